//! `colmin robustness` end to end: one benchmark directory per condition and a table whose rows
//! are the conditions and whose cells are what those directories' results say; it resumes; bad
//! arguments are refused before anything runs.

use std::path::Path;
use std::process::{Command, Output};

fn colmin(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_colmin")).args(args).output().expect("colmin runs")
}

fn study(out: &Path, extra: &[&str]) -> Output {
    let scenarios = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios/interdrive");
    let (s, o) = (scenarios.display().to_string(), out.display().to_string());
    let mut args = vec![
        "robustness",
        "--scenarios",
        s.as_str(),
        "--filter",
        "ic_straight_straight_01",
        "--traffic",
        "none",
        "--method",
        "none",
        "--method",
        "colmin",
        "--out",
        o.as_str(),
    ];
    args.extend_from_slice(extra);
    colmin(&args)
}

/// The cells of the table's row `label` in the section headed `section`.
fn row(md: &str, section: &str, label: &str) -> Vec<String> {
    let part = md.split("## ").find(|p| p.starts_with(section)).unwrap_or_else(|| panic!("no {section}:\n{md}"));
    let line = part
        .lines()
        .find(|l| l.starts_with(&format!("| {label} |")))
        .unwrap_or_else(|| panic!("no row {label} in {section}:\n{md}"));
    line.trim_matches('|').split('|').skip(1).map(|c| c.trim().to_string()).collect()
}

#[test]
fn the_study_runs_every_condition_and_its_table_says_what_the_runs_say() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rob");
    let o = study(&out, &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let md = std::fs::read_to_string(out.join("robustness.md")).unwrap();
    // 4 adversary settings + 2 loss rates, each with AEB off and on.
    for name in [
        "clean",
        "ignore_plan",
        "claim_priority",
        "false_intent",
        "loss10",
        "loss30",
        "clean+aeb",
        "false_intent+aeb",
        "loss30+aeb",
    ] {
        let results = std::fs::read_to_string(out.join(name).join("results.jsonl")).unwrap();
        assert_eq!(results.lines().count(), 2, "{name}: one route x two methods");
        assert!(out.join(name).join("summary.md").exists());
    }
    assert_eq!(md.lines().filter(|l| l.starts_with("| ")).count(), 3 * (12 + 1), "{md}");
    // The lying partner crashes colmin's crossing; emergency braking prevents it.
    let lying = row(&md, "Collisions", "adversary: false intent");
    assert_ne!(lying[1], "0 (0/1)", "{md}");
    assert_eq!(row(&md, "Collisions", "adversary: false intent, AEB on")[1], "0 (0/1)", "{md}");
    assert_eq!(row(&md, "Collisions", "clean")[1], "0 (0/1)");
    assert_eq!(row(&md, "Driving score", "clean")[1], "100.00 (n = 1)");
    // Cells are the runs' own figures.
    let line = std::fs::read_to_string(out.join("false_intent/results.jsonl")).unwrap();
    let colmin: serde_json::Value = line
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .find(|v| v["method"] == "colmin")
        .unwrap();
    assert_eq!(
        row(&md, "Driving score", "adversary: false intent")[1],
        format!("{:.2} (n = 1)", colmin["ds"].as_f64().unwrap())
    );
    // The configuration of each run says its condition.
    let run: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("loss30+aeb/run.json")).unwrap()).unwrap();
    let text = run.to_string();
    assert!(text.contains("\"negotiation_loss\":0.3") && text.contains("\"observation_loss\":0.3"), "{text}");
    // Resuming a finished study runs nothing again and writes the same table.
    let o = study(&out, &["--resume"]);
    assert!(o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("0 episodes run, 2 already done"));
    assert_eq!(std::fs::read_to_string(out.join("robustness.md")).unwrap(), md);
}

#[test]
fn bad_study_arguments_are_refused_before_anything_runs() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rob");
    let o = study(&out, &["--loss", "1.5"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--loss 1.5"), "{}", String::from_utf8_lossy(&o.stderr));
    let o = study(&out, &["--method", "telepathy"]);
    assert!(!o.status.success());
    assert!(!out.exists(), "nothing is written for refused arguments");
}
