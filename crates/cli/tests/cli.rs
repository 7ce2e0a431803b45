//! The `colmin` binary end to end: bad input gets a clear message and a non-zero exit and leaves
//! no results behind; runs are deterministic across seeds and thread counts; an interrupted
//! benchmark resumes to the same results; shards merge to the whole.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn colmin(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_colmin")).args(args).output().expect("colmin runs")
}

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

fn fixture(name: &str) -> String {
    fixtures().join(name).display().to_string()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn bench(out: &Path, extra: &[&str]) -> Output {
    let fx = fixtures().display().to_string();
    let out = out.display().to_string();
    let mut args = vec![
        "bench",
        "--scenarios",
        fx.as_str(),
        "--out",
        out.as_str(),
        "--quiet",
        "--seeds",
        "2",
        "--method",
        "none",
        "--method",
        "rule",
        "--method",
        "colmin",
    ];
    args.extend_from_slice(extra);
    colmin(&args)
}

#[test]
fn malformed_scenario_names_file_field_and_problem() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("broken.toml");
    std::fs::copy(fixtures().join("malformed.txt"), &p).unwrap();
    let o = colmin(&["run", p.to_str().unwrap()]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("broken.toml: line 5: invalid type: string \"two\", expected usize (at `lanes = \"two\"`)"),
        "{e}"
    );
    // A route that cannot be driven is rejected at load time, naming the CAV.
    let text = std::fs::read_to_string(fixtures().join("cross.toml"))
        .unwrap()
        .replace("lane = \"e_in_0\"", "lane = \"e_in_7\"");
    std::fs::write(&p, text).unwrap();
    let o = colmin(&["run", p.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("cav[1].route: unknown lane `e_in_7`"), "{}", stderr(&o));
}

#[test]
fn unknown_scenario_and_unknown_method_are_refused() {
    let fx = fixtures().display().to_string();
    let o = colmin(&["run", "no_such_route", "--scenarios", &fx]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("unknown scenario `no_such_route`"), "{}", stderr(&o));
    let o = colmin(&["run", &fixture("cross.toml"), "--method", "telepathy"]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains(
            "unknown method `telepathy` (known methods: none, rule, single, lmin, lmin+esrm, colmin, search; model-driven ones also as NAME/k=1..8)"
        ),
        "{}",
        stderr(&o)
    );
    let dir = tempfile::tempdir().unwrap();
    let o = bench(&dir.path().join("r"), &["--method", "telepathy"]);
    assert!(!o.status.success());
    assert!(!dir.path().join("r").join("results.jsonl").exists(), "no partial results");
}

#[test]
fn unwritable_output_directory_is_refused_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("a-file");
    std::fs::write(&file, "x").unwrap();
    let out = file.join("results");
    let o = bench(&out, &[]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("cannot write to the output directory"), "{}", stderr(&o));
    let o = colmin(&["run", &fixture("cross.toml"), "--out", out.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("cannot create output directory"), "{}", stderr(&o));
}

#[test]
fn run_prints_the_scenario_outcomes_and_scores_and_writes_its_line() {
    let dir = tempfile::tempdir().unwrap();
    let o = colmin(&["run", &fixture("cross.toml"), "--method", "none", "--out", dir.path().to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    assert!(out.contains("scenario fixture_cross (straight_straight, IC)"), "{out}");
    assert!(out.contains("legend:"), "the scenario is drawn");
    assert!(out.contains("collision with vehicle"), "without coordination the two CAVs collide: {out}");
    assert!(out.contains("route: DS 36.00"), "{out}");
    let line = std::fs::read_to_string(dir.path().join("results.jsonl")).unwrap();
    let v: serde_json::Value = serde_json::from_str(line.trim()).unwrap();
    assert_eq!(v["method"], "none");
    assert_eq!(v["config"]["sim"]["dt"], 0.05);
    let o = colmin(&["run", &fixture("cross.toml"), "--method", "rule", "--no-map"]);
    assert!(stdout(&o).contains("route: DS 100.00"), "{}", stdout(&o));
    assert!(stdout(&o).contains("negotiation at"), "{}", stdout(&o));
}

#[test]
fn same_seed_gives_identical_results_whatever_the_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b, c) = (dir.path().join("a"), dir.path().join("b"), dir.path().join("c"));
    assert!(bench(&a, &["--jobs", "1"]).status.success());
    assert!(bench(&b, &["--jobs", "2"]).status.success());
    assert!(bench(&c, &["--jobs", "2"]).status.success());
    let ra = std::fs::read(a.join("results.jsonl")).unwrap();
    assert_eq!(ra, std::fs::read(b.join("results.jsonl")).unwrap());
    assert_eq!(ra, std::fs::read(c.join("results.jsonl")).unwrap());
    assert_eq!(
        std::fs::read(a.join("transcripts.jsonl")).unwrap(),
        std::fs::read(b.join("transcripts.jsonl")).unwrap()
    );
    // 2 scenarios x 2 traffic x 3 methods x 2 seeds.
    assert_eq!(String::from_utf8(ra).unwrap().lines().count(), 24);
    let summary = std::fs::read_to_string(a.join("summary.md")).unwrap();
    assert!(
        summary.contains("| none@modelled |")
            && summary.contains("| rule@modelled |")
            && summary.contains("With traffic participants"),
        "the default latency is modelled, and the labels say so:\n{summary}"
    );
}

#[test]
fn an_interrupted_run_resumes_to_the_same_results_and_a_torn_line_is_repaired() {
    let dir = tempfile::tempdir().unwrap();
    let (full, cut) = (dir.path().join("full"), dir.path().join("cut"));
    assert!(bench(&full, &[]).status.success());
    assert!(bench(&cut, &[]).status.success());
    // Keep 5 lines and half of the 6th, as if killed mid-write.
    let text = std::fs::read_to_string(cut.join("results.jsonl")).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let torn = format!("{}\n{}", lines[..5].join("\n"), &lines[5][..lines[5].len() / 2]);
    std::fs::write(cut.join("results.jsonl"), torn).unwrap();
    // Without --resume the directory is refused.
    let o = bench(&cut, &[]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("pass --resume"), "{}", stderr(&o));
    let o = bench(&cut, &["--resume"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("19 episodes run, 5 already done, a torn last line was repaired"), "{}", stderr(&o));
    assert_eq!(std::fs::read(full.join("results.jsonl")).unwrap(), std::fs::read(cut.join("results.jsonl")).unwrap());
    // A different configuration cannot resume into it.
    let cfg = dir.path().join("c.toml");
    std::fs::write(&cfg, "[sensor]\ndropout = 0.2\n").unwrap();
    let o = bench(&cut, &["--resume", "--config", cfg.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("different configuration (sensor.dropout: 0.02 there, 0.2 here)"), "{}", stderr(&o));
}

#[test]
fn shards_merge_into_the_whole_and_different_configs_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n);
    assert!(bench(&p("full"), &[]).status.success());
    assert!(bench(&p("s0"), &["--shard", "0/2"]).status.success());
    assert!(bench(&p("s1"), &["--shard", "1/2"]).status.success());
    let merge = |a: &str, b: &str, out: &str| {
        colmin(&["merge", p(a).to_str().unwrap(), p(b).to_str().unwrap(), "--out", p(out).to_str().unwrap()])
    };
    let o = merge("s0", "s1", "merged");
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        std::fs::read(p("full").join("results.jsonl")).unwrap(),
        std::fs::read(p("merged").join("results.jsonl")).unwrap()
    );
    // The shards' replays come along, and the merged report links them as the whole run's does.
    let pages = |d: &str| -> Vec<(std::ffi::OsString, Vec<u8>)> {
        let mut v: Vec<_> = std::fs::read_dir(p(d).join("replays"))
            .unwrap()
            .map(|e| e.unwrap())
            .map(|e| (e.file_name(), std::fs::read(e.path()).unwrap()))
            .collect();
        v.sort();
        v
    };
    assert!(!pages("full").is_empty());
    assert!(pages("full") == pages("merged"), "the merged replays are the whole run's");
    let links =
        |d: &str| std::fs::read_to_string(p(d).join("report.html")).unwrap().matches("class=\"replay-link\"").count();
    assert_eq!(links("merged"), links("full"));
    assert_eq!(links("full"), pages("full").len());
    let cfg = p("c.toml");
    std::fs::write(&cfg, "[sensor]\ndropout = 0.2\n").unwrap();
    assert!(bench(&p("other"), &["--shard", "1/2", "--config", cfg.to_str().unwrap()]).status.success());
    let o = merge("s0", "other", "bad");
    assert!(!o.status.success());
    assert!(stderr(&o).contains("different configurations; refusing to merge"), "{}", stderr(&o));
    // A directory that holds no run, or a damaged manifest, is named.
    std::fs::create_dir_all(p("empty")).unwrap();
    let o = merge("s0", "empty", "bad2");
    assert!(!o.status.success());
    assert!(stderr(&o).contains("run.json: no manifest: not a results directory"), "{}", stderr(&o));
    std::fs::write(p("empty").join("run.json"), "{").unwrap();
    let o = merge("s0", "empty", "bad2");
    assert!(stderr(&o).contains("run.json: not a benchmark manifest"), "{}", stderr(&o));
    let o = bench(&p("x"), &["--shard", "2/2"]);
    assert!(!o.status.success() && stderr(&o).contains("need 0 <= I < N"));
}

#[test]
fn every_scenario_type_of_the_suite_lists_and_renders_as_text() {
    let suite = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios/interdrive");
    let o = colmin(&["list", "--scenarios", suite.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let listing = stdout(&o);
    assert!(listing.contains("46 scenarios in"), "{listing}");
    let kinds = [
        "straight_straight",
        "straight_left",
        "opposite_lane",
        "chaos",
        "neighbour_lane",
        "straight_right",
        "left_right",
        "highway_merge",
        "change_right_straight",
        "highway_lane_change",
    ];
    for kind in kinds {
        let name = listing
            .lines()
            .find(|l| l.split_whitespace().nth(1) == Some(kind))
            .and_then(|l| l.split_whitespace().next())
            .unwrap_or_else(|| panic!("no {kind} in the listing"));
        let o = colmin(&["run", name, "--scenarios", suite.to_str().unwrap(), "--method", "none"]);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        let out = stdout(&o);
        assert!(out.contains(&format!("scenario {name} ({kind}")), "{out}");
        assert!(
            out.contains("legend:") && out.contains('A') && out.contains('B'),
            "{name}: the map and spawns are drawn"
        );
        assert!(out.contains("route: DS"), "{out}");
    }
}

#[test]
fn run_prints_the_negotiation_round_by_round_and_bench_runs_the_candidate_ablation() {
    let o = colmin(&["run", &fixture("cross.toml"), "--method", "colmin", "--transcript", "--no-map"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    for needle in [
        "=== negotiation at",
        "-- round 1 (speaking at once",
        "[aggressive] FASTER",
        "plan 1",
        "S 1.00",
        "-> executed:",
        "(all proposed or accepted)",
    ] {
        assert!(out.contains(needle), "{needle} missing in\n{out}");
    }
    assert!(out.contains("route: DS 100.00"), "{out}");
    let dir = tempfile::tempdir().unwrap();
    let fx = fixtures().display().to_string();
    let d = dir.path().join("k");
    let o = colmin(&[
        "bench",
        "--scenarios",
        &fx,
        "--out",
        d.to_str().unwrap(),
        "--quiet",
        "--traffic",
        "none",
        "--candidates",
        "1,2",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let results = std::fs::read_to_string(d.join("results.jsonl")).unwrap();
    assert!(results.contains("\"method\":\"colmin/k=1\"") && results.contains("\"method\":\"colmin/k=2\""));
    assert!(std::fs::read_to_string(d.join("summary.md")).unwrap().contains("Candidate count"));
    let o = colmin(&["run", &fixture("cross.toml"), "--method", "colmin", "--tau", "1.5"]);
    assert!(!o.status.success() && stderr(&o).contains("negotiation.tau = 1.5"), "{}", stderr(&o));
    // Any value by --set; the results line records it.
    let d = dir.path().join("set");
    let o = colmin(&[
        "run",
        &fixture("cross.toml"),
        "--method",
        "colmin",
        "--no-map",
        "--set",
        "negotiation.w_safety=0.6",
        "--set",
        "negotiation.feedback=\"model\"",
        "--out",
        d.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let line: serde_json::Value =
        serde_json::from_str(std::fs::read_to_string(d.join("results.jsonl")).unwrap().trim()).unwrap();
    assert_eq!(line["config"]["negotiation"]["w_safety"], 0.6);
    assert_eq!(line["config"]["negotiation"]["feedback"], "model");
    let o = colmin(&["run", &fixture("cross.toml"), "--set", "negotiation.tua=1"]);
    assert!(!o.status.success() && stderr(&o).contains("unknown key `negotiation.tua`"), "{}", stderr(&o));
    // A key its section leaves out of the TOML at its default is still a key `--set` takes,
    // and a misspelt one beside it is not.
    let o = colmin(&["run", &fixture("cross.toml"), "--set", "drive.conflict.lookahead_s=8"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = colmin(&["run", &fixture("cross.toml"), "--set", "drive.conflict.lookahead=8"]);
    assert!(!o.status.success() && stderr(&o).contains("unknown key `drive.conflict.lookahead`"), "{}", stderr(&o));
}

#[test]
fn bench_runs_each_method_under_each_latency_mode_as_configuration() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().join("lat");
    let fx = fixtures().display().to_string();
    let args =
        ["bench", "--scenarios", &fx, "--out", d.to_str().unwrap(), "--quiet", "--traffic", "none", "--seeds", "1"];
    let o = colmin(&[&args[..], &["--method", "colmin", "--latency", "ideal,modelled"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(d.join("results.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    // Every line is method `colmin`; the mode is a field of its own (absent when ideal) and the
    // line's configuration says the same.
    assert!(!lines.is_empty() && lines.iter().all(|l| l["method"] == "colmin"));
    let modelled: Vec<&serde_json::Value> = lines.iter().filter(|l| l["latency"] == "modelled").collect();
    assert_eq!(modelled.len() * 2, lines.len());
    assert!(modelled.iter().all(|l| l["config"]["latency"]["mode"] == "modelled"));
    assert!(lines.iter().filter(|l| l.get("latency").is_none()).all(|l| l["config"]["latency"]["mode"] == "ideal"));
    let summary = std::fs::read_to_string(d.join("summary.md")).unwrap();
    assert!(summary.contains("| colmin@modelled |") && summary.contains("Negotiation latency in simulated time"));
    // A method name with a latency suffix is not a method.
    let o = colmin(&[&args[..], &["--method", "colmin@modelled"]].concat());
    assert!(!o.status.success() && stderr(&o).contains("unknown method `colmin@modelled`"), "{}", stderr(&o));
}

#[test]
fn bench_runs_each_model_driven_method_under_each_builtin_model_and_resumes_and_renders_them() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().join("models");
    let fx = fixtures().display().to_string();
    let args =
        ["bench", "--scenarios", &fx, "--out", d.to_str().unwrap(), "--quiet", "--traffic", "none", "--seeds", "1"];
    let models =
        ["--method", "none", "--method", "colmin", "--llm", "builtin:embedded,builtin:timid", "--replays", "none"];
    let o = colmin(&[&args[..], &models].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(d.join("results.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let count = |method: &str, model: Option<&str>| {
        lines.iter().filter(|l| l["method"] == method && l.get("model").and_then(|m| m.as_str()) == model).count()
    };
    // none once; colmin under the embedded model (the default line, no model field) and under timid.
    let routes = count("none", None);
    assert!(routes > 0 && count("none", Some("builtin:timid")) == 0);
    assert_eq!((count("colmin", None), count("colmin", Some("builtin:timid"))), (routes, routes));
    let timid = lines.iter().find(|l| l["model"] == "builtin:timid").unwrap();
    assert_eq!(timid["config"]["models"]["negotiator"], "builtin:timid");
    let plain = lines.iter().find(|l| l["method"] == "colmin" && l.get("model").is_none()).unwrap();
    assert_eq!(plain["config"]["models"]["negotiator"], "embedded");
    let summary = std::fs::read_to_string(d.join("summary.md")).unwrap();
    assert!(summary.contains("| colmin[timid]@modelled |") && summary.contains("Models in every role"), "{summary}");
    // timid against embedded, paired over every route the two ran.
    assert!(summary.contains("Each model against embedded (paired by route"), "{summary}");
    let pair = summary.lines().find(|l| l.starts_with("| colmin@modelled | timid |")).unwrap_or_default();
    assert!(pair.ends_with(&format!("| {routes} |")), "{pair}");
    // Resuming finds every test done.
    let o = colmin(&[&args[..], &models, &["--resume"]].concat());
    assert!(o.status.success() && stderr(&o).contains("0 episodes run"), "{}", stderr(&o));
    // Two shards merge into the same results.
    let shard = |i: &str| {
        let sd = dir.path().join(format!("shard{i}"));
        let mut a = args.to_vec();
        a[4] = sd.to_str().unwrap();
        let o = colmin(&[&a[..], &models, &["--shard", &format!("{i}/2")]].concat());
        assert!(o.status.success(), "{}", stderr(&o));
        sd.display().to_string()
    };
    let (s0, s1) = (shard("0"), shard("1"));
    let merged = dir.path().join("merged");
    let o = colmin(&["merge", &s0, &s1, "--out", merged.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let read = |d: &Path| std::fs::read_to_string(d.join("results.jsonl")).unwrap();
    assert_eq!(read(&merged), read(&d));
    // render --results picks the model's line by --llm and reproduces it.
    let page = dir.path().join("r.html");
    let render = |llm: &str| {
        colmin(&[
            "render",
            "fixture_cross",
            "--results",
            d.to_str().unwrap(),
            "--scenarios",
            &fx,
            "--method",
            "colmin",
            "--llm",
            llm,
            "--out",
            page.to_str().unwrap(),
        ])
    };
    let o = render("builtin:timid");
    assert!(o.status.success() && !stderr(&o).contains("differs"), "{}", stderr(&o));
    assert!(render("builtin:embedded").status.success());
    // The label is not a method; an unknown built-in model is refused by name.
    let o = colmin(&[&args[..], &["--method", "colmin[timid]"]].concat());
    assert!(!o.status.success() && stderr(&o).contains("choose the model with --llm"), "{}", stderr(&o));
    let o = colmin(&[&args[..], &["--method", "colmin", "--llm", "builtin:oracle"]].concat());
    assert!(!o.status.success() && stderr(&o).contains("unknown built-in model"), "{}", stderr(&o));
}

#[test]
fn a_negotiation_whose_final_plan_came_too_late_says_which_round_plan_took_effect() {
    // ic_straight_left_02, seed 2, with participants, realistic configuration with every
    // round run (`late_rounds = "run"`; by default the later rounds are not started, since
    // they could not arrive in time): round 1's best plan arrives at 2.02 s and applies; the
    // final plan arrives after the closest approach.
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/realistic.toml");
    let o = colmin(&[
        "run",
        "ic_straight_left_02",
        "--traffic",
        "participants",
        "--seed",
        "2",
        "--method",
        "colmin",
        "--no-map",
        "--transcript",
        "--config",
        config.to_str().unwrap(),
        "--set",
        "negotiation.late_rounds=\"run\"",
    ]);
    let out = stdout(&o);
    assert!(o.status.success(), "{out}{}", stderr(&o));
    let summary = out.lines().find(|l| l.starts_with("negotiation at 0.0 s")).expect("a negotiation at 0.0 s");
    assert!(
        summary.contains("(not executed: arrived")
            && summary.contains("too late; round 1's plan took effect at 2.02 s)"),
        "{summary}"
    );
    assert!(
        out.lines()
            .any(|l| l.starts_with("-> not executed (") && l.contains("; round 1's plan took effect at 2.02 s)")),
        "{out}"
    );
}

#[test]
fn a_run_says_how_many_negotiations_ended_out_of_time_and_the_transcript_why() {
    // ic_chaos_01, seed 0, the default setting: each of its three negotiations has time for
    // one round only.
    let o = colmin(&["run", "ic_chaos_01", "--method", "colmin", "--no-map", "--transcript"]);
    let out = stdout(&o);
    assert!(o.status.success(), "{out}{}", stderr(&o));
    assert!(
        out.lines().any(|l| l
            == "3 of 3 negotiations ended out of time: another round could not have ended before their conflict's closest approach"),
        "{out}"
    );
    let why: Vec<&str> = out.lines().filter(|l| l.starts_with("   ended out of time: 1 round(s) took ")).collect();
    assert_eq!(why.len(), 3, "{out}");
    assert!(why.iter().all(|l| l.contains(", and another would end at about ") && l.ends_with(" s limit")), "{why:?}");
    // Every round run: no such line.
    let o =
        colmin(&["run", "ic_chaos_01", "--method", "colmin", "--no-map", "--set", "negotiation.late_rounds=\"run\""]);
    assert!(!stdout(&o).contains("ended out of time"), "{}", stdout(&o));
}

#[test]
fn on_the_states_at_arrival_the_transcript_says_how_far_ahead_they_were_predicted() {
    // ic_straight_straight_01, seed 0: one negotiation of two, whose first round is expected
    // to take the nominal 2.06 s (2.0 s to the planner's step).
    let args = ["run", "ic_straight_straight_01", "--method", "colmin", "--no-map", "--transcript"];
    let o = colmin(&[&args[..], &["--set", "negotiation.states=\"arrival\""]].concat());
    let out = stdout(&o);
    assert!(o.status.success(), "{out}{}", stderr(&o));
    let line = "   held on the states predicted for 2.00 s ahead, when its first round's plan was expected to arrive";
    assert!(out.lines().any(|l| l == line), "{out}");
    // On the states at detection (the default) and without latency: no such line.
    for more in [&[][..], &["--latency", "ideal", "--set", "negotiation.states=\"arrival\""][..]] {
        let o = colmin(&[&args[..], more].concat());
        assert!(!stdout(&o).contains("held on the states predicted"), "{more:?}: {}", stdout(&o));
    }
}
