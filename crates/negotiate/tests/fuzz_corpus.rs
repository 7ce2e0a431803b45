//! Every input of the committed fuzz corpora of the model-answer parser targets, and every input that once crashed one
//! (`fuzz/corpus/T`, `fuzz/regressions/T`), through the same body the fuzz target runs
//! (`colmin_negotiate::parse::fuzzing`), so `cargo test` keeps what the fuzzer found fixed without libFuzzer.

use std::path::{Path, PathBuf};

/// Runs `body` on every file of `fuzz/corpus/TARGET` and `fuzz/regressions/TARGET`.
fn replay(target: &str, body: fn(&[u8])) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz");
    let mut corpus = 0;
    let mut failed = Vec::new();
    for kind in ["corpus", "regressions"] {
        let Ok(entries) = std::fs::read_dir(root.join(kind).join(target)) else { continue };
        let mut paths: Vec<PathBuf> =
            entries.filter_map(|e| e.ok()).map(|e| e.path()).filter(|p| p.is_file()).collect();
        paths.sort();
        for p in paths {
            let data = std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            corpus += usize::from(kind == "corpus");
            if std::panic::catch_unwind(|| body(&data)).is_err() {
                failed.push(p.display().to_string());
            }
        }
    }
    assert!(corpus > 0, "no corpus for {target} in {}", root.display());
    assert!(failed.is_empty(), "{} inputs of {target} fail: {failed:#?}", failed.len());
}

use colmin_negotiate::parse::fuzzing;

#[test]
fn proposals_corpus_and_regressions() {
    replay("parse_proposals", fuzzing::proposals);
}

#[test]
fn candidates_corpus_and_regressions() {
    replay("parse_candidates", fuzzing::candidates);
}

#[test]
fn consensus_corpus_and_regressions() {
    replay("parse_consensus", fuzzing::consensus);
}

#[test]
fn feedback_corpus_and_regressions() {
    replay("parse_feedback", fuzzing::feedback);
}

#[test]
fn guidance_corpus_and_regressions() {
    replay("parse_guidance", fuzzing::guidance);
}
