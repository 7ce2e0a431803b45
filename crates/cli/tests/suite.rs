//! The suite ships inside the binary: `colmin list`, `run`, `bench` and `render` read the built-in
//! InterDrive suite wherever they are started (an empty directory, one with an unrelated
//! `scenarios/` folder), `--scenarios DIR` points them at a directory instead, and the built-in
//! suite is exactly the files of `scenarios/interdrive`.

use colmin_sim::suite;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// `colmin ARGS` run in the directory `cwd`.
fn colmin_in(cwd: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_colmin")).current_dir(cwd).args(args).output().expect("colmin runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn interdrive_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios/interdrive")
}

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name)
}

/// The stems of the `*.toml` files of `scenarios/interdrive` (the suite's names).
fn interdrive_names() -> BTreeSet<String> {
    let rd = std::fs::read_dir(interdrive_dir()).expect("scenarios/interdrive lists");
    let names: BTreeSet<String> = rd
        .map(|e| e.expect("a directory entry").path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .map(|p| p.file_stem().expect("a file name").to_string_lossy().into_owned())
        .collect();
    assert_eq!(names.len(), 46, "the InterDrive suite on disk");
    names
}

/// A directory with a `scenarios/` folder of its own: one unrelated scenario at the top and an
/// `interdrive/` subfolder holding only the fixture that is named like no InterDrive route, the
/// layout that the current directory's lookup used to pick up.
fn dir_with_unrelated_scenarios() -> tempfile::TempDir {
    let d = tempfile::tempdir().unwrap();
    let own = d.path().join("scenarios");
    std::fs::create_dir_all(own.join("interdrive")).unwrap();
    std::fs::copy(fixture("merge.toml"), own.join("merge.toml")).unwrap();
    std::fs::copy(fixture("cross.toml"), own.join("interdrive").join("cross.toml")).unwrap();
    d
}

/// The names in the first column of `colmin list`'s table (header and total line left out).
fn listed_names(listing: &str) -> BTreeSet<String> {
    let lines: Vec<&str> = listing.lines().collect();
    assert!(lines.len() >= 2, "{listing}");
    lines[1..lines.len() - 1].iter().filter_map(|l| l.split_whitespace().next()).map(str::to_string).collect()
}

fn assert_lists_the_built_in_suite(cwd: &Path) {
    let o = colmin_in(cwd, &["list"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let listing = stdout(&o);
    assert_eq!(listed_names(&listing), interdrive_names(), "{listing}");
    assert!(listing.trim_end().ends_with("46 scenarios in the built-in suite"), "{listing}");
}

#[test]
fn list_in_an_empty_directory_shows_the_46_interdrive_routes() {
    let d = tempfile::tempdir().unwrap();
    assert_lists_the_built_in_suite(d.path());
}

#[test]
fn list_beside_an_unrelated_scenarios_folder_still_shows_the_46_interdrive_routes() {
    let d = dir_with_unrelated_scenarios();
    assert_lists_the_built_in_suite(d.path());
}

#[test]
fn run_finds_an_interdrive_route_by_name_wherever_it_is_started() {
    let empty = tempfile::tempdir().unwrap();
    let other = dir_with_unrelated_scenarios();
    for cwd in [empty.path(), other.path()] {
        let o = colmin_in(cwd, &["run", "ic_straight_straight_01", "--method", "none", "--no-map"]);
        assert!(o.status.success(), "{}", stderr(&o));
        let out = stdout(&o);
        assert!(out.contains("scenario ic_straight_straight_01 (straight_straight"), "{out}");
        assert!(out.contains("route: DS"), "{out}");
    }
    // A path to a file is still a path, relative to where colmin runs.
    let o = colmin_in(other.path(), &["run", "scenarios/merge.toml", "--method", "none", "--no-map"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("scenario fixture_merge ("), "{}", stdout(&o));
}

#[test]
fn bench_and_render_use_the_built_in_suite_by_default() {
    let d = dir_with_unrelated_scenarios();
    let args = ["bench", "--filter", "ic_straight_straight_01", "--method", "none", "--traffic", "none"];
    let o = colmin_in(d.path(), &[&args[..], &["--quiet", "--replays", "none", "--out", "b"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let results = colmin_bench::results::read_jsonl::<colmin_bench::results::ResultLine>(
        &d.path().join("b/results.jsonl"),
        false,
    )
    .unwrap();
    let names: Vec<&str> = results.lines.iter().map(|l| l.result.scenario.as_str()).collect();
    assert_eq!(names, ["ic_straight_straight_01"]);
    let o = colmin_in(d.path(), &["render", "ic_straight_straight_01", "--method", "none", "--out", "r.html"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(d.path().join("r.html").is_file());
    // The unrelated folder's route is not in the built-in suite.
    let o = colmin_in(d.path(), &["run", "fixture_cross", "--method", "none"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("unknown scenario `fixture_cross` in the built-in suite"), "{}", stderr(&o));
}

#[test]
fn scenarios_dir_points_list_run_and_bench_at_that_directory() {
    let d = dir_with_unrelated_scenarios();
    let own = d.path().join("scenarios").display().to_string();
    let o = colmin_in(d.path(), &["list", "--scenarios", &own]);
    assert!(o.status.success(), "{}", stderr(&o));
    let listing = stdout(&o);
    assert_eq!(listed_names(&listing), BTreeSet::from(["fixture_cross".to_string(), "fixture_merge".to_string()]));
    assert!(listing.trim_end().ends_with(&format!("2 scenarios in {own}")), "{listing}");
    let o = colmin_in(d.path(), &["run", "fixture_cross", "--scenarios", &own, "--method", "none", "--no-map"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("scenario fixture_cross ("), "{}", stdout(&o));
    let o = colmin_in(d.path(), &["run", "ic_straight_straight_01", "--scenarios", &own, "--method", "none"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains(&format!("unknown scenario `ic_straight_straight_01` in {own}")), "{}", stderr(&o));
    let args = ["bench", "--scenarios", &own, "--method", "none", "--traffic", "none", "--quiet", "--replays", "none"];
    let o = colmin_in(d.path(), &[&args[..], &["--out", "b"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let results = colmin_bench::results::read_jsonl::<colmin_bench::results::ResultLine>(
        &d.path().join("b/results.jsonl"),
        false,
    )
    .unwrap();
    let names: BTreeSet<&str> = results.lines.iter().map(|l| l.result.scenario.as_str()).collect();
    assert_eq!(names, BTreeSet::from(["fixture_cross", "fixture_merge"]));
}

/// The map a scenario built, as text (its lane-name index, a hash map, left out: its order is
/// not the map's).
fn map_text(s: &colmin_sim::Scenario) -> String {
    let m = &s.map;
    format!(
        "{:?} {:?} {:?} {:?} {:?} {:?}",
        m.lanes(),
        m.conflict_zones(),
        m.crosswalks,
        m.cycle_paths,
        m.reckless_crossings,
        m.junctions
    )
}

#[test]
fn the_built_in_suite_is_the_files_of_scenarios_interdrive() {
    let files: BTreeSet<String> = suite::builtin_files().iter().map(|(p, _)| p.to_string()).collect();
    let expected: BTreeSet<String> = interdrive_names().iter().map(|n| format!("interdrive/{n}.toml")).collect();
    assert_eq!(files, expected);
    for (path, text) in suite::builtin_files() {
        let on_disk = std::fs::read_to_string(interdrive_dir().join("..").join(path)).unwrap();
        assert_eq!(*text, on_disk, "{path}");
    }
    let built_in = suite::builtin().unwrap_or_else(|e| panic!("{e}"));
    let loaded = suite::load_dir(&interdrive_dir()).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(built_in.len(), loaded.len());
    for (b, l) in built_in.iter().zip(&loaded) {
        assert_eq!(b.name(), l.name());
        assert_eq!(b.origin, format!("builtin:interdrive/{}.toml", l.name()));
        assert_eq!(b.file, l.file, "{}", b.name());
        assert_eq!(b.routes, l.routes, "{}", b.name());
        assert_eq!(map_text(b), map_text(l), "{}", b.name());
    }
}
