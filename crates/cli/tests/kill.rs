//! Nothing lost: `colmin bench` killed with SIGKILL at random moments, several times, then
//! resumed, ends with exactly the results of an uninterrupted run (results, transcripts,
//! summary, replays), and no temporary file is left behind.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn suite() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios/interdrive").display().to_string()
}

fn args(out: &Path) -> Vec<String> {
    let mut v: Vec<String> = ["bench", "--scenarios", &suite(), "--filter", "ic_straight", "--traffic", "both"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    for m in ["none", "rule", "colmin"] {
        v.extend(["--method".to_string(), m.to_string()]);
    }
    v.extend(["--seeds", "2", "--jobs", "2", "--quiet", "--out"].map(String::from));
    v.push(out.display().to_string());
    v
}

/// The lines of a results file so far (0 when it does not exist yet).
fn lines(path: &Path) -> usize {
    std::fs::read_to_string(path).map(|t| t.lines().count()).unwrap_or(0)
}

fn files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            if e.path().is_dir() {
                stack.push(e.path());
            } else {
                out.push(e.path());
            }
        }
    }
    out.sort();
    out
}

/// summary.md with the cells of its `wall ms` column blanked.
fn without_wall_ms(md: &str) -> String {
    let mut col: Option<usize> = None;
    let mut out = String::new();
    for line in md.lines() {
        if !line.starts_with('|') {
            col = None;
        } else if let Some(k) = line.split('|').position(|c| c.trim() == "wall ms") {
            col = Some(k);
        } else if let Some(k) = col {
            let cells: Vec<&str> = line.split('|').enumerate().map(|(i, c)| if i == k { "*" } else { c }).collect();
            out.push_str(&cells.join("|"));
            out.push('\n');
            continue;
        }
        out.push_str(line);
        out.push('\n');
    }
    out
}

#[test]
fn a_benchmark_killed_at_random_moments_resumes_to_the_uninterrupted_results() {
    let d = tempfile::tempdir().unwrap();
    let (full, cut) = (d.path().join("full"), d.path().join("cut"));
    let o = Command::new(env!("CARGO_BIN_EXE_colmin")).args(args(&full)).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let total = lines(&full.join("results.jsonl"));
    assert!(total >= 8, "the benchmark is long enough to be cut several times ({total} lines)");
    // Kill points by progress, not by wall time (a loaded machine makes wall-time points land
    // after the run's end): each try is killed once its results reach a line count drawn
    // between the lines already there and the total, then after a jitter of 0-5 ms, so the kill
    // lands at a random moment of writing the next episodes. The draws come from a fixed seed
    // (an LCG: the same points on every run of the test).
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut kills = 0;
    let mut interrupted_lines = Vec::new();
    for attempt in 0..6 {
        x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        let frac = (x >> 33) as f64 / (1u64 << 31) as f64;
        let before = lines(&cut.join("results.jsonl"));
        let left = total.saturating_sub(before);
        let target = before + ((left as f64 * 0.8 * frac) as usize).min(left.saturating_sub(2));
        let jitter = Duration::from_micros((x >> 20) % 5_000);
        let mut a = args(&cut);
        if attempt > 0 {
            a.push("--resume".into());
        }
        let mut child = Command::new(env!("CARGO_BIN_EXE_colmin"))
            .args(&a)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let started = Instant::now();
        while child.try_wait().unwrap().is_none()
            && lines(&cut.join("results.jsonl")) < target
            && started.elapsed() < Duration::from_secs(300)
        {
            std::thread::sleep(Duration::from_millis(1));
        }
        std::thread::sleep(jitter);
        if child.try_wait().unwrap().is_none() {
            child.kill().unwrap(); // SIGKILL
            kills += 1;
        }
        child.wait().unwrap();
        interrupted_lines.push(lines(&cut.join("results.jsonl")));
    }
    assert!(
        kills >= 3,
        "the run was killed mid-way at least three times ({kills}; lines after each: {interrupted_lines:?})"
    );
    let o = Command::new(env!("CARGO_BIN_EXE_colmin")).args(args(&cut)).arg("--resume").output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in ["results.jsonl", "transcripts.jsonl"] {
        assert!(
            std::fs::read(full.join(f)).unwrap() == std::fs::read(cut.join(f)).unwrap(),
            "{f} differs from the uninterrupted run's (lines after each kill: {interrupted_lines:?})"
        );
    }
    // The summary too, but for its wall-clock column (two uninterrupted runs differ there).
    let summary = |d: &Path| without_wall_ms(&std::fs::read_to_string(d.join("summary.md")).unwrap());
    assert_eq!(summary(&full), summary(&cut));
    let names = |dir: &Path| -> Vec<(String, Vec<u8>)> {
        files(&dir.join("replays"))
            .into_iter()
            .map(|p| (p.file_name().unwrap().to_string_lossy().into_owned(), std::fs::read(&p).unwrap()))
            .collect()
    };
    assert!(names(&full) == names(&cut), "the replays differ");
    let tmp: Vec<PathBuf> = files(&cut).into_iter().filter(|p| p.to_string_lossy().ends_with(".tmp")).collect();
    assert!(tmp.is_empty(), "temporary files left: {tmp:?}");
    // Every line of timings.jsonl is of a finished test, once.
    let timings = std::fs::read_to_string(cut.join("timings.jsonl")).unwrap();
    let results = std::fs::read_to_string(cut.join("results.jsonl")).unwrap();
    assert_eq!(timings.lines().count(), results.lines().count());
}
