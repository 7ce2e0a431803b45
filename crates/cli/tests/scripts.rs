//! The benchmark scripts that the docs' figures come from, run as a user runs them:
//! `scripts/realtime-criteria.py` on a results file whose figures are known, and on a small
//! benchmark it runs itself with this build. Needs `python3` (the Python package's tests do too);
//! without it the tests say SKIPPED.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts").join(name)
}

/// `python3 scripts/NAME ARGS`, or None (and SKIPPED on stderr) where there is no python3.
fn python(name: &str, args: &[&str]) -> Option<Output> {
    match Command::new("python3").arg(script(name)).args(args).output() {
        Ok(o) => Some(o),
        Err(e) => {
            eprintln!("SKIPPED: python3 does not run ({e})");
            None
        }
    }
}

fn text(o: &Output) -> (String, String) {
    (String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned())
}

/// One results line as `colmin bench` writes it, with the fields the script reads.
fn line(scenario: &str, seed: u32, model: Option<&str>, latency: Option<&str>, ds: f64, loss: f64) -> String {
    let mut r = serde_json::json!({
        "scenario": scenario, "traffic": "none", "method": "colmin", "seed": seed, "ds": ds,
        "cavs": [{"name": "cav1", "time_loss_s": loss}, {"name": "cav2", "time_loss_s": loss}],
        "pending_collisions": 0,
        "process": {"negotiations": 2, "prompt_tokens": 1000, "completion_tokens": 200,
                    "critical_calls": 4, "converged": 1},
    });
    if let Some(m) = model {
        r["model"] = m.into();
    }
    if let Some(l) = latency {
        r["latency"] = l.into();
    }
    r.to_string()
}

/// A results directory of colmin over `routes`, seeds 0 and 1: the embedded model at DS 100
/// and 1.0 s per CAV without latency and at `modelled_ds` and 1.5 s with it, the random
/// negotiator 1.0 s further below without latency and, under modelled latency, further below by
/// 1.5 s plus the route's widening (seed 0) or plus `seed1_widening` (seed 1).
fn results(routes: &[(&str, f64)], modelled_ds: f64, seed1_widening: f64) -> tempfile::TempDir {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut lines = Vec::new();
    for &(route, widening) in routes {
        for seed in 0..2 {
            let w = if seed == 0 { widening } else { seed1_widening };
            lines.push(line(route, seed, None, None, 100.0, 1.0));
            lines.push(line(route, seed, None, Some("modelled"), modelled_ds, 1.5));
            lines.push(line(route, seed, Some("builtin:random"), None, 100.0, 2.0));
            lines.push(line(route, seed, Some("builtin:random"), Some("modelled"), 100.0, 3.0 + w));
        }
    }
    // A line of another method and one without CAVs are not read.
    lines.push(line("a", 0, None, Some("modelled"), 0.0, 50.0).replace("\"colmin\"", "\"rule\""));
    lines.push(
        serde_json::json!({"scenario": "d", "method": "colmin", "traffic": "none", "seed": 0, "ds": 0.0, "cavs": []})
            .to_string(),
    );
    std::fs::write(dir.path().join("results.jsonl"), lines.join("\n") + "\n").expect("write");
    dir
}

/// A transcripts line of `method` with `n` negotiations, the first `converged` of them
/// converged and the first `applied` of those taking effect (the others refused as too late),
/// and one negotiation without a transcript, which is not counted.
#[allow(clippy::too_many_arguments)]
fn transcripts_line(
    method: &str,
    traffic: &str,
    seed: u32,
    model: Option<&str>,
    latency: Option<&str>,
    n: usize,
    converged: usize,
    applied: usize,
) -> String {
    let mut negotiations: Vec<serde_json::Value> = (0..n)
        .map(|i| {
            let not_executed = if i < applied { serde_json::Value::Null } else { "too late to apply".into() };
            serde_json::json!({"transcript": {"converged": i < converged, "rounds": []}, "not_executed": not_executed})
        })
        .collect();
    negotiations.push(serde_json::json!({"members": ["cav1", "cav2"]}));
    let mut r = serde_json::json!({"scenario": "a", "traffic": traffic, "method": method, "seed": seed,
                                   "negotiations": negotiations});
    if let Some(m) = model {
        r["model"] = m.into();
    }
    if let Some(l) = latency {
        r["latency"] = l.into();
    }
    r.to_string()
}

/// Writes `dir`/transcripts.jsonl: colmin, the embedded model, modelled latency, no participants,
/// seed 0, with `n` negotiations of which `converged` converged and `applied` took effect, and
/// lines the script does not read (another method, traffic, model, latency mode, seed 5).
fn transcripts(dir: &Path, n: usize, converged: usize, applied: usize) {
    let lines = [
        transcripts_line("colmin", "none", 0, None, Some("modelled"), n, converged, applied),
        transcripts_line("rule", "none", 0, None, Some("modelled"), 9, 9, 9),
        transcripts_line("colmin", "participants", 0, None, Some("modelled"), 9, 9, 9),
        transcripts_line("colmin", "none", 0, Some("builtin:random"), Some("modelled"), 9, 9, 9),
        transcripts_line("colmin", "none", 0, None, None, 9, 9, 9),
        transcripts_line("colmin", "none", 5, None, Some("modelled"), 9, 9, 9),
    ];
    std::fs::create_dir_all(dir).expect("mkdir");
    std::fs::write(dir.join("transcripts.jsonl"), lines.join("\n") + "\n").expect("write");
}

const APPLIED: &str = "| converged plans that take effect (the convergence target as colmin reads it) |";

/// The script's table on `dir` with the given arguments (and no binary for perf).
fn criteria(dir: &Path, args: &[&str]) -> Option<String> {
    let from = dir.display().to_string();
    let mut all = vec!["--from", from.as_str(), "--colmin", "/nonexistent/colmin"];
    all.extend_from_slice(args);
    let o = python("realtime-criteria.py", &all)?;
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    Some(out)
}

fn has(out: &str, rows: &[&str]) {
    for row in rows {
        assert!(out.contains(row), "missing {row}\nin\n{out}");
    }
}

const GAP: &str = "| random minus embedded, time loss per CAV: modelled - ideal | above 0 |";

#[test]
fn realtime_criteria_reads_each_figure_against_its_target() {
    // Three routes, each widening by 0.5 s on both seeds: no spread.
    let even = results(&[("a", 0.0), ("b", 0.0), ("c", 0.0)], 98.0, 0.0);
    let Some(out) = criteria(even.path(), &["--seeds", "2", "--gap-seeds", "2"]) else { return };
    has(
        &out,
        &[
            "| DS, modelled against ideal | within 3 points | 98.00 against 100.00 | yes |",
            "| collisions while a negotiation was pending | 0 | 0 | yes |",
            "| tokens per negotiation | at most 2,500 | 600 | yes |",
            "| sequential calls per negotiation | at most 6 | 2.00 | yes |",
            "| convergence | at least 52.8 % | 50.0 % of 12 | **no** |",
            "| overhead outside the model per round, shorter protocol (this build) | at most 200 us | not measured: no binary at /nonexistent/colmin | |",
            &format!("{GAP} +0.50 ± 0.00 s (ideal +1.00 ± 0.00, modelled +1.50 ± 0.00) | yes |"),
        ],
    );
    // The DS and token criteria read seeds below --seeds only: one seed, half the negotiations.
    let Some(out) = criteria(even.path(), &["--seeds", "1"]) else { return };
    has(&out, &["| convergence | at least 52.8 % | 50.0 % of 6 | **no** |", "over seeds 0;"]);
    // Widenings that spread across zero are not separated; all below it, no; a DS 4 points
    // down fails.
    let spread = results(&[("a", 1.0), ("b", -1.5), ("c", -0.5)], 96.0, -0.5);
    let Some(out) = criteria(spread.path(), &[]) else { return };
    has(
        &out,
        &[
            "| DS, modelled against ideal | within 3 points | 96.00 against 100.00 | **no** |",
            &format!("{GAP} +0.08 ± 1.52 s (ideal +1.00 ± 0.00, modelled +1.08 ± 1.52) | not separated |"),
        ],
    );
    let below = results(&[("a", -1.0), ("b", -1.0), ("c", -1.0)], 100.0, -1.0);
    let Some(out) = criteria(below.path(), &[]) else { return };
    has(&out, &[&format!("{GAP} -0.50 ± 0.00 s (ideal +1.00 ± 0.00, modelled +0.50 ± 0.00) | **no** |")]);
    // The gap reads the seeds below --gap-seeds only: seed 0 alone.
    let Some(out) = criteria(spread.path(), &["--gap-seeds", "1"]) else { return };
    has(&out, &[&format!("{GAP} +0.17 ± 3.03 s (ideal +1.00 ± 0.00, modelled +1.17 ± 3.03) | not separated |")]);
}

#[test]
fn realtime_criteria_reads_the_converged_plans_that_take_effect_against_every_round_run() {
    let run = results(&[("a", 0.0), ("b", 0.0)], 100.0, 0.0);
    let every = run.path().join("every-round");
    // No transcripts at all, then none of the run with every round: not measured.
    let Some(out) = criteria(run.path(), &[]) else { return };
    has(&out, &[&format!("{APPLIED} | not measured: no transcripts.jsonl in the run | **no** |")]);
    transcripts(run.path(), 10, 6, 4);
    let Some(out) = criteria(run.path(), &[]) else { return };
    has(&out, &[&format!("{APPLIED} | not measured: no run with every round in {} | |", every.display())]);
    // 4 of 10 against 3 of 10: no fewer. Only colmin's embedded, modelled, no-participant lines
    // below --seeds are counted, in both runs.
    transcripts(&every, 10, 9, 3);
    let Some(out) = criteria(run.path(), &[]) else { return };
    let target = "at least as with every round run: 30.0 % of 10 (converging 90.0 %)";
    has(&out, &[&format!("{APPLIED} {target} | 40.0 % of 10 (+10.0 ± 41.6 points) | yes |")]);
    // 4 of 10 against 5 of 10: fewer, within the interval; 1 of 100 against 50 of 100: fewer.
    transcripts(&every, 10, 9, 5);
    let Some(out) = criteria(run.path(), &[]) else { return };
    has(&out, &[&format!("{APPLIED} at least as with every round run: 50.0 % of 10 (converging 90.0 %) | 40.0 % of 10 (-10.0 ± 43.4 points) | not separated |")]);
    transcripts(run.path(), 100, 1, 1);
    transcripts(&every, 100, 50, 50);
    let Some(out) = criteria(run.path(), &[]) else { return };
    has(&out, &[&format!("{APPLIED} at least as with every round run: 50.0 % of 100 (converging 50.0 %) | 1.0 % of 100 (-49.0 ± 10.0 points) | **no** |")]);
    // A torn transcripts line: the file and line are named.
    let path = every.join("transcripts.jsonl");
    let good = std::fs::read_to_string(&path).expect("read");
    std::fs::write(&path, format!("{good}{{\"method\": \"colmin\", \"negotiations\": 3}}\n")).expect("write");
    let from = run.path().display().to_string();
    let Some(o) = python("realtime-criteria.py", &["--from", from.as_str(), "--colmin", "/nonexistent"]) else {
        return;
    };
    let (_, err) = text(&o);
    assert!(!o.status.success(), "{err}");
    assert!(err.starts_with(&format!("realtime-criteria: {}:7: not a transcripts line", path.display())), "{err}");
    assert!(!err.contains("Traceback"), "{err}");
}

#[test]
fn realtime_criteria_refuses_bad_input_with_a_clear_error() {
    let even = results(&[("a", 0.0), ("b", 0.0)], 100.0, 0.0);
    let from = even.path().display().to_string();
    let refused = |args: &[&str], want: &str| {
        let Some(o) = python("realtime-criteria.py", args) else { return };
        let (out, err) = text(&o);
        assert!(!o.status.success() && out.is_empty(), "{args:?}: {out}");
        assert!(err.starts_with("realtime-criteria: ") && err.contains(want), "{args:?}: {err}");
        assert!(!err.contains("Traceback"), "{err}");
    };
    refused(&["--from", "/nonexistent"], "results.jsonl");
    refused(&["--from", from.as_str(), "--set", "negotiation.states=arrival"], "--from reads a finished run");
    refused(&["--seeds", "0"], "at least 1");
    // A torn line and a line without a field it reads: the file and line are named.
    let path = even.path().join("results.jsonl");
    let good = std::fs::read_to_string(&path).expect("read");
    std::fs::write(&path, format!("{good}{{\"scenario\": \"a\", \"cav")).expect("write");
    refused(&["--from", from.as_str()], &format!("{}:19: not a results line", path.display()));
    std::fs::write(&path, format!("{good}{{\"scenario\": \"a\", \"cavs\": []}}\n")).expect("write");
    refused(&["--from", from.as_str()], "no traffic, method, seed, ds");
}

#[test]
fn realtime_criteria_runs_the_benchmark_it_reads_with_this_build() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("bench").display().to_string();
    let args = [
        "--colmin",
        env!("CARGO_BIN_EXE_colmin"),
        "--seeds",
        "1",
        "--gap-seeds",
        "2",
        "--filter",
        "lm_left_right_01",
        "--perf-iterations",
        "3",
        "--out",
        out.as_str(),
        "--set",
        "negotiation.late_hold=plan",
    ];
    let Some(o) = python("realtime-criteria.py", &args) else { return };
    let (text, err) = text(&o);
    assert!(o.status.success(), "{err}");
    assert!(text.starts_with("## Issue 16's benchmark criteria: --set negotiation.late_hold=plan\n"), "{text}");
    // Every row is there, and the overhead was measured under both protocols.
    let rows = text.lines().filter(|l| l.starts_with("| ") && !l.starts_with("| criterion")).count();
    assert_eq!(rows, 9, "{text}");
    assert!(
        text.contains("shorter protocol (this build) | at most 200 us | ") && !text.contains("not measured"),
        "{text}"
    );
    // The run it made: both models under both latency modes, two seeds, the setting applied.
    let results = std::fs::read_to_string(dir.path().join("bench/results.jsonl")).expect("results");
    assert_eq!(results.lines().count(), 8, "1 route x 2 seeds x 2 models x 2 latency modes");
    assert!(results.lines().all(|l| l.contains("\"late_hold\":\"plan\"")), "the --set reached the run");
    // And the run with every round: the embedded model under modelled latency, the same setting
    // with every round run, and its row measured.
    let every = std::fs::read_to_string(dir.path().join("bench/every-round/results.jsonl")).expect("every round");
    assert_eq!(every.lines().count(), 1, "1 route x 1 seed, the embedded model, modelled latency");
    assert!(every.contains("\"late_hold\":\"plan\"") && every.contains("\"late_rounds\":\"run\""), "{every}");
    assert!(text.contains(APPLIED) && text.contains("at least as with every round run: "), "{text}");
}
