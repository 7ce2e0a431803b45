//! How far the deterministic token estimate (`colmin_llm::estimate_tokens`, what the embedded
//! model reports) is from a real BPE vocabulary (`cl100k_base`, `colmin_llm::count_tokens`) on
//! the negotiation's own traffic: the figures `crates/llm/src/tokens.rs` and docs/models.md
//! quote. `cargo test -p colmin-negotiate --test token_estimate -- --nocapture` prints them.

use std::sync::Arc;

use colmin_llm::{count_tokens, estimate_tokens, RecordingModel};
use colmin_negotiate::EmbeddedModel;

#[test]
fn the_estimate_is_close_on_prompts_and_high_on_the_compact_json_answers() {
    let model = Arc::new(RecordingModel::new(EmbeddedModel::default()));
    // One three-round negotiation of two CAVs (`colmin perf --negotiation --vehicles 2`).
    colmin_negotiate::perf::measure_with(model.clone(), 1, 4, 2);
    // Every prompt (all its messages' text) and answer.
    let texts: Vec<(String, String)> = model
        .seen()
        .into_iter()
        .map(|(r, a)| (r.messages.iter().map(|m| m.content.as_str()).collect::<Vec<_>>().join("\n"), a))
        .collect();
    let sum = |f: &dyn Fn(&str) -> u64, answers: bool| -> u64 {
        texts.iter().map(|(p, a)| f(if answers { a } else { p })).sum()
    };
    let count = |t: &str| count_tokens(t).expect("cl100k counts any text");
    let (pe, pc) = (sum(&estimate_tokens, false), sum(&count, false));
    let (ae, ac) = (sum(&estimate_tokens, true), sum(&count, true));
    println!("{} calls: prompts {pe} estimated, {pc} cl100k; answers {ae} estimated, {ac} cl100k", texts.len());
    let ratio = |e: u64, c: u64| e as f64 / c as f64;
    assert!((0.9..1.15).contains(&ratio(pe, pc)), "prompts {pe} against {pc}");
    assert!((1.1..1.4).contains(&ratio(ae, ac)), "answers {ae} against {ac}");
}
