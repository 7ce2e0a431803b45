//! The record/replay cache ([`CachedModel`]): against a real HTTP server on loopback
//! ([`FakeServer`]) and scripted models; the keys, corrupt files, concurrent recorders.

use std::sync::Arc;

use colmin_llm::{ChatError, ChatModel, ChatRequest, Message, Role, ScriptedModel};
use colmin_models::{request_key, CacheEntry, CachedModel};
use colmin_openai::testserver::{FakeReply, FakeServer};
use serde_json::{json, Value};

use colmin_openai::testserver::{model_for, request, schema_request, MODEL};

#[test]
fn record_then_replay_without_the_server() {
    let dir = tempfile::tempdir().unwrap();
    let mut server = FakeServer::start(|req| {
        let last = req.body["messages"].as_array().and_then(|m| m.last()).cloned().unwrap_or(Value::Null);
        FakeReply::chat(&format!("answer to {}", last["content"].as_str().unwrap_or("?")))
    });
    let live: Arc<dyn ChatModel> = Arc::new(model_for(&server));
    let requests: Vec<ChatRequest> = (0..3)
        .map(|i| ChatRequest::new(Role::ALL[i], vec![Message::system("s"), Message::user(format!("question {i}"))]))
        .collect();
    let recorder = CachedModel::record(live, dir.path()).unwrap();
    assert_eq!(recorder.name(), MODEL);
    let recorded: Vec<_> = requests.iter().map(|r| recorder.chat(r).unwrap()).collect();
    // A second identical request is a hit: the server is not asked again.
    assert_eq!(recorder.chat(&requests[0]).unwrap(), recorded[0]);
    assert_eq!((recorder.hits(), recorder.misses()), (1, 3));
    assert_eq!(server.requests().len(), 3);
    server.stop();

    let replayer = CachedModel::replay(MODEL, dir.path()).unwrap();
    for (request, answer) in requests.iter().zip(&recorded) {
        assert_eq!(&replayer.chat(request).unwrap(), answer);
    }
    let file = replayer.path_for(&requests[1]);
    let key = request_key(MODEL, &requests[1]);
    assert_eq!(file, dir.path().join(&key[..2]).join(format!("{key}.json")));
    let entry = CacheEntry::read(&file).unwrap().unwrap();
    assert_eq!((entry.key.as_str(), entry.model.as_str(), entry.role), (key.as_str(), MODEL, Role::Candidates));
    assert_eq!(entry.request.messages, requests[1].messages);
    assert_eq!(entry.response.text, "answer to question 1");
    let raw: Value = serde_json::from_slice(&std::fs::read(&file).unwrap()).unwrap();
    let mut fields: Vec<&str> = raw.as_object().unwrap().keys().map(String::as_str).collect();
    fields.sort_unstable();
    assert_eq!(fields, ["key", "model", "request", "response", "role"]);
}

#[test]
fn replay_miss_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let replayer = CachedModel::replay("some-model", dir.path()).unwrap();
    let e = replayer.chat(&request()).unwrap_err();
    let ChatError::Refused(m) = &e else { panic!("{e:?}") };
    let key = request_key("some-model", &request());
    assert!(m.starts_with("replay: no recorded answer for") && m.contains(&key), "{m}");
    assert!(m.contains("negotiator") && m.contains("some-model"), "{m}");
    assert!(!e.is_retryable());
    let missing = dir.path().join("nope");
    assert!(matches!(CachedModel::replay("m", &missing), Err(ChatError::Refused(m)) if m.contains("does not exist")));
}

#[test]
fn keys_depend_on_what_reaches_the_model_only() {
    let base = schema_request();
    let key = request_key(MODEL, &base);
    let mut same = base.clone().with_context(json!({"speed": 3}));
    same.typed = Some(colmin_llm::TypedContext::new(5u32));
    assert_eq!(request_key(MODEL, &same), key, "contexts are not part of the key");
    assert_eq!(request_key(MODEL, &base.clone()), key);

    let mut variants = vec![request_key("other-model", &base)];
    let mut r = base.clone();
    r.messages.push(Message::user("more"));
    variants.push(request_key(MODEL, &r));
    let mut r = base.clone();
    r.messages[1].content.push('!');
    variants.push(request_key(MODEL, &r));
    let mut r = base.clone();
    r.role = Role::Consensus;
    variants.push(request_key(MODEL, &r));
    let mut r = base.clone();
    r.sampling.temperature = 0.5;
    variants.push(request_key(MODEL, &r));
    let mut r = base.clone();
    r.sampling.seed = Some(1);
    variants.push(request_key(MODEL, &r));
    let mut r = base.clone();
    r.sampling.max_tokens = 64;
    variants.push(request_key(MODEL, &r));
    let mut r = base.clone();
    r.response_schema = None;
    variants.push(request_key(MODEL, &r));
    let mut r = base.clone();
    r.response_schema = Some(json!({"type": "array"}).into());
    variants.push(request_key(MODEL, &r));
    let mut all = variants.clone();
    all.push(key.clone());
    all.sort();
    all.dedup();
    assert_eq!(all.len(), variants.len() + 1, "every variant has its own key");
}

#[test]
fn a_corrupt_cache_file_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let inner: Arc<dyn ChatModel> = Arc::new(ScriptedModel::from_fn("m", |_| Ok("fresh".into())));
    let recorder = CachedModel::record(inner, dir.path()).unwrap();
    let file = recorder.path_for(&request());
    std::fs::create_dir_all(file.parent().unwrap()).unwrap();
    std::fs::write(&file, "{\"key\": \"trunc").unwrap();
    for model in [recorder, CachedModel::replay("m", dir.path()).unwrap()] {
        let e = model.chat(&request()).unwrap_err();
        let ChatError::BadResponse(m) = &e else { panic!("{e:?}") };
        assert!(m.contains("corrupt") && m.contains(&file.display().to_string()), "{m}");
    }
    // A valid entry under the wrong key is corrupt too.
    let other = ChatRequest::new(Role::Consensus, vec![Message::user("other")]);
    let inner: Arc<dyn ChatModel> = Arc::new(ScriptedModel::from_fn("m", |_| Ok("x".into())));
    let recorder = CachedModel::record(inner, dir.path()).unwrap();
    recorder.chat(&other).unwrap();
    std::fs::copy(recorder.path_for(&other), &file).unwrap();
    let e = recorder.chat(&request()).unwrap_err();
    assert!(matches!(&e, ChatError::BadResponse(m) if m.contains("holds key")), "{e:?}");
}

#[test]
fn concurrent_recorders_of_one_key_are_safe() {
    let dir = tempfile::tempdir().unwrap();
    let inner: Arc<dyn ChatModel> = Arc::new(ScriptedModel::from_fn("m", |_| Ok("same".into())));
    let recorder = Arc::new(CachedModel::record(inner, dir.path()).unwrap());
    let threads: Vec<_> = (0..6)
        .map(|_| {
            let recorder = Arc::clone(&recorder);
            std::thread::spawn(move || {
                (0..5).map(|_| recorder.chat(&request()).map(|r| r.text)).collect::<Result<Vec<_>, _>>()
            })
        })
        .collect();
    for t in threads {
        assert!(t.join().unwrap().unwrap().iter().all(|t| t == "same"));
    }
    let file = recorder.path_for(&request());
    let folder: Vec<_> = std::fs::read_dir(file.parent().unwrap()).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(folder, std::slice::from_ref(&file), "one file, no temporary files left");
    assert_eq!(CacheEntry::read(&file).unwrap().unwrap().response.text, "same");
    // Errors are not recorded.
    let failing: Arc<dyn ChatModel> = Arc::new(ScriptedModel::from_fn("f", |_| Err(ChatError::Timeout("slow".into()))));
    let recorder = CachedModel::record(failing, dir.path()).unwrap();
    assert!(matches!(recorder.chat(&request()), Err(ChatError::Timeout(_))));
    assert!(!recorder.path_for(&request()).exists());
}
