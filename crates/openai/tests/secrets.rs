//! The API key never leaves the environment variable and the Authorization header: not in
//! errors, Debug output, serialised configurations or doctor reports (the record/replay cache's
//! files: colmin-models' `tests/secrets.rs`).
//!
//! One test in its own binary (its own process), because it sets an environment variable.

use colmin_llm::{ChatError, ChatModel, ChatRequest, Message, Role};
use colmin_openai::testserver::{FakeReply, FakeServer};
use colmin_openai::{doctor, ServerConfig, ServerModel};

const KEY_ENV: &str = "COLMIN_TEST_SECRET_7f3a";
const KEY: &str = "sk-test-PLANTED-123";

#[test]
fn the_api_key_is_sent_but_never_shown() {
    // Single-threaded here: no other test in this process reads the environment.
    std::env::set_var(KEY_ENV, KEY);
    let server = FakeServer::start(|req| {
        let auth = req.header("authorization").unwrap_or_default().to_string();
        match req.body["messages"][0]["content"].as_str() {
            // Servers do echo keys back in error bodies.
            Some("bad") => FakeReply::status(401, &format!("Incorrect API key provided: {auth}")),
            Some("echo") => FakeReply::status(400, &format!("invalid request from {auth}")),
            _ if req.path == "/v1/models" => FakeReply::status(403, &format!("forbidden: {auth}")),
            _ => FakeReply::chat("{\"ok\": true}"),
        }
    });
    let mut config = ServerConfig::new(server.url(), "m");
    config.api_key_env = KEY_ENV.into();
    config.max_retries = 0;
    assert!(config.api_key_set());
    let model = ServerModel::new(config.clone()).unwrap();
    let ask = |text: &str| model.chat(&ChatRequest::new(Role::Negotiator, vec![Message::user(text)]));

    let mut shown: Vec<String> = Vec::new();
    let unauthorized = ask("bad").unwrap_err();
    let ChatError::Refused(m) = &unauthorized else { panic!("{unauthorized:?}") };
    assert!(m.contains("401") && m.contains(&format!("${KEY_ENV}")), "{m}");
    shown.push(unauthorized.to_string());
    shown.push(format!("{unauthorized:?}"));
    let echoed = ask("echo").unwrap_err();
    assert!(matches!(&echoed, ChatError::Refused(m) if m.contains("[redacted]")), "{echoed:?}");
    shown.push(echoed.to_string());
    shown.push(format!("{echoed:?}"));
    let listing = model.list_models().unwrap_err();
    shown.push(format!("{listing} {listing:?}"));
    shown.push(format!("{model:?} {config:?}"));
    shown.push(serde_json::to_string(&config).unwrap());

    // The key does go to the server.
    let sent: Vec<String> =
        server.requests().iter().filter_map(|r| r.header("authorization").map(str::to_string)).collect();
    assert!(!sent.is_empty() && sent.iter().all(|a| *a == format!("Bearer {KEY}")), "{sent:?}");

    // Doctor reports.
    let report = doctor(&config);
    shown.push(report.to_string());
    shown.push(format!("{report:?}"));
    shown.push(serde_json::to_string(&report).unwrap());
    shown.push(report.problem().unwrap_or_default());

    for text in &shown {
        assert!(!text.contains(KEY), "the key leaked into: {text}");
        assert!(!text.contains("PLANTED"), "part of the key leaked into: {text}");
    }
    std::env::remove_var(KEY_ENV);
    assert!(!config.api_key_set());
}
