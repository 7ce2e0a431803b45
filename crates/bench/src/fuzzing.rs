//! The bodies of the configuration and results-file fuzz targets (`fuzz/fuzz_targets/`), shared
//! with the corpus test `crates/bench/tests/fuzz_corpus.rs`. Each panics only when reading breaks a promise
//! the rest of the program relies on.

use crate::config::Config;
use crate::results::{self, Jsonl, Manifest, ResultLine, ResultsError, TimingLine, TranscriptLine};
use serde::{Deserialize, Serialize};
use std::fmt::Debug;
use std::path::Path;

/// [`Config::from_toml_str`] of the input as text (invalid UTF-8 replaced): the path of
/// `Config::load`. A configuration that loads comes back equal and valid through JSON (`run.json`
/// and every results line store it so, and `--resume` compares it) and through a TOML value (what
/// `--set` edits); an error says what is wrong.
pub fn config(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    match Config::from_toml_str(&text) {
        Ok(c) => {
            let json = serde_json::to_vec(&c).expect("a configuration serialises");
            let back: Config = match serde_json::from_slice(&json) {
                Ok(b) => b,
                Err(e) => panic!("a valid configuration does not read back from its JSON ({e}): {}", text),
            };
            assert_eq!(back, c, "a valid configuration changes through JSON");
            let value = toml::Value::try_from(&c).expect("a valid configuration is a TOML value");
            let back: Config = value.try_into().expect("a valid configuration reads back from its TOML value");
            assert_eq!(back, c, "a valid configuration changes through TOML");
        }
        Err(e) => assert!(!e.trim().is_empty()),
    }
}

fn jsonl<T>(data: &[u8])
where
    T: for<'de> Deserialize<'de> + Serialize + PartialEq + Debug,
{
    let path = Path::new("fuzz.jsonl");
    match results::parse_jsonl::<T>(data, path) {
        Ok(Jsonl { read, good_len }) => {
            assert!(good_len <= data.len());
            if read.torn {
                let rest = &data[good_len..];
                assert!(rest.iter().any(|b| !b.is_ascii_whitespace()), "torn without a torn line");
            }
            // What a repair keeps reads the same lines, and is not torn.
            let kept = match results::parse_jsonl::<T>(&data[..good_len], path) {
                Ok(k) => k,
                Err(e) => panic!("the part a repair keeps does not read: {e}"),
            };
            assert!(!kept.read.torn && kept.good_len == good_len);
            assert_eq!(kept.read.lines, read.lines, "a repair changes the lines");
            // `finalize` and `merge` rewrite the lines they read: they must read back equal.
            let rewritten = results::to_jsonl(&read.lines);
            let again = match results::parse_jsonl::<T>(&rewritten, path) {
                Ok(a) => a,
                Err(e) => panic!("rewritten lines do not read back: {e}"),
            };
            assert!(!again.read.torn);
            assert_eq!(again.read.lines, read.lines, "lines change when rewritten");
            // The byte ranges the streaming readers hand out (what `keep_lines_atomic` copies)
            // hold each line exactly, with its newline after it.
            let mut ranges = Vec::new();
            let scan = results::scan_jsonl::<T, _>(data, path, |v, off, len| {
                ranges.push((v, off, len));
                Ok(())
            });
            assert!(matches!(scan, Ok(s) if s.torn == read.torn && s.good_len as usize == good_len));
            assert_eq!(ranges.len(), read.lines.len());
            for ((v, off, len), line) in ranges.iter().zip(&read.lines) {
                assert_eq!(v, line);
                let (off, len) = (*off as usize, *len);
                assert_eq!(data.get(off + len), Some(&b'\n'), "a range does not end at a newline");
                let alone: T = serde_json::from_slice(&data[off..off + len]).expect("a range holds its line");
                assert_eq!(&alone, line, "a range holds another line");
            }
        }
        Err(ResultsError::Corrupt { path: p, line, message }) => {
            assert_eq!(p, "fuzz.jsonl");
            let lines = data.iter().filter(|&&b| b == b'\n').count();
            assert!(line >= 1 && line <= lines, "line {line} of {lines}");
            assert!(!message.trim().is_empty());
        }
        Err(e @ (ResultsError::Io { .. } | ResultsError::BadManifest { .. })) => {
            panic!("reading lines from bytes fails only on a bad line: {e}")
        }
    }
}

/// [`results::parse_jsonl`] of the input as `results.jsonl` (what `--resume`, `merge`, `report`
/// and `render` read).
pub fn result_lines(data: &[u8]) {
    jsonl::<ResultLine>(data);
}

/// [`results::parse_jsonl`] of the input as `transcripts.jsonl`.
pub fn transcript_lines(data: &[u8]) {
    jsonl::<TranscriptLine>(data);
}

/// [`results::parse_jsonl`] of the input as `timings.jsonl`.
pub fn timing_lines(data: &[u8]) {
    jsonl::<TimingLine>(data);
}

/// [`results::parse_manifest`] of the input as `run.json` (what `--resume`, `merge` and
/// `report` read through [`results::read_manifest`]): a manifest that reads comes back equal
/// from the JSON `colmin bench` writes for it; an error names the file.
pub fn manifest(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    match results::parse_manifest(&text, Path::new("run.json")) {
        Ok(m) => {
            let json = serde_json::to_vec_pretty(&m).expect("a manifest serialises");
            match serde_json::from_slice::<Manifest>(&json) {
                Ok(back) => assert_eq!(back, m, "a manifest changes when written again"),
                Err(e) => panic!("a manifest that was read does not read back ({e})"),
            }
        }
        Err(e) => {
            assert!(matches!(e, ResultsError::BadManifest { .. }), "{e}");
            assert!(e.to_string().starts_with("run.json: not a benchmark manifest: "), "{e}");
        }
    }
}
