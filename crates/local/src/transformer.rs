//! The decoder-only transformers of the llama, qwen2 and qwen3 families, run from the quantized
//! tensors of a GGUF file with candle's CPU kernels.
//!
//! Written here rather than taken from `candle-transformers` for one reason: the KV cache. The
//! library's models keep their cache private and only ever append to it, so a prompt that
//! shares its first 900 tokens with the previous one must be read again from the start. Here a
//! [`Session`] owns its cache and can be cut back to any length ([`Session::truncate`]), which
//! is what reusing the shared prefix of successive negotiation prompts needs. The arithmetic is
//! the same as the library's (its models are the oracle of this module's tests).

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
}

impl Arch {
    /// The architecture named `name`, if this module runs it.
    pub fn from_name(name: &str) -> Option<Arch> {
        match name {
            "llama" => Some(Arch::Llama),
            "qwen2" => Some(Arch::Qwen2),
            "qwen3" => Some(Arch::Qwen3),
            _ => None,
        }
    }
    /// The GGUF name (`llama`, `qwen2`, `qwen3`).
    pub fn as_str(self) -> &'static str {
        match self {
            Arch::Llama => "llama",
            Arch::Qwen2 => "qwen2",
            Arch::Qwen3 => "qwen3",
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
        Ok(Config { arch, n_layer, n_head, n_kv_head, head_dim, hidden, rms_eps, rope_base, context })
    }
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
    ffn_norm: Tensor,
    gate: Linear,
    up: Linear,
    down: Linear,
}

/// A loaded model: weights only (the cache lives in each [`Session`]), shared between threads.
pub struct Transformer {
    pub config: Config,
    embed: candle_nn::Embedding,
    layers: Vec<Layer>,
    norm: Tensor,
    output: QMatMul,
    cos: Tensor,
    sin: Tensor,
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

/// Rotary tables: `(positions, head_dim / 2)` cosines and sines.
fn rope_tables(head_dim: usize, base: f32, positions: usize) -> candle_core::Result<(Tensor, Tensor)> {
    let half = head_dim / 2;
    let inv: Vec<f32> = (0..half).map(|i| 1.0 / base.powf(2.0 * i as f32 / head_dim as f32)).collect();
    let inv = Tensor::from_vec(inv, (1, half), &Device::Cpu)?;
    let pos = Tensor::arange(0u32, positions as u32, &Device::Cpu)?.to_dtype(DType::F32)?.reshape((positions, 1))?;
    let freqs = pos.matmul(&inv)?;
    Ok((freqs.cos()?, freqs.sin()?))
}

/// Causal mask for `seq` new tokens after `past` cached ones: 1 where a query may not look.
fn causal_mask(seq: usize, past: usize) -> candle_core::Result<Tensor> {
    let kv = past + seq;
    let mask: Vec<u8> = (0..seq).flat_map(|i| (0..kv).map(move |j| u8::from(j > past + i))).collect();
    Tensor::from_slice(&mask, (seq, kv), &Device::Cpu)
}

fn repeat_kv(x: Tensor, n_rep: usize) -> candle_core::Result<Tensor> {
    if n_rep == 1 {
        return Ok(x);
    }
    let (b, h, t, d) = x.dims4()?;
    Tensor::cat(&vec![&x; n_rep], 2)?.reshape((b, h * n_rep, t, d))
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
            let p = format!("blk.{i}");
            layers.push(Layer {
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
                ffn_norm: dense(ct, r, &format!("{p}.ffn_norm.weight"))?,
                gate: linear(ct, r, &format!("{p}.ffn_gate.weight"), keep_dense)?,
                up: linear(ct, r, &format!("{p}.ffn_up.weight"), keep_dense)?,
                down: linear(ct, r, &format!("{p}.ffn_down.weight"), keep_dense)?,
            });
        }
        let norm = dense(ct, r, "output_norm.weight")?;
        let (cos, sin) = rope_tables(config.head_dim, config.rope_base, config.context)
            .map_err(|e| format!("rotary tables: {e}"))?;
        Ok(Transformer {
            embed: candle_nn::Embedding::new(embed, hidden),
            layers,
            norm,
            output,
            cos,
            sin,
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
        let eps = c.rms_eps as f32;
        let ids = Tensor::new(tokens, &Device::Cpu)?.unsqueeze(0)?;
        let mut h = self.embed.forward(&ids)?;
        let mask = if seq > 1 { Some(causal_mask(seq, past)?) } else { None };
        let cos = self.cos.narrow(0, past, seq)?;
        let sin = self.sin.narrow(0, past, seq)?;
        let neox = c.arch != Arch::Llama;
        for (layer, cache) in self.layers.iter().zip(session.kv.iter_mut()) {
            let x = candle_nn::ops::rms_norm(&h, &layer.attn_norm, eps)?;
            let mut q = layer.wq.forward(&x, pass)?;
            let mut k = layer.wk.forward(&x, pass)?;
            let mut v = layer.wv.forward(&x, pass)?;
            if let Some(b) = &layer.bq {
                q = q.broadcast_add(b)?;
            }
            if let Some(b) = &layer.bk {
                k = k.broadcast_add(b)?;
            }
            if let Some(b) = &layer.bv {
                v = v.broadcast_add(b)?;
            }
            let mut q = q.reshape((1, seq, c.n_head, c.head_dim))?.transpose(1, 2)?.contiguous()?;
            let mut k = k.reshape((1, seq, c.n_kv_head, c.head_dim))?.transpose(1, 2)?.contiguous()?;
            let v = v.reshape((1, seq, c.n_kv_head, c.head_dim))?.transpose(1, 2)?.contiguous()?;
            if let Some(w) = &layer.q_norm {
                q = candle_nn::ops::rms_norm(&q, w, eps)?;
            }
            if let Some(w) = &layer.k_norm {
                k = candle_nn::ops::rms_norm(&k, w, eps)?;
            }
            let (q, k) = if neox {
                (candle_nn::rotary_emb::rope(&q, &cos, &sin)?, candle_nn::rotary_emb::rope(&k, &cos, &sin)?)
            } else {
                (candle_nn::rotary_emb::rope_i(&q, &cos, &sin)?, candle_nn::rotary_emb::rope_i(&k, &cos, &sin)?)
            };
            let (k, v) = match cache.take() {
                Some((pk, pv)) if past > 0 => (Tensor::cat(&[&pk, &k], 2)?, Tensor::cat(&[&pv, &v], 2)?),
                _ => (k, v),
            };
            *cache = Some((k.clone(), v.clone()));
            let n_rep = c.n_head / c.n_kv_head;
            let k = repeat_kv(k, n_rep)?;
            let v = repeat_kv(v, n_rep)?.contiguous()?;
            let att = (q.matmul(&k.t()?)? / (c.head_dim as f64).sqrt())?;
            let att = match &mask {
                Some(m) => {
                    let m = m.broadcast_as(att.shape())?;
                    let neg = Tensor::new(f32::NEG_INFINITY, &Device::Cpu)?.broadcast_as(att.shape())?;
                    m.where_cond(&neg, &att)?
                }
                None => att,
            };
            let att = candle_nn::ops::softmax_last_dim(&att)?;
            let y = att.matmul(&v)?.transpose(1, 2)?.reshape((1, seq, c.n_head * c.head_dim))?;
            h = (layer.wo.forward(&y, pass)? + h)?;
            let x = candle_nn::ops::rms_norm(&h, &layer.ffn_norm, eps)?;
            let ff = (candle_nn::ops::silu(&layer.gate.forward(&x, pass)?)? * layer.up.forward(&x, pass)?)?;
            h = (layer.down.forward(&ff, pass)? + h)?;
        }
        let last = h.narrow(1, seq - 1, 1)?;
        let last = candle_nn::ops::rms_norm(&last, &self.norm, eps)?;
        let logits = self.output.forward(&last)?.squeeze(0)?.squeeze(0)?.to_dtype(DType::F32)?;
        session.tokens.extend_from_slice(tokens);
        logits.to_vec1::<f32>()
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
        what: format!("architecture `{name}` (this build runs llama, qwen2 and qwen3)"),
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
