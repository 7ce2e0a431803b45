//! `colmin doctor --config FILE` as a run's configuration gives it: each role's model in its
//! `[models]` section (servers probed, built-in models listed as in process), each of a role's
//! base URLs checked on its own, `--json-mode` applied to the probes, and `--write-latency`
//! writing a `[latency]` section a run accepts. Servers are loopback ones: the scripted
//! [`FakeServer`] (its requests recorded) or a `colmin fake-server` process.

mod support;

use colmin_openai::testserver::{FakeReply, FakeRequest, FakeServer};
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use support::Server;

const MODEL: &str = "test-model";

fn colmin(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_colmin")).args(args).output().expect("colmin runs")
}

fn text(o: &Output) -> (String, String) {
    (String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned())
}

/// A server listing [`MODEL`] and answering every chat request `{"ok": true}`, in the form it
/// was asked for (it takes every structured-output form).
fn server() -> FakeServer {
    FakeServer::start(|r| {
        if r.path.ends_with("/models") {
            FakeReply::models(&[MODEL])
        } else {
            FakeReply::chat("{\"ok\": true}")
        }
    })
}

/// The URL of a loopback port nothing listens on.
fn dead_url() -> String {
    let listener = TcpListener::bind("127.0.0.1:0").expect("a free port");
    let port = listener.local_addr().expect("its address").port();
    format!("http://127.0.0.1:{port}/v1")
}

/// The roles a server's chat requests probed (from the probe's system message), in order.
fn probed(server: &FakeServer) -> Vec<&'static str> {
    let probes: Vec<FakeRequest> =
        server.requests().into_iter().filter(|r| r.path.ends_with("/chat/completions")).collect();
    probes
        .iter()
        .map(|r| {
            let system = r.body["messages"][0]["content"].as_str().unwrap_or_default();
            colmin_llm::Role::ALL
                .into_iter()
                .map(|role| role.as_str())
                .find(|role| system.starts_with(&format!("You are the {role} of")))
                .unwrap_or("not a probe")
        })
        .collect()
}

/// A `[models.ROLE]` server table: `base_url` as given (a TOML string or list), quick
/// timeouts and backoff.
fn server_table(role: &str, base_url: &str) -> String {
    format!(
        "[models.{role}]\nbase_url = {base_url}\nmodel = \"{MODEL}\"\ntimeout_s = 2.0\nmax_retries = 1\n\
         backoff_initial_s = 0.01\nbackoff_max_s = 0.02\napi_key_env = \"COLMIN_TEST_KEY_THAT_IS_NEVER_SET\"\n\n"
    )
}

fn write(dir: &Path, name: &str, toml: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, toml).expect("the configuration is written");
    path
}

/// The `ok` line of `role` for each URL it names.
fn ok_lines<'a>(out: &'a str, role: &str) -> Vec<&'a str> {
    out.lines().filter(|l| l.starts_with("ok ") && l.split_whitespace().nth(1) == Some(role)).collect()
}

#[test]
fn a_dead_endpoint_among_a_roles_base_urls_fails_doctor_naming_it() {
    let (live, dead) = (server(), dead_url());
    let dir = tempfile::tempdir().expect("a temporary directory");
    let config =
        write(dir.path(), "failover.toml", &server_table("negotiator", &format!("[\"{}\", \"{dead}\"]", live.url())));
    let o = colmin(&["doctor", "--config", &config.display().to_string()]);
    let (out, err) = text(&o);
    // Failover would have sent every probe to the live one and said ok.
    assert!(!o.status.success(), "a dead endpoint is a problem: {out}{err}");
    let error: Vec<&str> = err.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(error.len(), 1, "said once: {err}");
    assert!(error[0].contains("negotiator") && error[0].contains(&dead), "names the role and the dead URL: {err}");
    assert!(!error[0].contains(&live.url()), "not the live one: {err}");
    assert!(out.contains(&format!("server  {dead}")), "a report for the dead endpoint: {out}");
    // The live endpoint is checked too, and is fine.
    let lines = ok_lines(&out, "negotiator");
    assert_eq!(lines.len(), 1, "{out}");
    assert!(lines[0].ends_with(&format!("{MODEL} at {} (structured output json_schema)", live.url())), "{out}");
    assert_eq!(probed(&live), ["negotiator"]);

    // Two live endpoints: doctor passes and names each.
    let other = server();
    let config = write(
        dir.path(),
        "two.toml",
        &server_table("negotiator", &format!("[\"{}\", \"{}/\"]", live.url(), other.url())),
    );
    let o = colmin(&["doctor", "--config", &config.display().to_string()]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}{err}");
    let lines = ok_lines(&out, "negotiator");
    assert_eq!(lines.len(), 2, "{out}");
    assert!(lines[0].ends_with(&format!("at {} (structured output json_schema)", live.url())), "{out}");
    assert!(lines[1].ends_with(&format!("at {} (structured output json_schema)", other.url())), "{out}");
    assert_eq!(probed(&other), ["negotiator"], "the second endpoint probed on its own");
}

#[test]
fn doctor_config_probes_exactly_the_server_roles_and_lists_the_built_in_ones() {
    let (a, b) = (server(), server());
    let dir = tempfile::tempdir().expect("a temporary directory");
    let url = |s: &FakeServer| format!("\"{}\"", s.url());
    let toml = format!(
        "[models]\ncandidates = \"builtin:timid\"\ndeep_reflection = \"embedded\"\n\n{}{}{}",
        server_table("negotiator", &url(&a)),
        server_table("consensus", &url(&a)),
        server_table("shallow_reflection", &url(&b)),
    );
    let config = write(dir.path(), "roles.toml", &toml).display().to_string();
    let o = colmin(&["doctor", "--config", &config]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}{err}");
    assert_eq!(probed(&a), ["negotiator", "consensus"], "{out}");
    assert_eq!(probed(&b), ["shallow_reflection"], "{out}");
    for (role, server) in [("negotiator", &a), ("consensus", &a), ("shallow_reflection", &b)] {
        let lines = ok_lines(&out, role);
        assert_eq!(lines.len(), 1, "{role}: {out}");
        assert!(lines[0].contains(&format!("{MODEL} at {} (structured output json_schema)", server.url())), "{out}");
    }
    // Unlisted roles are the embedded model, as in a run.
    for role in ["candidates", "deep_reflection"] {
        let lines = ok_lines(&out, role);
        assert_eq!(lines.len(), 1, "{role}: {out}");
        assert!(lines[0].ends_with("(in process: nothing to reach)"), "{role}: {out}");
    }
    assert!(ok_lines(&out, "candidates")[0].contains("timid"), "{out}");

    // --json-mode off reaches every probe: no structured output asked, and the lines say so.
    let asked = |s: &FakeServer| s.requests().into_iter().filter(|r| r.path.ends_with("/chat/completions")).count();
    let before = (asked(&a), asked(&b));
    let o = colmin(&["doctor", "--config", &config, "--json-mode", "off"]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}{err}");
    let after: Vec<FakeRequest> = [(&a, before.0), (&b, before.1)]
        .into_iter()
        .flat_map(|(s, n)| s.requests().into_iter().filter(|r| r.path.ends_with("/chat/completions")).skip(n))
        .collect();
    assert_eq!(after.len(), 3, "one probe per server role");
    for r in &after {
        assert!(r.body.get("response_format").is_none() && r.body.get("guided_json").is_none(), "{}", r.raw_body);
    }
    for role in ["negotiator", "consensus", "shallow_reflection"] {
        let lines = ok_lines(&out, role);
        assert_eq!(lines.len(), 1, "{role}: {out}");
        assert!(lines[0].ends_with("(structured output none)"), "{out}");
    }
}

#[test]
fn write_latency_writes_a_section_a_run_accepts() {
    let server = Server::start(&["--model", MODEL]);
    let dir = tempfile::tempdir().expect("a temporary directory");
    let config = write(dir.path(), "server.toml", &server_table("negotiator", &format!("\"{}\"", server.url)));
    let latency = dir.path().join("latency.toml");
    let o = colmin(&[
        "doctor",
        "--config",
        &config.display().to_string(),
        "--write-latency",
        &latency.display().to_string(),
    ]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}{err}");
    assert!(out.lines().any(|l| l.starts_with("latency ") && l.contains("written to")), "{out}");
    let written = std::fs::read_to_string(&latency).expect("the latency file");
    let parsed: toml::Table = toml::from_str(&written).expect("the file is TOML");
    let section = parsed.get("latency").and_then(|l| l.as_table()).expect("a [latency] section");
    let number = |key: &str| section.get(key).and_then(|v| v.as_float()).unwrap_or(f64::NAN);
    for key in ["prefill_tokens_per_s", "decode_tokens_per_s", "cached_prefill_tokens_per_s"] {
        assert!(number(key).is_finite() && number(key) > 0.0, "{key}: {written}");
    }
    assert!(number("per_call_s").is_finite() && number("per_call_s") >= 0.0, "{written}");
    assert_eq!(section.len(), 4, "the four rates and nothing else: {written}");
    // A run takes it as its configuration...
    let path = latency.display().to_string();
    let o = colmin(&["run", "ic_straight_left_01", "--config", &path, "--method", "rule"]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}{err}");
    assert!(out.contains("success yes"), "{out}");
    // ... and reads the section (a zero rate in it is refused).
    let zero: String = written
        .lines()
        .map(|l| {
            if l.starts_with("decode_tokens_per_s") {
                "decode_tokens_per_s = 0.0\n".to_string()
            } else {
                format!("{l}\n")
            }
        })
        .collect();
    let broken = write(dir.path(), "zero.toml", &zero);
    let o = colmin(&["run", "ic_straight_left_01", "--config", &broken.display().to_string(), "--method", "rule"]);
    assert!(!o.status.success(), "{zero}");
    assert!(text(&o).1.contains("latency"), "{}", text(&o).1);
}
