//! What the report and the figures are made from: a benchmark directory's files as read
//! ([`BenchData`]: the results, the manifest's methods, the best score of every negotiation round
//! ([`RoundData`])), and the order of the summary's traffic settings ([`TRAFFIC`]) and categories
//! ([`CATEGORIES`]). [`crate::plots`] and [`crate::report`] both read it; it knows neither.

use colmin_bench::episode::EpisodeResult;
use colmin_bench::results::{self, Manifest, ResultsError, TranscriptLine};
use colmin_bench::summary::MethodRow;
use colmin_negotiate::protocol::Transcript;
use colmin_sim::metrics::CategoryFigures;
use colmin_sim::Traffic;
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// A results directory that cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("{0} does not exist: no benchmark results there (make them with `colmin bench --out DIR`)")]
    NoResults(String),
    #[error(transparent)]
    Results(#[from] ResultsError),
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> LoadError + '_ {
    move |source| LoadError::Io { path: path.display().to_string(), source }
}

/// The traffic settings, in the order of the summary.
pub const TRAFFIC: [Traffic; 2] = [Traffic::None, Traffic::Participants];

/// The category names of the summary, in its order.
pub const CATEGORIES: [&str; 4] = ["Total", "IC", "LM", "LC"];

/// The figures of `r` in the order of [`CATEGORIES`].
pub fn categories(r: &MethodRow) -> [&CategoryFigures; 4] {
    [&r.total, &r.ic, &r.lm, &r.lc]
}

/// The total score of each round's best candidate; `None` for a round whose `best` does not
/// name one of its candidates.
pub fn round_best_scores(t: &Transcript) -> Vec<Option<f64>> {
    t.rounds.iter().map(|r| r.candidates.get(r.best).map(|c| c.scores.total)).collect()
}

/// The best score of each round of every protocol transcript, by traffic setting and method,
/// gathered one transcripts line at a time (so a long run's transcripts need not be held in
/// memory).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RoundData {
    by: std::collections::BTreeMap<(Traffic, String), MethodRoundScores>,
}

/// Negotiations with a protocol transcript, and per round the best scores.
type MethodRoundScores = (usize, Vec<Vec<f64>>);

impl RoundData {
    /// Adds one transcripts line.
    pub fn add(&mut self, line: &TranscriptLine) {
        for rec in &line.negotiations {
            let Ok(t) = Transcript::deserialize(&rec.transcript) else { continue };
            let (negotiations, per_round) = self.by.entry((line.key.traffic, line.key.label())).or_default();
            *negotiations += 1;
            for (r, s) in round_best_scores(&t).into_iter().enumerate() {
                if per_round.len() <= r {
                    per_round.resize(r + 1, Vec::new());
                }
                if let Some(s) = s {
                    per_round[r].push(s);
                }
            }
        }
    }
    /// The negotiations of `method` under `traffic` that have a protocol transcript, and the
    /// best scores of each of their rounds (`[r]`: round r + 1); `None` when there are none.
    pub fn scores(&self, traffic: Traffic, method: &str) -> Option<(usize, &[Vec<f64>])> {
        self.by.get(&(traffic, method.to_string())).map(|(n, per_round)| (*n, per_round.as_slice()))
    }
    /// From lines in memory.
    pub fn from_lines(lines: &[TranscriptLine]) -> RoundData {
        let mut d = RoundData::default();
        for l in lines {
            d.add(l);
        }
        d
    }
}

/// What a results directory holds, read.
#[derive(Debug)]
pub struct BenchData {
    pub dir: PathBuf,
    /// `run.json`, when there is one.
    pub manifest: Option<Manifest>,
    pub results: Vec<EpisodeResult>,
    /// The best score of each negotiation round, from `transcripts.jsonl`.
    pub rounds: RoundData,
    /// The manifest's runs in order, then any other run of the results, as tables label them
    /// ([`colmin_bench::results::run_label`]: the method, with `@MODE` under latency).
    pub methods: Vec<String>,
    /// Files whose unterminated last line (a run still writing, or killed) was skipped.
    pub torn: Vec<PathBuf>,
}

impl BenchData {
    /// Reads `results.jsonl` (required), `transcripts.jsonl` and `run.json` (optional) of `dir`.
    /// The files are not modified: a torn last line is skipped, not cut off.
    pub fn load(dir: &Path) -> Result<BenchData, LoadError> {
        let (res_path, tr_path, man_path, _) = colmin_bench::runner::paths(dir);
        match std::fs::metadata(&res_path) {
            Ok(m) if m.is_file() => {}
            Ok(_) => {
                return Err(LoadError::Io {
                    path: res_path.display().to_string(),
                    source: std::io::Error::other("not a file"),
                })
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(LoadError::NoResults(res_path.display().to_string()))
            }
            Err(e) => return Err(io(&res_path)(e)),
        }
        let mut torn = Vec::new();
        // One line at a time, each result without its configuration.
        let mut results: Vec<EpisodeResult> = Vec::new();
        let res_torn = results::for_each_jsonl::<EpisodeResult>(&res_path, false, |r, _, _| {
            results.push(r);
            Ok(())
        })?;
        if res_torn {
            torn.push(res_path.clone());
        }
        // Only the per-round scores are kept from the transcripts, read one line at a time.
        let mut rounds = RoundData::default();
        let tr_torn = results::for_each_jsonl::<TranscriptLine>(&tr_path, false, |line, _, _| {
            rounds.add(&line);
            Ok(())
        })?;
        if tr_torn {
            torn.push(tr_path.clone());
        }
        let manifest = colmin_bench::results::read_manifest(&man_path)?;
        let mut methods: Vec<String> = manifest.as_ref().map(Manifest::labels).unwrap_or_default();
        for r in &results {
            let label = r.label();
            if !methods.contains(&label) {
                methods.push(label);
            }
        }
        Ok(BenchData { dir: dir.to_path_buf(), manifest, results, rounds, methods, torn })
    }
}
