//! `colmin render` and the replays `colmin bench` writes: files that open, data that matches the
//! results they come from, clear refusals.

use colmin_bench::results::{read_jsonl, ResultLine};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn colmin(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_colmin")).args(args).output().expect("colmin runs")
}

fn fixtures() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").display().to_string()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn bench(out: &Path, extra: &[&str]) -> Vec<ResultLine> {
    let fx = fixtures();
    let out_s = out.display().to_string();
    let mut args =
        vec!["bench", "--scenarios", &fx, "--out", &out_s, "--quiet", "--method", "none", "--method", "colmin"];
    args.extend_from_slice(extra);
    let o = colmin(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    read_jsonl::<ResultLine>(&out.join("results.jsonl"), false).unwrap().lines
}

fn page_data(path: &Path) -> colmin_viz::replay::ReplayData {
    let page = std::fs::read_to_string(path).unwrap();
    colmin_viz::replay::data_of_html(&page).expect("replay data in the page")
}

#[test]
fn render_writes_a_replay_pictures_and_an_animation() {
    let d = tempfile::tempdir().unwrap();
    let p = |n: &str| d.path().join(n).display().to_string();
    let fx = fixtures();
    let o = colmin(&[
        "render",
        "fixture_cross",
        "--scenarios",
        &fx,
        "--method",
        "colmin",
        "--traffic",
        "participants",
        "--out",
        &p("r.html"),
        "--svg",
        &p("pics/s.svg"),
        "--png",
        &p("pics/s.png"),
        "--gif",
        &p("a.gif"),
        "--width",
        "320",
        "--gif-speed",
        "8",
        "--at",
        "3.5",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let data = page_data(&d.path().join("r.html"));
    assert_eq!((data.meta.scenario.as_str(), data.meta.method.as_str()), ("fixture_cross", "colmin"));
    assert!(data.frames.len() > 10 && !data.negotiations.is_empty());
    assert!(std::fs::read_to_string(p("pics/s.svg")).unwrap().contains("t = 3.5 s"));
    assert_eq!(&std::fs::read(p("pics/s.png")).unwrap()[1..4], b"PNG");
    assert_eq!(&std::fs::read(p("a.gif")).unwrap()[..6], b"GIF89a");
}

#[test]
fn render_from_a_results_line_reproduces_it_and_bad_selections_are_refused() {
    let d = tempfile::tempdir().unwrap();
    let dir = d.path().join("b");
    let lines = bench(&dir, &[]);
    let dir_s = dir.display().to_string();
    let fx = fixtures();
    let out = d.path().join("x.html").display().to_string();
    let o = colmin(&[
        "render",
        "fixture_merge",
        "--results",
        &dir_s,
        "--scenarios",
        &fx,
        "--traffic",
        "participants",
        "--method",
        "colmin",
        "--out",
        &out,
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!stderr(&o).contains("differs"), "{}", stderr(&o));
    let data = page_data(Path::new(&out));
    let line = lines
        .iter()
        .find(|l| {
            l.result.scenario == "fixture_merge"
                && l.result.method == "colmin"
                && l.result.traffic.as_str() == "participants"
        })
        .unwrap();
    assert_eq!(data.meta.ds, line.result.score.ds);
    assert_eq!(data.negotiations.len(), line.result.negotiations);
    assert!(data.note.is_none());
    // By line number too.
    let o = colmin(&["render", "--results", &dir_s, "--scenarios", &fx, "--line", "1", "--out", &out]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(page_data(Path::new(&out)).meta.scenario, lines[0].result.scenario);
    // Ambiguous, absent, out of range.
    let o = colmin(&["render", "--results", &dir_s, "--scenarios", &fx, "--method", "none", "--out", &out]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("4 results in") && stderr(&o).contains("narrow it"), "{}", stderr(&o));
    let o = colmin(&["render", "--results", &dir_s, "--scenarios", &fx, "--method", "search", "--out", &out]);
    assert!(!o.status.success() && stderr(&o).contains("no result in"), "{}", stderr(&o));
    let o = colmin(&["render", "--results", &dir_s, "--line", "99", "--out", &out]);
    assert!(!o.status.success() && stderr(&o).contains("has 8 results"), "{}", stderr(&o));
    let o = colmin(&["render", "fixture_cross", "--scenarios", &fx, "--traffic", "both"]);
    assert!(!o.status.success() && stderr(&o).contains("invalid value 'both'"), "{}", stderr(&o));
    // A bad argument writes nothing, not even the outputs before it.
    let fresh = d.path().join("fresh.html");
    let gif = d.path().join("a.gif").display().to_string();
    let o = colmin(&[
        "render",
        "fixture_cross",
        "--scenarios",
        &fx,
        "--out",
        fresh.to_str().unwrap(),
        "--gif",
        &gif,
        "--fps",
        "0",
    ]);
    assert!(!o.status.success() && stderr(&o).contains("--fps 0"), "{}", stderr(&o));
    assert!(!fresh.exists());
    let o = colmin(&["render", "fixture_cross", "--scenarios", &fx, "--at=-1", "--png", &out]);
    assert!(!o.status.success() && stderr(&o).contains("--at -1"), "{}", stderr(&o));
}

fn replay_files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = match std::fs::read_dir(dir.join("replays")) {
        Ok(rd) => rd.map(|e| e.unwrap().path()).collect(),
        Err(_) => Vec::new(),
    };
    v.sort();
    v
}

#[test]
fn bench_writes_a_replay_for_every_failed_route_and_only_those() {
    let d = tempfile::tempdir().unwrap();
    let dir = d.path().join("b");
    let lines = bench(&dir, &[]);
    let failed: Vec<&ResultLine> = lines.iter().filter(|l| colmin_viz::replay::failed(&l.result)).collect();
    assert!(!failed.is_empty() && failed.len() < lines.len());
    let mut expected: Vec<PathBuf> =
        failed.iter().map(|l| dir.join("replays").join(colmin_viz::replay::file_name(&l.key()))).collect();
    expected.sort();
    assert_eq!(replay_files(&dir), expected);
    for (l, p) in failed.iter().map(|l| (l, dir.join("replays").join(colmin_viz::replay::file_name(&l.key())))) {
        let data = page_data(&p);
        assert_eq!((data.meta.seed, data.meta.ds), (l.result.seed, l.result.score.ds));
    }
    // All, or none.
    let all = d.path().join("all");
    let n = bench(&all, &["--replays", "all"]).len();
    assert_eq!(replay_files(&all).len(), n);
    let none = d.path().join("none");
    bench(&none, &["--replays", "none"]);
    assert!(replay_files(&none).is_empty());
    // Replays do not change results.
    let strip = |ls: Vec<ResultLine>| ls.into_iter().map(|l| serde_json::to_string(&l).unwrap()).collect::<Vec<_>>();
    assert_eq!(strip(read_jsonl(&none.join("results.jsonl"), false).unwrap().lines), strip(lines));
}
