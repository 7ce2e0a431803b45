//! Results as data: one JSON line per finished episode in `results.jsonl` (appended as each
//! episode finishes, so an interrupted run loses nothing and resumes), the negotiation
//! transcripts in `transcripts.jsonl`, and `run.json`, the manifest with the configuration every
//! line was made with. A torn last line (a run killed mid-write) is cut off on resume, never
//! misread; any other unreadable line is an error. Files that are replaced are replaced
//! atomically (written beside, synced, renamed).

use crate::config::Config;
use crate::episode::{EpisodeResult, NegotiationRecord};
use colmin_negotiate::LatencyMode;
use colmin_sim::Traffic;
use serde::{Deserialize, Serialize};
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Identifies one test of a benchmark.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct TestKey {
    pub scenario: String,
    pub traffic: Traffic,
    pub method: String,
    /// The model of every role when the benchmark runs the method under several models
    /// (`--llm builtin:random,...`: `builtin:random`); left out of files for the configuration's
    /// models (the embedded one by default).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
    /// The latency mode the method's negotiations run under (left out of files when ideal).
    #[serde(default, skip_serializing_if = "LatencyMode::is_ideal")]
    pub latency: LatencyMode,
    pub seed: u64,
}

impl TestKey {
    /// The method, its model and its latency mode as tables show them ([`model_label`]).
    pub fn label(&self) -> String {
        model_label(&self.method, self.model.as_deref(), self.latency)
    }
}

impl std::fmt::Display for TestKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} [{}] {} seed {}", self.scenario, self.traffic.as_str(), self.label(), self.seed)
    }
}

/// How summaries, plots and reports name a method run under a latency mode: the method's name,
/// with `@MODE` when its negotiations take simulated time (`colmin@modelled`). A label for
/// people: files keep the method and the mode as separate fields.
pub fn run_label(method: &str, latency: LatencyMode) -> String {
    model_label(method, None, latency)
}

/// [`run_label`] of a method run under a model of the benchmark's model axis: the model's
/// name without `builtin:` in brackets after the method (`colmin[random]`,
/// `colmin[random]@modelled`). Display only: `--method colmin[random]` is refused.
pub fn model_label(method: &str, model: Option<&str>, latency: LatencyMode) -> String {
    let mut label = method.to_string();
    if let Some(m) = model {
        label.push_str(&format!("[{}]", m.strip_prefix("builtin:").unwrap_or(m)));
    }
    if !latency.is_ideal() {
        label.push_str(&format!("@{}", latency.as_str()));
    }
    label
}

/// Whether a method asks models at all (`single`, `lmin`, `lmin+esrm`, `colmin`, with or
/// without `/k=K`): the methods the model axis multiplies.
pub fn uses_model(method: &str) -> bool {
    matches!(colmin_negotiate::split_method(method).0, "single" | "lmin" | "lmin+esrm" | "colmin")
}

/// The models of the model axis `models` (`builtin:NAME`, or `embedded`) as tests name them:
/// the embedded model as `None` (the configuration's models), the others as `builtin:NAME`,
/// each once, in order.
pub fn axis_models(models: &[String]) -> Vec<Option<String>> {
    let mut out: Vec<Option<String>> = Vec::new();
    for m in models {
        let m = match colmin_models::config::builtin(m) {
            Some("embedded") => None,
            Some(b) => Some(format!("builtin:{b}")),
            None => Some(m.clone()),
        };
        if !out.contains(&m) {
            out.push(m);
        }
    }
    out
}

/// The models a method runs under: each of the axis ([`axis_models`]) for a method that uses
/// models, else (or with no axis) the configuration's alone (`None`).
pub fn method_models(method: &str, models: &[String]) -> Vec<Option<String>> {
    if models.is_empty() || !uses_model(method) {
        vec![None]
    } else {
        axis_models(models)
    }
}

/// One line of `results.jsonl`: an episode's result and the configuration it ran with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResultLine {
    #[serde(flatten)]
    pub result: EpisodeResult,
    pub config: Config,
}

impl ResultLine {
    pub fn key(&self) -> TestKey {
        self.result.key()
    }
}

impl EpisodeResult {
    /// The test this is the result of.
    pub fn key(&self) -> TestKey {
        TestKey {
            scenario: self.scenario.clone(),
            traffic: self.traffic,
            method: self.method.clone(),
            model: self.model.clone(),
            latency: self.latency,
            seed: self.seed,
        }
    }

    /// The method, its model and its latency mode as tables show them ([`model_label`]).
    pub fn label(&self) -> String {
        model_label(&self.method, self.model.as_deref(), self.latency)
    }
}

/// One line of `transcripts.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TranscriptLine {
    #[serde(flatten)]
    pub key: TestKey,
    pub negotiations: Vec<NegotiationRecord>,
}

/// One line of `timings.jsonl`: wall-clock figures, kept apart from the deterministic results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TimingLine {
    #[serde(flatten)]
    pub key: TestKey,
    pub negotiation_wall_s: f64,
}

fn ideal_only() -> Vec<LatencyMode> {
    vec![LatencyMode::Ideal]
}

/// The manifest of a results directory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub colmin_version: String,
    pub config: Config,
    pub methods: Vec<String>,
    /// The model axis: the models every model-driven method ran under (`builtin:NAME`, in the
    /// order given; empty, and left out, when they ran under the configuration's models alone).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub models: Vec<String>,
    /// The latency modes each method ran under (each method once per mode).
    #[serde(default = "ideal_only")]
    pub latency: Vec<LatencyMode>,
    pub traffic: Vec<Traffic>,
    pub seeds: Vec<u64>,
    pub scenarios: Vec<String>,
    /// `I/N` when this directory holds one shard of a sweep.
    pub shard: Option<String>,
}

impl Manifest {
    /// The runs of the directory as tables name them: each method under each of its models
    /// and each latency mode.
    pub fn labels(&self) -> Vec<String> {
        let mut out = Vec::new();
        for m in &self.methods {
            for model in method_models(m, &self.models) {
                out.extend(self.latency.iter().map(|&l| model_label(m, model.as_deref(), l)));
            }
        }
        out
    }
}

/// Each method under each latency mode, as tables name them ([`run_label`]), methods outer.
pub fn run_labels(methods: &[String], latency: &[LatencyMode]) -> Vec<String> {
    methods.iter().flat_map(|m| latency.iter().map(move |&l| run_label(m, l))).collect()
}

/// A results-file problem.
#[derive(Debug, thiserror::Error)]
pub enum ResultsError {
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{path}: line {line} is not a result: {message}")]
    Corrupt { path: String, line: usize, message: String },
    #[error("{path}: not a benchmark manifest: {message}")]
    BadManifest { path: String, message: String },
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> ResultsError + '_ {
    move |source| ResultsError::Io { path: path.display().to_string(), source }
}

/// What reading a JSON-lines file found.
#[derive(Debug)]
pub struct Read<T> {
    pub lines: Vec<T>,
    /// A torn last line was found (and, with `repair`, cut off).
    pub torn: bool,
}

/// Reads a results directory's manifest (`run.json`); `None` when there is none. What every
/// reader of a manifest (`--resume`, `merge`, `report`) goes through.
pub fn read_manifest(path: &Path) -> Result<Option<Manifest>, ResultsError> {
    read_manifest_text(path)?.map(|text| parse_manifest(&text, path)).transpose()
}

/// The text of a results directory's manifest (`run.json`); `None` when there is none.
pub fn read_manifest_text(path: &Path) -> Result<Option<String>, ResultsError> {
    match std::fs::read_to_string(path) {
        Ok(text) => Ok(Some(text)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(io(path)(e)),
    }
}

/// Parses the text of a manifest (`path` only names it in errors): [`read_manifest`] without
/// the file system.
pub fn parse_manifest(text: &str, path: &Path) -> Result<Manifest, ResultsError> {
    serde_json::from_str(text)
        .map_err(|e| ResultsError::BadManifest { path: path.display().to_string(), message: e.to_string() })
}

/// Reads a JSON-lines file of `T`. A missing file is empty. An unterminated last line is torn:
/// dropped (and, if `repair`, truncated away). Any other bad line is an error.
pub fn read_jsonl<T: for<'de> Deserialize<'de>>(path: &Path, repair: bool) -> Result<Read<T>, ResultsError> {
    let mut lines = Vec::new();
    let torn = for_each_jsonl(path, repair, |v, _, _| {
        lines.push(v);
        Ok(())
    })?;
    Ok(Read { lines, torn })
}

/// What [`parse_jsonl`] read from the bytes of a JSON-lines file.
#[derive(Debug)]
pub struct Jsonl<T> {
    pub read: Read<T>,
    /// How many leading bytes hold the complete lines: what repairing a torn file keeps.
    pub good_len: usize,
}

/// Reads the bytes of a JSON-lines file of `T` (`path` only names it in errors): [`read_jsonl`]
/// without the file system, through the same [`scan_jsonl`].
pub fn parse_jsonl<T: for<'de> Deserialize<'de>>(bytes: &[u8], path: &Path) -> Result<Jsonl<T>, ResultsError> {
    let mut lines = Vec::new();
    let scan = scan_jsonl(bytes, path, |v, _, _| {
        lines.push(v);
        Ok(())
    })?;
    // The bytes are in memory, so their length fits a usize.
    let good_len = usize::try_from(scan.good_len).unwrap_or(bytes.len());
    Ok(Jsonl { read: Read { lines, torn: scan.torn }, good_len })
}

/// What [`scan_jsonl`] found besides the lines.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Scan {
    /// An unterminated last line that is not blank was found (and not read).
    pub torn: bool,
    /// How many leading bytes hold the complete lines: what repairing a torn file keeps.
    pub good_len: u64,
}

/// The rules of every JSON-lines reader here, over any buffered source, one line at a time:
/// blank lines are skipped; an unterminated last line is torn (a write cut short: every line is
/// written with its newline in one write), not read, and left out of `good_len`; any other line
/// that is not a `T` is an error with its number. `f(value, offset, len)` gets each line's value
/// with its byte range (without the newline). `path` only names the source in errors.
pub fn scan_jsonl<T: for<'de> Deserialize<'de>, R: std::io::BufRead>(
    mut reader: R,
    path: &Path,
    mut f: impl FnMut(T, u64, usize) -> Result<(), ResultsError>,
) -> Result<Scan, ResultsError> {
    let mut buf = Vec::new();
    let (mut offset, mut good_len, mut lineno) = (0u64, 0u64, 0usize);
    let mut torn = false;
    loop {
        buf.clear();
        let n = reader.read_until(b'\n', &mut buf).map_err(io(path))?;
        if n == 0 {
            break;
        }
        lineno += 1;
        let terminated = buf.last() == Some(&b'\n');
        let line = if terminated { &buf[..n - 1] } else { &buf[..] };
        let next = offset + n as u64;
        if line.iter().all(|b| b.is_ascii_whitespace()) {
            if terminated {
                good_len = next;
            }
            offset = next;
            continue;
        }
        if !terminated {
            torn = true;
            break;
        }
        let value = serde_json::from_slice::<T>(line).map_err(|e| ResultsError::Corrupt {
            path: path.display().to_string(),
            line: lineno,
            message: e.to_string(),
        })?;
        f(value, offset, line.len())?;
        good_len = next;
        offset = next;
    }
    Ok(Scan { torn, good_len })
}

/// [`read_jsonl`] one line at a time, in constant memory: [`scan_jsonl`] over the file. Returns
/// whether a torn last line was found (and, with `repair`, cut off).
pub fn for_each_jsonl<T: for<'de> Deserialize<'de>>(
    path: &Path,
    repair: bool,
    f: impl FnMut(T, u64, usize) -> Result<(), ResultsError>,
) -> Result<bool, ResultsError> {
    let file = match File::open(path) {
        Ok(file) => file,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(false),
        Err(e) => return Err(io(path)(e)),
    };
    let scan = scan_jsonl(std::io::BufReader::with_capacity(1 << 16, file), path, f)?;
    if scan.torn && repair {
        let f = OpenOptions::new().write(true).open(path).map_err(io(path))?;
        f.set_len(scan.good_len).map_err(io(path))?;
        f.sync_all().map_err(io(path))?;
    }
    Ok(scan.torn)
}

/// Replaces `path` atomically with the lines at `ranges` (offset, length without the newline)
/// of its current content, in that order, each ending with a newline; reads one line at a time.
/// No ranges make an empty file, whether or not `path` exists.
pub fn keep_lines_atomic(path: &Path, ranges: &[(u64, usize)]) -> Result<(), ResultsError> {
    use std::io::{Read as _, Seek, SeekFrom};
    if ranges.is_empty() {
        return write_atomic(path, b"");
    }
    let tmp: PathBuf = path.with_extension(format!("{}.tmp", path.extension().and_then(|e| e.to_str()).unwrap_or("")));
    {
        let mut src = File::open(path).map_err(io(path))?;
        let out = File::create(&tmp).map_err(io(&tmp))?;
        let mut w = std::io::BufWriter::new(out);
        let mut buf = Vec::new();
        for &(offset, len) in ranges {
            buf.resize(len, 0);
            src.seek(SeekFrom::Start(offset)).map_err(io(path))?;
            src.read_exact(&mut buf).map_err(io(path))?;
            w.write_all(&buf).map_err(io(&tmp))?;
            w.write_all(b"\n").map_err(io(&tmp))?;
        }
        let f = w.into_inner().map_err(|e| io(&tmp)(e.into_error()))?;
        f.sync_all().map_err(io(&tmp))?;
    }
    std::fs::rename(&tmp, path).map_err(io(path))
}

/// Appends one JSON line (a single write, then flushed).
pub fn append_jsonl<T: Serialize>(file: &mut File, path: &Path, value: &T) -> Result<(), ResultsError> {
    let mut line = serde_json::to_vec(value)
        .map_err(|e| ResultsError::Io { path: path.display().to_string(), source: e.into() })?;
    line.push(b'\n');
    file.write_all(&line).map_err(io(path))?;
    file.flush().map_err(io(path))
}

/// Opens a JSON-lines file for appending, creating it.
pub fn open_append(path: &Path) -> Result<File, ResultsError> {
    OpenOptions::new().create(true).append(true).open(path).map_err(io(path))
}

/// Replaces `path` atomically with `bytes`.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ResultsError> {
    let tmp: PathBuf = path.with_extension(format!("{}.tmp", path.extension().and_then(|e| e.to_str()).unwrap_or("")));
    {
        let mut f = File::create(&tmp).map_err(io(&tmp))?;
        f.write_all(bytes).map_err(io(&tmp))?;
        f.sync_all().map_err(io(&tmp))?;
    }
    std::fs::rename(&tmp, path).map_err(io(path))
}

/// Serialises values as JSON lines.
pub fn to_jsonl<T: Serialize>(values: &[T]) -> Vec<u8> {
    let mut out = Vec::new();
    for v in values {
        // Serialising our own plain data cannot fail.
        if let Ok(mut l) = serde_json::to_vec(v) {
            out.append(&mut l);
            out.push(b'\n');
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct Row {
        a: u32,
    }

    #[test]
    fn a_torn_last_line_is_dropped_and_repaired_but_a_bad_middle_line_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("r.jsonl");
        std::fs::write(&p, "{\"a\":1}\n{\"a\":2}\n{\"a\":").unwrap();
        let r: Read<Row> = read_jsonl(&p, false).unwrap();
        assert_eq!(r.lines, vec![Row { a: 1 }, Row { a: 2 }]);
        assert!(r.torn);
        assert_eq!(std::fs::read_to_string(&p).unwrap().len(), 21, "not repaired without repair");
        let r: Read<Row> = read_jsonl(&p, true).unwrap();
        assert!(r.torn);
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "{\"a\":1}\n{\"a\":2}\n");
        // An unterminated but complete last line is torn too (the newline is part of the write).
        std::fs::write(&p, "{\"a\":1}\n{\"a\":2}").unwrap();
        let r: Read<Row> = read_jsonl(&p, true).unwrap();
        assert_eq!(r.lines.len(), 1);
        std::fs::write(&p, "{\"a\":1}\nnot json\n{\"a\":3}\n").unwrap();
        let e = read_jsonl::<Row>(&p, true).unwrap_err().to_string();
        assert!(e.contains("line 2 is not a result"), "{e}");
    }

    #[test]
    fn streaming_reads_the_same_lines_and_ranges_and_keeps_lines_atomically() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("r.jsonl");
        std::fs::write(&p, "{\"a\":1}\n\n{\"a\":22, \"b\": [1, 2]}\n{\"a\":3}\n{\"a\":").unwrap();
        let mut seen = Vec::new();
        let torn = for_each_jsonl::<Row>(&p, false, |r, off, len| {
            seen.push((r.a, off, len));
            Ok(())
        })
        .unwrap();
        assert!(torn);
        assert_eq!(seen, vec![(1, 0, 7), (22, 9, 21), (3, 31, 7)]);
        let all: Read<Row> = read_jsonl(&p, false).unwrap();
        assert_eq!(all.lines.iter().map(|r| r.a).collect::<Vec<_>>(), vec![1, 22, 3]);
        // Repair cuts the torn line off, as read_jsonl does.
        assert!(for_each_jsonl::<Row>(&p, true, |_, _, _| Ok(())).unwrap());
        assert!(std::fs::read_to_string(&p).unwrap().ends_with("{\"a\":3}\n"));
        keep_lines_atomic(&p, &[(31, 7), (0, 7)]).unwrap();
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "{\"a\":3}\n{\"a\":1}\n");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1, "no temporary file left");
        // A bad middle line is an error naming it; a missing file is empty.
        std::fs::write(&p, "{\"a\":1}\nnot json\n").unwrap();
        let e = for_each_jsonl::<Row>(&p, false, |_, _, _| Ok(())).unwrap_err().to_string();
        assert!(e.contains("line 2"), "{e}");
        assert!(!for_each_jsonl::<Row>(&dir.path().join("none.jsonl"), false, |_, _, _| Ok(())).unwrap());
    }

    #[test]
    fn parse_jsonl_reads_bytes_as_read_jsonl_reads_the_file() {
        let p = Path::new("r.jsonl");
        let j: Jsonl<Row> = parse_jsonl(b"{\"a\":1}\n\n{\"a\":2}\n{\"a\":", p).unwrap();
        assert_eq!((j.read.lines, j.read.torn, j.good_len), (vec![Row { a: 1 }, Row { a: 2 }], true, 17));
        let j: Jsonl<Row> = parse_jsonl(b"{\"a\":1}\n  ", p).unwrap();
        assert_eq!((j.read.lines.len(), j.read.torn, j.good_len), (1, false, 8));
        let e = parse_jsonl::<Row>(b"{\"a\":1}\n{\"b\":1}\n", p).unwrap_err().to_string();
        assert!(e.starts_with("r.jsonl: line 2 is not a result: missing field `a`"), "{e}");
    }

    #[test]
    fn a_manifest_is_absent_unreadable_with_its_path_or_read() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("run.json");
        assert!(read_manifest(&p).unwrap().is_none());
        std::fs::write(&p, "{\"colmin_version\": 1}").unwrap();
        let e = read_manifest(&p).unwrap_err().to_string();
        assert!(e.starts_with(&format!("{}: not a benchmark manifest: ", p.display())), "{e}");
        std::fs::create_dir(dir.path().join("sub.json")).unwrap();
        let e = read_manifest(&dir.path().join("sub.json")).unwrap_err();
        assert!(matches!(e, ResultsError::Io { .. }), "a directory is an I/O error, not absent: {e}");
        let m = Manifest {
            colmin_version: "x".into(),
            config: crate::config::Config::default(),
            methods: vec!["colmin".into()],
            models: Vec::new(),
            latency: vec![colmin_negotiate::LatencyMode::Ideal],
            traffic: vec![Traffic::None],
            seeds: vec![0],
            scenarios: vec!["a".into()],
            shard: None,
        };
        std::fs::write(&p, serde_json::to_vec_pretty(&m).unwrap()).unwrap();
        assert_eq!(read_manifest(&p).unwrap(), Some(m));
    }

    #[test]
    fn the_model_axis_labels_runs_and_keys_and_is_left_out_for_the_default_model() {
        let key = |model: Option<&str>| TestKey {
            scenario: "a".into(),
            traffic: Traffic::None,
            method: "colmin".into(),
            model: model.map(str::to_string),
            latency: LatencyMode::Ideal,
            seed: 0,
        };
        let plain = serde_json::to_value(key(None)).unwrap();
        assert!(plain.get("model").is_none(), "{plain}");
        let random = serde_json::to_value(key(Some("builtin:random"))).unwrap();
        assert_eq!(random["model"], "builtin:random");
        assert_eq!(serde_json::from_value::<TestKey>(random).unwrap(), key(Some("builtin:random")));
        assert_eq!(key(Some("builtin:random")).label(), "colmin[random]");
        assert_eq!(
            model_label("colmin/k=2", Some("builtin:timid"), LatencyMode::Modelled),
            "colmin/k=2[timid]@modelled"
        );
        assert!(key(None) < key(Some("builtin:random")), "default runs first, as before");
        // The axis multiplies the model-driven methods only; the embedded model is the default.
        let axis: Vec<String> = ["builtin:embedded", "builtin:random", "embedded"].map(String::from).to_vec();
        assert_eq!(axis_models(&axis), [None, Some("builtin:random".to_string())]);
        assert_eq!(method_models("rule", &axis), [None]);
        assert_eq!(method_models("lmin+esrm/k=2", &axis).len(), 2);
        let mut m = Manifest {
            colmin_version: "x".into(),
            config: crate::config::Config::default(),
            methods: vec!["none".into(), "colmin".into()],
            models: axis,
            latency: vec![LatencyMode::Ideal],
            traffic: vec![Traffic::None],
            seeds: vec![0],
            scenarios: vec!["a".into()],
            shard: None,
        };
        assert_eq!(m.labels(), ["none", "colmin", "colmin[random]"]);
        m.models.clear();
        let text = serde_json::to_string(&m).unwrap();
        assert!(!text.contains("\"models\":["), "an axis-less manifest keeps its shape");
        assert_eq!(parse_manifest(&text, Path::new("run.json")).unwrap().labels(), ["none", "colmin"]);
    }

    #[test]
    fn atomic_write_replaces_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("summary.md");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "two");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }
}
