//! Results as data: one JSON line per finished episode in `results.jsonl` (appended as each
//! episode finishes, so an interrupted run loses nothing and resumes), the negotiation
//! transcripts in `transcripts.jsonl`, and `run.json`, the manifest with the configuration every
//! line was made with. A torn last line (a run killed mid-write) is cut off on resume, never
//! misread; any other unreadable line is an error. Files that are replaced are replaced
//! atomically (written beside, synced, renamed).

use crate::config::Config;
use crate::episode::{EpisodeResult, NegotiationRecord};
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
    pub seed: u64,
}

impl std::fmt::Display for TestKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} [{}] {} seed {}", self.scenario, self.traffic.as_str(), self.method, self.seed)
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
        TestKey { scenario: self.scenario.clone(), traffic: self.traffic, method: self.method.clone(), seed: self.seed }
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

/// The manifest of a results directory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub colmin_version: String,
    pub config: Config,
    pub methods: Vec<String>,
    pub traffic: Vec<Traffic>,
    pub seeds: Vec<u64>,
    pub scenarios: Vec<String>,
    /// `I/N` when this directory holds one shard of a sweep.
    pub shard: Option<String>,
}

/// A results-file problem.
#[derive(Debug, thiserror::Error)]
pub enum ResultsError {
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{path}: line {line} is not a result: {message}")]
    Corrupt { path: String, line: usize, message: String },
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

/// Reads a JSON-lines file of `T`. A missing file is empty. An unterminated last line is torn:
/// dropped (and, if `repair`, truncated away). Any other bad line is an error.
pub fn read_jsonl<T: for<'de> Deserialize<'de>>(path: &Path, repair: bool) -> Result<Read<T>, ResultsError> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Read { lines: Vec::new(), torn: false }),
        Err(e) => return Err(io(path)(e)),
    };
    let Jsonl { read, good_len } = parse_jsonl(&bytes, path)?;
    if read.torn && repair {
        let f = OpenOptions::new().write(true).open(path).map_err(io(path))?;
        f.set_len(good_len as u64).map_err(io(path))?;
        f.sync_all().map_err(io(path))?;
    }
    Ok(read)
}

/// What [`parse_jsonl`] read from the bytes of a JSON-lines file.
#[derive(Debug)]
pub struct Jsonl<T> {
    pub read: Read<T>,
    /// How many leading bytes hold the complete lines: what repairing a torn file keeps.
    pub good_len: usize,
}

/// Reads the bytes of a JSON-lines file of `T` (`path` only names it in errors): [`read_jsonl`]
/// without the file system. Blank lines are skipped; an unterminated last line is torn (dropped,
/// and left out of `good_len`); any other line that is not a `T` is an error with its number.
pub fn parse_jsonl<T: for<'de> Deserialize<'de>>(bytes: &[u8], path: &Path) -> Result<Jsonl<T>, ResultsError> {
    let mut lines = Vec::new();
    let mut good_len = 0usize;
    let mut torn = false;
    let mut start = 0usize;
    let mut lineno = 0usize;
    while start < bytes.len() {
        lineno += 1;
        let end = bytes[start..].iter().position(|&b| b == b'\n').map(|p| start + p);
        let (line, next, terminated) = match end {
            Some(e) => (&bytes[start..e], e + 1, true),
            None => (&bytes[start..], bytes.len(), false),
        };
        if line.iter().all(|b| b.is_ascii_whitespace()) {
            start = next;
            if terminated {
                good_len = next;
            }
            continue;
        }
        if !terminated {
            // A write cut short: every line is written with its newline in one write.
            torn = true;
            break;
        }
        match serde_json::from_slice::<T>(line) {
            Ok(v) => {
                lines.push(v);
                good_len = next;
            }
            Err(e) => {
                return Err(ResultsError::Corrupt {
                    path: path.display().to_string(),
                    line: lineno,
                    message: e.to_string(),
                });
            }
        }
        start = next;
    }
    Ok(Jsonl { read: Read { lines, torn }, good_len })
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
    fn atomic_write_replaces_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("summary.md");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "two");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }
}
