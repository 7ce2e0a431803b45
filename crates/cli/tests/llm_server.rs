//! `colmin` against a real HTTP server on loopback speaking the chat-completions protocol with
//! scripted behaviour, through the real client: good answers, broken answers, server errors,
//! record and replay, the API key kept out of every file, and `colmin doctor`.

use colmin_openai::testserver::{FakeReply, FakeRequest, FakeServer};
use serde_json::json;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

fn fixture(name: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name).display().to_string()
}

fn colmin(args: &[&str], envs: &[(&str, &str)]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_colmin"));
    c.args(args);
    for (k, v) in envs {
        c.env(k, v);
    }
    c.output().expect("colmin runs")
}

fn text(o: &Output) -> (String, String) {
    (String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned())
}

/// The prompt text of a chat request.
fn prompt(r: &FakeRequest) -> String {
    r.body["messages"].as_array().and_then(|m| m.last()).and_then(|m| m["content"].as_str()).unwrap_or("").to_string()
}

/// The system message: the role's instructions.
fn instructions(r: &FakeRequest) -> String {
    r.body["messages"].as_array().and_then(|m| m.first()).and_then(|m| m["content"].as_str()).unwrap_or("").to_string()
}

/// Which role a request is for, from its instructions.
fn role(r: &FakeRequest) -> &'static str {
    let p = instructions(r);
    if p.contains("You are a connected autonomous vehicle negotiating") {
        "negotiator"
    } else if p.contains("You are the evaluator") {
        "candidates"
    } else if p.contains("You judge") {
        "consensus"
    } else if p.contains("You give feedback") {
        "shallow"
    } else {
        "deep"
    }
}

/// The speaking vehicle of a negotiator request (its state opens with `You are cav1.`).
fn vehicle(r: &FakeRequest) -> String {
    prompt(r).trim_start_matches("You are ").split('.').next().unwrap_or("cav1").to_string()
}

/// A competent model: cav1 goes first.
fn good(r: &FakeRequest) -> FakeReply {
    if r.path.ends_with("/models") {
        return FakeReply::models(&["test-model"]);
    }
    if r.body["model"] != "test-model" {
        return FakeReply::status(
            404,
            &format!("The model `{}` does not exist.", r.body["model"].as_str().unwrap_or("")),
        );
    }
    let answer = match role(r) {
        "negotiator" => {
            let v = vehicle(r);
            let mine = if v == "cav1" { "FASTER" } else { "STOP" };
            json!({"messages": [{"strategy": if v == "cav1" {"aggressive"} else {"safe"}, "my_intent": mine, "others": {}, "text": format!("{v}: {mine}")}]})
        }
        "candidates" => {
            json!({"candidates": [{"cav1": "FASTER", "cav2": "STOP"}, {"cav1": "STOP", "cav2": "FASTER"}]})
        }
        "consensus" => json!({"scores": [{"analysis": "agreed", "score": 90}, {"analysis": "agreed", "score": 90}]}),
        "shallow" => json!({"feedback": []}),
        _ => json!({"mistake": "none", "new_rule": "cav2 must yield to cav1.", "trend_analysis": "flat"}),
    };
    FakeReply::chat(&answer.to_string())
}

/// `colmin run` of the crossing fixture against `server`, in the paper's setting (no latency,
/// in turn, candidates by the model: every role asked, in an order these tests script).
fn run_colmin(server: &FakeServer, out: &Path, extra: &[&str], envs: &[(&str, &str)]) -> Output {
    let url = server.url();
    let out = out.display().to_string();
    let fx = fixture_path();
    let paper = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/paper.toml");
    let mut args = vec![
        "run",
        fx.as_str(),
        "--config",
        paper,
        "--method",
        "colmin",
        "--no-map",
        "--llm",
        url.as_str(),
        "--model",
        "test-model",
        "--out",
        out.as_str(),
        "--llm-retries",
        "1",
        "--llm-timeout",
        "5",
    ];
    args.extend_from_slice(extra);
    colmin(&args, envs)
}

fn fixture_path() -> String {
    fixture("cross.toml")
}

fn read_line(dir: &Path) -> serde_json::Value {
    serde_json::from_str(std::fs::read_to_string(dir.join("results.jsonl")).unwrap().trim()).unwrap()
}

fn transcripts(dir: &Path) -> String {
    std::fs::read_to_string(dir.join("transcripts.jsonl")).unwrap()
}

#[test]
fn a_competent_server_negotiates_the_crossing_without_fallbacks() {
    let server = FakeServer::start(good);
    let dir = tempfile::tempdir().unwrap();
    let o = run_colmin(&server, dir.path(), &[], &[]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    assert!(out.contains("route: DS 100.00"), "{out}");
    let line = read_line(dir.path());
    let p = &line["process"];
    assert!(p["calls"].as_u64().unwrap() > 0);
    assert_eq!(p["fallbacks"], json!({}));
    assert!(transcripts(dir.path()).contains("\"usage_source\":\"server\""));
    // The consensus calls carry the role's JSON schema.
    let reqs = server.requests();
    assert!(reqs.iter().any(|r| r.body["response_format"]["json_schema"]["name"] == "consensus"));
}

#[test]
fn broken_answers_and_server_errors_are_repaired_or_recorded_fallbacks_and_the_episode_completes() {
    let n = Arc::new(AtomicUsize::new(0));
    let n2 = n.clone();
    let failing: Arc<std::sync::Mutex<Option<String>>> = Default::default();
    let server = FakeServer::start(move |r| {
        let k = n2.fetch_add(1, Ordering::SeqCst);
        match role(r) {
            // Prose around the JSON, a code fence, trailing commas, a wrong id, an illegal intent.
            "negotiator" if k.is_multiple_of(3) => FakeReply::chat("Sure! ```json\n{\"messages\": [{\"strategy\": \"safe\", \"my_intent\": \"STOP\", \"others\": {\"cav9\": \"FLY\",},},]}\n``` Hope it helps."),
            "negotiator" if k % 3 == 1 => FakeReply::chat("I'd rather not answer in JSON."),
            "negotiator" => FakeReply::chat(""),
            "candidates" => FakeReply::chat("{\"candidates\": [{\"plan\": {\"cav1\": \"FASTER\"}}, {\"plan\": {\"cav1\": \"FASTER\", \"cav2\": \"TELEPORT\"}}]}"),
            // Consensus: a 500 every time for the first prompt (retried, then a fallback), an
            // endless answer for the others.
            "consensus" if *failing.lock().unwrap().get_or_insert_with(|| prompt(r)) == prompt(r) => {
                FakeReply::status(500, "internal error")
            }
            "consensus" => FakeReply::chat(&"x".repeat(5000)),
            _ => FakeReply::chat("{\"feedback\": [\"cav1 and cav2 may conflict\"]}"),
        }
    });
    let dir = tempfile::tempdir().unwrap();
    let o = run_colmin(&server, &dir.path().join("out"), &[], &[]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    assert!(out.contains("route: DS"), "{out}");
    let t = transcripts(&dir.path().join("out"));
    for needle in [
        "dropped unknown vehicle `cav9`",
        "illegal intent",
        "trailing comma",
        "unusable answer",
        "cav2 missing, given KEEP",
        "model error",
    ] {
        assert!(t.contains(needle), "`{needle}` not recorded in the transcript");
    }
    let line = read_line(&dir.path().join("out"));
    let fb = &line["process"]["fallbacks"];
    assert!(fb["negotiator"].as_u64().unwrap_or(0) > 0 && fb["consensus"].as_u64().unwrap_or(0) > 0, "{fb}");
}

#[test]
fn a_dead_server_still_gives_a_complete_episode_with_every_call_a_recorded_fallback() {
    let mut server = FakeServer::start(good);
    server.stop();
    let dir = tempfile::tempdir().unwrap();
    let o = run_colmin(&server, dir.path(), &["--set", "negotiation.max_rounds=1"], &[]);
    let (_, err) = text(&o);
    assert!(o.status.success(), "{err}");
    let line = read_line(dir.path());
    assert!(line["process"]["fallbacks"]["negotiator"].as_u64().unwrap() > 0);
    let t = transcripts(dir.path());
    assert!(t.contains("model error"), "{t}");
}

#[test]
fn a_run_recorded_with_cache_replays_identically_with_the_server_stopped_and_the_key_is_in_no_file() {
    let key = "sk-test-PLANTED-98765";
    let seen_auth = Arc::new(AtomicUsize::new(0));
    let s2 = seen_auth.clone();
    let mut server = FakeServer::start(move |r| {
        if r.header("authorization").is_some_and(|h| h.contains(key)) {
            s2.fetch_add(1, Ordering::SeqCst);
        }
        good(r)
    });
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let envs = [("COLMIN_TEST_PLANTED_KEY", key)];
    let o = run_colmin(
        &server,
        &a,
        &["--cache", cache.to_str().unwrap(), "--api-key-env", "COLMIN_TEST_PLANTED_KEY"],
        &envs,
    );
    assert!(o.status.success(), "{}", text(&o).1);
    assert!(seen_auth.load(Ordering::SeqCst) > 0, "the key was sent to the server");
    server.stop();
    let o = run_colmin(
        &server,
        &b,
        &["--replay", cache.to_str().unwrap(), "--api-key-env", "COLMIN_TEST_PLANTED_KEY"],
        &envs,
    );
    assert!(o.status.success(), "{}", text(&o).1);
    assert_eq!(std::fs::read(a.join("results.jsonl")).unwrap(), std::fs::read(b.join("results.jsonl")).unwrap());
    assert_eq!(
        std::fs::read(a.join("transcripts.jsonl")).unwrap(),
        std::fs::read(b.join("transcripts.jsonl")).unwrap()
    );
    // The planted key is in no file the runs wrote, nor in their output.
    let mut files: Vec<PathBuf> = Vec::new();
    fn walk(d: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(&p, out);
            } else {
                out.push(p);
            }
        }
    }
    walk(dir.path(), &mut files);
    assert!(files.len() > 4, "{files:?}");
    for f in files {
        let bytes = std::fs::read(&f).unwrap();
        assert!(!String::from_utf8_lossy(&bytes).contains(key), "the key leaked into {}", f.display());
    }
    assert!(!text(&o).0.contains(key) && !text(&o).1.contains(key));
    // The results line renders from the recorded answers, the server still stopped, and the
    // re-run is the line.
    let page = dir.path().join("replay.html");
    let fx = Path::new(&fixture_path()).parent().unwrap().display().to_string();
    let o = colmin(
        &[
            "render",
            "--results",
            a.to_str().unwrap(),
            "--scenarios",
            &fx,
            "--replay",
            cache.to_str().unwrap(),
            "--out",
            page.to_str().unwrap(),
        ],
        &envs,
    );
    assert!(o.status.success(), "{}", text(&o).1);
    assert!(!text(&o).1.contains("differs"), "{}", text(&o).1);
    let html = std::fs::read_to_string(&page).unwrap();
    let data = colmin_viz::replay::data_of_html(&html).expect("replay data");
    assert_eq!(data.negotiations.len() as u64, read_line(&a)["negotiations"].as_u64().unwrap());
    assert!(data.note.is_none());
    // A replay that misses fails clearly.
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let o = run_colmin(
        &server,
        &dir.path().join("c"),
        &["--replay", empty.to_str().unwrap(), "--set", "negotiation.max_rounds=1"],
        &[],
    );
    assert!(!o.status.success(), "a replay that misses fails");
    assert!(text(&o).1.contains("were not in the replay cache"), "{}", text(&o).1);
    // ... after writing its results and transcripts, with the misses recorded.
    assert!(transcripts(&dir.path().join("c")).contains("replay: no recorded answer"));
}

#[test]
fn doctor_reports_a_good_server_and_names_the_problem_of_a_bad_one() {
    let server = FakeServer::start(good);
    let o = colmin(&["doctor", "--llm", &server.url(), "--model", "test-model"], &[]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}\n{err}");
    assert_eq!(out.lines().filter(|l| l.starts_with("ok ") && l.contains("test-model at")).count(), 5, "{out}");
    let o = colmin(&["doctor", "--llm", &server.url(), "--model", "no-such-model"], &[]);
    assert!(!o.status.success());
    assert!(text(&o).1.contains("no-such-model"), "{}", text(&o).1);
    let unauthorized = FakeServer::start(|_| FakeReply::status(401, "invalid api key"));
    let o = colmin(&["doctor", "--llm", &unauthorized.url(), "--model", "m"], &[]);
    assert!(!o.status.success());
    assert!(text(&o).1.to_lowercase().contains("401"), "{}", text(&o).1);
    let o = colmin(&["doctor", "--llm", "http://127.0.0.1:9/v1", "--model", "m", "--timeout", "2"], &[]);
    assert!(!o.status.success());
    assert!(text(&o).1.contains("unreachable") || text(&o).1.contains("127.0.0.1:9"), "{}", text(&o).1);
}

#[test]
fn a_server_that_dies_mid_run_leaves_a_complete_episode_with_recorded_fallbacks() {
    let n = Arc::new(AtomicUsize::new(0));
    let n2 = n.clone();
    let server =
        FakeServer::start(move |r| if n2.fetch_add(1, Ordering::SeqCst) < 3 { good(r) } else { FakeReply::Close });
    let dir = tempfile::tempdir().unwrap();
    let o = run_colmin(&server, dir.path(), &[], &[]);
    assert!(o.status.success(), "{}", text(&o).1);
    let line = read_line(dir.path());
    let p = &line["process"];
    assert!(p["calls"].as_u64().unwrap() > 3);
    assert!(p["fallbacks"].as_object().is_some_and(|f| !f.is_empty()), "{p}");
    assert!(p["usage_sources"]["server"].as_u64().is_some(), "{p}");
}

#[test]
fn rate_limits_hangs_and_slow_answers_are_waited_out_retried_or_fallen_back_from() {
    let n = Arc::new(AtomicUsize::new(0));
    let n2 = n.clone();
    let server = FakeServer::start(move |r| {
        let k = n2.fetch_add(1, Ordering::SeqCst);
        match k {
            // The first call is rate-limited once, the next hangs past the timeout (then is
            // retried), another is slow but in time.
            0 => FakeReply::status(429, "slow down").with_header("Retry-After", "1"),
            2 => FakeReply::Hang,
            4 => good(r).with_delay(std::time::Duration::from_millis(300)),
            _ => good(r),
        }
    });
    let dir = tempfile::tempdir().unwrap();
    let t0 = std::time::Instant::now();
    let o = run_colmin(&server, dir.path(), &[], &[]);
    assert!(o.status.success(), "{}", text(&o).1);
    assert!(t0.elapsed().as_secs_f64() >= 2.0, "the Retry-After and the timeout were waited for");
    let (out, _) = text(&o);
    assert!(out.contains("route: DS 100.00"), "{out}");
    // Every call got an answer in the end: no fallbacks.
    assert_eq!(read_line(dir.path())["process"]["fallbacks"], json!({}));
}
