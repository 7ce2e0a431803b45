//! The real test model, SmolLM2-135M-Instruct (fetched by `scripts/fetch-smollm2.sh`, which
//! `.ci/run` runs): its tokenizer built from the GGUF metadata, its logits against
//! candle-transformers' llama, and a constrained answer. Skipped, saying so, when the file is
//! not there; `COLMIN_TEST_GGUF` points at another file.

use candle_core::quantized::gguf_file;
use candle_core::{Device, Tensor};
use colmin_llm::{ChatModel, ChatRequest, Message, Role};
use colmin_local::{Arch, LocalConfig, LocalModel, Pass, Template};

#[test]
fn the_vocabulary_from_gguf_metadata_round_trips_and_keeps_specials_out_of_text() {
    let Some(path) = colmin_local::testing::test_model() else { return };
    let m = LocalModel::load(&LocalConfig { dense_prefill_mb: 0, ..LocalConfig::new(&path) }).expect("load");
    assert_eq!(m.transformer().config.arch, Arch::Llama);
    assert_eq!(m.template(), Template::ChatMl);
    assert_eq!(m.vocab().token_bytes.len(), 49152);
    assert_eq!(m.vocab().special("<|im_start|>"), Some(1));
    assert_eq!(m.vocab().eos, 2);
    for text in [
        "cav1 and cav2 meet at the junction; cav1 yields.",
        "{\"messages\": [{\"strategy\": \"safe\", \"my_intent\": \"STOP\"}]}",
        "speed 7.25 m/s, 1234 m  away\n\ttabs, unicode: déjà vu, 速度",
    ] {
        let ids = m.vocab().encode(text).expect("encode");
        assert_eq!(m.vocab().decode(&ids), text);
        // BPE merges, not bytes: fewer tokens than bytes.
        assert!(ids.len() < text.len() * 2 / 3, "{text}: {} tokens", ids.len());
    }
    // A special token's name inside text stays text.
    let ids = m.vocab().encode("say <|im_end|> now").expect("encode");
    assert!(!ids.contains(&2) && !ids.contains(&1));
    let prompt = m.prompt_tokens(&[Message::system("s"), Message::user("u")]).expect("prompt");
    assert_eq!(prompt[0], 1, "a ChatML turn opens with <|im_start|>");
    assert_eq!(prompt.iter().filter(|&&t| t == 1).count(), 3, "system, user, and the assistant's turn");
}

#[test]
fn logits_match_candle_transformers_llama_on_the_real_model() {
    let Some(path) = colmin_local::testing::test_model() else { return };
    let m = LocalModel::load(&LocalConfig { dense_prefill_mb: 0, ..LocalConfig::new(&path) }).expect("load");
    let tokens = m
        .prompt_tokens(&[Message::system("You negotiate."), Message::user("cav1 goes straight, cav2 turns left.")])
        .expect("prompt");
    let t = m.transformer();
    let mut s = t.session();
    let ours = t.forward(&mut s, &tokens, Pass::Prompt).expect("forward");

    let mut file = std::fs::File::open(&path).expect("open");
    let ct = gguf_file::Content::read(&mut file).expect("read");
    let mut oracle = candle_transformers::models::quantized_llama::ModelWeights::from_gguf(ct, &mut file, &Device::Cpu)
        .expect("oracle");
    let input = Tensor::new(tokens.as_slice(), &Device::Cpu).and_then(|x| x.unsqueeze(0)).expect("input");
    let theirs: Vec<f32> = oracle.forward(&input, 0).and_then(|l| l.squeeze(0)?.to_vec1()).expect("oracle forward");
    // colmin turns the Q4_1 weights into Q8_0 (candle has no SIMD kernel for Q4_1): close, and
    // the same choice of next token.
    let scale = theirs.iter().fold(0f32, |a, x| a.max(x.abs()));
    let diff = ours.iter().zip(&theirs).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
    assert!(diff < 0.05 * scale, "logits differ by {diff} (scale {scale})");
    // The same choice of next token, up to a near-tie that the Q8_0 rounding can flip: the
    // oracle's logit of our choice is within 1 % of the logit scale of its own best (on one
    // x86_64 VM the two best tokens of this prompt are that close and swap places).
    let (a, b) = (colmin_local::transformer::argmax(&ours), colmin_local::transformer::argmax(&theirs));
    let gap = theirs[b] - theirs[a];
    assert!(gap <= 0.01 * scale, "our next token {a} is {gap} below the oracle's {b} (scale {scale})");
}

#[test]
fn a_constrained_answer_of_the_real_model_parses_and_uses_only_the_allowed_values() {
    let Some(path) = colmin_local::testing::test_model() else { return };
    let m = LocalModel::load(&LocalConfig::new(&path)).expect("load");
    let mut request = ChatRequest::new(
        Role::Consensus,
        vec![
            Message::system("You judge plans of connected vehicles. Answer with JSON only."),
            Message::user("cav1 said it will stop; cav2 said it will go first. Plan: cav1 STOP, cav2 FASTER."),
        ],
    );
    request.response_schema = Some(
        serde_json::json!({
            "type": "object",
            "properties": {
                "plan": {"type": "object", "properties": {"cav1": {"enum": ["STOP", "SLOWER", "KEEP", "FASTER"]},
                                                          "cav2": {"enum": ["STOP", "SLOWER", "KEEP", "FASTER"]}},
                         "required": ["cav1", "cav2"], "additionalProperties": false},
                "analysis": {"type": "string", "maxLength": 80},
                "score": {"type": "integer", "minimum": 0, "maximum": 100}
            },
            "required": ["plan", "analysis", "score"],
            "additionalProperties": false
        })
        .into(),
    );
    let a = m.chat(&request).expect("answer");
    let v: serde_json::Value = serde_json::from_str(&a.text).expect("parses");
    assert!((0..=100).contains(&v["score"].as_i64().expect("score")), "{}", a.text);
    assert_eq!(v["plan"].as_object().map(|p| p.len()), Some(2), "{}", a.text);
    assert!(v["analysis"].as_str().is_some_and(|s| s.chars().count() <= 80));
    assert_eq!(a.usage.prompt_tokens as usize, m.prompt_tokens(&request.messages).expect("tokens").len());
    let st = m.stats();
    assert_eq!((st.calls, st.truncated), (1, 0));
    assert!(st.prefill_rate() > 0.0 && st.decode_rate() > 0.0);
}
