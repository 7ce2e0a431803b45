//! Gemma 3 on tiny random-weight files written by the test: the sliding-window layers, the
//! final soft-cap, the SentencePiece-style vocabulary and the turn template with the system
//! text folded into the first user turn. (The arithmetic of the real model is checked against
//! llama.cpp by `scripts/compare-llamacpp.py`; candle-transformers' `quantized_gemma3` is no
//! oracle here: its feed-forward uses SiLU where Gemma uses GELU.)

use colmin_llm::{ChatModel, ChatRequest, Message, Role};
use colmin_local::testing::{write_tiny_gguf, TinySpec};
use colmin_local::{Arch, LocalConfig, LocalModel, Pass, Template};
use serde_json::json;

fn tiny(dir: &tempfile::TempDir, name: &str, spec: TinySpec) -> LocalModel {
    let path = dir.path().join(format!("{name}.gguf"));
    write_tiny_gguf(&path, spec).expect("write tiny gguf");
    LocalModel::load(&LocalConfig { dense_prefill_mb: 0, ..LocalConfig::new(&path) }).expect("load")
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

fn logits(model: &LocalModel, tokens: &[u32]) -> Vec<f32> {
    let t = model.transformer();
    t.forward(&mut t.session(), tokens, Pass::Prompt).expect("forward")
}

#[test]
fn sliding_layers_see_only_their_window() {
    let dir = tempfile::tempdir().expect("tempdir");
    // One layer, sliding (a period of 2 makes every layer but the second of each pair local).
    let spec = TinySpec { layers: 1, window: 4, ..TinySpec::new(Arch::Gemma3) };
    let model = tiny(&dir, "window4", spec);
    assert!(model.transformer().config.is_sliding(0));
    let tail = [300, 301, 302, 303];
    let with = |first: u32| [&[first][..], &tail].concat();
    // The first token is 4 positions behind the last: outside a window of 4.
    let a = logits(&model, &with(290));
    let b = logits(&model, &with(291));
    assert!(max_diff(&a, &b) < 1e-5, "a token outside the window changed the logits by {}", max_diff(&a, &b));
    // Decoding the last token alone (the mask of a single query) gives the same logits.
    let t = model.transformer();
    let mut s = t.session();
    t.forward(&mut s, &with(290)[..4], Pass::Prompt).expect("prefix");
    let step = t.forward(&mut s, &[303], Pass::Prompt).expect("step");
    assert!(max_diff(&step, &a) < 1e-4, "one-token step differs by {}", max_diff(&step, &a));

    // A window of 5 sees the first token: now it matters (the check above can fail).
    let wide = tiny(&dir, "window5", TinySpec { window: 5, ..spec });
    let c = logits(&wide, &with(290));
    let d = logits(&wide, &with(291));
    assert!(max_diff(&c, &d) > 1e-3, "inside the window the first token must matter");
    // A global layer (period 1: none slides) sees everything too.
    let global = tiny(&dir, "global", TinySpec { window_period: 1, ..spec });
    assert!(!global.transformer().config.is_sliding(0));
    assert!(max_diff(&logits(&global, &with(290)), &logits(&global, &with(291))) > 1e-3);
}

#[test]
fn the_final_soft_cap_bounds_the_logits() {
    let dir = tempfile::tempdir().expect("tempdir");
    let spec = TinySpec::new(Arch::Gemma3);
    let plain = logits(&tiny(&dir, "plain", spec), &[2, 300, 301]);
    let capped = logits(&tiny(&dir, "capped", TinySpec { softcap: Some(0.5), ..spec }), &[2, 300, 301]);
    assert!(plain.iter().any(|x| x.abs() > 0.6), "the uncapped logits exceed the cap");
    let expected: Vec<f32> = plain.iter().map(|x| 0.5 * (x / 0.5).tanh()).collect();
    assert!(max_diff(&capped, &expected) < 1e-4, "soft-cap differs by {}", max_diff(&capped, &expected));
}

#[test]
fn the_sentencepiece_vocabulary_reads_spaces_bytes_and_user_pieces() {
    let dir = tempfile::tempdir().expect("tempdir");
    let model = tiny(&dir, "vocab", TinySpec::new(Arch::Gemma3));
    let v = model.vocab();
    assert_eq!(v.source, "gguf metadata");
    assert_eq!((v.bos, v.eos), (Some(2), 1));
    let id = |piece: &str| {
        let (tokens, _, _) = colmin_local::testing::tiny_spm_vocab();
        tokens.iter().position(|t| t == piece).expect("piece") as u32
    };
    // A space is `▁`; merges take the best-scoring pair first ("ST" and "OP", then "STOP").
    assert_eq!(v.encode(" STOP").expect("encode"), vec![id("\u{2581}"), id("STOP")]);
    assert_eq!(v.encode("cav").expect("encode"), vec![id("cav")]);
    // No space prefix (the file says add_space_prefix = false).
    assert_eq!(v.encode("a").expect("encode"), vec![id("a")]);
    // A character with no piece falls back to its UTF-8 bytes.
    assert_eq!(v.encode("é").expect("encode"), vec![id("<0xC3>"), id("<0xA9>")]);
    // User-defined pieces are matched whole before the merges.
    assert_eq!(v.encode("a\n\nb").expect("encode"), vec![id("a"), id("\n\n"), id("b")]);
    // Turn tokens are never read from text.
    assert!(!v.encode("<end_of_turn>").expect("encode").contains(&5));
    let text = "cav1 \"STOP\", naïve\n\nok";
    assert_eq!(v.decode(&v.encode(text).expect("encode")), text);
}

#[test]
fn the_gemma_template_folds_the_system_text_into_the_first_user_turn() {
    let dir = tempfile::tempdir().expect("tempdir");
    let model = tiny(&dir, "template", TinySpec::new(Arch::Gemma3));
    // No chat template in the file: recognised from its turn tokens.
    assert_eq!(model.vocab().chat_template, None);
    assert_eq!(model.template(), Template::Gemma);
    let messages = [Message::system("Be brief."), Message::user("Go?")];
    let prompt = model.prompt_tokens(&messages).expect("prompt");
    assert_eq!(
        model.vocab().decode(&prompt),
        "<bos><start_of_turn>user\nBe brief.\n\nGo?<end_of_turn>\n<start_of_turn>model\n"
    );
    assert_eq!(prompt[..2], [2, 4], "<bos> then <start_of_turn> as single tokens");

    // An answer under a schema parses, and ends at the end of the JSON.
    let mut request = ChatRequest::new(Role::Consensus, messages.to_vec());
    request.response_schema = Some(
        json!({
            "type": "object", "properties": {"cav1": {"enum": ["STOP", "KEEP"]}}, "required": ["cav1"],
            "additionalProperties": false
        })
        .into(),
    );
    let answer = model.chat(&request).expect("answer");
    let value: serde_json::Value = serde_json::from_str(&answer.text).expect("answer parses");
    assert!(["STOP", "KEEP"].contains(&value["cav1"].as_str().unwrap_or("")), "{}", answer.text);
}

/// The real Gemma 3 270M: loads, reads a prompt, answers under a schema. Ignored in CI (a
/// 242 MB download and seconds of debug-build inference); run with
/// `scripts/fetch-gemma3.sh && cargo test --workspace -- --ignored gemma3_270m`.
#[test]
#[ignore]
fn gemma3_270m_answers_under_its_schema() {
    let Some(path) = colmin_local::testing::gemma3_model() else { return };
    let model = LocalModel::load(&LocalConfig::new(&path)).expect("load");
    let c = &model.transformer().config;
    assert_eq!((c.arch, c.n_layer, c.head_dim, c.extra.sliding_window), (Arch::Gemma3, 18, 256, 512));
    assert_eq!((0..18).filter(|&i| !c.is_sliding(i)).collect::<Vec<_>>(), vec![5, 11, 17]);
    assert_eq!(model.template(), Template::Gemma);
    let mut request = ChatRequest::new(
        Role::Consensus,
        vec![Message::system("Answer in JSON."), Message::user("Should cav1 stop? Score 0 to 100.")],
    );
    request.response_schema = Some(
        json!({
            "type": "object", "properties": {"cav1": {"enum": ["STOP", "KEEP"]}, "score": {"type": "integer"}},
            "required": ["cav1", "score"], "additionalProperties": false
        })
        .into(),
    );
    let answer = model.chat(&request).expect("answer");
    let value: serde_json::Value = serde_json::from_str(&answer.text).expect("answer parses");
    assert!(value["score"].is_i64(), "{}", answer.text);
}
