//! The benchmark runner: every (scenario, traffic, method, model, latency, seed) test, in parallel on a rayon
//! pool, each finished episode appended to `results.jsonl` as it ends; `resume` skips what a
//! directory already holds; `shard` runs every N-th test; at the end the results are rewritten
//! in canonical order (so the file does not depend on the thread count) and summarised.

use crate::config::Config;
use crate::episode::{run_episode_traced, EpisodeResult};
use crate::free_flow::{self, FreeFlow};
use crate::results::{self, Manifest, ResultLine, ResultsError, TestKey, TimingLine, TranscriptLine};
use crate::summary;
use crate::trace::Trace;
use colmin_sim::{Scenario, Traffic};
use rayon::prelude::*;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// What to run.
#[derive(Debug, Clone)]
pub struct BenchSpec {
    pub scenarios: Vec<Scenario>,
    pub methods: Vec<String>,
    /// The model axis: every model-driven method runs under each of these models in every
    /// role (`--llm builtin:embedded,builtin:random`: each such method twice; `embedded` is the
    /// configuration's models, whose runs keep the default key and label); the other methods
    /// run once. Empty: the configuration's models alone ([`backends`](Self::backends)).
    pub models: Vec<String>,
    /// The latency modes each method runs under (`--latency ideal,modelled`: each method
    /// twice); empty: the configuration's `[latency] mode` alone.
    pub latency: Vec<colmin_negotiate::LatencyMode>,
    pub traffic: Vec<Traffic>,
    pub seeds: Vec<u64>,
    pub config: Config,
    /// Worker threads (0 = all cores).
    pub jobs: usize,
    /// `(i, n)`: run only tests whose index is `i` modulo `n`.
    pub shard: Option<(usize, usize)>,
    pub out: PathBuf,
    pub resume: bool,
    /// The models, built once for the whole run.
    pub backends: colmin_negotiate::Backends,
    /// Called with every episode's trace before its results line is written (episodes run with
    /// their traces recorded only when this is set); for the replays of failed routes.
    pub on_trace: Option<TraceHook>,
}

/// What [`BenchSpec::on_trace`] calls: the test, its scenario, its result and its trace. An
/// error stops the run before the episode's results line is written (a resume runs it again).
pub type TraceFn = dyn Fn(&TestKey, &Scenario, &EpisodeResult, &Trace) -> Result<(), String> + Send + Sync;

/// A shared [`TraceFn`].
#[derive(Clone)]
pub struct TraceHook(pub std::sync::Arc<TraceFn>);

impl std::fmt::Debug for TraceHook {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("TraceHook")
    }
}

/// A benchmark problem.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(transparent)]
    Results(#[from] ResultsError),
    #[error("cannot write to the output directory {0}: {1}")]
    Unwritable(String, std::io::Error),
    #[error("{0} already holds results; pass --resume to complete that run, or choose another --out")]
    Exists(String),
    #[error("{dir} was made with a different {what}{differences}; resume it with the same settings, or choose another --out")]
    Mismatch { dir: String, what: &'static str, differences: String },
    #[error("{dir} was made by a build before {settings}: its results and this build's cannot be mixed; write to another --out, or resume with the build that made it")]
    OlderBuild { dir: String, settings: String },
    #[error(transparent)]
    Method(#[from] colmin_negotiate::UnknownMethod),
    #[error("episode {key}: {message}")]
    Episode { key: String, message: String },
    #[error("merge: {0}")]
    Merge(String),
    #[error("{0}")]
    Model(String),
}

/// What a run did.
#[derive(Debug)]
pub struct BenchOutcome {
    /// All results in the directory (resumed and new), in canonical order.
    pub results: Vec<EpisodeResult>,
    pub ran: usize,
    pub skipped: usize,
    pub repaired_torn_line: bool,
    pub summary: String,
}

impl BenchSpec {
    /// The latency modes each method runs under.
    pub fn latency_modes(&self) -> Vec<colmin_negotiate::LatencyMode> {
        if self.latency.is_empty() {
            vec![self.config.latency.mode]
        } else {
            self.latency.clone()
        }
    }

    /// The configuration a test runs with: the spec's, under the test's latency mode and, on
    /// the model axis, with the test's model in every role.
    pub fn config_for(&self, key: &TestKey) -> Config {
        let mut c = self.config.clone();
        c.latency.mode = key.latency;
        if let Some(m) = &key.model {
            c.models = colmin_models::ModelsConfig::all(colmin_models::ModelSpec::Named(m.clone()));
        }
        c
    }

    /// The models of each model of the axis (the configuration's are [`backends`](Self::backends)),
    /// built once for the run.
    fn axis_backends(&self) -> Result<Vec<(String, colmin_negotiate::Backends)>, BenchError> {
        let mut out = Vec::new();
        for m in results::axis_models(&self.models).into_iter().flatten() {
            let models = colmin_models::ModelsConfig::all(colmin_models::ModelSpec::Named(m.clone()));
            let b = models
                .build(&self.config.embedded, &colmin_models::Recording::None)
                .map_err(|e| BenchError::Model(format!("model axis: {e}")))?;
            out.push((m, b));
        }
        Ok(out)
    }
}

/// Every test of the spec, in canonical order, before sharding.
pub fn all_tests(spec: &BenchSpec) -> Vec<TestKey> {
    let mut v = Vec::new();
    let modes = spec.latency_modes();
    for s in &spec.scenarios {
        for &traffic in &spec.traffic {
            for m in &spec.methods {
                for model in results::method_models(m, &spec.models) {
                    for &latency in &modes {
                        for &seed in &spec.seeds {
                            let (scenario, method, model) = (s.name().to_string(), m.clone(), model.clone());
                            v.push(TestKey { scenario, traffic, method, model, latency, seed });
                        }
                    }
                }
            }
        }
    }
    v
}

/// The tests this invocation is responsible for (its shard).
pub fn shard_tests(spec: &BenchSpec) -> Vec<TestKey> {
    let all = all_tests(spec);
    match spec.shard {
        Some((i, n)) => all.into_iter().enumerate().filter(|(k, _)| k % n == i).map(|(_, t)| t).collect(),
        None => all,
    }
}

fn manifest(spec: &BenchSpec) -> Manifest {
    Manifest {
        colmin_version: env!("CARGO_PKG_VERSION").to_string(),
        config: spec.config.clone(),
        methods: spec.methods.clone(),
        models: spec.models.clone(),
        latency: spec.latency_modes(),
        traffic: spec.traffic.clone(),
        seeds: spec.seeds.clone(),
        scenarios: spec.scenarios.iter().map(|s| s.name().to_string()).collect(),
        shard: spec.shard.map(|(i, n)| format!("{i}/{n}")),
    }
}

/// Paths of a results directory.
pub fn timings_path(dir: &Path) -> PathBuf {
    dir.join("timings.jsonl")
}

/// Paths of a results directory: results, transcripts, manifest, summary.
pub fn paths(dir: &Path) -> (PathBuf, PathBuf, PathBuf, PathBuf) {
    (dir.join("results.jsonl"), dir.join("transcripts.jsonl"), dir.join("run.json"), dir.join("summary.md"))
}

/// Runs the benchmark; `progress(done, total, result)` is called after every episode.
pub fn run_bench(
    spec: &BenchSpec,
    progress: &(dyn Fn(usize, usize, &EpisodeResult) + Sync),
) -> Result<BenchOutcome, BenchError> {
    for m in &spec.methods {
        colmin_negotiate::coordinator(m)?;
    }
    let axis = spec.axis_backends()?;
    let dir = &spec.out;
    let unwritable = |e: std::io::Error| BenchError::Unwritable(dir.display().to_string(), e);
    std::fs::create_dir_all(dir).map_err(unwritable)?;
    let (res_path, tr_path, man_path, _) = paths(dir);
    let probe = dir.join(".colmin-write-probe");
    std::fs::write(&probe, b"").map_err(unwritable)?;
    let _ = std::fs::remove_file(&probe);

    let man = manifest(spec);
    let (done, repaired) = already_done(spec, &man)?;
    results::write_atomic(&man_path, &serde_json::to_vec_pretty(&man).unwrap_or_default())?;

    let tests = shard_tests(spec);
    let pending: Vec<&TestKey> = tests.iter().filter(|t| !done.contains(t)).collect();
    let skipped = tests.len() - pending.len();
    let total = tests.len();
    let tm_path = timings_path(dir);
    let writer = Mutex::new((
        results::open_append(&res_path)?,
        results::open_append(&tr_path)?,
        skipped,
        results::open_append(&tm_path)?,
    ));
    let by_name = |n: &str| spec.scenarios.iter().find(|s| s.name() == n);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(spec.jobs)
        .build()
        .map_err(|e| BenchError::Episode { key: "thread pool".into(), message: e.to_string() })?;
    let free = free_flows(spec, &pending, &pool)?;
    let run_one = |key: &&TestKey| -> Result<(), BenchError> {
        let scenario = by_name(&key.scenario)
            .ok_or_else(|| BenchError::Episode { key: key.to_string(), message: "scenario vanished".into() })?;
        let backends = backends_for(spec, &axis, key)?;
        let mut coord = colmin_negotiate::coordinator_with(&key.method, &spec.config.methods(), key.seed, backends)?;
        let mut trace = spec.on_trace.as_ref().map(|_| Trace::default());
        let config = spec.config_for(key);
        let mut result = run_episode_traced(scenario, key.traffic, coord.as_mut(), key.seed, &config, trace.as_mut())
            .map_err(|e| BenchError::Episode { key: key.to_string(), message: e.to_string() })?;
        result.model = key.model.clone();
        if let Some(ff) = free.get(&key.scenario) {
            free_flow::score_time_loss(&mut result, ff);
        }
        let line = ResultLine { result, config };
        // The results line is the episode's commit record, written last: a run killed before it
        // reruns the episode on resume, and what it wrote before (a replay, a transcript, a
        // timing) is written again and the later copy kept (see `finalize`).
        if let (Some(hook), Some(trace)) = (&spec.on_trace, &trace) {
            (hook.0)(key, scenario, &line.result, trace)
                .map_err(|message| BenchError::Episode { key: key.to_string(), message })?;
        }
        let tl = TranscriptLine { key: (*key).clone(), negotiations: line.result.records.clone() };
        let timing = TimingLine { key: (*key).clone(), negotiation_wall_s: line.result.negotiation_wall_s };
        let mut w = writer.lock().unwrap_or_else(|p| p.into_inner());
        results::append_jsonl(&mut w.1, &tr_path, &tl)?;
        results::append_jsonl(&mut w.3, &tm_path, &timing)?;
        results::append_jsonl(&mut w.0, &res_path, &line)?;
        w.2 += 1;
        progress(w.2, total, &line.result);
        Ok(())
    };
    let outcome: Result<Vec<()>, BenchError> = pool.install(|| pending.par_iter().map(run_one).collect());
    drop(writer);
    outcome?;
    let ran = pending.len();
    let (results, summary) = finalize(dir, &man)?;
    Ok(BenchOutcome { results, ran, skipped, repaired_torn_line: repaired, summary })
}

/// Where two configurations differ, as the refusal to resume says it: ` (latency.mode: "ideal"
/// there, "modelled" here; ...)`, the first four settings by name, and a hint when they are the
/// settings whose defaults changed with the realistic setting.
pub fn config_differences(there: &Config, here: &Config) -> String {
    fn walk(path: &str, a: &serde_json::Value, b: &serde_json::Value, out: &mut Vec<String>) {
        match (a, b) {
            (serde_json::Value::Object(x), serde_json::Value::Object(y)) => {
                let keys: BTreeSet<&String> = x.keys().chain(y.keys()).collect();
                for k in keys {
                    let p = if path.is_empty() { k.clone() } else { format!("{path}.{k}") };
                    let null = serde_json::Value::Null;
                    walk(&p, x.get(k).unwrap_or(&null), y.get(k).unwrap_or(&null), out);
                }
            }
            _ if a != b => out.push(format!("{path}: {a} there, {b} here")),
            _ => {}
        }
    }
    let (Ok(a), Ok(b)) = (serde_json::to_value(there), serde_json::to_value(here)) else { return String::new() };
    let mut out = Vec::new();
    walk("", &a, &b, &mut out);
    if out.is_empty() {
        return String::new();
    }
    let paper = Config::paper().named_setting();
    let hint = if there.named_setting() == paper && here.named_setting() != paper {
        "; the directory is in the paper's setting, the default before 2026-12-24: add --config configs/paper.toml"
    } else {
        ""
    };
    let more = if out.len() > 4 { format!(" and {} more", out.len() - 4) } else { String::new() };
    out.truncate(4);
    format!(" ({}{more}{hint})", out.join("; "))
}

/// Settings added since results directories were first written, by section and key, with
/// the value whose behaviour the builds before them had: a directory whose manifest lacks one
/// was run that way, whatever the setting reads back as now.
const ADDED_SETTINGS: &[(&str, &str, &str)] = &[
    ("negotiation", "late_rounds", "run"),
    ("negotiation", "states", "detection"),
    ("negotiation", "late_hold", "own"),
];

/// The settings of [`ADDED_SETTINGS`] that the manifest `text` does not record, as the
/// refusal to resume names them (`negotiation.late_rounds (it ran as "run" does)`); empty
/// when it records them all, or is no JSON object (the manifest's own parse says why).
fn unrecorded_settings(text: &str) -> String {
    let raw = serde_json::from_str::<serde_json::Value>(text).ok();
    let Some(config) = raw.as_ref().and_then(|r| r.get("config")) else { return String::new() };
    ADDED_SETTINGS
        .iter()
        .filter(|(section, key, _)| config.get(section).is_some_and(|s| s.get(key).is_none()))
        .map(|(section, key, before)| format!("{section}.{key} (it ran as \"{before}\" does)"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// What a results directory already holds, when the run resumes it: the tests done, and whether
/// a torn last line was repaired. A directory that holds results and is not resumed, or was made
/// with another configuration or shard, is an error.
fn already_done(spec: &BenchSpec, man: &Manifest) -> Result<(BTreeSet<TestKey>, bool), BenchError> {
    let dir = &spec.out;
    let (res_path, tr_path, man_path, _) = paths(dir);
    let mut repaired = false;
    let mut done: BTreeSet<TestKey> = BTreeSet::new();
    if !(res_path.exists() || man_path.exists()) {
        return Ok((done, repaired));
    }
    if !spec.resume {
        return Err(BenchError::Exists(dir.display().to_string()));
    }
    if let Some(text) = results::read_manifest_text(&man_path)? {
        let old = results::parse_manifest(&text, &man_path)?;
        let settings = unrecorded_settings(&text);
        if !settings.is_empty() {
            return Err(BenchError::OlderBuild { dir: dir.display().to_string(), settings });
        }
        if old.config != man.config {
            let differences = config_differences(&old.config, &man.config);
            return Err(BenchError::Mismatch { dir: dir.display().to_string(), what: "configuration", differences });
        }
        if old.shard != man.shard {
            return Err(BenchError::Mismatch {
                dir: dir.display().to_string(),
                what: "shard",
                differences: String::new(),
            });
        }
    }
    let mut mismatch: Option<String> = None;
    repaired = results::for_each_jsonl::<ResultLine>(&res_path, true, |l, _, _| {
        let wanted = spec.config_for(&l.key());
        if mismatch.is_none() && l.config != wanted {
            mismatch = Some(config_differences(&l.config, &wanted));
        }
        done.insert(l.key());
        Ok(())
    })?;
    if let Some(differences) = mismatch {
        return Err(BenchError::Mismatch { dir: dir.display().to_string(), what: "configuration", differences });
    }
    // Transcripts and timings are checked and repaired one line at a time, by their keys (the
    // transcripts are the bulk of a run: they are not held in memory).
    repaired |= results::for_each_jsonl::<TestKey>(&tr_path, true, |_, _, _| Ok(()))?;
    repaired |= results::for_each_jsonl::<TestKey>(&timings_path(dir), true, |_, _, _| Ok(()))?;
    Ok((done, repaired))
}

/// The models a test runs with: its model's on the model axis (`axis`, built by
/// `axis_backends`), else the configuration's.
fn backends_for<'a>(
    spec: &'a BenchSpec,
    axis: &'a [(String, colmin_negotiate::Backends)],
    key: &TestKey,
) -> Result<&'a colmin_negotiate::Backends, BenchError> {
    let Some(m) = &key.model else { return Ok(&spec.backends) };
    axis.iter().find(|(n, _)| n == m).map(|(_, b)| b).ok_or_else(|| BenchError::Episode {
        key: key.to_string(),
        message: format!("model {m} is not on the model axis"),
    })
}

/// The free-flow drives of every scenario with a pending test, each computed once (they depend
/// on neither the method nor the seed), in parallel on the run's pool.
fn free_flows(
    spec: &BenchSpec,
    pending: &[&TestKey],
    pool: &rayon::ThreadPool,
) -> Result<BTreeMap<String, Vec<FreeFlow>>, BenchError> {
    let names: Vec<&str> = pending.iter().map(|k| k.scenario.as_str()).collect::<BTreeSet<_>>().into_iter().collect();
    pool.install(|| {
        names
            .par_iter()
            .filter_map(|n| spec.scenarios.iter().find(|s| s.name() == *n))
            .map(|s| {
                free_flow::free_flow(s, &spec.config)
                    .map(|f| (s.name().to_string(), f))
                    .map_err(|e| BenchError::Episode { key: format!("{} free flow", s.name()), message: e.to_string() })
            })
            .collect()
    })
}

/// The lines of finished tests, one per test, in canonical order: of several lines of a test (a
/// run killed after writing it and before its results line, then resumed) the last one
/// appended; lines of tests without a results line (killed before it) are dropped.
fn latest_of_done<T>(mut lines: Vec<T>, done: &BTreeSet<TestKey>, key: impl Fn(&T) -> &TestKey) -> Vec<T> {
    lines.reverse();
    // Stable: among lines of one test, the last appended comes first, and is kept.
    lines.sort_by(|a, b| key(a).cmp(key(b)));
    lines.dedup_by(|a, b| key(a) == key(b));
    lines.retain(|l| done.contains(key(l)));
    lines
}

/// Rewrites a directory's results and transcripts in canonical order and writes its summary.
pub fn finalize(dir: &Path, man: &Manifest) -> Result<(Vec<EpisodeResult>, String), BenchError> {
    let (res_path, tr_path, _, sum_path) = paths(dir);
    // Read one line at a time, each result without its configuration (checked on resume), and
    // rewritten by copying the lines: memory grows with the results, not with the files.
    let mut lines: Vec<(EpisodeResult, u64, usize)> = Vec::new();
    results::for_each_jsonl::<EpisodeResult>(&res_path, true, |r, offset, len| {
        lines.push((r, offset, len));
        Ok(())
    })?;
    // Stable: of several lines of one test, the first appended is kept.
    lines.sort_by_key(|l| l.0.key());
    lines.dedup_by_key(|l| l.0.key());
    results::keep_lines_atomic(&res_path, &lines.iter().map(|l| (l.1, l.2)).collect::<Vec<_>>())?;
    let done: BTreeSet<TestKey> = lines.iter().map(|l| l.0.key()).collect();
    // Transcripts are the bulk of a run: they are indexed by key and copied line by line, never
    // all held in memory.
    let mut index: Vec<(TestKey, u64, usize)> = Vec::new();
    results::for_each_jsonl::<TestKey>(&tr_path, true, |k, offset, len| {
        index.push((k, offset, len));
        Ok(())
    })?;
    let keep = latest_of_done(index, &done, |l| &l.0);
    results::keep_lines_atomic(&tr_path, &keep.iter().map(|l| (l.1, l.2)).collect::<Vec<_>>())?;
    let mut results: Vec<EpisodeResult> = lines.into_iter().map(|l| l.0).collect();
    // Wall times, where this directory has them (merged shards keep theirs).
    if let Ok(t) = results::read_jsonl::<TimingLine>(&timings_path(dir), true) {
        let tm = latest_of_done(t.lines, &done, |l| &l.key);
        results::write_atomic(&timings_path(dir), &results::to_jsonl(&tm))?;
        let by_key: std::collections::BTreeMap<TestKey, f64> =
            tm.into_iter().map(|l| (l.key, l.negotiation_wall_s)).collect();
        for r in &mut results {
            if let Some(w) = by_key.get(&r.key()) {
                r.negotiation_wall_s = *w;
            }
        }
    }
    let methods = man.labels();
    let header = format!(
        "colmin {} · methods: {} · seeds: {} · {} results · {} · configuration in run.json",
        man.colmin_version,
        methods.join(", "),
        man.seeds.len(),
        results.len(),
        man.config.setting(&man.latency)
    );
    let md = summary::markdown(&results, &methods, &header);
    results::write_atomic(&sum_path, md.as_bytes())?;
    Ok((results, md))
}

/// Merges shard directories into `out`: their configurations must be identical; a test present
/// in two shards must have identical results.
pub fn merge(dirs: &[PathBuf], out: &Path) -> Result<(Vec<EpisodeResult>, String), BenchError> {
    if dirs.is_empty() {
        return Err(BenchError::Merge("no directories given".into()));
    }
    let mut manifests = Vec::new();
    for d in dirs {
        let (_, _, man_path, _) = paths(d);
        let m = results::read_manifest(&man_path)?.ok_or_else(|| {
            BenchError::Merge(format!("{}: no manifest: not a results directory", man_path.display()))
        })?;
        manifests.push(m);
    }
    for (d, m) in dirs.iter().zip(&manifests).skip(1) {
        if m.config != manifests[0].config {
            return Err(BenchError::Merge(format!(
                "{} and {} were run with different configurations; refusing to merge",
                dirs[0].display(),
                d.display()
            )));
        }
    }
    let mut all: Vec<ResultLine> = Vec::new();
    let mut transcripts: Vec<TranscriptLine> = Vec::new();
    let mut timings: Vec<TimingLine> = Vec::new();
    for d in dirs {
        let (res, tr, _, _) = paths(d);
        all.extend(results::read_jsonl::<ResultLine>(&res, false)?.lines);
        transcripts.extend(results::read_jsonl::<TranscriptLine>(&tr, false)?.lines);
        timings.extend(results::read_jsonl::<TimingLine>(&timings_path(d), false)?.lines);
    }
    timings.sort_by(|a, b| a.key.cmp(&b.key));
    timings.dedup_by(|a, b| a.key == b.key);
    all.sort_by_key(|l| l.key());
    for w in all.windows(2) {
        if w[0].key() == w[1].key() && w[0] != w[1] {
            return Err(BenchError::Merge(format!("{} appears twice with different results", w[0].key())));
        }
    }
    all.dedup_by_key(|l| l.key());
    transcripts.sort_by(|a, b| a.key.cmp(&b.key));
    transcripts.dedup_by(|a, b| a.key == b.key);
    std::fs::create_dir_all(out).map_err(|e| BenchError::Unwritable(out.display().to_string(), e))?;
    let (res_path, tr_path, man_path, _) = paths(out);
    if res_path.exists() {
        return Err(BenchError::Exists(out.display().to_string()));
    }
    let mut methods: Vec<String> = Vec::new();
    for m in manifests.iter().flat_map(|m| &m.methods) {
        if !methods.contains(m) {
            methods.push(m.clone());
        }
    }
    let mut latency = Vec::new();
    for l in manifests.iter().flat_map(|m| &m.latency) {
        if !latency.contains(l) {
            latency.push(*l);
        }
    }
    let mut models: Vec<String> = Vec::new();
    for m in manifests.iter().flat_map(|m| &m.models) {
        if !models.contains(m) {
            models.push(m.clone());
        }
    }
    let mut man = manifests[0].clone();
    man.shard = None;
    man.methods = methods;
    man.models = models;
    man.latency = latency;
    results::write_atomic(&res_path, &results::to_jsonl(&all))?;
    results::write_atomic(&tr_path, &results::to_jsonl(&transcripts))?;
    results::write_atomic(&timings_path(out), &results::to_jsonl(&timings))?;
    results::write_atomic(&man_path, &serde_json::to_vec_pretty(&man).unwrap_or_default())?;
    finalize(out, &man)
}

#[cfg(test)]
mod tests {
    use super::{config_differences, unrecorded_settings};
    use crate::config::Config;

    #[test]
    fn a_summary_names_its_setting() {
        use colmin_negotiate::LatencyMode::{Ideal, Modelled};
        let d = Config::default();
        assert_eq!(
            d.setting(&[]),
            "latency modelled, the shorter protocol (at once, candidates by rules): the realistic setting"
        );
        assert_eq!(
            Config::paper().setting(&[]),
            "latency ideal, the paper's protocol (in turn, candidates by the model): the paper's setting"
        );
        // Both latencies of one run: no single setting's name.
        assert_eq!(
            d.setting(&[Ideal, Modelled]),
            "latency ideal, modelled, the shorter protocol (at once, candidates by rules)"
        );
        let mut mixed = Config::paper();
        mixed.latency.mode = Modelled;
        assert_eq!(mixed.setting(&[]), "latency modelled, the paper's protocol (in turn, candidates by the model)");
    }

    #[test]
    fn a_refused_resume_names_the_settings_that_differ() {
        let here = Config::default();
        assert_eq!(config_differences(&here, &here), "");
        let mut there = here.clone();
        there.sensor.dropout = 0.2;
        assert_eq!(config_differences(&there, &here), " (sensor.dropout: 0.2 there, 0.02 here)");
        // A directory of the paper's setting, resumed with the defaults: the three settings and
        // the flag that resumes it.
        let why = config_differences(&Config::paper(), &here);
        for needle in [
            "latency.mode: \"ideal\" there, \"modelled\" here",
            "negotiation.speaking: \"in_turn\" there, \"at_once\" here",
            "negotiation.candidate_plans: \"model\" there, \"rules\" here",
            "add --config configs/paper.toml",
        ] {
            assert!(why.contains(needle), "{needle}: {why}");
        }
        // More than four differences: the first four and a count.
        let mut many = here.clone();
        many.sensor.dropout = 0.2;
        many.sensor.range = 40.0;
        many.sensor.pos_noise = 0.2;
        many.sensor.speed_noise = 0.2;
        many.sensor.heading_noise = 0.1;
        assert!(config_differences(&many, &here).ends_with(" and 1 more)"), "{}", config_differences(&many, &here));
    }

    #[test]
    fn a_directory_made_before_a_setting_existed_is_not_resumed_under_it() {
        let here = Config::default();
        let mut man = serde_json::json!({"colmin_version": "0.1.0", "config": serde_json::to_value(&here).unwrap()});
        assert_eq!(unrecorded_settings(&man.to_string()), "", "it records every added setting");
        // A key left out for another reason (an optional value at its default) is no concern
        // of this check: the configurations' own comparison judges it.
        man["config"]["drive"]["conflict"].as_object_mut().unwrap().remove("lookahead_s");
        assert_eq!(unrecorded_settings(&man.to_string()), "");
        // The manifest of a build before `negotiation.late_rounds`: it reads back as the
        // default, but the directory ran every round.
        man["config"]["negotiation"].as_object_mut().unwrap().remove("late_rounds");
        assert_eq!(unrecorded_settings(&man.to_string()), "negotiation.late_rounds (it ran as \"run\" does)");
        let e = super::BenchError::OlderBuild { dir: "d".into(), settings: unrecorded_settings(&man.to_string()) };
        assert_eq!(
            e.to_string(),
            "d was made by a build before negotiation.late_rounds (it ran as \"run\" does): its results and this build's cannot be mixed; write to another --out, or resume with the build that made it"
        );
        // And before `negotiation.states` as well: both are named.
        man["config"]["negotiation"].as_object_mut().unwrap().remove("states");
        assert_eq!(
            unrecorded_settings(&man.to_string()),
            "negotiation.late_rounds (it ran as \"run\" does), negotiation.states (it ran as \"detection\" does)"
        );
        // And before `negotiation.late_hold`: all three.
        man["config"]["negotiation"].as_object_mut().unwrap().remove("late_hold");
        assert_eq!(
            unrecorded_settings(&man.to_string()),
            "negotiation.late_rounds (it ran as \"run\" does), negotiation.states (it ran as \"detection\" does), negotiation.late_hold (it ran as \"own\" does)"
        );
        // A text that is no manifest is left to the manifest's own parse.
        assert_eq!(unrecorded_settings("{"), "");
    }
}
