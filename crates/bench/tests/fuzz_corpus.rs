//! Every input of the committed fuzz corpora, and every input that once crashed a fuzz target
//! (`fuzz/corpus/T`, `fuzz/regressions/T`, for all twelve targets), through the same body the
//! target runs (`colmin_negotiate::parse::fuzzing`, `colmin_llm::extract::fuzzing`,
//! `colmin_sim::scenario::fuzzing`, [`colmin_bench::fuzzing`]), so `cargo test` keeps what the
//! fuzzer found fixed without libFuzzer. `write_model_answer_seeds` (ignored) records the
//! embedded model's answers of a few benchmark episodes as seeds for the model-answer targets.

use colmin_bench::config::Config;
use colmin_bench::episode::run_episode;
use colmin_bench::fuzzing;
use colmin_llm::{ChatError, ChatModel, ChatRequest, ChatResponse};
use colmin_negotiate::context::RoleContext;
use colmin_negotiate::{Backends, EmbeddedModel, RoleModels};
use colmin_sim::Traffic;
use std::path::{Path, PathBuf};
use std::sync::Arc;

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

#[test]
fn proposals_corpus_and_regressions() {
    replay("parse_proposals", colmin_negotiate::parse::fuzzing::proposals);
}

#[test]
fn candidates_corpus_and_regressions() {
    replay("parse_candidates", colmin_negotiate::parse::fuzzing::candidates);
}

#[test]
fn consensus_corpus_and_regressions() {
    replay("parse_consensus", colmin_negotiate::parse::fuzzing::consensus);
}

#[test]
fn feedback_corpus_and_regressions() {
    replay("parse_feedback", colmin_negotiate::parse::fuzzing::feedback);
}

#[test]
fn guidance_corpus_and_regressions() {
    replay("parse_guidance", colmin_negotiate::parse::fuzzing::guidance);
}

#[test]
fn extract_json_corpus_and_regressions() {
    replay("extract_json", colmin_llm::extract::fuzzing::extract);
}

#[test]
fn scenario_corpus_and_regressions() {
    replay("scenario", colmin_sim::scenario::fuzzing::scenario);
}

#[test]
fn config_corpus_and_regressions() {
    replay("config", fuzzing::config);
}

#[test]
fn results_jsonl_corpus_and_regressions() {
    replay("results_jsonl", fuzzing::result_lines);
}

#[test]
fn transcripts_jsonl_corpus_and_regressions() {
    replay("transcripts_jsonl", fuzzing::transcript_lines);
}

#[test]
fn timings_jsonl_corpus_and_regressions() {
    replay("timings_jsonl", fuzzing::timing_lines);
}

#[test]
fn manifest_corpus_and_regressions() {
    replay("manifest", fuzzing::manifest);
}

/// The embedded model, writing each answer as a seed of its role's parser target, with the
/// header bytes that select the request's group, speaker, k and rule limit
/// (see `colmin_negotiate::parse::fuzzing`).
struct Recorder {
    inner: EmbeddedModel,
    out: PathBuf,
}

fn mask(ids: impl IntoIterator<Item = String>) -> Option<(u16, Vec<String>)> {
    let mut m = 0u16;
    for id in ids {
        let n: u32 = id.strip_prefix("cav")?.parse().ok()?;
        m |= 1u16.checked_shl(n.checked_sub(1)?)?;
    }
    let sorted = (0..16).filter(|b| m & (1 << b) != 0).map(|b| format!("cav{}", b + 1)).collect();
    Some((m, sorted))
}

impl ChatModel for Recorder {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn chat(&self, request: &ChatRequest) -> Result<ChatResponse, ChatError> {
        let answer = self.inner.chat(request)?;
        let Some(ctx) = request.typed.as_ref().and_then(|t| t.get::<RoleContext>()) else { return Ok(answer) };
        let seed: Option<(&str, Vec<u8>)> = match ctx {
            RoleContext::Negotiator { me, others, k, .. } => {
                mask(std::iter::once(me.id.clone()).chain(others.iter().map(|o| o.id.clone()))).and_then(|(m, ids)| {
                    let speaker = ids.iter().position(|i| *i == me.id)? as u8;
                    let [a, b] = m.to_le_bytes();
                    Some(("parse_proposals", vec![a, b, speaker, (*k as u8).wrapping_sub(1)]))
                })
            }
            RoleContext::Candidates { members, k, .. } => mask(members.iter().map(|s| s.id.clone())).map(|(m, _)| {
                let [a, b] = m.to_le_bytes();
                ("parse_candidates", vec![a, b, (*k as u8).wrapping_sub(1)])
            }),
            RoleContext::Consensus { .. } => Some(("parse_consensus", Vec::new())),
            RoleContext::ShallowReflection { .. } => Some(("parse_feedback", Vec::new())),
            RoleContext::DeepReflection { max_chars, .. } => {
                Some(("parse_guidance", ((*max_chars as u16).wrapping_sub(1)).to_le_bytes().to_vec()))
            }
        };
        if let Some((target, mut bytes)) = seed {
            bytes.extend_from_slice(answer.text.as_bytes());
            for (t, data) in [(target, bytes.clone()), ("extract_json", answer.text.as_bytes().to_vec())] {
                let dir = self.out.join(t);
                std::fs::create_dir_all(&dir).map_err(|e| ChatError::BadResponse(e.to_string()))?;
                let name = format!("{:016x}", fnv1a(&data));
                std::fs::write(dir.join(name), &data).map_err(|e| ChatError::BadResponse(e.to_string()))?;
            }
        }
        Ok(answer)
    }
}

fn fnv1a(data: &[u8]) -> u64 {
    colmin_sim::rng::fnv1a(data)
}

/// `COLMIN_FUZZ_SEEDS=DIR cargo test -p colmin-bench --test fuzz_corpus -- --ignored`: runs the
/// model-driven methods on a few routes (model-written feedback, stubborn vehicles, so every role
/// answers) and writes the embedded model's answers under DIR/<target>/.
#[test]
#[ignore = "writes seed inputs for the fuzz targets; run by hand"]
fn write_model_answer_seeds() {
    let Some(out) = std::env::var_os("COLMIN_FUZZ_SEEDS").map(PathBuf::from) else {
        panic!("set COLMIN_FUZZ_SEEDS to the directory to write the seeds to")
    };
    let scenarios = colmin_bench::suite::builtin().unwrap();
    let mut config = Config::default();
    config.negotiation.feedback = colmin_negotiate::params::FeedbackMode::Model;
    config.embedded.self_priority_bias = 0.6;
    let recorder = Recorder { inner: EmbeddedModel::new(config.embedded.clone()), out };
    let backends = Backends { models: RoleModels::all(Arc::new(recorder)) };
    for s in scenarios.iter().filter(|s| s.name().ends_with("_01")) {
        for method in ["single", "lmin+esrm", "colmin"] {
            for traffic in [Traffic::None, Traffic::Participants] {
                let mut coord = colmin_negotiate::coordinator_with(method, &config.methods(), 0, &backends).unwrap();
                run_episode(s, traffic, coord.as_mut(), 0, &config).unwrap();
            }
        }
    }
}
