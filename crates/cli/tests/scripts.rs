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

#[test]
fn realtime_criteria_reads_each_figure_against_its_target() {
    let dir = tempfile::tempdir().expect("tempdir");
    // Three routes, two seeds. The embedded model: DS 100 and 1.0 s per CAV without latency,
    // 98 and 1.5 s with it; the random negotiator 1.0 s further below without latency and 1.5 s
    // with it, on every route: a widening of 0.5 s with no spread.
    let mut lines = Vec::new();
    for route in ["a", "b", "c"] {
        for seed in 0..2 {
            lines.push(line(route, seed, None, None, 100.0, 1.0));
            lines.push(line(route, seed, None, Some("modelled"), 98.0, 1.5));
            lines.push(line(route, seed, Some("builtin:random"), None, 100.0, 2.0));
            lines.push(line(route, seed, Some("builtin:random"), Some("modelled"), 100.0, 3.0));
        }
    }
    // A line of another method and one without CAVs are not read.
    lines.push(line("a", 0, None, Some("modelled"), 0.0, 50.0).replace("\"colmin\"", "\"rule\""));
    lines.push(
        serde_json::json!({"scenario": "d", "method": "colmin", "traffic": "none", "seed": 0, "ds": 0.0, "cavs": []})
            .to_string(),
    );
    std::fs::write(dir.path().join("results.jsonl"), lines.join("\n") + "\n").expect("write");
    let from = dir.path().display().to_string();
    let args = ["--from", from.as_str(), "--seeds", "2", "--gap-seeds", "2", "--colmin", "/nonexistent/colmin"];
    let Some(o) = python("realtime-criteria.py", &args) else { return };
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    for row in [
        "| DS, modelled against ideal | within 3 points | 98.00 against 100.00 | yes |",
        "| collisions while a negotiation was pending | 0 | 0 | yes |",
        "| tokens per negotiation | at most 2,500 | 600 | yes |",
        "| sequential calls per negotiation | at most 6 | 2.00 | yes |",
        "| convergence | at least 52.8 % | 50.0 % of 12 | **no** |",
        "| overhead outside the model per round, shorter protocol | at most 200 us | not measured: no binary at /nonexistent/colmin | |",
        "| random minus embedded, time loss per CAV: modelled - ideal | above 0 | +0.50 ± 0.00 s (ideal +1.00 ± 0.00, modelled +1.50 ± 0.00) | yes |",
    ] {
        assert!(out.contains(row), "missing {row}\nin\n{out}");
    }
    // Seeds past --seeds count for the gap only: with one seed, half the negotiations.
    let one = ["--from", from.as_str(), "--seeds", "1", "--colmin", "/nonexistent/colmin"];
    let Some(o) = python("realtime-criteria.py", &one) else { return };
    assert!(text(&o).0.contains("| convergence | at least 52.8 % | 50.0 % of 6 | **no** |"), "{}", text(&o).0);
    // Bad input: a directory without results, and a finished run with settings for a new one.
    let Some(o) = python("realtime-criteria.py", &["--from", "/nonexistent"]) else { return };
    assert!(!o.status.success() && text(&o).1.contains("realtime-criteria: ") && text(&o).1.contains("results.jsonl"));
    let Some(o) = python("realtime-criteria.py", &["--from", from.as_str(), "--set", "negotiation.states=arrival"])
    else {
        return;
    };
    assert!(!o.status.success() && text(&o).1.contains("--from reads a finished run"), "{}", text(&o).1);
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
    assert_eq!(rows, 8, "{text}");
    assert!(text.contains("shorter protocol | at most 200 us | ") && !text.contains("not measured"), "{text}");
    // The run it made: both models under both latency modes, two seeds, the setting applied.
    let results = std::fs::read_to_string(dir.path().join("bench/results.jsonl")).expect("results");
    assert_eq!(results.lines().count(), 8, "1 route x 2 seeds x 2 models x 2 latency modes");
    assert!(results.lines().all(|l| l.contains("\"late_hold\":\"plan\"")), "the --set reached the run");
}
