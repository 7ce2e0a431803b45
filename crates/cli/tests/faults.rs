//! Faults at scale: `colmin bench` against `colmin fake-server`, which answers every role
//! competently but fails 30 % of the calls in every way the client knows (5xx, 429 with
//! Retry-After, closed connections, bodies cut off, hangs, prose, fenced and truncated JSON,
//! empty, wrong ids, oversized answers, bodies over the client's limit, bodies that are not a
//! chat completion). Every episode completes, every fallback is recorded and accounted for by
//! the server's log, and the same run repeated gives byte-identical results and transcripts.

mod support;

use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;
use support::Server;

const SCENARIOS: [&str; 4] = ["ic_straight_left_01", "lm_neighbour_lane_01", "ic_opposite_lane_01", "ic_chaos_01"];
const METHODS: [&str; 2] = ["colmin", "single"];
const SEEDS: u64 = 2;
/// The client's retries: a retryable fault on attempt MAX_RETRIES + 1 is a fallback.
const MAX_RETRIES: u64 = 2;

/// What the client makes of each kind (crates/fake-server/src/faults.rs, `Fault::effect`).
const RETRIED: [&str; 7] = [
    "http_500",
    "http_503",
    "http_429_retry_after_0",
    "http_429_retry_after_1",
    "connection_closed",
    "body_cut_off",
    "hang",
];
const MODEL_ERROR: [&str; 2] = ["huge_body", "not_openai"];
const UNUSABLE: [&str; 4] = ["prose", "truncated_json", "empty_answer", "oversized_answer"];
const REPAIRED: [&str; 2] = ["fenced_json", "wrong_ids"];

/// A directory holding only the test's scenarios.
fn scenario_dir(root: &Path) -> PathBuf {
    let suite = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios/interdrive");
    let dir = root.join("scenarios");
    std::fs::create_dir_all(&dir).unwrap();
    for s in SCENARIOS {
        std::fs::copy(suite.join(format!("{s}.toml")), dir.join(format!("{s}.toml"))).unwrap();
    }
    dir
}

/// Every role on the server, with a short timeout and quick retries; ESRM's feedback from the
/// model, so that all five roles are called.
fn config(root: &Path, name: &str, url: &str) -> PathBuf {
    let mut toml = String::new();
    for role in ["negotiator", "candidates", "consensus", "shallow_reflection", "deep_reflection"] {
        toml.push_str(&format!(
            "[models.{role}]\nbase_url = \"{url}\"\nmodel = \"fake-model\"\ntimeout_s = 1.0\nmax_retries = {MAX_RETRIES}\n\
             backoff_initial_s = 0.01\nbackoff_max_s = 0.02\n\n"
        ));
    }
    // Every role called: feedback by the model, in the paper's setting (no latency, in turn,
    // candidates by the model).
    toml.push_str("[latency]\nmode = \"ideal\"\n\n");
    toml.push_str("[negotiation]\nfeedback = \"model\"\ncandidate_plans = \"model\"\nspeaking = \"in_turn\"\n");
    let path = root.join(name);
    std::fs::write(&path, toml).unwrap();
    path
}

fn bench(scenarios: &Path, config: &Path, out: &Path, methods: &[&str], seeds: u64) -> (String, String) {
    let mut args: Vec<String> = ["bench", "--scenarios", &scenarios.display().to_string(), "--traffic", "both"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    for m in methods {
        args.extend(["--method".to_string(), m.to_string()]);
    }
    args.extend(["--seeds".into(), seeds.to_string(), "--jobs".into(), "6".into(), "--quiet".into()]);
    args.extend(["--replays".into(), "none".into(), "--config".into(), config.display().to_string()]);
    args.extend(["--out".into(), out.display().to_string()]);
    let o = Command::new(env!("CARGO_BIN_EXE_colmin")).args(&args).output().expect("colmin bench runs");
    let (stdout, stderr) =
        (String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned());
    assert!(o.status.success(), "colmin bench failed:\n{stderr}");
    (stdout, stderr)
}

fn lines(path: &Path) -> Vec<Value> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{}: {e}: {l}", path.display())))
        .collect()
}

/// Fallbacks by role, summed over the results lines.
fn result_fallbacks(results: &[Value]) -> BTreeMap<String, u64> {
    let mut out = BTreeMap::new();
    for r in results {
        if let Some(f) = r["process"]["fallbacks"].as_object() {
            for (role, n) in f {
                *out.entry(role.clone()).or_default() += n.as_u64().unwrap();
            }
        }
    }
    out
}

/// Every repair and fallback of the transcripts: (role, reason, fallback).
fn transcript_repairs(transcripts: &[Value]) -> Vec<(String, String, bool)> {
    let mut out = Vec::new();
    for line in transcripts {
        for n in line["negotiations"].as_array().unwrap() {
            for r in n["transcript"]["repairs"].as_array().into_iter().flatten() {
                out.push((
                    r["role"].as_str().unwrap().to_string(),
                    r["reason"].as_str().unwrap().to_string(),
                    r["fallback"].as_bool().unwrap(),
                ));
            }
        }
    }
    out
}

/// The faults of a server log (every line but the summary) and its summary.
fn fault_log(path: &Path) -> (Vec<Value>, Value) {
    let all = lines(path);
    let (summary, faults): (Vec<Value>, Vec<Value>) = all.into_iter().partition(|l| l.get("summary").is_some());
    assert_eq!(summary.len(), 1, "one summary line at the end of {}", path.display());
    (faults, summary[0]["summary"].clone())
}

fn count(faults: &[Value], role: &str, kinds: &[&str], only_last_attempt: bool) -> u64 {
    faults
        .iter()
        .filter(|f| f["role"] == role && kinds.contains(&f["kind"].as_str().unwrap()))
        .filter(|f| !only_last_attempt || f["retry"].as_u64() == Some(MAX_RETRIES))
        .count() as u64
}

/// Every episode of the grid is there, once, with a driving score, and the models were called.
fn check_grid(results: &[Value]) {
    let keys: BTreeSet<(String, String, String, u64)> = results
        .iter()
        .map(|r| {
            (
                r["scenario"].as_str().unwrap().to_string(),
                r["traffic"].as_str().unwrap().to_string(),
                r["method"].as_str().unwrap().to_string(),
                r["seed"].as_u64().unwrap(),
            )
        })
        .collect();
    let grid = SCENARIOS.len() * 2 * METHODS.len() * SEEDS as usize;
    assert_eq!((results.len(), keys.len()), (grid, grid), "{keys:?}");
    for r in results {
        assert!(r["ds"].as_f64().is_some(), "{r}");
    }
    let calls: u64 = results.iter().filter_map(|r| r["process"]["calls"].as_u64()).sum();
    assert!(calls > 300, "{calls} model calls");
}

/// The server injected every kind, at about the rate asked, the same faults both times.
fn check_faults_injected(log_a: &Path, log_b: &Path, stderr_a: &str) -> Vec<Value> {
    let (faults_a, sum_a) = fault_log(log_a);
    let (faults_b, sum_b) = fault_log(log_b);
    let kinds: BTreeSet<&str> = faults_a.iter().map(|f| f["kind"].as_str().unwrap()).collect();
    let every: BTreeSet<&str> = RETRIED.iter().chain(&MODEL_ERROR).chain(&UNUSABLE).chain(&REPAIRED).copied().collect();
    assert_eq!(kinds, every, "fault kinds injected");
    let rate = sum_a["fault_rate"].as_f64().unwrap();
    // (Identical requests get identical draws, so the share of calls varies more than 30 %
    // of independent draws would.)
    assert!((0.2..0.4).contains(&rate), "fault rate {rate}: {sum_a}");
    let multiset = |faults: &[Value]| {
        let mut v: Vec<String> =
            faults.iter().map(|f| format!("{} {} {} {}", f["body"], f["kind"], f["role"], f["retry"])).collect();
        v.sort();
        v
    };
    assert_eq!(multiset(&faults_a), multiset(&faults_b), "the two servers injected different faults");
    assert_eq!(sum_a["by_kind"], sum_b["by_kind"]);
    assert!(stderr_a.contains("chat calls") && stderr_a.contains("by kind: body_cut_off"), "{stderr_a}");
    faults_a
}

/// Fallbacks were recorded, by role, the same in the results and the transcripts, and each one
/// is accounted for by a fault the server injected: an unusable answer for each answer it
/// spoilt, a model error for each body that was not a readable completion and for each call
/// whose every attempt failed. Repairs too (fenced JSON, wrong ids).
fn check_fallbacks_accounted(results: &[Value], transcripts: &[Value], faults: &[Value]) {
    let repairs = transcript_repairs(transcripts);
    let fallbacks = result_fallbacks(results);
    let mut from_transcripts: BTreeMap<String, u64> = BTreeMap::new();
    for (role, _, fallback) in &repairs {
        if *fallback {
            *from_transcripts.entry(role.clone()).or_default() += 1;
        }
    }
    assert_eq!(fallbacks, from_transcripts);
    for role in ["negotiator", "candidates", "consensus", "shallow_reflection", "deep_reflection"] {
        assert!(fallbacks.get(role).copied().unwrap_or(0) > 0, "no {role} fallback: {fallbacks:?}");
        let unusable =
            repairs.iter().filter(|(r, why, f)| r == role && *f && why.starts_with("unusable answer")).count();
        let model_error =
            repairs.iter().filter(|(r, why, f)| r == role && *f && why.starts_with("model error")).count();
        assert_eq!(unusable + model_error, fallbacks[role] as usize, "{role}: every fallback is one of the two");
        assert_eq!(unusable as u64, count(faults, role, &UNUSABLE, false), "{role}: unusable answers");
        assert_eq!(
            model_error as u64,
            count(faults, role, &MODEL_ERROR, false) + count(faults, role, &RETRIED, true),
            "{role}: model errors"
        );
    }
    // The retried faults left traces in no fallback but the exhausted ones.
    assert!(repairs.iter().any(|(_, why, f)| !f && why.contains("code fence")), "a fence was removed");
    assert!(repairs.iter().any(|(_, why, f)| !f && why.contains("unknown vehicle `ghost9`")), "a ghost was dropped");
    let repairs_in_results: u64 = results.iter().map(|r| r["process"]["repairs"].as_u64().unwrap_or(0)).sum();
    assert_eq!(repairs_in_results, repairs.iter().filter(|(_, _, f)| !f).count() as u64);
}

/// The summary reports them: the process table's fallbacks column, per method and traffic.
fn check_summary_table(out: &Path, printed: &str, results: &[Value]) {
    let summary_md = std::fs::read_to_string(out.join("summary.md")).unwrap();
    assert!(printed.contains("| fallbacks | repairs |"), "the summary printed has the process table");
    for traffic in ["none", "participants"] {
        for method in METHODS {
            let rs: Vec<Value> =
                results.iter().filter(|r| r["traffic"] == traffic && r["method"] == method).cloned().collect();
            let by_role = result_fallbacks(&rs);
            let cell = if by_role.is_empty() {
                "0".to_string()
            } else {
                by_role.iter().map(|(k, v)| format!("{k} {v}")).collect::<Vec<_>>().join(", ")
            };
            let repaired: u64 = rs.iter().map(|r| r["process"]["repairs"].as_u64().unwrap_or(0)).sum();
            let row = summary_md
                .lines()
                .filter(|l| l.starts_with(&format!("| {method} | ")) && l.contains(" % | "))
                .map(str::to_string)
                .collect::<Vec<_>>();
            assert!(
                row.iter().any(|l| l.contains(&format!("| {cell} | {repaired} |"))),
                "the summary's process rows of {method} lack `{cell} | {repaired}` ({traffic}): {row:?}"
            );
        }
    }
}

/// No faults, no fallbacks and no repairs, on the same grid.
fn check_clean_run(root: &Path, scenarios: &Path) {
    let server = Server::start(&["--fail-rate", "0"]);
    let cfg = config(root, "clean.toml", &server.url);
    let out_c = root.join("c");
    let _ = bench(scenarios, &cfg, &out_c, &METHODS, 1);
    let stderr_c = server.stop();
    let clean = lines(&out_c.join("results.jsonl"));
    assert_eq!(clean.len(), SCENARIOS.len() * 2 * METHODS.len());
    assert!(result_fallbacks(&clean).is_empty(), "{:?}", result_fallbacks(&clean));
    let clean_repairs = transcript_repairs(&lines(&out_c.join("transcripts.jsonl")));
    assert!(clean_repairs.is_empty(), "{clean_repairs:?}");
    assert!(stderr_c.contains(" 0 faults"), "{stderr_c}");
}

#[test]
fn a_benchmark_against_a_server_failing_30_percent_of_calls_completes_records_every_fallback_and_repeats_exactly() {
    let t0 = Instant::now();
    let root = tempfile::tempdir().unwrap();
    let scenarios = scenario_dir(root.path());
    let (log_a, log_b) = (root.path().join("a.log"), root.path().join("b.log"));
    let (out_a, out_b) = (root.path().join("a"), root.path().join("b"));

    // Two runs, each against a fresh server on the same port (the URL is in every results line).
    let server = Server::start(&["--fail-rate", "0.3", "--seed", "1", "--log", log_a.to_str().unwrap()]);
    let port = server.port();
    let cfg = config(root.path(), "faults.toml", &server.url);
    let (summary_a, _) = bench(&scenarios, &cfg, &out_a, &METHODS, SEEDS);
    let stderr_a = server.stop();
    let server =
        Server::start(&["--fail-rate", "0.3", "--seed", "1", "--port", &port, "--log", log_b.to_str().unwrap()]);
    let _ = bench(&scenarios, &cfg, &out_b, &METHODS, SEEDS);
    let stderr_b = server.stop();
    eprintln!("two runs in {:.1} s\n{stderr_a}\n{stderr_b}", t0.elapsed().as_secs_f64());

    let results = lines(&out_a.join("results.jsonl"));
    check_grid(&results);
    // The same run twice: the same bytes.
    for file in ["results.jsonl", "transcripts.jsonl"] {
        let (a, b) = (std::fs::read(out_a.join(file)).unwrap(), std::fs::read(out_b.join(file)).unwrap());
        assert!(a == b, "{file} differs between two runs with the same faults");
    }
    let faults = check_faults_injected(&log_a, &log_b, &stderr_a);
    check_fallbacks_accounted(&results, &lines(&out_a.join("transcripts.jsonl")), &faults);
    check_summary_table(&out_a, &summary_a, &results);
    check_clean_run(root.path(), &scenarios);
    eprintln!("whole test {:.1} s", t0.elapsed().as_secs_f64());
}

#[test]
fn doctor_negotiate_runs_every_round_through_the_server_and_fails_on_a_fallback() {
    let doctor = |url: &str| {
        Command::new(env!("CARGO_BIN_EXE_colmin"))
            .args(["doctor", "--llm", url, "--model", "m1", "--timeout", "5", "--negotiate"])
            .output()
            .unwrap()
    };
    let server = Server::start(&["--model", "m1"]);
    let o = doctor(&server.url);
    let out = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(o.status.success(), "{out}{}", String::from_utf8_lossy(&o.stderr));
    for role in ["negotiator", "consensus", "deep_reflection"] {
        assert!(
            out.lines().any(|l| l.starts_with("trial   ok") && l.contains(role) && l.contains(" 0 fell back")),
            "{role}: {out}"
        );
    }
    // Feedback from the rules and candidates by rules (the defaults): no shallow-reflection or
    // candidates call to try.
    for role in ["shallow_reflection", "candidates"] {
        assert!(out.lines().any(|l| l.starts_with("trial   unused") && l.contains(role)), "{role}: {out}");
    }
    assert!(out.contains("trial   3 rounds"), "{out}");
    // With the candidate step by the model (the paper's protocol), the candidates model is tried.
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("paper.toml");
    std::fs::write(&config, "[negotiation]\ncandidate_plans = \"model\"\n").unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_colmin"))
        .args(["doctor", "--llm", &server.url, "--model", "m1", "--timeout", "5", "--negotiate", "--config"])
        .arg(&config)
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(o.status.success(), "{out}{}", String::from_utf8_lossy(&o.stderr));
    for role in ["candidates", "negotiator"] {
        assert!(
            out.lines().any(|l| l.starts_with("trial   ok") && l.contains(role) && l.contains(" 0 fell back")),
            "{role}: {out}"
        );
    }
    server.stop();
    // Half the calls faulty (seed 0): the one-field probes get through, real requests do not.
    let server = Server::start(&["--model", "m1", "--fail-rate", "0.5", "--seed", "0"]);
    let o = doctor(&server.url);
    let (out, err) = (String::from_utf8_lossy(&o.stdout).to_string(), String::from_utf8_lossy(&o.stderr).to_string());
    assert_eq!(out.lines().filter(|l| l.starts_with("ok ")).count(), 5, "the probes pass with this seed: {out}{err}");
    assert!(!o.status.success(), "{out}");
    assert!(out.lines().any(|l| l.starts_with("trial   FAILED")), "{out}");
    assert!(err.contains("the trial negotiation fell back on") && err.contains("in round"), "{err}");
    // Said once (the cause it quotes may hold `error:` itself: "model error: ...").
    assert_eq!(err.lines().filter(|l| l.starts_with("error:")).count(), 1, "said once: {err}");
    server.stop();
}

#[test]
fn the_fake_server_lists_its_model_refuses_others_and_passes_doctor() {
    let server = Server::start(&["--model", "m1"]);
    let o = Command::new(env!("CARGO_BIN_EXE_colmin"))
        .args(["doctor", "--llm", &server.url, "--model", "m1", "--timeout", "5"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).lines().any(|l| l.starts_with("ok ") && l.contains("m1 at")));
    let o = Command::new(env!("CARGO_BIN_EXE_colmin"))
        .args(["doctor", "--llm", &server.url, "--model", "other", "--timeout", "5"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("other"), "{}", String::from_utf8_lossy(&o.stderr));
    let err = server.stop();
    assert!(err.contains("requests"), "{err}");
    // Bad arguments are refused.
    for bad in [["--fail-rate", "1.5"], ["--faults", "gremlins"]] {
        let o = Command::new(env!("CARGO_BIN_EXE_colmin")).arg("fake-server").args(bad).output().unwrap();
        assert!(!o.status.success(), "{bad:?}");
    }
}

/// `colmin ARGS`: exit status, stdout, stderr.
fn colmin(args: &[&str]) -> (Option<i32>, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_colmin")).args(args).output().expect("colmin runs");
    (o.status.code(), String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned())
}

#[test]
fn a_run_says_how_many_calls_fell_back_and_why_and_strict_makes_any_an_error() {
    let dir = tempfile::tempdir().expect("tempdir");
    // Every answer unusable: one line says so, the run keeps rule-level safety and exits 0.
    let dead = Server::start(&["--fail-rate", "1", "--faults", "prose"]);
    let llm = ["--llm", dead.url.as_str(), "--model", "fake-model"];
    let run = |extra: &[&str]| {
        let mut args = vec!["run", "ic_straight_left_01", "--method", "colmin"];
        args.extend_from_slice(&llm);
        args.extend_from_slice(extra);
        colmin(&args)
    };
    let (code, out, err) = run(&[]);
    assert_eq!(code, Some(0), "{err}");
    let heads: Vec<&str> = err.lines().filter(|l| l.contains("fell back")).collect();
    assert_eq!(heads.len(), 1, "one line says it: {err}");
    assert!(
        heads[0].starts_with("every model call fell back (")
            && heads[0].ends_with("no plan was negotiated; the groups kept their interim plans"),
        "{err}"
    );
    assert!(err.lines().any(|l| l.trim_start().ends_with("x negotiator: unusable answer")), "{err}");
    assert!(out.contains("(0 collisions"), "rule-level safety: {out}");
    // --strict: the same run is an error, which says why.
    let (code, _, err) = run(&["--strict"]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("--strict: ") && err.contains("model calls fell back"), "{err}");
    // A benchmark under --strict writes every result before it fails.
    let out_dir = dir.path().join("strict");
    let out_s = out_dir.display().to_string();
    let mut args =
        vec!["bench", "--method", "colmin", "--traffic", "none", "--seeds", "1", "--filter", "ic_straight_left"];
    args.extend_from_slice(&llm);
    args.extend_from_slice(&["--quiet", "--replays", "none", "--strict", "--out", out_s.as_str()]);
    let (code, _, err) = colmin(&args);
    assert_eq!(code, Some(1), "{err}");
    let results = std::fs::read_to_string(out_dir.join("results.jsonl")).expect("results written");
    let scenarios = std::fs::read_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios/interdrive"))
        .expect("the suite")
        .filter(|e| e.as_ref().is_ok_and(|e| e.file_name().to_string_lossy().starts_with("ic_straight_left")))
        .count();
    assert_eq!(results.lines().count(), scenarios, "{results}");
    dead.stop();
    // Some answers unusable: the share, and how many negotiations lost every call.
    let flaky = Server::start(&["--fail-rate", "0.3", "--faults", "prose"]);
    let (code, _, err) =
        colmin(&["run", "ic_chaos_01", "--method", "colmin", "--llm", flaky.url.as_str(), "--model", "fake-model"]);
    assert_eq!(code, Some(0), "{err}");
    let head = err.lines().find(|l| l.contains("fell back")).unwrap_or_default();
    assert!(
        head.contains(" model calls fell back; in ") && head.ends_with("(those kept their interim plans)"),
        "{err}"
    );
    flaky.stop();
    // No fallback: not a word about it.
    let clean = Server::start(&["--fail-rate", "0"]);
    let (code, _, err) = colmin(&[
        "run",
        "ic_straight_left_01",
        "--method",
        "colmin",
        "--llm",
        clean.url.as_str(),
        "--model",
        "fake-model",
        "--strict",
    ]);
    assert_eq!(code, Some(0), "{err}");
    assert!(!err.contains("fell back"), "{err}");
    clean.stop();
}
