//! The tokenizer of a GGUF model: built from the file's own metadata (byte-level BPE, the
//! `gpt2` tokenizer model of Qwen2/2.5/3, SmolLM and Llama 3; SentencePiece-style pieces, the
//! `llama` tokenizer model of Gemma, see [`crate::spm`]), or read from a `tokenizer.json`
//! beside the file (any Hugging Face tokenizer), plus the bytes of every token that the
//! constrained decoder's token trie needs.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use candle_core::quantized::gguf_file;
use serde_json::{json, Value};

use crate::spm::{self, Spm};
use crate::LocalError;

/// What turns text into token ids.
pub enum Encoder {
    /// A Hugging Face tokenizer (byte-level BPE from the metadata, or a `tokenizer.json`).
    Hf(Box<tokenizers::Tokenizer>),
    /// SentencePiece-style pieces from the metadata (`tokenizer.ggml.model = "llama"`).
    Spm(Box<Spm>),
}

impl Encoder {
    /// The token ids of `text` (special-token names in it are read as text).
    pub fn encode(&self, text: &str) -> Result<Vec<u32>, String> {
        match self {
            Encoder::Hf(t) => {
                t.encode(text, false).map(|e| e.get_ids().to_vec()).map_err(|e| format!("tokenizer: {e}"))
            }
            Encoder::Spm(s) => Ok(s.encode(text)),
        }
    }

    /// The token ids of a bare string, with no space prefix (what the constrained decoder asks
    /// for when it tokenises a piece of an answer).
    pub fn encode_bare(&self, text: &str) -> Result<Vec<u32>, String> {
        match self {
            Encoder::Hf(_) => self.encode(text),
            Encoder::Spm(s) => Ok(s.encode_with(text, false)),
        }
    }
}

/// A model's vocabulary: the tokenizer, every token's bytes, and its special tokens.
pub struct Vocab {
    pub tokenizer: Arc<Encoder>,
    /// Bytes of every token id (special tokens as `0xFF` followed by their text, the
    /// convention of `toktrie`), as many as the model has logits.
    pub token_bytes: Vec<Vec<u8>>,
    /// Special tokens by their text (`<|im_start|>` -> 1).
    pub specials: HashMap<String, u32>,
    pub eos: u32,
    pub bos: Option<u32>,
    /// The chat template the file carries (Jinja text), to recognise its family.
    pub chat_template: Option<String>,
    /// Where the tokenizer came from, for messages: `gguf metadata` or a file path.
    pub source: String,
}

/// The pre-tokenizer regular expressions of the byte-level BPE families, by the
/// `tokenizer.ggml.pre` name llama.cpp's converter writes.
const QWEN2_SPLIT: &str =
    r"(?i:'s|'t|'re|'ve|'m|'ll|'d)|[^\r\n\p{L}\p{N}]?\p{L}+|\p{N}| ?[^\s\p{L}\p{N}]+[\r\n]*|\s*[\r\n]+|\s+(?!\S)|\s+";
const LLAMA3_SPLIT: &str = r"(?i:'s|'t|'re|'ve|'m|'ll|'d)|[^\r\n\p{L}\p{N}]?\p{L}+|\p{N}{1,3}| ?[^\s\p{L}\p{N}]+[\r\n]*|\s*[\r\n]+|\s+(?!\S)|\s+";

fn pre_tokenizer(pre: &str) -> Value {
    let byte_level = |use_regex: bool| json!({"type": "ByteLevel", "add_prefix_space": false, "trim_offsets": false, "use_regex": use_regex});
    let split = |pattern: &str| json!({"type": "Split", "pattern": {"Regex": pattern}, "behavior": "Isolated", "invert": false});
    match pre {
        "qwen2" | "deepseek-r1-qwen" => {
            json!({"type": "Sequence", "pretokenizers": [split(QWEN2_SPLIT), byte_level(false)]})
        }
        "llama3" | "llama-bpe" | "smaug-bpe" => {
            json!({"type": "Sequence", "pretokenizers": [split(LLAMA3_SPLIT), byte_level(false)]})
        }
        "smollm" | "starcoder" | "refact" => json!({"type": "Sequence", "pretokenizers": [
            {"type": "Digits", "individual_digits": true}, byte_level(true)
        ]}),
        // gpt2 and anything else: GPT-2's own regex.
        _ => byte_level(true),
    }
}

fn strings(ct: &gguf_file::Content, key: &str) -> Result<Vec<String>, String> {
    let v = ct.metadata.get(key).ok_or_else(|| format!("metadata key `{key}` is missing"))?;
    let items = v.to_vec().map_err(|e| format!("metadata key `{key}`: {e}"))?;
    items.iter().map(|x| x.to_string().cloned().map_err(|e| format!("metadata key `{key}`: {e}"))).collect()
}

fn token_id(ct: &gguf_file::Content, key: &str) -> Option<u32> {
    ct.metadata.get(key).and_then(|v| v.to_u32().ok().or_else(|| v.to_u64().ok().map(|x| x as u32)))
}

/// A Hugging Face `tokenizer.json` document equivalent to the byte-level BPE vocabulary in a
/// GGUF's metadata.
fn tokenizer_json_from_gguf(ct: &gguf_file::Content) -> Result<Value, String> {
    let model = ct.metadata.get("tokenizer.ggml.model").and_then(|v| v.to_string().ok()).cloned().unwrap_or_default();
    if model != "gpt2" {
        return Err(format!(
            "tokenizer model `{model}` in the metadata (byte-level BPE, `gpt2`, and SentencePiece pieces, `llama`, are built from GGUF metadata; put the model's tokenizer.json beside the file)"
        ));
    }
    let tokens = strings(ct, "tokenizer.ggml.tokens")?;
    let merges = strings(ct, "tokenizer.ggml.merges")?;
    let types: Vec<i64> = match ct.metadata.get("tokenizer.ggml.token_type").map(|v| v.to_vec()) {
        Some(Ok(items)) => items.iter().map(|x| x.to_i32().map(i64::from).unwrap_or(1)).collect(),
        _ => vec![1; tokens.len()],
    };
    let pre = ct.metadata.get("tokenizer.ggml.pre").and_then(|v| v.to_string().ok()).cloned().unwrap_or_default();
    let mut vocab = serde_json::Map::new();
    let mut added = Vec::new();
    for (id, tok) in tokens.iter().enumerate() {
        // 3: control, 4: user defined (llama.cpp's token types): added tokens, matched whole.
        if matches!(types.get(id), Some(3) | Some(4)) {
            added.push(json!({"id": id, "content": tok, "single_word": false, "lstrip": false, "rstrip": false, "normalized": false, "special": true}));
        }
        vocab.entry(tok.clone()).or_insert(json!(id));
    }
    Ok(json!({
        "version": "1.0",
        "truncation": null,
        "padding": null,
        "added_tokens": added,
        "normalizer": null,
        "pre_tokenizer": pre_tokenizer(&pre),
        "post_processor": null,
        "decoder": {"type": "ByteLevel", "add_prefix_space": false, "trim_offsets": false, "use_regex": false},
        "model": {
            "type": "BPE", "dropout": null, "unk_token": null, "continuing_subword_prefix": null,
            "end_of_word_suffix": null, "fuse_unk": false, "byte_fallback": false, "ignore_merges": false,
            "vocab": vocab, "merges": merges
        }
    }))
}

fn unusable(id: usize) -> Vec<u8> {
    [&[toktrie::TokTrie::SPECIAL_TOKEN_MARKER][..], format!("<[unused {id}]>").as_bytes()].concat()
}

/// What [`Vocab::load`] reads before the checks common to every kind of tokenizer.
struct Parts {
    encoder: Encoder,
    token_bytes: Vec<Vec<u8>>,
    specials: HashMap<String, u32>,
    source: String,
}

fn tokenizer_model(ct: &gguf_file::Content) -> String {
    ct.metadata.get("tokenizer.ggml.model").and_then(|v| v.to_string().ok()).cloned().unwrap_or_default()
}

fn token_types(ct: &gguf_file::Content, n: usize) -> Vec<i32> {
    match ct.metadata.get("tokenizer.ggml.token_type").map(|v| v.to_vec()) {
        Some(Ok(items)) => items.iter().map(|x| x.to_i32().unwrap_or(spm::kind::NORMAL)).collect(),
        _ => vec![spm::kind::NORMAL; n],
    }
}

/// The SentencePiece-style vocabulary in a GGUF's metadata (`tokenizer.ggml.model = "llama"`).
fn spm_parts(ct: &gguf_file::Content) -> Result<Parts, String> {
    let tokens = strings(ct, "tokenizer.ggml.tokens")?;
    let key = "tokenizer.ggml.scores";
    let scores: Vec<f32> = match ct.metadata.get(key) {
        Some(v) => v
            .to_vec()
            .map_err(|e| format!("metadata key `{key}`: {e}"))?
            .iter()
            .map(|x| x.to_f32().map_err(|e| format!("metadata key `{key}`: {e}")))
            .collect::<Result<_, _>>()?,
        None => return Err(format!("metadata key `{key}` is missing")),
    };
    let types = token_types(ct, tokens.len());
    // llama.cpp's default for this tokenizer model is to add the prefix.
    let prefix = ct.metadata.get("tokenizer.ggml.add_space_prefix").and_then(|v| v.to_bool().ok()).unwrap_or(true);
    let encoder = Spm::new(&tokens, &scores, &types, prefix)?;
    let mut specials = HashMap::new();
    let mut token_bytes = Vec::with_capacity(tokens.len());
    for (id, (piece, &kind)) in tokens.iter().zip(&types).enumerate() {
        // Control, unknown and unused tokens are never text: specials, as `toktrie` marks them.
        if matches!(kind, spm::kind::CONTROL | spm::kind::UNKNOWN | spm::kind::UNUSED) {
            specials.insert(piece.clone(), id as u32);
            token_bytes.push([&[toktrie::TokTrie::SPECIAL_TOKEN_MARKER][..], piece.as_bytes()].concat());
        } else {
            token_bytes.push(spm::piece_bytes(piece, kind));
        }
    }
    Ok(Parts { encoder: Encoder::Spm(Box::new(encoder)), token_bytes, specials, source: "gguf metadata".into() })
}

/// A Hugging Face tokenizer: `doc` (a tokenizer.json) read from `source`.
fn hf_parts(doc: Value, source: String) -> Result<Parts, String> {
    let tok = tokenizers::Tokenizer::from_bytes(doc.to_string().as_bytes())
        .map_err(|e| format!("tokenizer does not load: {e}"))?;
    // llguidance asserts on some malformed vocabularies: a panic there is a load error.
    let token_bytes =
        std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| llguidance::token_bytes_from_tokenizer_json(&doc)))
            .map_err(|_| "tokenizer has a token whose bytes cannot be read".to_string())?
            .map_err(|e| format!("token bytes: {e}"))?;
    let mut specials = HashMap::new();
    if let Some(added) = doc["added_tokens"].as_array() {
        for a in added {
            if let (Some(id), Some(content)) = (a["id"].as_u64(), a["content"].as_str()) {
                specials.insert(content.to_string(), id as u32);
            }
        }
    }
    Ok(Parts { encoder: Encoder::Hf(Box::new(tok)), token_bytes, specials, source })
}

impl Vocab {
    /// The vocabulary of the GGUF at `path`: from `tokenizer` (a tokenizer.json) when given, else
    /// from a `tokenizer.json` beside the file, else from the file's metadata. `n_logits` is the
    /// model's output width (token ids past the tokenizer's are padded as unusable specials).
    pub fn load(
        ct: &gguf_file::Content,
        path: &Path,
        tokenizer: Option<&Path>,
        n_logits: usize,
    ) -> Result<Vocab, LocalError> {
        let beside = path.parent().map(|d| d.join("tokenizer.json")).filter(|p| p.is_file());
        let parts = match tokenizer.map(Path::to_path_buf).or(beside) {
            Some(file) => {
                let text =
                    std::fs::read_to_string(&file).map_err(|e| LocalError::Io { path: file.clone(), source: e })?;
                let doc: Value = serde_json::from_str(&text)
                    .map_err(|e| LocalError::format(&file, format!("not a tokenizer.json: {e}")))?;
                hf_parts(doc, file.display().to_string()).map_err(|e| LocalError::format(&file, e))?
            }
            None if tokenizer_model(ct) == "llama" => spm_parts(ct).map_err(|e| LocalError::format(path, e))?,
            None => {
                let doc = tokenizer_json_from_gguf(ct).map_err(|e| LocalError::format(path, e))?;
                hf_parts(doc, "gguf metadata".into()).map_err(|e| LocalError::format(path, e))?
            }
        };
        let Parts { encoder, mut token_bytes, specials, source } = parts;
        let bad = |e: String| LocalError::format(Path::new(&source), e);
        if token_bytes.len() > n_logits {
            return Err(bad(format!(
                "tokenizer has {} tokens but the model only {n_logits} logits",
                token_bytes.len()
            )));
        }
        // Ids the tokenizer lacks (padding rows of the embedding) become specials no grammar
        // allows.
        token_bytes.resize(n_logits, Vec::new());
        for (id, b) in token_bytes.iter_mut().enumerate() {
            if b.is_empty() {
                *b = unusable(id);
            }
        }
        let chat_template = ct.metadata.get("tokenizer.chat_template").and_then(|v| v.to_string().ok()).cloned();
        let by_name = |names: &[&str]| names.iter().find_map(|n| specials.get(*n).copied());
        let eos = token_id(ct, "tokenizer.ggml.eos_token_id")
            .filter(|&id| (id as usize) < n_logits)
            .or_else(|| by_name(&["<|im_end|>", "<|eot_id|>", "<end_of_turn>", "<|endoftext|>", "</s>"]))
            .ok_or_else(|| bad("no end-of-sequence token (tokenizer.ggml.eos_token_id)".into()))?;
        let bos = token_id(ct, "tokenizer.ggml.bos_token_id").filter(|&id| (id as usize) < n_logits);
        Ok(Vocab { tokenizer: Arc::new(encoder), token_bytes, specials, eos, bos, chat_template, source })
    }

    /// Token ids of plain text (special-token names in it are read as text, never as specials).
    pub fn encode(&self, text: &str) -> Result<Vec<u32>, String> {
        match self.tokenizer.as_ref() {
            // Never reads a control token from text (only user-defined pieces): nothing to defuse.
            Encoder::Spm(s) => Ok(s.encode(text)),
            Encoder::Hf(_) => self.tokenizer.encode(&self.defuse(text)),
        }
    }

    /// `text` with every special token's name broken by a space after its first character, so
    /// that text a model wrote cannot open or close a turn when it is read back in a prompt.
    fn defuse<'a>(&self, text: &'a str) -> std::borrow::Cow<'a, str> {
        if !self.specials.keys().any(|s| !s.is_empty() && text.contains(s.as_str())) {
            return std::borrow::Cow::Borrowed(text);
        }
        let mut out = text.to_string();
        for s in self.specials.keys().filter(|s| s.chars().count() > 1) {
            if out.contains(s.as_str()) {
                let mut chars = s.chars();
                let first = chars.next().map(String::from).unwrap_or_default();
                out = out.replace(s.as_str(), &format!("{first} {}", chars.as_str()));
            }
        }
        std::borrow::Cow::Owned(out)
    }

    /// The text of `tokens` (specials as their names).
    pub fn decode(&self, tokens: &[u32]) -> String {
        let mut bytes = Vec::new();
        for &t in tokens {
            if let Some(b) = self.token_bytes.get(t as usize) {
                let b = b.strip_prefix(&[toktrie::TokTrie::SPECIAL_TOKEN_MARKER][..]).unwrap_or(b);
                bytes.extend_from_slice(b);
            }
        }
        String::from_utf8_lossy(&bytes).into_owned()
    }

    /// The id of special token `name`.
    pub fn special(&self, name: &str) -> Option<u32> {
        self.specials.get(name).copied()
    }
}
