//! The GGUF loaders, tokenizer, template, KV-cache reuse and constrained decoder on tiny
//! random-weight models written by the test (no download).

use candle_core::quantized::gguf_file;
use candle_core::{Device, Tensor};
use colmin_llm::{ChatModel, ChatRequest, Message, Role, SamplingParams};
use colmin_local::testing::{write_tiny_gguf, TinySpec};
use colmin_local::{Arch, LocalConfig, LocalError, LocalModel, Pass, Template};
use serde_json::json;

fn tiny(arch: Arch, dir: &tempfile::TempDir) -> std::path::PathBuf {
    let path = dir.path().join(format!("tiny-{}.gguf", arch.as_str()));
    write_tiny_gguf(&path, TinySpec::new(arch)).expect("write tiny gguf");
    path
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

fn oracle_logits(path: &std::path::Path, arch: Arch, tokens: &[u32], next: u32) -> (Vec<f32>, Vec<f32>) {
    let mut file = std::fs::File::open(path).expect("open");
    let ct = gguf_file::Content::read(&mut file).expect("read");
    let input = Tensor::new(tokens, &Device::Cpu).and_then(|t| t.unsqueeze(0)).expect("input");
    let step = Tensor::new(&[next], &Device::Cpu).and_then(|t| t.unsqueeze(0)).expect("step");
    let to_vec = |t: Tensor| t.squeeze(0).and_then(|t| t.to_vec1::<f32>()).expect("logits");
    // Prefill then one step with candle-transformers' own model of `arch`.
    macro_rules! run {
        ($model:path) => {{
            let mut m = <$model>::from_gguf(ct, &mut file, &Device::Cpu).expect("oracle load");
            let a = to_vec(m.forward(&input, 0).expect("oracle forward"));
            (a, to_vec(m.forward(&step, tokens.len()).expect("oracle step")))
        }};
    }
    match arch {
        Arch::Qwen2 => run!(candle_transformers::models::quantized_qwen2::ModelWeights),
        Arch::Llama => run!(candle_transformers::models::quantized_llama::ModelWeights),
        Arch::Qwen3 => run!(candle_transformers::models::quantized_qwen3::ModelWeights),
        // Its quantized_gemma3 uses SiLU where Gemma uses GELU: no oracle (see tests/gemma3.rs).
        Arch::Gemma3 => panic!("no candle-transformers oracle for gemma3"),
    }
}

#[test]
fn each_family_matches_candle_transformers_and_reuses_its_cache() {
    let dir = tempfile::tempdir().expect("tempdir");
    for arch in [Arch::Qwen2, Arch::Llama, Arch::Qwen3] {
        let path = tiny(arch, &dir);
        // Quantized weights only: the same arithmetic as candle-transformers' models.
        let quantized =
            LocalModel::load(&LocalConfig { dense_prefill_mb: 0, ..LocalConfig::new(&path) }).expect("load");
        assert_eq!(quantized.transformer().config.arch, arch);
        assert_eq!(quantized.template(), Template::ChatMl);
        let tokens =
            quantized.prompt_tokens(&[Message::system("Be brief."), Message::user("cav1 STOP?")]).expect("tokens");
        assert!(tokens.len() > 10);
        let (theirs, theirs_step) = oracle_logits(&path, arch, &tokens, 5);
        let t = quantized.transformer();
        let mut s = t.session();
        let ours = t.forward(&mut s, &tokens, Pass::Prompt).expect("forward");
        let ours_step = t.forward(&mut s, &[5], Pass::Answer).expect("step");
        assert!(max_diff(&ours, &theirs) < 1e-3, "{arch:?} prefill differs by {}", max_diff(&ours, &theirs));
        assert!(max_diff(&ours_step, &theirs_step) < 1e-3, "{arch:?} step differs");

        // With the dense copy for prompts (the default for small models): the same model, but
        // activations are not rounded to 8 bits, so close rather than equal.
        let dense = LocalModel::load(&LocalConfig::new(&path)).expect("load");
        let t = dense.transformer();
        let mut s = t.session();
        let full = t.forward(&mut s, &tokens, Pass::Prompt).expect("forward");
        let scale = theirs.iter().fold(0f32, |m, x| m.max(x.abs()));
        assert!(max_diff(&full, &theirs) < 0.05 * scale, "{arch:?} dense differs by {}", max_diff(&full, &theirs));

        // Cut back to a prefix and read the rest again: the same logits as reading it whole.
        t.forward(&mut s, &[5, 6], Pass::Answer).expect("answer tokens");
        s.truncate(7).expect("truncate");
        assert_eq!(s.tokens.len(), 7);
        let again = t.forward(&mut s, &tokens[7..], Pass::Prompt).expect("rest");
        assert!(max_diff(&again, &full) < 1e-5, "{arch:?} cache reuse differs by {}", max_diff(&again, &full));
        // In two chunks as well.
        let mut s2 = t.session();
        t.forward(&mut s2, &tokens[..3], Pass::Prompt).expect("chunk 1");
        let chunked = t.forward(&mut s2, &tokens[3..], Pass::Prompt).expect("chunk 2");
        assert!(max_diff(&chunked, &full) < 1e-5, "{arch:?} chunked prefill differs");
    }
}

#[test]
fn answers_parse_under_their_schema_and_greedy_is_deterministic() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = tiny(Arch::Qwen2, &dir);
    let model = LocalModel::load(&LocalConfig::new(&path)).expect("load");
    let schema = json!({
        "type": "object",
        "properties": {
            "plan": {"type": "object", "properties": {"cav1": {"enum": ["STOP", "KEEP"]}, "cav2": {"enum": ["STOP", "KEEP"]}},
                     "required": ["cav1", "cav2"], "additionalProperties": false},
            "score": {"type": "integer", "minimum": 0, "maximum": 100},
            "why": {"type": "string", "maxLength": 20}
        },
        "required": ["plan", "score", "why"],
        "additionalProperties": false
    });
    let mut request = ChatRequest::new(Role::Consensus, vec![Message::system("s"), Message::user("u")]);
    request.response_schema = Some(schema.into());
    let a = model.chat(&request).expect("answer");
    let v: serde_json::Value = serde_json::from_str(&a.text).expect("answer parses");
    assert!(["STOP", "KEEP"].contains(&v["plan"]["cav1"].as_str().unwrap_or("")), "{}", a.text);
    let score = v["score"].as_i64().expect("integer score");
    assert!((0..=100).contains(&score));
    assert!(v["why"].as_str().map(|w| w.chars().count() <= 20).unwrap_or(false));
    assert!(a.usage.completion_tokens > 0 && a.usage.prompt_tokens > 5);
    let b = model.chat(&request).expect("again");
    assert_eq!(a.text, b.text, "greedy decoding is deterministic");
    // The second call found its whole prompt but the last token in the cache.
    let st = model.stats();
    assert_eq!(st.calls, 2);
    assert_eq!(st.reused_tokens as usize, a.usage.prompt_tokens as usize - 1);

    // The answer does not depend on what was asked before: a fresh model, and one whose cache
    // holds another conversation with the same system prompt and a longer user message, answer
    // alike.
    let other = LocalModel::load(&LocalConfig::new(&path)).expect("load");
    let mut detour = request.clone();
    detour.messages[1] = Message::user("u and then a much longer question about cav1 and cav2");
    other.chat(&detour).expect("detour");
    assert!(other.stats().reused_tokens == 0);
    let c = other.chat(&request).expect("after a detour");
    assert!(other.stats().reused_tokens > 0, "the shared prefix was reused");
    assert_eq!(c.text, a.text, "the cache changed the answer");

    // Sampling with a seed: the same seed, the same answer; still valid JSON.
    request.sampling = SamplingParams { temperature: 1.0, seed: Some(3), ..SamplingParams::default() };
    let c = model.chat(&request).expect("sampled");
    let d = model.chat(&request).expect("sampled again");
    assert_eq!(c.text, d.text);
    assert!(serde_json::from_str::<serde_json::Value>(&c.text).is_ok(), "{}", c.text);
}

#[test]
fn bad_files_get_errors_naming_the_file_and_what_was_found() {
    let dir = tempfile::tempdir().expect("tempdir");
    let missing = dir.path().join("nope.gguf");
    let e = LocalModel::load(&LocalConfig::new(&missing)).expect_err("missing");
    assert!(matches!(e, LocalError::Io { .. }) && e.to_string().contains("nope.gguf"), "{e}");

    let junk = dir.path().join("junk.gguf");
    std::fs::write(&junk, b"this is not a gguf file at all").expect("write");
    let e = LocalModel::load(&LocalConfig::new(&junk)).expect_err("junk");
    assert!(e.to_string().contains("junk.gguf") && e.to_string().contains("not a readable GGUF"), "{e}");

    // A well-formed GGUF of an architecture this build does not run.
    let other = dir.path().join("mamba.gguf");
    let arch = gguf_file::Value::String("mamba".into());
    let mut f = std::fs::File::create(&other).expect("create");
    gguf_file::write(&mut f, &[("general.architecture", &arch)], &[]).expect("write");
    drop(f);
    let e = LocalModel::load(&LocalConfig::new(&other)).expect_err("mamba");
    assert!(matches!(e, LocalError::Unsupported { .. }), "{e}");
    assert!(e.to_string().contains("mamba.gguf") && e.to_string().contains("architecture `mamba`"), "{e}");

    // A truncated model file.
    let good = tiny(Arch::Llama, &dir);
    let bytes = std::fs::read(&good).expect("read");
    let cut = dir.path().join("cut.gguf");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).expect("write");
    let e = LocalModel::load(&LocalConfig::new(&cut)).expect_err("cut");
    assert!(e.to_string().contains("cut.gguf"), "{e}");

    // An unknown template name.
    let mut c = LocalConfig::new(&good);
    c.template = Some("alpaca".into());
    let e = LocalModel::load(&c).expect_err("template");
    assert!(e.to_string().contains("alpaca"), "{e}");
}

#[test]
fn a_tokenizer_json_beside_the_file_is_used_and_a_broken_one_is_a_clear_error() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = tiny(Arch::Qwen2, &dir);
    let from_gguf = LocalModel::load(&LocalConfig::new(&path)).expect("load");
    assert_eq!(from_gguf.vocab().source, "gguf metadata");
    let text = "cav1 said \"STOP\": cav2 goes first, in order.";
    let expected = from_gguf.vocab().encode(text).expect("encode");

    // The same vocabulary as a Hugging Face tokenizer.json beside the model.
    let colmin_local::vocab::Encoder::Hf(hf) = from_gguf.vocab().tokenizer.as_ref() else {
        panic!("a byte-level BPE vocabulary is a Hugging Face tokenizer")
    };
    let json = hf.to_string(false).expect("serialise");
    std::fs::write(dir.path().join("tokenizer.json"), json).expect("write");
    let beside = LocalModel::load(&LocalConfig::new(&path)).expect("load with tokenizer.json");
    assert!(beside.vocab().source.ends_with("tokenizer.json"), "{}", beside.vocab().source);
    assert_eq!(beside.vocab().encode(text).expect("encode"), expected);
    assert_eq!(beside.vocab().token_bytes, from_gguf.vocab().token_bytes);

    // A broken one names itself.
    std::fs::write(dir.path().join("tokenizer.json"), "{\"model\": 3").expect("write");
    let e = LocalModel::load(&LocalConfig::new(&path)).expect_err("broken tokenizer.json");
    assert!(e.to_string().contains("tokenizer.json") && e.to_string().contains("not a tokenizer.json"), "{e}");
}

#[test]
fn a_call_past_its_deadline_is_not_computed_and_one_that_runs_out_stops() {
    use std::time::{Duration, Instant};
    let dir = tempfile::tempdir().expect("tempdir");
    let path = tiny(Arch::Qwen2, &dir);
    let model = LocalModel::load(&LocalConfig::new(&path)).expect("load");
    // A long answer: a string of at least 200 characters.
    let schema = json!({"type": "object", "properties": {"why": {"type": "string", "minLength": 200, "maxLength": 240}},
        "required": ["why"], "additionalProperties": false});
    let mut request = ChatRequest::new(Role::Negotiator, vec![Message::system("s"), Message::user("u")]);
    request.response_schema = Some(schema.into());
    request.sampling.max_tokens = 400;
    let free = model.chat(&request).expect("an answer without a deadline");
    // A deadline far off changes nothing.
    request.deadline = Some(Instant::now() + Duration::from_secs(3600));
    assert_eq!(model.chat(&request).expect("in time").text, free.text);
    let calls = model.stats().calls;
    // One already past: nothing is computed.
    request.deadline = Some(Instant::now());
    let e = model.chat(&request).expect_err("out of time");
    assert!(
        matches!(&e, colmin_llm::ChatError::Timeout(m) if m.contains("within the budget") && m.contains("not started")),
        "{e}"
    );
    assert_eq!(model.stats().calls, calls, "no call was computed");
    // One that passes while the answer is written: it stops there, long before the answer's end.
    let other = LocalModel::load(&LocalConfig::new(&path)).expect("load");
    request.deadline = None;
    let started = Instant::now();
    other.chat(&request).expect("warm");
    let whole = started.elapsed();
    let mut fresh = request.clone();
    fresh.messages[1] = Message::user("another question, so that little of it is cached");
    fresh.deadline = Some(Instant::now() + whole / 20);
    let e = other.chat(&fresh).expect_err("runs out");
    assert!(
        matches!(&e, colmin_llm::ChatError::Timeout(m) if m.contains("within the budget") && !m.contains("not started")),
        "{e}"
    );
    assert_eq!(other.stats().calls, 1, "the abandoned answer is not counted as a call");
}
