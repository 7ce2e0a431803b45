//! How far the deterministic token estimate (`colmin_llm::estimate_tokens`, what the embedded
//! model reports) is from a real BPE vocabulary (`cl100k_base`, `colmin_llm::count_tokens`) on
//! the negotiation's own traffic: the figures `crates/llm/src/tokens.rs` and docs/models.md
//! quote. `cargo test -p colmin-negotiate --test token_estimate -- --nocapture` prints them.

use std::sync::{Arc, Mutex};

use colmin_llm::{count_tokens, estimate_tokens, ChatError, ChatModel, ChatRequest, ChatResponse};
use colmin_negotiate::EmbeddedModel;

/// The embedded model, keeping every prompt (all its messages' text) and answer.
struct Keeping {
    inner: EmbeddedModel,
    texts: Mutex<Vec<(String, String)>>,
}

impl ChatModel for Keeping {
    fn name(&self) -> &str {
        "keeping"
    }
    fn chat(&self, request: &ChatRequest) -> Result<ChatResponse, ChatError> {
        let answer = self.inner.chat(request)?;
        let prompt: String = request.messages.iter().map(|m| m.content.as_str()).collect::<Vec<_>>().join("\n");
        self.texts.lock().unwrap().push((prompt, answer.text.clone()));
        Ok(answer)
    }
}

#[test]
fn the_estimate_is_close_on_prompts_and_high_on_the_compact_json_answers() {
    let model = Arc::new(Keeping { inner: EmbeddedModel::default(), texts: Mutex::new(Vec::new()) });
    // One three-round negotiation of two CAVs (`colmin perf --negotiation --vehicles 2`).
    colmin_negotiate::perf::measure_with(model.clone(), 1, 4, 2);
    let texts = model.texts.lock().unwrap();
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
