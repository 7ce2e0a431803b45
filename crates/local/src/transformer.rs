//! The decoder-only transformers of the llama, qwen2, qwen3 and gemma3 families, run from the
//! quantized tensors of a GGUF file with candle's CPU kernels.
//!
//! Written here rather than taken from `candle-transformers` for one reason: the KV cache. The
//! library's models keep their cache private and only ever append to it, so a prompt that
//! shares its first 900 tokens with the previous one must be read again from the start. Here a
//! [`Session`] owns its cache and can be cut back to any length ([`Session::truncate`]), which
//! is what reusing the shared prefix of successive negotiation prompts needs. The arithmetic is
//! the same as the library's (its models are the oracle of this module's tests).
//!
//! Gemma 3 follows llama.cpp's graph (`src/models/gemma3.cpp`), every number from the GGUF: the
//! embedding scaled by sqrt(d_model); RMS norms before and after attention and the
//! feed-forward (the files carry Gemma's `1 + weight` already added by the converter, so they
//! are plain RMS norms here as there); RMS norms of q and k per head; a GeGLU feed-forward
//! (tanh-approximated GELU); grouped-query attention with q scaled by 1/sqrt(key_length);
//! sliding-window ("local") layers, five of every six unless the file says otherwise, that see
//! only the last `attention.sliding_window` positions and rotate with their own base
//! (`rope.freq_base_swa`, 10 000 where the file has none, as llama.cpp); and a final logit
//! soft-cap when the file has one.

use std::io::{Read, Seek};

use candle_core::quantized::{gguf_file, GgmlDType, QMatMul, QTensor};
use candle_core::{DType, Device, Module, Tensor};

use crate::LocalError;

/// The architectures this module runs (`general.architecture` in the GGUF).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arch {
    /// Llama 2/3, SmolLM, Mistral-style files (interleaved rotary embedding, no biases).
    Llama,
    /// Qwen2 and Qwen2.5 (NeoX rotary embedding, biases on q, k, v).
    Qwen2,
    /// Qwen3 (NeoX rotary embedding, RMS norm of q and k per head).
    Qwen3,
    /// Gemma 3 (NeoX rotary embedding, q/k norms, post-norms, GeGLU, sliding-window layers).
    Gemma3,
}

impl Arch {
    /// The architecture named `name`, if this module runs it.
    pub fn from_name(name: &str) -> Option<Arch> {
        match name {
            "llama" => Some(Arch::Llama),
            "qwen2" => Some(Arch::Qwen2),
            "qwen3" => Some(Arch::Qwen3),
            "gemma3" => Some(Arch::Gemma3),
            _ => None,
        }
    }
    /// The GGUF name (`llama`, `qwen2`, `qwen3`, `gemma3`).
    pub fn as_str(self) -> &'static str {
        match self {
            Arch::Llama => "llama",
            Arch::Qwen2 => "qwen2",
            Arch::Qwen3 => "qwen3",
            Arch::Gemma3 => "gemma3",
        }
    }
}

/// The hyper-parameters read from a GGUF's metadata.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    pub arch: Arch,
    pub n_layer: usize,
    pub n_head: usize,
    pub n_kv_head: usize,
    pub head_dim: usize,
    pub hidden: usize,
    pub rms_eps: f64,
    pub rope_base: f32,
    /// The most positions the model was trained for (and the cache may hold).
    pub context: usize,
    /// What only some families have (all off for llama, qwen2 and qwen3).
    pub extra: Extra,
}

/// The feed-forward's gate activation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Activation {
    /// SwiGLU: `silu(gate) * up` (llama, qwen).
    #[default]
    Silu,
    /// GeGLU: `gelu_tanh(gate) * up` (Gemma).
    GeluTanh,
}

/// The settings beyond the llama layout, read from the GGUF (Gemma 3's).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Extra {
    /// Factor of the embedding rows (Gemma: sqrt(d_model)).
    pub embed_scale: Option<f64>,
    /// Factor of q·k (`None`: 1/sqrt(head_dim), divided rather than multiplied).
    pub attn_scale: Option<f64>,
    /// RMS norms after attention and after the feed-forward, before each residual sum.
    pub post_norms: bool,
    pub activation: Activation,
    /// One flag per layer: it sees only the last `sliding_window` positions (empty: none does).
    pub sliding: Vec<bool>,
    pub sliding_window: usize,
    /// Rotary base of the sliding layers.
    pub rope_base_local: f32,
    /// Linear rotary scaling of the global layers (positions divided by it; 1: none).
    pub rope_scale: f32,
    /// `cap * tanh(logit / cap)` on the output logits.
    pub final_softcap: Option<f32>,
}

fn md<'a>(ct: &'a gguf_file::Content, key: &str) -> Result<&'a gguf_file::Value, String> {
    ct.metadata.get(key).ok_or_else(|| format!("metadata key `{key}` is missing"))
}

fn md_usize(ct: &gguf_file::Content, key: &str) -> Result<usize, String> {
    md(ct, key)?.to_u64().map(|v| v as usize).map_err(|e| format!("metadata key `{key}`: {e}"))
}

fn md_f32(ct: &gguf_file::Content, key: &str) -> Result<f32, String> {
    let v = md(ct, key)?;
    v.to_f32().or_else(|_| v.to_f64().map(|x| x as f32)).map_err(|e| format!("metadata key `{key}`: {e}"))
}

impl Config {
    /// Reads the hyper-parameters of `arch` from `ct`, checking that they are consistent.
    pub fn from_gguf(ct: &gguf_file::Content, arch: Arch) -> Result<Config, String> {
        let a = arch.as_str();
        let n_head = md_usize(ct, &format!("{a}.attention.head_count"))?;
        let n_kv_head = md_usize(ct, &format!("{a}.attention.head_count_kv")).unwrap_or(n_head);
        let hidden = md_usize(ct, &format!("{a}.embedding_length"))?;
        let n_layer = md_usize(ct, &format!("{a}.block_count"))?;
        let context = md_usize(ct, &format!("{a}.context_length")).unwrap_or(4096).clamp(16, 1 << 17);
        let rms_eps = md_f32(ct, &format!("{a}.attention.layer_norm_rms_epsilon"))? as f64;
        let rope_base = md_f32(ct, &format!("{a}.rope.freq_base")).unwrap_or(10_000.0);
        if n_head == 0 || n_kv_head == 0 || hidden == 0 || n_layer == 0 {
            return Err(format!("zero in head_count {n_head}, head_count_kv {n_kv_head}, embedding_length {hidden} or block_count {n_layer}"));
        }
        let head_dim = md_usize(ct, &format!("{a}.attention.key_length")).unwrap_or(hidden / n_head);
        if head_dim == 0 || !head_dim.is_multiple_of(2) || !n_head.is_multiple_of(n_kv_head) {
            return Err(format!(
                "unsupported attention shape: head_dim {head_dim}, {n_head} heads, {n_kv_head} key/value heads"
            ));
        }
        if let Ok(rope_dim) = md_usize(ct, &format!("{a}.rope.dimension_count")) {
            if rope_dim != head_dim {
                return Err(format!("partial rotary embedding ({rope_dim} of {head_dim} dimensions) is not supported"));
            }
        }
        let extra = match arch {
            Arch::Gemma3 => gemma3_extra(ct, n_layer, n_head, head_dim, hidden)?,
            _ => Extra { rope_scale: 1.0, ..Extra::default() },
        };
        Ok(Config { arch, n_layer, n_head, n_kv_head, head_dim, hidden, rms_eps, rope_base, context, extra })
    }

    /// Whether layer `i` attends to a sliding window only.
    pub fn is_sliding(&self, i: usize) -> bool {
        self.extra.sliding_window > 0 && self.extra.sliding.get(i).copied().unwrap_or(false)
    }
}

/// Layers of a period of `period` that slide: all but the last of each period (llama.cpp's
/// `set_swa_pattern`; 0: none).
fn sliding_pattern(n_layer: usize, period: usize) -> Vec<bool> {
    (0..n_layer).map(|i| period > 0 && i % period < period - 1).collect()
}

/// Gemma 3's settings. Defaults where a file has no key are llama.cpp's: a window pattern of 6,
/// a local rotary base of 10 000, and the attention scale of the 27B model (62 layers) from
/// d_model / heads (Google's `query_pre_attn_scalar`), else from key_length.
fn gemma3_extra(
    ct: &gguf_file::Content,
    n_layer: usize,
    n_head: usize,
    head_dim: usize,
    hidden: usize,
) -> Result<Extra, String> {
    let a = "gemma3";
    if let Ok(v) = md_usize(ct, &format!("{a}.attention.value_length")) {
        if v != head_dim {
            return Err(format!("value_length {v} differs from key_length {head_dim}"));
        }
    }
    let sliding_window = md_usize(ct, &format!("{a}.attention.sliding_window")).unwrap_or(0);
    let pattern_key = format!("{a}.attention.sliding_window_pattern");
    let sliding = match ct.metadata.get(&pattern_key) {
        Some(gguf_file::Value::Array(flags)) => {
            let flags: Vec<bool> = flags.iter().map(|f| f.to_bool().unwrap_or(false)).collect();
            if flags.len() != n_layer {
                return Err(format!("metadata key `{pattern_key}` has {} flags for {n_layer} layers", flags.len()));
            }
            flags
        }
        Some(_) => sliding_pattern(n_layer, md_usize(ct, &pattern_key)?),
        None => sliding_pattern(n_layer, 6),
    };
    let rope_scale = match ct.metadata.get(&format!("{a}.rope.scaling.type")).and_then(|v| v.to_string().ok()) {
        Some(t) if t == "linear" => md_f32(ct, &format!("{a}.rope.scaling.factor")).unwrap_or(1.0),
        Some(t) if t != "none" => return Err(format!("rotary scaling `{t}` is not supported")),
        _ => 1.0,
    };
    if !(rope_scale.is_finite() && rope_scale > 0.0) {
        return Err(format!("rotary scaling factor {rope_scale} is not positive"));
    }
    let attn_scale = match md_f32(ct, &format!("{a}.attention.scale")) {
        Ok(s) => s as f64,
        Err(_) if n_layer == 62 => 1.0 / ((hidden / n_head) as f64).sqrt(),
        Err(_) => 1.0 / (head_dim as f64).sqrt(),
    };
    let final_softcap = md_f32(ct, &format!("{a}.final_logit_softcapping")).ok().filter(|&c| c > 0.0);
    Ok(Extra {
        embed_scale: Some((hidden as f64).sqrt()),
        attn_scale: Some(attn_scale),
        post_norms: true,
        activation: Activation::GeluTanh,
        sliding,
        sliding_window,
        rope_base_local: md_f32(ct, &format!("{a}.rope.freq_base_swa")).unwrap_or(10_000.0),
        rope_scale,
        final_softcap,
    })
}

/// A weight matrix: quantized, and optionally also dense for reading prompts.
///
/// candle multiplies quantized matrices one dot product at a time (14 GFLOP/s for Q8_0 on two
/// cores, measured by `examples/mm.rs`), while its f32 GEMM reaches 82 GFLOP/s; one token at a
/// time (decoding) is bound by memory instead, where the quantized copy is 4 times smaller. So
/// a model small enough keeps both and reads prompts with the dense copy.
struct Linear {
    q: QMatMul,
    /// `(in, out)`: the transposed f32 weights.
    dense_t: Option<Tensor>,
}

/// Tokens of a pass from which the dense copy is used (measured on SmolLM2-135M, two cores, by
/// `examples/speed.rs`: quantized passes cost about 14 ms plus 22 ms a token, dense ones about
/// 100 ms plus 6 ms a token).
const DENSE_FROM_TOKENS: usize = 6;

/// Which weights a pass multiplies with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pass {
    /// Prompt tokens: always the dense copy when there is one, so that a token's keys and
    /// values are the same whether its prompt was read whole or resumed from a cached prefix
    /// (the two kinds of weights give slightly different numbers, enough to change a greedy
    /// answer).
    Prompt,
    /// Answer tokens: the quantized weights for a few tokens, the dense copy from
    /// [`DENSE_FROM_TOKENS`].
    Answer,
}

impl Linear {
    fn forward(&self, x: &Tensor, pass: Pass) -> candle_core::Result<Tensor> {
        let tokens = x.dims().get(1).copied().unwrap_or(1);
        match &self.dense_t {
            Some(w) if pass == Pass::Prompt || tokens >= DENSE_FROM_TOKENS => x.broadcast_matmul(w),
            _ => self.q.forward(x),
        }
    }
}

struct Layer {
    attn_norm: Tensor,
    wq: Linear,
    wk: Linear,
    wv: Linear,
    bq: Option<Tensor>,
    bk: Option<Tensor>,
    bv: Option<Tensor>,
    q_norm: Option<Tensor>,
    k_norm: Option<Tensor>,
    wo: Linear,
    /// Gemma's norms of the attention's and the feed-forward's outputs.
    post_attn_norm: Option<Tensor>,
    ffn_norm: Tensor,
    gate: Linear,
    up: Linear,
    down: Linear,
    post_ffn_norm: Option<Tensor>,
    sliding: bool,
}

/// The rotary tables of one kind of layer: `(positions, head_dim / 2)` cosines and sines.
struct Rope {
    cos: Tensor,
    sin: Tensor,
}

impl Rope {
    fn new(head_dim: usize, base: f32, scale: f32, positions: usize) -> candle_core::Result<Rope> {
        let (cos, sin) = rope_tables(head_dim, base, scale, positions)?;
        Ok(Rope { cos, sin })
    }

    /// The rows of positions `past..past + seq`.
    fn at(&self, past: usize, seq: usize) -> candle_core::Result<(Tensor, Tensor)> {
        Ok((self.cos.narrow(0, past, seq)?, self.sin.narrow(0, past, seq)?))
    }
}

/// What every layer of one pass shares: its positions, masks and rotary rows.
struct PassInputs {
    past: usize,
    seq: usize,
    /// Causal mask (`None` for a single token).
    mask: Option<Tensor>,
    /// Causal and sliding-window mask of the local layers (`None` when nothing is hidden).
    local_mask: Option<Tensor>,
    rope: (Tensor, Tensor),
    local_rope: Option<(Tensor, Tensor)>,
}

/// A loaded model: weights only (the cache lives in each [`Session`]), shared between threads.
pub struct Transformer {
    pub config: Config,
    embed: candle_nn::Embedding,
    layers: Vec<Layer>,
    norm: Tensor,
    output: QMatMul,
    rope: Rope,
    /// The sliding layers' tables, where their base differs.
    local_rope: Option<Rope>,
    vocab: usize,
}

/// One conversation's state: the tokens read so far and their keys and values in every layer.
#[derive(Clone, Default)]
pub struct Session {
    pub tokens: Vec<u32>,
    kv: Vec<Option<(Tensor, Tensor)>>,
}

impl Session {
    /// Forgets everything after the first `len` tokens (their keys and values are dropped; the
    /// prefix's are kept).
    pub fn truncate(&mut self, len: usize) -> candle_core::Result<()> {
        if len >= self.tokens.len() {
            return Ok(());
        }
        if len == 0 {
            self.kv.clear();
        } else {
            for (k, v) in self.kv.iter_mut().flatten() {
                *k = k.narrow(2, 0, len)?;
                *v = v.narrow(2, 0, len)?;
            }
        }
        self.tokens.truncate(len);
        Ok(())
    }
}

fn tensor<R: Read + Seek>(ct: &gguf_file::Content, r: &mut R, name: &str) -> Result<QTensor, String> {
    ct.tensor(r, name, &Device::Cpu).map_err(|e| format!("tensor `{name}`: {e}"))
}

fn optional<R: Read + Seek>(ct: &gguf_file::Content, r: &mut R, name: &str) -> Result<Option<Tensor>, String> {
    if !ct.tensor_infos.contains_key(name) {
        return Ok(None);
    }
    let t = tensor(ct, r, name)?;
    t.dequantize(&Device::Cpu).map(Some).map_err(|e| format!("tensor `{name}`: {e}"))
}

fn dense<R: Read + Seek>(ct: &gguf_file::Content, r: &mut R, name: &str) -> Result<Tensor, String> {
    tensor(ct, r, name)?.dequantize(&Device::Cpu).map_err(|e| format!("tensor `{name}`: {e}"))
}

fn matmul<R: Read + Seek>(ct: &gguf_file::Content, r: &mut R, name: &str) -> Result<QMatMul, String> {
    let t = fast_kind(tensor(ct, r, name)?).map_err(|e| format!("tensor `{name}`: {e}"))?;
    QMatMul::from_qtensor(t).map_err(|e| format!("tensor `{name}`: {e}"))
}

fn linear<R: Read + Seek>(ct: &gguf_file::Content, r: &mut R, name: &str, dense: bool) -> Result<Linear, String> {
    let t = fast_kind(tensor(ct, r, name)?).map_err(|e| format!("tensor `{name}`: {e}"))?;
    let dense_t = if dense {
        // Contiguous `(in, out)`: measured twice as fast as a transposed view for a few tokens.
        Some(
            t.dequantize(&Device::Cpu)
                .and_then(|w| w.t()?.contiguous())
                .map_err(|e| format!("tensor `{name}`: {e}"))?,
        )
    } else {
        None
    };
    let q = QMatMul::from_qtensor(t).map_err(|e| format!("tensor `{name}`: {e}"))?;
    Ok(Linear { q, dense_t })
}

/// Elements of the per-layer weight matrices (what a dense copy would hold).
fn layer_weight_elements(ct: &gguf_file::Content) -> usize {
    ct.tensor_infos
        .iter()
        .filter(|(name, _)| name.starts_with("blk.") && name.ends_with(".weight") && !name.contains("norm"))
        .map(|(_, info)| info.shape.elem_count())
        .sum()
}

/// The quantizations candle multiplies with SIMD kernels on x86 and ARM.
fn has_simd_kernel(dtype: GgmlDType) -> bool {
    use GgmlDType::*;
    matches!(dtype, Q4_0 | Q8_0 | Q2K | Q3K | Q4K | Q5K | Q6K | Q8K | F32 | F16 | BF16)
}

/// `t` in a quantization with a SIMD kernel: the others (Q4_1, Q5_0, Q5_1, Q8_1), which candle
/// multiplies with scalar code (measured: SmolLM2-135M Q4_1 read 16 tokens a second on two
/// cores), are converted to Q8_0 once at load time, which keeps their values to within Q8_0's
/// rounding (8 bits per weight per block of 32) at 1.06 bytes a weight.
fn fast_kind(t: QTensor) -> candle_core::Result<QTensor> {
    let cols = t.shape().dims().last().copied().unwrap_or(0);
    if has_simd_kernel(t.dtype()) || cols % 32 != 0 {
        return Ok(t);
    }
    QTensor::quantize(&t.dequantize(&Device::Cpu)?, GgmlDType::Q8_0)
}

/// Rotary tables: `(positions, head_dim / 2)` cosines and sines, positions divided by `scale`.
fn rope_tables(head_dim: usize, base: f32, scale: f32, positions: usize) -> candle_core::Result<(Tensor, Tensor)> {
    let half = head_dim / 2;
    let inv: Vec<f32> = (0..half).map(|i| 1.0 / base.powf(2.0 * i as f32 / head_dim as f32) / scale).collect();
    let inv = Tensor::from_vec(inv, (1, half), &Device::Cpu)?;
    let pos = Tensor::arange(0u32, positions as u32, &Device::Cpu)?.to_dtype(DType::F32)?.reshape((positions, 1))?;
    let freqs = pos.matmul(&inv)?;
    Ok((freqs.cos()?, freqs.sin()?))
}

/// Causal mask for `seq` new tokens after `past` cached ones: 1 where a query may not look.
/// `window`: also hide the keys `window` or more positions behind the query (llama.cpp's
/// standard sliding window: a query sees itself and the `window - 1` positions before it).
fn causal_mask(seq: usize, past: usize, window: Option<usize>) -> candle_core::Result<Tensor> {
    let kv = past + seq;
    let hidden = |i: usize, j: usize| j > past + i || window.is_some_and(|w| past + i - j >= w);
    let mask: Vec<u8> = (0..seq).flat_map(|i| (0..kv).map(move |j| u8::from(hidden(i, j)))).collect();
    Tensor::from_slice(&mask, (seq, kv), &Device::Cpu)
}

fn repeat_kv(x: Tensor, n_rep: usize) -> candle_core::Result<Tensor> {
    if n_rep == 1 {
        return Ok(x);
    }
    let (b, h, t, d) = x.dims4()?;
    Tensor::cat(&vec![&x; n_rep], 2)?.reshape((b, h * n_rep, t, d))
}

/// The weights of layer `i`.
fn load_layer<R: Read + Seek>(
    ct: &gguf_file::Content,
    r: &mut R,
    config: &Config,
    i: usize,
    keep_dense: bool,
) -> Result<Layer, String> {
    let p = format!("blk.{i}");
    let post = |r: &mut R, name: &str| -> Result<Option<Tensor>, String> {
        if config.extra.post_norms {
            dense(ct, r, &format!("{p}.{name}.weight")).map(Some)
        } else {
            Ok(None)
        }
    };
    Ok(Layer {
        attn_norm: dense(ct, r, &format!("{p}.attn_norm.weight"))?,
        wq: linear(ct, r, &format!("{p}.attn_q.weight"), keep_dense)?,
        wk: linear(ct, r, &format!("{p}.attn_k.weight"), keep_dense)?,
        wv: linear(ct, r, &format!("{p}.attn_v.weight"), keep_dense)?,
        bq: optional(ct, r, &format!("{p}.attn_q.bias"))?,
        bk: optional(ct, r, &format!("{p}.attn_k.bias"))?,
        bv: optional(ct, r, &format!("{p}.attn_v.bias"))?,
        q_norm: optional(ct, r, &format!("{p}.attn_q_norm.weight"))?,
        k_norm: optional(ct, r, &format!("{p}.attn_k_norm.weight"))?,
        wo: linear(ct, r, &format!("{p}.attn_output.weight"), keep_dense)?,
        post_attn_norm: post(r, "post_attention_norm")?,
        ffn_norm: dense(ct, r, &format!("{p}.ffn_norm.weight"))?,
        gate: linear(ct, r, &format!("{p}.ffn_gate.weight"), keep_dense)?,
        up: linear(ct, r, &format!("{p}.ffn_up.weight"), keep_dense)?,
        down: linear(ct, r, &format!("{p}.ffn_down.weight"), keep_dense)?,
        post_ffn_norm: post(r, "post_ffw_norm")?,
        sliding: config.is_sliding(i),
    })
}

impl Transformer {
    /// Loads the weights of `config.arch` from an opened GGUF.
    /// `dense_budget`: the most bytes a dense f32 copy of the layers' weights may take (for fast
    /// prompt reading); a bigger model keeps only its quantized weights.
    pub fn load<R: Read + Seek>(
        ct: &gguf_file::Content,
        r: &mut R,
        config: Config,
        dense_budget: usize,
    ) -> Result<Transformer, String> {
        let keep_dense = layer_weight_elements(ct).saturating_mul(4) <= dense_budget;
        let embed_q = tensor(ct, r, "token_embd.weight")?;
        let dims = embed_q.shape().dims().to_vec();
        let [vocab, hidden] = dims[..] else {
            return Err(format!("tensor `token_embd.weight` has shape {dims:?}, expected [vocab, hidden]"));
        };
        if hidden != config.hidden {
            return Err(format!(
                "tensor `token_embd.weight` is {hidden} wide but embedding_length is {}",
                config.hidden
            ));
        }
        let embed = embed_q.dequantize(&Device::Cpu).map_err(|e| format!("tensor `token_embd.weight`: {e}"))?;
        let output = if ct.tensor_infos.contains_key("output.weight") {
            matmul(ct, r, "output.weight")?
        } else {
            let t = fast_kind(embed_q).map_err(|e| format!("tied output: {e}"))?;
            QMatMul::from_qtensor(t).map_err(|e| format!("tied output: {e}"))?
        };
        let mut layers = Vec::with_capacity(config.n_layer);
        for i in 0..config.n_layer {
            layers.push(load_layer(ct, r, &config, i, keep_dense)?);
        }
        let norm = dense(ct, r, "output_norm.weight")?;
        let x = &config.extra;
        let rotary = |e| format!("rotary tables: {e}");
        let rope = Rope::new(config.head_dim, config.rope_base, x.rope_scale, config.context).map_err(rotary)?;
        let local_rope =
            if layers.iter().any(|l| l.sliding) && (x.rope_base_local != config.rope_base || x.rope_scale != 1.0) {
                Some(Rope::new(config.head_dim, x.rope_base_local, 1.0, config.context).map_err(rotary)?)
            } else {
                None
            };
        Ok(Transformer {
            embed: candle_nn::Embedding::new(embed, hidden),
            layers,
            norm,
            output,
            rope,
            local_rope,
            vocab,
            config,
        })
    }

    /// Rows of the embedding (and logits per position).
    pub fn vocab_size(&self) -> usize {
        self.vocab
    }

    /// A new, empty session for this model.
    pub fn session(&self) -> Session {
        Session { tokens: Vec::new(), kv: vec![None; self.config.n_layer] }
    }

    /// Reads `tokens` after what `session` holds and returns the logits that follow the last of
    /// them (`vocab_size` values).
    pub fn forward(&self, session: &mut Session, tokens: &[u32], pass: Pass) -> candle_core::Result<Vec<f32>> {
        let past = session.tokens.len();
        let seq = tokens.len();
        if seq == 0 {
            candle_core::bail!("forward with no tokens");
        }
        if past + seq > self.config.context {
            candle_core::bail!("{} tokens exceed the model's context of {}", past + seq, self.config.context);
        }
        if let Some(&t) = tokens.iter().find(|&&t| t as usize >= self.vocab) {
            candle_core::bail!("token {t} is outside the vocabulary of {}", self.vocab);
        }
        if session.kv.len() != self.layers.len() {
            session.kv = vec![None; self.layers.len()];
        }
        let c = &self.config;
        let ids = Tensor::new(tokens, &Device::Cpu)?.unsqueeze(0)?;
        let mut h = self.embed.forward(&ids)?;
        if let Some(scale) = c.extra.embed_scale {
            h = (h * scale)?;
        }
        let window = c.extra.sliding_window;
        let inputs = PassInputs {
            past,
            seq,
            mask: if seq > 1 { Some(causal_mask(seq, past, None)?) } else { None },
            local_mask: if window > 0 && (seq > 1 || past + seq > window) {
                Some(causal_mask(seq, past, Some(window))?)
            } else {
                None
            },
            rope: self.rope.at(past, seq)?,
            local_rope: self.local_rope.as_ref().map(|r| r.at(past, seq)).transpose()?,
        };
        for (layer, cache) in self.layers.iter().zip(session.kv.iter_mut()) {
            h = self.block(layer, cache, h, &inputs, pass)?;
        }
        let last = h.narrow(1, seq - 1, 1)?;
        let last = candle_nn::ops::rms_norm(&last, &self.norm, c.rms_eps as f32)?;
        let mut logits = self.output.forward(&last)?.squeeze(0)?.squeeze(0)?.to_dtype(DType::F32)?;
        if let Some(cap) = c.extra.final_softcap {
            logits = ((logits / cap as f64)?.tanh()? * cap as f64)?;
        }
        session.tokens.extend_from_slice(tokens);
        logits.to_vec1::<f32>()
    }

    /// One layer: attention and feed-forward, each with its residual sum.
    fn block(
        &self,
        layer: &Layer,
        cache: &mut Option<(Tensor, Tensor)>,
        h: Tensor,
        inputs: &PassInputs,
        pass: Pass,
    ) -> candle_core::Result<Tensor> {
        let eps = self.config.rms_eps as f32;
        let post = |x: Tensor, norm: &Option<Tensor>| match norm {
            Some(w) => candle_nn::ops::rms_norm(&x, w, eps),
            None => Ok(x),
        };
        let x = candle_nn::ops::rms_norm(&h, &layer.attn_norm, eps)?;
        let a = post(self.attention(layer, cache, &x, inputs, pass)?, &layer.post_attn_norm)?;
        let h = (a + h)?;
        let x = candle_nn::ops::rms_norm(&h, &layer.ffn_norm, eps)?;
        let gate = layer.gate.forward(&x, pass)?;
        let gate = match self.config.extra.activation {
            Activation::Silu => candle_nn::ops::silu(&gate)?,
            Activation::GeluTanh => gate.gelu()?,
        };
        let ff = layer.down.forward(&(gate * layer.up.forward(&x, pass)?)?, pass)?;
        post(ff, &layer.post_ffn_norm)? + h
    }

    /// Self-attention of `x` (already normed) over the cached keys and values and its own.
    fn attention(
        &self,
        layer: &Layer,
        cache: &mut Option<(Tensor, Tensor)>,
        x: &Tensor,
        inputs: &PassInputs,
        pass: Pass,
    ) -> candle_core::Result<Tensor> {
        let c = &self.config;
        let (past, seq) = (inputs.past, inputs.seq);
        let eps = c.rms_eps as f32;
        let bias = |t: Tensor, b: &Option<Tensor>| match b {
            Some(b) => t.broadcast_add(b),
            None => Ok(t),
        };
        let q = bias(layer.wq.forward(x, pass)?, &layer.bq)?;
        let k = bias(layer.wk.forward(x, pass)?, &layer.bk)?;
        let v = bias(layer.wv.forward(x, pass)?, &layer.bv)?;
        let mut q = q.reshape((1, seq, c.n_head, c.head_dim))?.transpose(1, 2)?.contiguous()?;
        let mut k = k.reshape((1, seq, c.n_kv_head, c.head_dim))?.transpose(1, 2)?.contiguous()?;
        let v = v.reshape((1, seq, c.n_kv_head, c.head_dim))?.transpose(1, 2)?.contiguous()?;
        if let Some(w) = &layer.q_norm {
            q = candle_nn::ops::rms_norm(&q, w, eps)?;
        }
        if let Some(w) = &layer.k_norm {
            k = candle_nn::ops::rms_norm(&k, w, eps)?;
        }
        let (cos, sin) = match (&inputs.local_rope, layer.sliding) {
            (Some(local), true) => local,
            _ => &inputs.rope,
        };
        let (q, k) = if c.arch == Arch::Llama {
            (candle_nn::rotary_emb::rope_i(&q, cos, sin)?, candle_nn::rotary_emb::rope_i(&k, cos, sin)?)
        } else {
            (candle_nn::rotary_emb::rope(&q, cos, sin)?, candle_nn::rotary_emb::rope(&k, cos, sin)?)
        };
        let (k, v) = match cache.take() {
            Some((pk, pv)) if past > 0 => (Tensor::cat(&[&pk, &k], 2)?, Tensor::cat(&[&pv, &v], 2)?),
            _ => (k, v),
        };
        *cache = Some((k.clone(), v.clone()));
        let n_rep = c.n_head / c.n_kv_head;
        let k = repeat_kv(k, n_rep)?;
        let v = repeat_kv(v, n_rep)?.contiguous()?;
        let att = q.matmul(&k.t()?)?;
        let att = match c.extra.attn_scale {
            Some(s) => (att * s)?,
            None => (att / (c.head_dim as f64).sqrt())?,
        };
        let mask = if layer.sliding { inputs.local_mask.as_ref() } else { inputs.mask.as_ref() };
        let att = match mask {
            Some(m) => {
                let m = m.broadcast_as(att.shape())?;
                let neg = Tensor::new(f32::NEG_INFINITY, &Device::Cpu)?.broadcast_as(att.shape())?;
                m.where_cond(&neg, &att)?
            }
            None => att,
        };
        let att = candle_nn::ops::softmax_last_dim(&att)?;
        let y = att.matmul(&v)?.transpose(1, 2)?.reshape((1, seq, c.n_head * c.head_dim))?;
        layer.wo.forward(&y, pass)
    }
}

/// Reads the architecture name of an opened GGUF.
pub fn architecture(ct: &gguf_file::Content) -> Option<String> {
    ct.metadata.get("general.architecture").and_then(|v| v.to_string().ok()).cloned()
}

/// Loads the transformer of an opened GGUF, naming `path` in errors.
pub fn load_transformer<R: Read + Seek>(
    ct: &gguf_file::Content,
    r: &mut R,
    path: &std::path::Path,
    dense_budget: usize,
) -> Result<Transformer, LocalError> {
    let name = architecture(ct).ok_or_else(|| LocalError::format(path, "no `general.architecture` in its metadata"))?;
    let arch = Arch::from_name(&name).ok_or_else(|| LocalError::Unsupported {
        path: path.to_path_buf(),
        what: format!("architecture `{name}` (this build runs llama, qwen2, qwen3 and gemma3)"),
    })?;
    let config = Config::from_gguf(ct, arch).map_err(|e| LocalError::format(path, e))?;
    Transformer::load(ct, r, config, dense_budget).map_err(|e| LocalError::format(path, e))
}

/// Softmax-free helper for tests: the index of the largest value.
pub fn argmax(xs: &[f32]) -> usize {
    let mut best = 0;
    for (i, &x) in xs.iter().enumerate() {
        if x > xs[best] {
            best = i;
        }
    }
    best
}
