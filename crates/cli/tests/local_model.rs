//! The embedded GGUF backend end to end: a closed-loop episode negotiated by a real language
//! model (SmolLM2-135M-Instruct, fetched by `scripts/fetch-smollm2.sh`, which `.ci/run` runs),
//! and the CLI's errors for bad model files (no model needed).
//!
//! The real-model test is skipped, with a message saying so, only when the model file is not
//! there; `COLMIN_TEST_GGUF` points it at another file.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn colmin(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_colmin")).args(args).output().expect("colmin runs")
}

fn scenarios() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios/interdrive")
}

fn lines(path: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect()
}

#[test]
fn smollm2_negotiates_a_closed_loop_colmin_episode_with_every_answer_parsed() {
    let Some(model) = colmin_local::testing::test_model() else { return };
    let out = tempfile::tempdir().expect("tempdir");
    let dir = scenarios();
    let llm = format!("local:{}", model.display());
    let o = colmin(&[
        "bench",
        "--method",
        "colmin",
        "--traffic",
        "none",
        "--filter",
        "ic_straight_straight_01",
        "--scenarios",
        dir.to_str().expect("utf-8 path"),
        "--jobs",
        "1",
        "--quiet",
        "--out",
        out.path().to_str().expect("utf-8 path"),
        "--llm",
        &llm,
        // Two candidates a round instead of four and two rounds instead of three, deep
        // reflection after the first, to keep the suite's time down; all three modules (LMin,
        // ESRM, LDRM) still run.
        "--candidates",
        "2",
        "--rounds",
        "2",
        "--deep-after",
        "1",
        // One negotiation: the pair is not renegotiated within the episode.
        "--set",
        "drive.conflict.cooldown_s=60",
    ]);
    assert!(o.status.success(), "bench failed: {}", String::from_utf8_lossy(&o.stderr));

    let results = lines(&out.path().join("results.jsonl"));
    assert_eq!(results.len(), 1, "one episode");
    let r = &results[0];
    assert_eq!(r["method"], "colmin/k=2");
    assert!(r["ds"].as_f64().is_some() && r["rc"].as_f64().is_some(), "the episode was scored: {r}");
    assert_eq!(r["negotiations"].as_u64(), Some(1), "the two CAVs negotiated once: {r}");
    let p = &r["process"];
    // Every role's answer parsed: no fallback anywhere.
    assert!(p["fallbacks"].as_object().is_some_and(|f| f.is_empty()), "fallbacks: {}", p["fallbacks"]);
    // Tokens counted by the engine itself.
    assert!(p["prompt_tokens"].as_u64().unwrap_or(0) > 100, "{p}");
    assert!(p["completion_tokens"].as_u64().unwrap_or(0) > 10, "{p}");
    assert!(p["usage_sources"]["server"].as_u64().unwrap_or(0) >= 1, "usage from the engine: {p}");
    // The model was really asked, in every role colmin uses each round.
    assert!(p["calls"].as_u64().unwrap_or(0) >= 4, "{p}");
    // Latency recorded beside the results.
    let timings = lines(&out.path().join("timings.jsonl"));
    assert!(timings[0]["negotiation_wall_s"].as_f64().unwrap_or(0.0) > 0.0, "{}", timings[0]);
    // The transcript names the local model and holds no fallback.
    let transcripts = std::fs::read_to_string(out.path().join("transcripts.jsonl")).expect("transcripts");
    assert!(!transcripts.contains("\"fallback\":true"), "a fallback in the transcript");
    // SmolLM2 does not reach tau in round 1, so the deep reflection ran before round 2.
    assert!(transcripts.contains("\"deep_reflection\":"), "LDRM was asked");
    // The report is written beside the results.
    assert!(out.path().join("report.html").is_file());
    let manifest = std::fs::read_to_string(out.path().join("run.json")).expect("manifest");
    assert!(manifest.contains("SmolLM2-135M-Instruct.Q4_1.gguf"), "the manifest names the model");
}

#[test]
fn bad_model_files_are_clear_errors_before_any_episode_runs() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scenario = scenarios().join("ic_straight_straight_01.toml");
    let scenario = scenario.to_str().expect("utf-8 path");

    let missing = dir.path().join("missing.gguf");
    let o = colmin(&["run", scenario, "--method", "colmin", "--llm", &format!("local:{}", missing.display())]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("missing.gguf") && err.contains("No such file"), "{err}");

    let junk = dir.path().join("junk.gguf");
    std::fs::write(&junk, b"GGUF but not really").expect("write");
    let o = colmin(&["run", scenario, "--method", "colmin", "--llm", &format!("local:{}", junk.display())]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("junk.gguf") && err.contains("not a readable GGUF"), "{err}");

    let o = colmin(&["run", scenario, "--method", "colmin", "--llm", "local:"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("needs a path"));

    let o = colmin(&["run", scenario, "--llm", "local:x.gguf", "--model", "m"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--model is for servers"));

    // A config file's [models] table with an unknown template is refused when it is read.
    let cfg = dir.path().join("c.toml");
    std::fs::write(&cfg, format!("[models.negotiator]\ngguf = \"{}\"\ntemplate = \"alpaca\"\n", junk.display()))
        .expect("write");
    let o = colmin(&["run", scenario, "--method", "colmin", "--config", cfg.to_str().expect("utf-8")]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("models.negotiator") && err.contains("alpaca"), "{err}");
}
