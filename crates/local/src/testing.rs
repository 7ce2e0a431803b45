//! Tiny random-weight GGUF files, so that the loaders, the tokenizer built from metadata, the
//! chat template and the constrained decoder are tested without downloading a model.
//!
//! The vocabulary is a real byte-level BPE one: the 256 byte tokens, a few merges, and the
//! ChatML special tokens; the weights are seeded random numbers, quantized to Q8_0. Gemma 3
//! files get a SentencePiece-style vocabulary instead (scored pieces, `<0xNN>` byte tokens,
//! user-defined newline pieces, Gemma's turn tokens) and Gemma's extra weights and metadata.

use std::path::{Path, PathBuf};

use candle_core::quantized::{gguf_file, GgmlDType, QTensor};
use candle_core::{Device, Tensor};

use crate::transformer::Arch;

/// The shape of a tiny model.
#[derive(Debug, Clone, Copy)]
pub struct TinySpec {
    pub arch: Arch,
    pub layers: usize,
    pub hidden: usize,
    pub heads: usize,
    pub kv_heads: usize,
    pub ffn: usize,
    pub seed: u64,
    /// Leave out `output.weight` (the output shares the embedding).
    pub tied: bool,
    /// Gemma 3 only: `attention.sliding_window` (0: none) and the period of its layer pattern
    /// (`attention.sliding_window_pattern`; the last layer of each period is global).
    pub window: usize,
    pub window_period: usize,
    /// Gemma 3 only: `final_logit_softcapping`.
    pub softcap: Option<f32>,
}

impl TinySpec {
    /// Two layers, 64 wide, 4 heads over 2 key/value heads.
    pub fn new(arch: Arch) -> TinySpec {
        TinySpec {
            arch,
            layers: 2,
            hidden: 64,
            heads: 4,
            kv_heads: 2,
            ffn: 128,
            seed: 7,
            tied: false,
            window: 64,
            window_period: 2,
            softcap: None,
        }
    }
}

/// GPT-2's printable stand-in for each byte (the alphabet of byte-level BPE vocabularies).
pub fn byte_char(b: u8) -> char {
    let printable = matches!(b, b'!'..=b'~' | 0xA1..=0xAC | 0xAE..=0xFF);
    if printable {
        return b as char;
    }
    let shifted = (0..=255u8)
        .filter(|&x| !matches!(x, b'!'..=b'~' | 0xA1..=0xAC | 0xAE..=0xFF))
        .position(|x| x == b)
        .unwrap_or(0);
    char::from_u32(256 + shifted as u32).unwrap_or('?')
}

fn encoded(s: &str) -> String {
    s.bytes().map(byte_char).collect()
}

/// The special tokens of the tiny vocabulary, ids 0, 1, 2.
pub const SPECIALS: [&str; 3] = ["<|endoftext|>", "<|im_start|>", "<|im_end|>"];

/// The tiny vocabulary: specials, the 256 bytes, then merges; with the merges' rules.
pub fn tiny_vocab() -> (Vec<String>, Vec<i32>, Vec<String>) {
    let mut tokens: Vec<String> = SPECIALS.iter().map(|s| s.to_string()).collect();
    let mut types = vec![3; SPECIALS.len()];
    for b in 0..=255u8 {
        tokens.push(byte_char(b).to_string());
        types.push(1);
    }
    let mut merges = Vec::new();
    for pair in [("\"", ":"), (" ", "\""), ("S", "T"), ("ST", "O"), ("STO", "P"), ("e", "r"), ("i", "n"), ("a", "n")] {
        let (a, b) = (encoded(pair.0), encoded(pair.1));
        merges.push(format!("{a} {b}"));
        tokens.push(format!("{a}{b}"));
        types.push(1);
    }
    (tokens, types, merges)
}

struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> f32 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((self.0 >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }
    fn tensor(&mut self, rows: usize, cols: usize, scale: f32) -> candle_core::Result<Tensor> {
        let v: Vec<f32> = (0..rows * cols).map(|_| self.next() * scale).collect();
        if rows == 1 {
            Tensor::from_vec(v, cols, &Device::Cpu)
        } else {
            Tensor::from_vec(v, (rows, cols), &Device::Cpu)
        }
    }
}

/// The metadata every tiny model has: its architecture, name, shape and norm epsilon.
fn shape_metadata(a: &str, name: &str, spec: &TinySpec) -> Vec<(String, gguf_file::Value)> {
    let u = gguf_file::Value::U32;
    vec![
        ("general.architecture".into(), gguf_file::Value::String(a.to_string())),
        ("general.name".into(), gguf_file::Value::String(name.to_string())),
        (format!("{a}.block_count"), u(spec.layers as u32)),
        (format!("{a}.context_length"), u(2048)),
        (format!("{a}.embedding_length"), u(spec.hidden as u32)),
        (format!("{a}.feed_forward_length"), u(spec.ffn as u32)),
        (format!("{a}.attention.head_count"), u(spec.heads as u32)),
        (format!("{a}.attention.head_count_kv"), u(spec.kv_heads as u32)),
        (format!("{a}.attention.layer_norm_rms_epsilon"), gguf_file::Value::F32(1e-6)),
    ]
}

fn write_gguf(
    path: &Path,
    md: &[(String, gguf_file::Value)],
    tensors: &[(String, QTensor)],
) -> candle_core::Result<()> {
    let md_refs: Vec<(&str, &gguf_file::Value)> = md.iter().map(|(k, v)| (k.as_str(), v)).collect();
    let t_refs: Vec<(&str, &QTensor)> = tensors.iter().map(|(k, v)| (k.as_str(), v)).collect();
    let mut file = std::fs::File::create(path)?;
    gguf_file::write(&mut file, &md_refs, &t_refs)
}

/// Writes a tiny model of `spec` to `path`.
pub fn write_tiny_gguf(path: &Path, spec: TinySpec) -> candle_core::Result<()> {
    if spec.arch == Arch::Gemma3 {
        return write_tiny_gemma3(path, spec);
    }
    let (tokens, types, merges) = tiny_vocab();
    let vocab = tokens.len();
    let a = spec.arch.as_str();
    let head_dim = spec.hidden / spec.heads;
    let s = |x: &str| gguf_file::Value::String(x.to_string());
    let u = gguf_file::Value::U32;
    let f = gguf_file::Value::F32;
    let mut md = shape_metadata(a, "tiny random test model", &spec);
    md.extend([
        // f32 (candle-transformers' qwen3 loader reads this; the oracle tests compare with it).
        ("general.dtype".into(), u(0)),
        (format!("{a}.rope.freq_base"), f(10_000.0)),
        (format!("{a}.rope.dimension_count"), u(head_dim as u32)),
        ("tokenizer.ggml.model".into(), s("gpt2")),
        ("tokenizer.ggml.pre".into(), s(if spec.arch == Arch::Llama { "smollm" } else { "qwen2" })),
        ("tokenizer.ggml.tokens".into(), gguf_file::Value::Array(tokens.iter().map(|t| s(t)).collect())),
        ("tokenizer.ggml.token_type".into(), gguf_file::Value::Array(types.into_iter().map(gguf_file::Value::I32).collect())),
        ("tokenizer.ggml.merges".into(), gguf_file::Value::Array(merges.iter().map(|m| s(m)).collect())),
        ("tokenizer.ggml.eos_token_id".into(), u(2)),
        ("tokenizer.ggml.bos_token_id".into(), u(1)),
        (
            "tokenizer.chat_template".into(),
            s("{% for message in messages %}{{'<|im_start|>' + message['role'] + '\n' + message['content'] + '<|im_end|>' + '\n'}}{% endfor %}"),
        ),
    ]);
    if spec.arch == Arch::Qwen3 {
        md.push((format!("{a}.attention.key_length"), u(head_dim as u32)));
    }
    let mut rng = Lcg(spec.seed);
    let q8 = |t: &Tensor| QTensor::quantize(t, GgmlDType::Q8_0);
    let f32t = |t: &Tensor| QTensor::quantize(t, GgmlDType::F32);
    let mut tensors: Vec<(String, QTensor)> = Vec::new();
    tensors.push(("token_embd.weight".into(), q8(&rng.tensor(vocab, spec.hidden, 0.5)?)?));
    if !spec.tied {
        tensors.push(("output.weight".into(), q8(&rng.tensor(vocab, spec.hidden, 0.5)?)?));
    }
    let ones = |n: usize| Tensor::ones(n, candle_core::DType::F32, &Device::Cpu);
    tensors.push(("output_norm.weight".into(), f32t(&ones(spec.hidden)?)?));
    let kv = spec.kv_heads * head_dim;
    for i in 0..spec.layers {
        let p = format!("blk.{i}");
        let sc = 0.3;
        tensors.push((format!("{p}.attn_norm.weight"), f32t(&ones(spec.hidden)?)?));
        tensors.push((format!("{p}.attn_q.weight"), q8(&rng.tensor(spec.hidden, spec.hidden, sc)?)?));
        tensors.push((format!("{p}.attn_k.weight"), q8(&rng.tensor(kv, spec.hidden, sc)?)?));
        tensors.push((format!("{p}.attn_v.weight"), q8(&rng.tensor(kv, spec.hidden, sc)?)?));
        if spec.arch == Arch::Qwen2 {
            tensors.push((format!("{p}.attn_q.bias"), f32t(&rng.tensor(1, spec.hidden, 0.1)?)?));
            tensors.push((format!("{p}.attn_k.bias"), f32t(&rng.tensor(1, kv, 0.1)?)?));
            tensors.push((format!("{p}.attn_v.bias"), f32t(&rng.tensor(1, kv, 0.1)?)?));
        }
        if spec.arch == Arch::Qwen3 {
            tensors.push((format!("{p}.attn_q_norm.weight"), f32t(&ones(head_dim)?)?));
            tensors.push((format!("{p}.attn_k_norm.weight"), f32t(&ones(head_dim)?)?));
        }
        tensors.push((format!("{p}.attn_output.weight"), q8(&rng.tensor(spec.hidden, spec.hidden, sc)?)?));
        tensors.push((format!("{p}.ffn_norm.weight"), f32t(&ones(spec.hidden)?)?));
        tensors.push((format!("{p}.ffn_gate.weight"), q8(&rng.tensor(spec.ffn, spec.hidden, sc)?)?));
        tensors.push((format!("{p}.ffn_up.weight"), q8(&rng.tensor(spec.ffn, spec.hidden, sc)?)?));
        tensors.push((format!("{p}.ffn_down.weight"), q8(&rng.tensor(spec.hidden, spec.ffn, sc)?)?));
    }
    write_gguf(path, &md, &tensors)
}

/// The real test model, SmolLM2-135M-Instruct (Q4_1), where `scripts/fetch-smollm2.sh` puts it
/// (`$COLMIN_MODELS`, else `~/.cache/colmin/models`), or the file `$COLMIN_TEST_GGUF` names.
/// `None`, after printing `SKIPPED` and why, when the file is not there: tests that need it
/// return early then.
pub fn test_model() -> Option<PathBuf> {
    let path = match std::env::var_os("COLMIN_TEST_GGUF") {
        Some(p) => PathBuf::from(p),
        None => std::env::var_os("COLMIN_MODELS")
            .map(PathBuf::from)
            .unwrap_or_else(|| PathBuf::from(std::env::var_os("HOME").unwrap_or_default()).join(".cache/colmin/models"))
            .join("SmolLM2-135M-Instruct.Q4_1.gguf"),
    };
    if path.is_file() {
        Some(path)
    } else {
        eprintln!(
            "SKIPPED: no test model at {} (run scripts/fetch-smollm2.sh, or set COLMIN_TEST_GGUF)",
            path.display()
        );
        None
    }
}

/// The special tokens of the tiny Gemma vocabulary, ids 0 to 5 (llama.cpp token types 3 and 2).
pub const GEMMA_SPECIALS: [&str; 6] = ["<pad>", "<eos>", "<bos>", "<unk>", "<start_of_turn>", "<end_of_turn>"];

/// The tiny SentencePiece-style vocabulary: the specials, the user-defined pieces `\n` and
/// `\n\n`, the 256 `<0xNN>` byte tokens, `▁`, the printable ASCII characters, then a few merged
/// pieces with rising scores; with each token's score and type.
pub fn tiny_spm_vocab() -> (Vec<String>, Vec<f32>, Vec<i32>) {
    let mut tokens: Vec<String> = GEMMA_SPECIALS.iter().map(|s| s.to_string()).collect();
    let mut types = vec![3, 3, 3, 2, 3, 3];
    for piece in ["\n", "\n\n"] {
        tokens.push(piece.into());
        types.push(4);
    }
    for b in 0..=255u8 {
        tokens.push(format!("<0x{b:02X}>"));
        types.push(6);
    }
    tokens.push("\u{2581}".into());
    types.push(1);
    for c in '!'..='~' {
        tokens.push(c.to_string());
        types.push(1);
    }
    let mut scores = vec![0.0; tokens.len()];
    for (i, piece) in
        ["ST", "OP", "STOP", "\u{2581}S", "av", "cav", "er", "in", "\u{2581}c", "\u{2581}cav"].iter().enumerate()
    {
        tokens.push(piece.to_string());
        types.push(1);
        scores.push(-(i as f32));
    }
    (tokens, scores, types)
}

/// Writes a tiny Gemma 3 model of `spec` to `path`: random norms (so that each of the four per
/// layer matters), q/k norms, the sliding-window metadata of `spec`.
fn write_tiny_gemma3(path: &Path, spec: TinySpec) -> candle_core::Result<()> {
    let (tokens, scores, types) = tiny_spm_vocab();
    let vocab = tokens.len();
    let head_dim = spec.hidden / spec.heads;
    let s = |x: &str| gguf_file::Value::String(x.to_string());
    let u = gguf_file::Value::U32;
    let f = gguf_file::Value::F32;
    let a = "gemma3";
    let mut md = shape_metadata(a, "tiny random gemma3 test model", &spec);
    md.extend([
        (format!("{a}.attention.key_length"), u(head_dim as u32)),
        (format!("{a}.attention.value_length"), u(head_dim as u32)),
        (format!("{a}.attention.sliding_window"), u(spec.window as u32)),
        (format!("{a}.attention.sliding_window_pattern"), u(spec.window_period as u32)),
        // candle-transformers' name of the same period (its model is the tests' oracle).
        (format!("{a}.attention.sliding_window_type"), u(spec.window_period as u32)),
        (format!("{a}.rope.freq_base"), f(1_000_000.0)),
        (format!("{a}.rope.freq_base_swa"), f(10_000.0)),
        ("tokenizer.ggml.model".into(), s("llama")),
        ("tokenizer.ggml.tokens".into(), gguf_file::Value::Array(tokens.iter().map(|t| s(t)).collect())),
        ("tokenizer.ggml.scores".into(), gguf_file::Value::Array(scores.into_iter().map(f).collect())),
        (
            "tokenizer.ggml.token_type".into(),
            gguf_file::Value::Array(types.into_iter().map(gguf_file::Value::I32).collect()),
        ),
        ("tokenizer.ggml.bos_token_id".into(), u(2)),
        ("tokenizer.ggml.eos_token_id".into(), u(1)),
        ("tokenizer.ggml.unknown_token_id".into(), u(3)),
        ("tokenizer.ggml.add_space_prefix".into(), gguf_file::Value::Bool(false)),
    ]);
    if let Some(cap) = spec.softcap {
        md.push((format!("{a}.final_logit_softcapping"), f(cap)));
    }
    let mut rng = Lcg(spec.seed);
    let q8 = |t: &Tensor| QTensor::quantize(t, GgmlDType::Q8_0);
    let f32t = |t: &Tensor| QTensor::quantize(t, GgmlDType::F32);
    let norm = |rng: &mut Lcg, n: usize| -> candle_core::Result<QTensor> { f32t(&(rng.tensor(1, n, 0.3)? + 1.0)?) };
    let mut tensors: Vec<(String, QTensor)> = Vec::new();
    tensors.push(("token_embd.weight".into(), q8(&rng.tensor(vocab, spec.hidden, 0.5)?)?));
    if !spec.tied {
        tensors.push(("output.weight".into(), q8(&rng.tensor(vocab, spec.hidden, 0.5)?)?));
    }
    tensors.push(("output_norm.weight".into(), norm(&mut rng, spec.hidden)?));
    let (q, kv) = (spec.heads * head_dim, spec.kv_heads * head_dim);
    for i in 0..spec.layers {
        let p = format!("blk.{i}");
        let sc = 0.3;
        tensors.push((format!("{p}.attn_norm.weight"), norm(&mut rng, spec.hidden)?));
        tensors.push((format!("{p}.attn_q.weight"), q8(&rng.tensor(q, spec.hidden, sc)?)?));
        tensors.push((format!("{p}.attn_k.weight"), q8(&rng.tensor(kv, spec.hidden, sc)?)?));
        tensors.push((format!("{p}.attn_v.weight"), q8(&rng.tensor(kv, spec.hidden, sc)?)?));
        tensors.push((format!("{p}.attn_q_norm.weight"), norm(&mut rng, head_dim)?));
        tensors.push((format!("{p}.attn_k_norm.weight"), norm(&mut rng, head_dim)?));
        tensors.push((format!("{p}.attn_output.weight"), q8(&rng.tensor(spec.hidden, q, sc)?)?));
        tensors.push((format!("{p}.post_attention_norm.weight"), norm(&mut rng, spec.hidden)?));
        tensors.push((format!("{p}.ffn_norm.weight"), norm(&mut rng, spec.hidden)?));
        tensors.push((format!("{p}.ffn_gate.weight"), q8(&rng.tensor(spec.ffn, spec.hidden, sc)?)?));
        tensors.push((format!("{p}.ffn_up.weight"), q8(&rng.tensor(spec.ffn, spec.hidden, sc)?)?));
        tensors.push((format!("{p}.ffn_down.weight"), q8(&rng.tensor(spec.hidden, spec.ffn, sc)?)?));
        tensors.push((format!("{p}.post_ffw_norm.weight"), norm(&mut rng, spec.hidden)?));
    }
    write_gguf(path, &md, &tensors)
}

/// Gemma 3 270M (Q4_K_M), where `scripts/fetch-gemma3.sh` puts it, or the file
/// `$COLMIN_TEST_GEMMA3` names; `None`, after printing `SKIPPED` and why, when it is not there.
pub fn gemma3_model() -> Option<PathBuf> {
    let path = match std::env::var_os("COLMIN_TEST_GEMMA3") {
        Some(p) => PathBuf::from(p),
        None => std::env::var_os("COLMIN_MODELS")
            .map(PathBuf::from)
            .unwrap_or_else(|| PathBuf::from(std::env::var_os("HOME").unwrap_or_default()).join(".cache/colmin/models"))
            .join("gemma-3-270m-q4_k_m.gguf"),
    };
    if path.is_file() {
        Some(path)
    } else {
        eprintln!("SKIPPED: no Gemma 3 model at {} (run scripts/fetch-gemma3.sh)", path.display());
        None
    }
}
