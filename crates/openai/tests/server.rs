//! The HTTP backend and the doctor against a real HTTP server on loopback
//! ([`FakeServer`]). Every test is bounded: short timeouts, few retries, tiny backoffs.

use std::net::TcpListener;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use colmin_llm::{
    count_prompt_tokens, count_tokens, ChatError, ChatModel, ChatRequest, Message, Role, SamplingParams, UsageSource,
};
use colmin_openai::testserver::Dialect;
use colmin_openai::testserver::{FakeReply, FakeRequest, FakeServer};
use colmin_openai::{doctor, JsonMode, OutputForm, ServerErrorKind, ServerModel};
use serde_json::json;

use colmin_openai::forms::fits;
use colmin_openai::testserver::{config_for, instance, model_for, request, schema_request, schema_sent, MODEL};

/// A port nothing listens on.
fn dead_url() -> String {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    drop(listener);
    format!("http://127.0.0.1:{port}/v1")
}

fn chat_requests(server: &FakeServer) -> Vec<FakeRequest> {
    server.requests().into_iter().filter(|r| r.path == "/v1/chat/completions").collect()
}

#[test]
fn good_answer_with_server_usage() {
    let server = FakeServer::start(|_| FakeReply::chat("{\"go\": true}"));
    let model = model_for(&server);
    assert_eq!(model.name(), MODEL);
    let mut req = request();
    req.sampling = SamplingParams { temperature: 0.3, top_p: 0.9, max_tokens: 99, seed: Some(5) };
    let r = model.chat(&req).unwrap();
    assert_eq!(r.text, "{\"go\": true}");
    assert_eq!((r.usage.prompt_tokens, r.usage.completion_tokens), (11, 7));
    assert_eq!(r.usage_source, UsageSource::Server);
    assert_eq!(r.model, "fake-server");
    let seen = server.requests();
    assert_eq!(seen.len(), 1);
    let sent = &seen[0];
    assert_eq!((sent.method.as_str(), sent.path.as_str()), ("POST", "/v1/chat/completions"));
    assert_eq!(sent.header("content-type"), Some("application/json"));
    assert_eq!(sent.header("authorization"), None);
    assert_eq!(
        sent.body,
        json!({
            "model": MODEL,
            "messages": [{"role": "system", "content": "You negotiate."}, {"role": "user", "content": "cav1 and cav2 meet."}],
            "temperature": 0.3, "top_p": 0.9, "max_tokens": 99, "seed": 5, "stream": false
        })
    );
}

#[test]
fn trailing_slash_and_config_overrides() {
    let server = FakeServer::start(|_| FakeReply::chat("x"));
    let mut c = config_for(&format!("{}/", server.url()));
    c.temperature = Some(1.0);
    c.max_tokens = Some(7);
    c.seed = Some(42);
    let model = ServerModel::new(c).unwrap();
    model.chat(&request()).unwrap();
    let body = &server.requests()[0].body;
    assert_eq!(server.requests()[0].path, "/v1/chat/completions");
    assert_eq!((&body["temperature"], &body["max_tokens"], &body["seed"]), (&json!(1.0), &json!(7), &json!(42)));
    assert_eq!(body["top_p"], json!(1.0));
}

#[test]
fn answer_without_usage_is_counted_with_bpe() {
    let server = FakeServer::start(|_| FakeReply::chat_no_usage("{\"go\": false, \"why\": \"cav2 has priority\"}"));
    let r = model_for(&server).chat(&request()).unwrap();
    assert_eq!(r.usage_source, UsageSource::Counted);
    assert_eq!(Some(r.usage.completion_tokens), count_tokens(&r.text));
    assert_eq!(Some(r.usage.prompt_tokens), count_prompt_tokens(&request().messages));
    // No `model` in the answer: the configured one.
    assert_eq!(r.model, MODEL);
}

#[test]
fn tolerant_reading_of_odd_answers() {
    let bodies = [
        (json!({"choices": [{"message": {"role": "assistant", "content": null}, "finish_reason": ""}]}), ""),
        (json!({"choices": [{"message": {"role": "assistant"}}], "extra": {"x": 1}}), ""),
        (json!({"choices": [{"message": {"content": ""}, "finish_reason": null}], "usage": null}), ""),
        (
            json!({"choices": [{"message": {"content": [{"type": "text", "text": "a"}, {"type": "text", "text": "b"}]}}]}),
            "ab",
        ),
        (json!({"choices": [{"text": "legacy"}]}), "legacy"),
        (
            json!({"choices": [{"message": {"content": "z"}}], "usage": {"prompt_tokens": 0, "completion_tokens": 0}}),
            "z",
        ),
    ];
    let index = Arc::new(AtomicUsize::new(0));
    let served = bodies.clone();
    let counter = Arc::clone(&index);
    let server = FakeServer::start(move |_| FakeReply::json(served[counter.fetch_add(1, Ordering::SeqCst)].0.clone()));
    let model = model_for(&server);
    for (body, text) in &bodies {
        let r = model.chat(&request()).unwrap_or_else(|e| panic!("{body}: {e}"));
        assert_eq!(r.text, *text, "{body}");
        assert_eq!(r.usage_source, UsageSource::Counted, "{body}");
    }
}

#[test]
fn json_schema_is_sent_and_acceptance_remembered() {
    let server = FakeServer::start(|_| FakeReply::chat("{\"go\": true}"));
    let model = model_for(&server);
    assert_eq!(model.json_mode_supported(), None);
    model.chat(&request()).unwrap();
    assert_eq!(model.json_mode_supported(), None, "no schema, nothing learnt");
    model.chat(&schema_request()).unwrap();
    assert_eq!(model.json_mode_supported(), Some(true));
    let seen = server.requests();
    assert!(seen[0].body.get("response_format").is_none());
    assert_eq!(
        seen[1].body["response_format"],
        json!({"type": "json_schema", "json_schema": {"name": "negotiator", "schema": schema_request().response_schema, "strict": true}})
    );
}

/// What a model writes when nothing constrains it: JSON, but not of the schema asked for
/// (`go` is not a boolean, and there is a key no schema allows).
const LOOSE: &str = "{\"go\": \"yes\", \"aside\": \"written freely\"}";

/// A server of `dialect`: where it constrains the answer, a value that fits the schema sent
/// ([`instance`]); where not, [`LOOSE`] (whether constrained or not is recorded).
fn dialect_server(dialect: Dialect) -> (FakeServer, Arc<Mutex<Vec<bool>>>) {
    let constrained = Arc::new(Mutex::new(Vec::new()));
    let seen = Arc::clone(&constrained);
    let server = FakeServer::start(move |req| {
        if req.path == "/v1/models" {
            return FakeReply::models(&[MODEL]);
        }
        match dialect.judge(&req.body) {
            Ok(c) => {
                seen.lock().unwrap().push(c);
                match schema_sent(&req.body).filter(|_| c) {
                    Some(schema) => FakeReply::chat(&instance(schema).to_string()),
                    None => FakeReply::chat(LOOSE),
                }
            }
            Err(refusal) => refusal,
        }
    });
    (server, constrained)
}

/// A tight per-request schema, as the negotiation sends for a server's constraint.
fn tight() -> serde_json::Value {
    json!({"type": "object", "properties": {"go": {"type": "boolean"}}, "required": ["go"], "additionalProperties": false})
}

/// The structured-output form of each chat request a server got.
fn forms_sent(server: &FakeServer) -> Vec<&'static str> {
    chat_requests(server)
        .iter()
        .map(|r| match r.body.get("response_format").and_then(|f| f["type"].as_str()) {
            Some("json_schema") => "json_schema",
            Some("json_object") => "json_object",
            _ if r.body.get("guided_json").is_some() => "guided_json",
            _ => "none",
        })
        .collect()
}

#[test]
fn each_dialect_gets_the_form_it_takes_once_negotiated() {
    use OutputForm::*;
    // An older vLLM takes `json_object` as plain JSON mode, the schema unread: its answer does
    // not fit, so the request goes again in `guided_json`, whose answer fits, and that form is
    // kept. llama-cpp-python's `json_object` constrains: its answers fit, nothing more is sent.
    type Case = (Dialect, OutputForm, Vec<&'static str>, Vec<bool>, Vec<OutputForm>, Vec<OutputForm>);
    let cases: [Case; 4] = [
        (Dialect::OpenAi, JsonSchema, vec!["json_schema"], vec![true, true], vec![], vec![]),
        (
            Dialect::LlamaCppPython,
            JsonObject,
            vec!["json_schema", "json_object"],
            vec![true, true],
            vec![JsonSchema],
            vec![],
        ),
        (
            Dialect::GuidedJsonOnly,
            GuidedJson,
            vec!["json_schema", "json_object", "guided_json"],
            vec![false, true, true],
            vec![JsonSchema],
            vec![JsonObject],
        ),
        (
            Dialect::Plain,
            None,
            vec!["json_schema", "json_object", "guided_json", "none"],
            vec![false, false],
            vec![JsonSchema, JsonObject, GuidedJson],
            vec![],
        ),
    ];
    for (dialect, form, first_call, constrained_seen, refused, ignored) in cases {
        let (server, constrained) = dialect_server(dialect);
        let model = model_for(&server);
        let mut req = schema_request();
        req.constraint_schema = Some(tight());
        for call in 0..2 {
            let answer = model.chat(&req).unwrap();
            let text = answer.text;
            // What the caller gets fits the schema wherever the server can constrain at all.
            assert_eq!(fits(&text, &tight()), form != None, "{dialect:?} call {call}: {text}");
            // Its usage is every answered request's (11 + 7 tokens each): the json_object
            // answer that was asked again in guided_json ran on the server too.
            let answered = if dialect == Dialect::GuidedJsonOnly && call == 0 { 2 } else { 1 };
            assert_eq!(
                (answer.usage.prompt_tokens, answer.usage.completion_tokens),
                (11 * answered, 7 * answered),
                "{dialect:?} call {call}"
            );
        }
        assert_eq!(model.output_form(), Some(form), "{dialect:?}");
        assert_eq!(model.json_mode_supported(), Some(form != None), "{dialect:?}");
        assert_eq!((model.refused_forms(), model.ignored_forms()), (refused, ignored), "{dialect:?}");
        let mut expected = first_call.clone();
        expected.push(form.as_str());
        assert_eq!(forms_sent(&server), expected, "{dialect:?}: refusals not retried as faults, the form remembered");
        assert_eq!(*constrained.lock().unwrap(), constrained_seen, "{dialect:?}");
        // The tight per-request schema is what the server gets.
        let last = chat_requests(&server).pop().unwrap().body;
        assert_eq!(schema_sent(&last).cloned(), (form != None).then(tight), "{dialect:?}");
    }
    let (server, constrained) = dialect_server(Dialect::GuidedJsonOnly);
    let mut c = config_for(&server.url());
    c.json_mode = JsonMode::GuidedJson;
    ServerModel::new(c).unwrap().chat(&schema_request()).unwrap();
    assert_eq!((forms_sent(&server), constrained.lock().unwrap().clone()), (vec!["guided_json"], vec![true]));
}

/// A llama-cpp-python server (its `json_object` constrains, `guided_json` is ignored) whose
/// model answers the `json_object` requests numbered in `odd` (from 0) off the schema anyway,
/// the one numbered in `cut` cut off at `max_tokens`.
fn badly_writing_llama(odd: &'static [usize], cut: &'static [usize]) -> FakeServer {
    let n = Arc::new(AtomicUsize::new(0));
    FakeServer::start(move |req| match Dialect::LlamaCppPython.judge(&req.body) {
        Err(refusal) => refusal,
        Ok(false) => FakeReply::chat(LOOSE),
        Ok(true) => {
            let i = n.fetch_add(1, Ordering::SeqCst);
            if cut.contains(&i) {
                let mut reply = FakeReply::chat("{\"go\": tr");
                if let FakeReply::Json { body, .. } = &mut reply {
                    body["choices"][0]["finish_reason"] = json!("length");
                }
                reply
            } else if odd.contains(&i) {
                FakeReply::chat(LOOSE)
            } else {
                FakeReply::chat(&instance(schema_sent(&req.body).unwrap()).to_string())
            }
        }
    })
}

#[test]
fn an_odd_answer_under_a_json_object_that_constrains_costs_one_guided_json_request_and_keeps_the_form() {
    // Request 0 is cut off (no evidence), 1 and 2 miss the schema, 3 fits.
    let server = badly_writing_llama(&[1, 2], &[0]);
    let model = model_for(&server);
    let mut req = schema_request();
    req.constraint_schema = Some(tight());
    let answers: Vec<_> = (0..4).map(|_| model.chat(&req).unwrap()).collect();
    let tokens: Vec<u64> = answers.iter().map(|a| a.usage.prompt_tokens + a.usage.completion_tokens).collect();
    assert_eq!(tokens, [18, 36, 18, 18], "the guided_json request's tokens are counted with the answer kept");
    let texts: Vec<String> = answers.into_iter().map(|a| a.text).collect();
    assert_eq!(texts[0], "{\"go\": tr", "a cut-off answer is returned as it is");
    assert_eq!(texts[1..3], [LOOSE, LOOSE], "guided_json did no better: the form's own answer");
    assert!(fits(&texts[3], &tight()));
    assert_eq!(
        forms_sent(&server),
        ["json_schema", "json_object", "json_object", "guided_json", "json_object", "json_object"],
        "one guided_json request, for the first answer that missed (not the cut-off one)"
    );
    assert_eq!(model.output_form(), Some(OutputForm::JsonObject));
    assert_eq!(model.json_mode_supported(), Some(true));
    assert!(model.ignored_forms().is_empty());
    // Without guided_json in the mode, nothing is sent again.
    let server = badly_writing_llama(&[0], &[]);
    let mut c = config_for(&server.url());
    c.json_mode = JsonMode::JsonObject;
    assert_eq!(ServerModel::new(c).unwrap().chat(&req).unwrap().text, LOOSE);
    assert_eq!(forms_sent(&server), ["json_object"]);
}

#[test]
fn json_object_ignored_and_guided_json_refused_keeps_json_object() {
    // json_schema refused, json_object read as plain JSON mode, guided_json unknown.
    let server = FakeServer::start(|req| {
        if req.body.get("guided_json").is_some() {
            return FakeReply::status(400, "Unrecognized request argument supplied: guided_json");
        }
        match Dialect::GuidedJsonOnly.judge(&req.body) {
            Err(refusal) => refusal,
            Ok(_) => FakeReply::chat(LOOSE),
        }
    });
    let model = model_for(&server);
    let mut req = schema_request();
    req.constraint_schema = Some(tight());
    assert_eq!(model.chat(&req).unwrap().text, LOOSE);
    assert_eq!(model.chat(&req).unwrap().text, LOOSE);
    assert_eq!(forms_sent(&server), ["json_schema", "json_object", "guided_json", "json_object"]);
    assert_eq!(model.refused_forms(), [OutputForm::JsonSchema, OutputForm::GuidedJson]);
    assert_eq!(model.output_form(), Some(OutputForm::JsonObject));
}

#[test]
fn concurrent_calls_to_a_server_that_ignores_json_object_all_get_constrained_answers() {
    let (server, _) = dialect_server(Dialect::GuidedJsonOnly);
    let model = Arc::new(model_for(&server));
    let mut req = schema_request();
    req.constraint_schema = Some(tight());
    let threads: Vec<_> = (0..6)
        .map(|_| {
            let (model, req) = (Arc::clone(&model), req.clone());
            std::thread::spawn(move || model.chat(&req).map(|r| r.text))
        })
        .collect();
    for t in threads {
        let text = t.join().unwrap().unwrap();
        assert!(fits(&text, &tight()), "{text}");
    }
    assert_eq!(model.output_form(), Some(OutputForm::GuidedJson));
    assert_eq!(model.ignored_forms(), [OutputForm::JsonObject]);
    let sent = forms_sent(&server);
    let json_objects = sent.iter().filter(|f| **f == "json_object").count();
    let guided = sent.iter().filter(|f| **f == "guided_json").count();
    assert_eq!(guided, 6, "{sent:?}: every call's answer in guided_json");
    assert!((1..=6).contains(&json_objects), "{sent:?}");
    // Later calls go straight to it.
    model.chat(&req).unwrap();
    assert_eq!(forms_sent(&server).last(), Some(&"guided_json"));
}

#[test]
fn llama_cpp_python_gets_string_lengths_its_grammar_parser_takes() {
    // Its server dies on a `maxLength` over 256 (the deep reflection's rule allows 300): the
    // json_object form caps them, and the answer comes back constrained, not as a fallback.
    let (server, constrained) = dialect_server(Dialect::LlamaCppPython);
    let model = model_for(&server);
    let mut req = schema_request();
    let schema = json!({"type": "object", "required": ["new_rule", "mistake"], "properties": {
        "new_rule": {"type": "string", "maxLength": 300},
        "mistake": {"type": "string", "maxLength": 120},
        "rules": {"type": "array", "items": {"type": "string", "maxLength": 1000}, "maxItems": 300}}});
    req.constraint_schema = Some(schema.clone());
    assert!(Dialect::LlamaCppPython
        .judge(&json!({"response_format": {"type": "json_object", "schema": schema}}))
        .is_err());
    model.chat(&req).unwrap();
    model.chat(&req).unwrap();
    assert_eq!(model.output_form(), Some(OutputForm::JsonObject));
    assert_eq!(*constrained.lock().unwrap(), [true, true]);
    let sent = chat_requests(&server).pop().unwrap().body["response_format"]["schema"].clone();
    assert_eq!(sent["properties"]["new_rule"]["maxLength"], 256);
    assert_eq!(sent["properties"]["mistake"]["maxLength"], 120, "a length within the limit is kept");
    assert_eq!(sent["properties"]["rules"]["items"]["maxLength"], 256);
    assert_eq!(sent["properties"]["rules"]["maxItems"], 300, "only string lengths are capped");
    assert_eq!(sent["required"], schema["required"]);
    // Servers of the other forms get the schema as it is.
    let (server, _) = dialect_server(Dialect::OpenAi);
    model_for(&server).chat(&req).unwrap();
    let body = chat_requests(&server).pop().unwrap().body;
    assert_eq!(body["response_format"]["json_schema"]["schema"], schema);
}

#[test]
fn a_400_without_a_reason_is_blamed_on_a_form_only_once_another_works() {
    let server = FakeServer::start(|req| {
        if req.body.get("response_format").is_some() {
            FakeReply::status(422, "bad request")
        } else {
            FakeReply::chat("{\"go\": true}")
        }
    });
    let model = model_for(&server);
    model.chat(&schema_request()).unwrap();
    assert_eq!(model.output_form(), Some(OutputForm::GuidedJson));
    assert_eq!(model.refused_forms(), [OutputForm::JsonSchema, OutputForm::JsonObject]);
    // A 400 that is about nothing of the kind: no form is blamed.
    let server = FakeServer::start(|_| FakeReply::status(400, "context length exceeded"));
    let model = model_for(&server);
    let e = model.chat(&schema_request()).unwrap_err();
    assert!(matches!(&e, ChatError::Refused(m) if m.contains("context length exceeded")), "{e}");
    assert_eq!(model.output_form(), None);
    assert!(model.refused_forms().is_empty());
    assert_eq!(server.requests().len(), 4, "each form once, then the error");
}

#[test]
fn required_and_forced_json_modes_fail_clearly() {
    let (server, _) = dialect_server(Dialect::Plain);
    let mut c = config_for(&server.url());
    c.json_mode = JsonMode::Required;
    let model = ServerModel::new(c.clone()).unwrap();
    let e = model.chat(&schema_request()).unwrap_err();
    let ChatError::Refused(message) = &e else { panic!("{e:?}") };
    assert!(message.contains("required") && message.contains("guided_json"), "{message}");
    assert_eq!(forms_sent(&server), ["json_schema", "json_object", "guided_json"], "not retried");
    assert_eq!(model.json_mode_supported(), None);
    // Then at once, sending nothing.
    assert!(model.chat(&schema_request()).is_err());
    assert_eq!(chat_requests(&server).len(), 3);
    // Without a schema there is nothing to require.
    assert!(model.chat(&request()).is_ok());
    // A forced form is the only one sent.
    let (server, _) = dialect_server(Dialect::LlamaCppPython);
    c = config_for(&server.url());
    c.json_mode = JsonMode::JsonObject;
    let model = ServerModel::new(c.clone()).unwrap();
    model.chat(&schema_request()).unwrap();
    assert_eq!(forms_sent(&server), ["json_object"]);
    c.json_mode = JsonMode::JsonSchema;
    let e = ServerModel::new(c).unwrap().chat(&schema_request()).unwrap_err().to_string();
    assert!(e.contains("json_schema") && e.contains("500") && e.contains("response_format"), "{e}");
}

#[test]
fn json_mode_off_never_sends_it() {
    let server = FakeServer::start(|_| FakeReply::chat("{}"));
    let mut c = config_for(&server.url());
    c.json_mode = JsonMode::Off;
    let model = ServerModel::new(c).unwrap();
    model.chat(&schema_request()).unwrap();
    assert!(server.requests()[0].body.get("response_format").is_none());
    assert_eq!(model.json_mode_supported(), Some(false), "answered in no form: not constrained");
}

#[test]
fn server_errors_are_retried_with_backoff() {
    let calls = Arc::new(AtomicUsize::new(0));
    let counter = Arc::clone(&calls);
    let server = FakeServer::start(move |_| match counter.fetch_add(1, Ordering::SeqCst) {
        0 => FakeReply::status(500, "overloaded"),
        1 => FakeReply::status(503, "loading"),
        _ => FakeReply::chat("ok"),
    });
    let delays = Arc::new(Mutex::new(Vec::new()));
    let record = Arc::clone(&delays);
    let mut c = config_for(&server.url());
    c.backoff_initial_s = 0.5;
    c.backoff_max_s = 8.0;
    let model = ServerModel::new(c).unwrap().with_sleep(move |d| record.lock().unwrap().push(d));
    assert_eq!(model.chat(&request()).unwrap().text, "ok");
    assert_eq!(*delays.lock().unwrap(), [Duration::from_millis(500), Duration::from_secs(1)]);
    assert_eq!(server.requests().len(), 3);
}

#[test]
fn retries_give_up_with_the_last_error() {
    let server = FakeServer::start(|_| FakeReply::status(502, "upstream down"));
    let model = model_for(&server);
    let e = model.chat(&request()).unwrap_err();
    assert!(e.is_retryable());
    let ChatError::Unavailable(m) = &e else { panic!("{e:?}") };
    assert!(m.contains("502") && m.contains("upstream down") && m.contains("after 3 attempts"), "{m}");
    assert_eq!(server.requests().len(), 3);
}

#[test]
fn too_many_requests_waits_for_retry_after() {
    let calls = Arc::new(AtomicUsize::new(0));
    let counter = Arc::clone(&calls);
    let server = FakeServer::start(move |_| {
        if counter.fetch_add(1, Ordering::SeqCst) == 0 {
            FakeReply::status(429, "slow down").with_header("Retry-After", "1")
        } else {
            FakeReply::chat("ok")
        }
    });
    let model = model_for(&server);
    let start = Instant::now();
    assert_eq!(model.chat(&request()).unwrap().text, "ok");
    let waited = start.elapsed();
    assert!(waited >= Duration::from_millis(950) && waited < Duration::from_secs(3), "{waited:?}");
}

#[test]
fn retry_after_is_capped() {
    let server = FakeServer::start(|_| FakeReply::status(429, "later").with_header("Retry-After", "3600"));
    let delays = Arc::new(Mutex::new(Vec::new()));
    let record = Arc::clone(&delays);
    let mut c = config_for(&server.url());
    c.max_retries = 1;
    c.retry_after_max_s = 2.0;
    let model = ServerModel::new(c).unwrap().with_sleep(move |d| record.lock().unwrap().push(d));
    let e = model.chat(&request()).unwrap_err();
    assert!(matches!(&e, ChatError::Unavailable(m) if m.contains("429")), "{e}");
    assert_eq!(*delays.lock().unwrap(), [Duration::from_secs(2)]);
}

#[test]
fn a_hanging_server_times_out_after_retries() {
    let server = FakeServer::start(|_| FakeReply::Hang);
    let mut c = config_for(&server.url());
    c.timeout_s = 1.0;
    c.max_retries = 1;
    let model = ServerModel::new(c).unwrap();
    let start = Instant::now();
    let e = model.chat(&request()).unwrap_err();
    let took = start.elapsed();
    let ChatError::Timeout(m) = &e else { panic!("{e:?}") };
    assert!(m.contains("1 s") && m.contains("after 2 attempts"), "{m}");
    assert!(took >= Duration::from_millis(1900) && took < Duration::from_secs(5), "{took:?}");
    assert_eq!(server.requests().len(), 2);
}

#[test]
fn a_slow_answer_within_the_timeout_succeeds() {
    let server = FakeServer::start(|_| FakeReply::chat("late but fine").with_delay(Duration::from_millis(400)));
    let mut c = config_for(&server.url());
    c.timeout_s = 3.0;
    let start = Instant::now();
    let r = ServerModel::new(c).unwrap().chat(&request()).unwrap();
    assert_eq!(r.text, "late but fine");
    assert!(start.elapsed() >= Duration::from_millis(400));
    assert_eq!(server.requests().len(), 1);
}

#[test]
fn connection_refused_is_unavailable() {
    let mut c = config_for(&dead_url());
    c.max_retries = 1;
    let e = ServerModel::new(c).unwrap().chat(&request()).unwrap_err();
    assert!(e.is_retryable());
    let ChatError::Unavailable(m) = &e else { panic!("{e:?}") };
    assert!(m.contains("refused") && m.contains("127.0.0.1"), "{m}");
}

#[test]
fn a_closed_connection_is_unavailable_and_retried() {
    let calls = Arc::new(AtomicUsize::new(0));
    let counter = Arc::clone(&calls);
    let server = FakeServer::start(move |_| {
        if counter.fetch_add(1, Ordering::SeqCst) == 0 {
            FakeReply::Close
        } else {
            FakeReply::chat("second time")
        }
    });
    assert_eq!(model_for(&server).chat(&request()).unwrap().text, "second time");
    let server = FakeServer::start(|_| FakeReply::Close);
    let e = model_for(&server).chat(&request()).unwrap_err();
    assert!(matches!(e, ChatError::Unavailable(_)), "{e:?}");
}

#[test]
fn every_attempt_says_how_many_came_before_it() {
    let calls = Arc::new(AtomicUsize::new(0));
    let counter = Arc::clone(&calls);
    let server = FakeServer::start(move |_| match counter.fetch_add(1, Ordering::SeqCst) {
        0 => FakeReply::status(500, "overloaded"),
        1 => FakeReply::Close,
        _ => FakeReply::chat("ok"),
    });
    let model = model_for(&server);
    assert_eq!(model.chat(&request()).unwrap().text, "ok");
    assert_eq!(model.chat(&request()).unwrap().text, "ok");
    let retries: Vec<Option<String>> =
        chat_requests(&server).iter().map(|r| r.header(colmin_openai::RETRY_HEADER).map(str::to_string)).collect();
    let expected: Vec<Option<String>> = ["0", "1", "2", "0"].iter().map(|s| Some(s.to_string())).collect();
    assert_eq!(retries, expected);
    // The same body each time: the header is what tells a retry from another call.
    let bodies: Vec<String> = chat_requests(&server).iter().map(|r| r.raw_body.clone()).collect();
    assert!(bodies.windows(2).all(|w| w[0] == w[1]));
}

#[test]
fn an_answer_cut_off_mid_body_is_unavailable_and_retried_and_a_stall_times_out() {
    let calls = Arc::new(AtomicUsize::new(0));
    let counter = Arc::clone(&calls);
    let whole = json!({"choices": [{"message": {"role": "assistant", "content": "complete"}}]}).to_string();
    let server = FakeServer::start(move |_| {
        if counter.fetch_add(1, Ordering::SeqCst) == 0 {
            FakeReply::Truncated { body: whole.clone(), sent: whole.len() / 2 }
        } else {
            FakeReply::chat("second time")
        }
    });
    assert_eq!(model_for(&server).chat(&request()).unwrap().text, "second time");
    let cut = FakeServer::start(|_| FakeReply::Truncated { body: "{\"choices\": []}".into(), sent: 3 });
    let e = model_for(&cut).chat(&request()).unwrap_err();
    assert!(matches!(e, ChatError::Unavailable(_)), "{e:?}");
    let stall = FakeServer::start(|_| FakeReply::Stall);
    let mut c = config_for(&stall.url());
    c.timeout_s = 0.5;
    c.max_retries = 0;
    let e = ServerModel::new(c).unwrap().chat(&request()).unwrap_err();
    assert!(matches!(e, ChatError::Timeout(_)), "{e:?}");
    // The client gave up and hung up: the server's side of the stall ends with it.
    let t0 = Instant::now();
    while stall.open_connections() > 0 && t0.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(stall.open_connections(), 0);
}

#[test]
fn a_body_announced_over_the_limit_is_refused_at_once_without_reading_it() {
    // The head says 5 MiB; a few bytes come, then nothing until the client gives up.
    let server = FakeServer::start(|_| FakeReply::Truncated { body: "x".repeat(5 << 20), sent: 100 });
    let mut c = config_for(&server.url());
    c.timeout_s = 2.0;
    let start = Instant::now();
    let e = ServerModel::new(c).unwrap().chat(&request()).unwrap_err();
    let ChatError::BadResponse(m) = &e else { panic!("{e:?}") };
    assert!(m.contains("too large (over 4 MiB)"), "{m}");
    assert_eq!(server.requests().len(), 1, "not retried");
    assert!(start.elapsed() < Duration::from_secs(2), "refused before the timeout");
}

#[test]
fn client_errors_are_refused_without_retry() {
    let server = FakeServer::start(|req| match req.body["model"].as_str() {
        Some("missing") => FakeReply::status(404, "The model `missing` does not exist."),
        _ => FakeReply::Raw {
            status: 413,
            body: format!("request too big {}", "x".repeat(2000)),
            headers: vec![],
            delay: Duration::ZERO,
        },
    });
    let mut c = config_for(&server.url());
    c.model = "missing".into();
    let e = ServerModel::new(c).unwrap().chat(&request()).unwrap_err();
    let ChatError::Refused(m) = &e else { panic!("{e:?}") };
    assert!(m.contains("404") && m.contains("unknown model `missing`") && m.contains("base URL"), "{m}");
    assert!(m.contains("does not exist"), "{m}");
    let e = model_for(&server).chat(&request()).unwrap_err();
    let ChatError::Refused(m) = &e else { panic!("{e:?}") };
    assert!(m.contains("413") && m.contains("request too big"), "{m}");
    assert!(m.len() < 500, "the body is cut: {} bytes", m.len());
    assert_eq!(server.requests().len(), 2);
}

#[test]
fn redirects_are_reported_not_followed() {
    let server = FakeServer::start(|_| {
        FakeReply::status(308, "moved").with_header("Location", "https://elsewhere.invalid/v1/chat/completions")
    });
    let e = model_for(&server).chat(&request()).unwrap_err();
    assert!(
        matches!(&e, ChatError::Refused(m) if m.contains("308 Permanent Redirect") && m.contains("https://elsewhere.invalid")),
        "{e:?}"
    );
    assert_eq!(server.requests().len(), 1);
}

#[test]
fn unreadable_answers_are_bad_responses() {
    let server = FakeServer::start(|req| match req.body["messages"][0]["content"].as_str() {
        Some("html") => {
            FakeReply::Raw { status: 200, body: "<html>hi</html>".into(), headers: vec![], delay: Duration::ZERO }
        }
        Some("error") => FakeReply::json(json!({"error": {"message": "model crashed"}})),
        Some("big") => FakeReply::Raw {
            status: 200,
            body: format!("{{\"choices\": [{{\"message\": {{\"content\": \"{}\"}}}}]}}", "a".repeat(5 << 20)),
            headers: vec![],
            delay: Duration::ZERO,
        },
        _ => FakeReply::json(json!({"choices": []})),
    });
    let model = model_for(&server);
    let ask = |what: &str| model.chat(&ChatRequest::new(Role::Consensus, vec![Message::user(what)])).unwrap_err();
    for (what, needle) in
        [("html", "not JSON"), ("error", "model crashed"), ("big", "too large"), ("none", "no choices")]
    {
        let e = ask(what);
        assert!(matches!(&e, ChatError::BadResponse(m) if m.contains(needle)), "{what}: {e:?}");
    }
    assert_eq!(server.requests().len(), 4, "bad responses are not retried");
}

#[test]
fn requests_in_flight_are_bounded() {
    let current = Arc::new(AtomicUsize::new(0));
    let peak = Arc::new(AtomicUsize::new(0));
    let (c2, p2) = (Arc::clone(&current), Arc::clone(&peak));
    let server = FakeServer::start(move |_| {
        let now = c2.fetch_add(1, Ordering::SeqCst) + 1;
        p2.fetch_max(now, Ordering::SeqCst);
        std::thread::sleep(Duration::from_millis(60));
        c2.fetch_sub(1, Ordering::SeqCst);
        FakeReply::chat("done")
    });
    let mut c = config_for(&server.url());
    c.max_in_flight = 2;
    let model = Arc::new(ServerModel::new(c).unwrap());
    let threads: Vec<_> = (0..8)
        .map(|_| {
            let model = Arc::clone(&model);
            std::thread::spawn(move || model.chat(&request()).map(|r| r.text))
        })
        .collect();
    for t in threads {
        assert_eq!(t.join().unwrap().unwrap(), "done");
    }
    assert_eq!(server.requests().len(), 8);
    let peak = peak.load(Ordering::SeqCst);
    assert!((1..=2).contains(&peak), "peak {peak}");
}

#[test]
fn list_models() {
    let server = FakeServer::start(|req| match (req.method.as_str(), req.path.as_str()) {
        ("GET", "/v1/models") => FakeReply::models(&["qwen-3b", "llama-8b"]),
        _ => FakeReply::status(404, "no"),
    });
    assert_eq!(model_for(&server).list_models().unwrap(), ["qwen-3b", "llama-8b"]);
    let wrong = ServerModel::new(config_for(&format!("{}/api", server.url()))).unwrap();
    let e = wrong.list_models().unwrap_err();
    assert!(matches!(&e, ChatError::Refused(m) if m.contains("404") && m.contains("base URL")), "{e:?}");
}

// ---- doctor ----

fn openai_like(models: &'static [&'static str], text: &'static str) -> FakeServer {
    FakeServer::start(move |req| {
        if req.path == "/v1/models" {
            return FakeReply::models(models);
        }
        match req.body["model"].as_str() {
            Some(m) if models.contains(&m) => FakeReply::chat(text),
            Some(m) => FakeReply::status(404, &format!("The model `{m}` does not exist.")),
            None => FakeReply::status(400, "no model"),
        }
    })
}

#[test]
fn doctor_on_a_good_server() {
    let server = openai_like(&["a", MODEL], "{\"ok\": true}");
    let report = doctor(&config_for(&server.url()));
    assert_eq!(report.problem(), None, "{report}");
    assert_eq!(report.listed(), Some(&["a".to_string(), MODEL.to_string()][..]));
    assert_eq!(report.probes.len(), Role::ALL.len());
    for (probe, role) in report.probes.iter().zip(Role::ALL) {
        assert_eq!(probe.role, role);
        let answer = probe.outcome.as_ref().unwrap();
        assert!(answer.parsed_json);
        assert_eq!(answer.usage_source, UsageSource::Server);
        assert_eq!(probe.json_mode, Some(true));
        assert!(probe.latency_ms >= 0.0);
    }
    let text = report.to_string();
    assert!(
        text.contains("2 listed")
            && text.contains("shallow_reflection")
            && text.contains("structured output json_schema"),
        "{text}"
    );
    // Probes carry the schema.
    let probes = chat_requests(&server);
    assert_eq!(probes.len(), 5);
    assert!(probes.iter().all(|r| r.body.get("response_format").is_some()));
}

#[test]
fn doctor_on_a_server_that_wants_a_key() {
    let server = FakeServer::start(|_| FakeReply::status(401, "Invalid API key"));
    let report = doctor(&config_for(&server.url()));
    let problem = report.problem().unwrap();
    assert!(problem.contains("401") && problem.contains("$COLMIN_TEST_KEY_THAT_IS_NEVER_SET"), "{problem}");
    assert!(problem.contains("not set"), "{problem}");
    assert!(report.probes.is_empty(), "probes are skipped");
    assert_eq!(server.requests().len(), 1);
    assert!(report.to_string().contains("skipped"));
}

#[test]
fn doctor_on_an_unknown_model() {
    let server = openai_like(&["m1", "m2", "m3", "m4", "m5", "m6", "m7"], "{\"ok\": true}");
    let report = doctor(&config_for(&server.url()));
    let problem = report.problem().unwrap();
    assert!(problem.contains("unknown model `test-model`"), "{problem}");
    assert!(problem.contains("m1, m2, m3, m4, m5 (and 2 more)"), "{problem}");
    assert!(report.probes.iter().all(|p| matches!(&p.outcome, Err(e) if e.kind == ServerErrorKind::NotFound)));
}

#[test]
fn doctor_on_a_dead_url() {
    let url = dead_url();
    let start = Instant::now();
    let report = doctor(&config_for(&url));
    assert!(start.elapsed() < Duration::from_secs(3));
    let problem = report.problem().unwrap();
    assert!(problem.contains("cannot reach") && problem.contains(url.as_str()), "{problem}");
    assert!(report.probes.is_empty());
}

#[test]
fn doctor_on_a_model_that_does_not_write_json() {
    let server = openai_like(&[MODEL], "Sure! I would be glad to help with that.");
    let report = doctor(&config_for(&server.url()));
    let problem = report.problem().unwrap();
    assert!(problem.contains("not JSON") && problem.contains("glad to help"), "{problem}");
}

#[test]
fn doctor_without_json_mode_support() {
    let (server, _) = dialect_server(Dialect::Plain);
    let report = doctor(&config_for(&server.url()));
    assert_eq!(report.problem(), None, "{report}");
    assert!(report.probes.iter().all(|p| p.json_mode == Some(false)));
    assert!(report.to_string().contains("structured output none"), "{report}");
    assert_eq!(chat_requests(&server).len(), 8, "only the first probe tried the forms");
}

#[test]
fn after_three_unreachable_calls_a_dead_server_is_tried_once_per_call_without_backoff() {
    let sleeps = Arc::new(AtomicUsize::new(0));
    let counter = Arc::clone(&sleeps);
    let mut c = config_for(&dead_url());
    c.max_retries = 3;
    let m = ServerModel::new(c).unwrap().with_sleep(move |_| {
        counter.fetch_add(1, Ordering::SeqCst);
    });
    for _ in 0..3 {
        assert!(m.chat(&request()).is_err());
    }
    assert_eq!(sleeps.load(Ordering::SeqCst), 9, "three calls, three retries each");
    let e = m.chat(&request()).unwrap_err();
    assert_eq!(sleeps.load(Ordering::SeqCst), 9, "the fourth is not retried");
    assert!(e.to_string().contains("not retried"), "{e}");
    // A server that comes back is noticed by the next call (each call still tries once).
    let calls = Arc::new(AtomicUsize::new(0));
    let seen = Arc::clone(&calls);
    let server = FakeServer::start(move |_| {
        if seen.fetch_add(1, Ordering::SeqCst) < 3 {
            FakeReply::Close
        } else {
            FakeReply::chat("back")
        }
    });
    let mut c = config_for(&server.url());
    c.max_retries = 0;
    let m = ServerModel::new(c).unwrap();
    for _ in 0..3 {
        assert!(m.chat(&request()).is_err());
    }
    assert_eq!(m.chat(&request()).unwrap().text, "back");
}

#[test]
fn a_deadline_bounds_the_wait_and_the_retries_and_the_server_sees_the_disconnect() {
    let server = FakeServer::start(|_| FakeReply::Stall);
    let mut c = config_for(&server.url());
    (c.timeout_s, c.max_retries) = (5.0, 4);
    let model = ServerModel::new(c.clone()).unwrap();
    let t0 = Instant::now();
    let req = schema_request().with_deadline(Some(t0 + Duration::from_millis(300)));
    let e = model.chat(&req).unwrap_err();
    let waited = t0.elapsed();
    assert!(matches!(&e, ChatError::Timeout(m) if m.contains("no answer within the budget")), "{e}");
    assert!(waited >= Duration::from_millis(300) && waited < Duration::from_secs(2), "{waited:?}");
    assert_eq!(chat_requests(&server).len(), 1, "no retry past the deadline");
    // The abandoned request's connection is closed: the server sees it go.
    let t1 = Instant::now();
    while server.open_connections() > 0 && t1.elapsed() < Duration::from_secs(3) {
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(server.open_connections(), 0, "the server still holds the abandoned request");
    // A deadline already past sends nothing.
    let e = model.chat(&schema_request().with_deadline(Some(Instant::now()))).unwrap_err();
    assert!(e.to_string().contains("within the budget"), "{e}");
    assert_eq!(chat_requests(&server).len(), 1);
    // follow_budget = false: only timeout_s counts.
    c.follow_budget = false;
    c.timeout_s = 0.5;
    c.max_retries = 0;
    let t0 = Instant::now();
    let e = ServerModel::new(c).unwrap().chat(&req).unwrap_err();
    assert!(matches!(&e, ChatError::Timeout(m) if !m.contains("budget")), "{e}");
    assert!(t0.elapsed() >= Duration::from_millis(450));
}

#[test]
fn impossible_usage_is_discarded_and_streamed_answers_are_read() {
    let server = FakeServer::start(|req| {
        if req.body["stream"] == json!(true) {
            let events = "data: {\"choices\":[{\"delta\":{\"content\":\"{\\\"go\\\": \"}}]}\n\n\
                          data: {\"choices\":[{\"delta\":{\"content\":\"true}\"},\"finish_reason\":\"stop\"}]}\n\n\
                          data: [DONE]\n\n";
            return FakeReply::Raw {
                status: 200,
                body: events.into(),
                headers: vec![("Content-Type".into(), "text/event-stream".into())],
                delay: Duration::ZERO,
            };
        }
        FakeReply::json(json!({
            "choices": [{"message": {"content": "{\"go\": true}"}}],
            "usage": {"prompt_tokens": 12, "completion_tokens": 72_750_145}
        }))
    });
    let model = model_for(&server);
    let r = model.chat(&request()).unwrap();
    assert_eq!(r.usage_source, UsageSource::Implausible);
    assert_eq!(Some(r.usage.completion_tokens), count_tokens("{\"go\": true}"));
    let mut c = config_for(&server.url());
    c.stream = true;
    let r = ServerModel::new(c).unwrap().chat(&request()).unwrap();
    assert_eq!(r.text, "{\"go\": true}");
    assert_eq!(r.usage_source, UsageSource::Counted);
}

#[test]
fn folded_system_text_leads_the_first_user_turn() {
    let server = FakeServer::start(|_| FakeReply::chat("{}"));
    let mut c = config_for(&server.url());
    c.system = colmin_openai::SystemMode::Fold;
    ServerModel::new(c).unwrap().chat(&request()).unwrap();
    assert_eq!(
        server.requests()[0].body["messages"],
        json!([{"role": "user", "content": "You negotiate.\n\ncav1 and cav2 meet."}])
    );
}
