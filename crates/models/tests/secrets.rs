//! The API key never reaches the record/replay cache's files (the rest of where it must not
//! show: colmin-openai's `tests/secrets.rs`).
//!
//! One test in its own binary (its own process), because it sets an environment variable.

use std::sync::Arc;

use colmin_llm::{ChatModel, ChatRequest, Message, Role};
use colmin_models::CachedModel;
use colmin_openai::testserver::{FakeReply, FakeServer};
use colmin_openai::{ServerConfig, ServerModel};

const KEY_ENV: &str = "COLMIN_TEST_SECRET_models_51c2";
const KEY: &str = "sk-test-PLANTED-456";

fn files_under(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            out.extend(files_under(&path));
        } else {
            out.push(path);
        }
    }
    out
}

#[test]
fn the_api_key_is_sent_but_never_recorded() {
    // Single-threaded here: no other test in this process reads the environment.
    std::env::set_var(KEY_ENV, KEY);
    let server = FakeServer::start(|_| FakeReply::chat("{\"ok\": true}"));
    let mut config = ServerConfig::new(server.url(), "m");
    config.api_key_env = KEY_ENV.into();
    config.max_retries = 0;
    let dir = tempfile::tempdir().unwrap();
    let recorder = CachedModel::record(Arc::new(ServerModel::new(config.clone()).unwrap()), dir.path()).unwrap();
    let answer = recorder.chat(&ChatRequest::new(Role::Consensus, vec![Message::user("fine")])).unwrap();
    assert_eq!(answer.text, "{\"ok\": true}");
    // The key did go to the server.
    let sent: Vec<String> =
        server.requests().iter().filter_map(|r| r.header("authorization").map(str::to_string)).collect();
    assert_eq!(sent, [format!("Bearer {KEY}")]);

    let mut shown = vec![format!("{recorder:?}")];
    let files = files_under(dir.path());
    assert_eq!(files.len(), 1);
    for file in files {
        shown.push(std::fs::read_to_string(file).unwrap());
    }
    for text in &shown {
        assert!(!text.contains(KEY), "the key leaked into: {text}");
        assert!(!text.contains("PLANTED"), "part of the key leaked into: {text}");
    }
    std::env::remove_var(KEY_ENV);
}
