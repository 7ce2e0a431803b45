//! # colmin-local
//!
//! A real language model in the negotiation loop with no server and no GPU: a quantized GGUF
//! file (SmolLM2, Qwen2.5, Qwen3, Llama 3 and other llama/qwen2/qwen3-family models) is loaded
//! and run on the CPU with candle, and every answer is decoded under the JSON schema of its
//! request with llguidance, so it always parses.
//!
//! - [`transformer`]: the llama/qwen2/qwen3 decoder with a KV cache that can be cut back, so
//!   the prefix successive prompts share (template, instructions, the scenario) is read once;
//! - [`vocab`]: the tokenizer, from the GGUF metadata or a `tokenizer.json` beside the file;
//! - [`template`]: the chat templates (ChatML, Llama 3, Gemma);
//! - [`constrain`]: schema-constrained decoding (greedy or seeded sampling);
//! - `testing` (feature `test-support`): writes tiny random-weight GGUF files, for tests that
//!   need no download, and finds the real test model `scripts/fetch-smollm2.sh` fetches.
//!
//! [`LocalModel`] implements [`colmin_llm::ChatModel`]:
//!
//! ```no_run
//! use colmin_llm::{ChatModel, ChatRequest, Message, Role};
//! use colmin_local::{LocalConfig, LocalModel};
//!
//! let model = LocalModel::load(&LocalConfig::new("SmolLM2-135M-Instruct.Q4_1.gguf"))?;
//! let mut request = ChatRequest::new(Role::Consensus, vec![Message::user("Score this plan from 0 to 100.")]);
//! request.response_schema = Some(serde_json::json!({
//!     "type": "object", "properties": {"score": {"type": "integer"}}, "required": ["score"]
//! }).into());
//! let answer = model.chat(&request)?;
//! let value: serde_json::Value = serde_json::from_str(&answer.text)?; // always parses
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod constrain;
pub mod spm;
pub mod template;
#[cfg(any(test, feature = "test-support"))]
pub mod testing;
pub mod transformer;
pub mod vocab;

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use colmin_llm::{ChatError, ChatModel, ChatRequest, ChatResponse, Message, SamplingParams, Usage, UsageSource};
use serde::{Deserialize, Serialize};

pub use constrain::{Constrainer, Sampler, Stop};
pub use template::Template;
pub use transformer::{Arch, Pass, Session, Transformer};
pub use vocab::Vocab;

/// Why a local model could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum LocalError {
    /// The file could not be read.
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    /// The file is not a usable GGUF (or tokenizer.json): what was found.
    #[error("{}: {detail}", path.display())]
    Format { path: PathBuf, detail: String },
    /// The file is well formed but this build cannot run it.
    #[error("{}: unsupported {what}", path.display())]
    Unsupported { path: PathBuf, what: String },
}

impl LocalError {
    fn format(path: &Path, detail: impl Into<String>) -> LocalError {
        LocalError::Format { path: path.to_path_buf(), detail: detail.into() }
    }
}

fn default_max_tokens() -> u32 {
    512
}

fn default_cache_slots() -> usize {
    8
}

fn default_cache_tokens() -> usize {
    32_768
}

fn default_dense_prefill_mb() -> usize {
    2048
}

/// A local model's settings (`[models]` tables with `gguf = "..."`, or `--llm local:PATH`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LocalConfig {
    /// The GGUF file.
    pub gguf: PathBuf,
    /// A `tokenizer.json` to use instead of the GGUF's own vocabulary (one beside the file is
    /// found without this).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tokenizer: Option<PathBuf>,
    /// `chatml`, `llama3` or `gemma`; recognised from the file when left out.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub template: Option<String>,
    /// The most tokens one answer may have (the request may ask for fewer).
    #[serde(default = "default_max_tokens")]
    pub max_tokens: u32,
    /// Overrides the requests' temperature (0: greedy).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub temperature: Option<f64>,
    /// Overrides the requests' sampling seed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// Conversations whose KV cache is kept for prefix reuse.
    #[serde(default = "default_cache_slots")]
    pub cache_slots: usize,
    /// The most tokens all kept caches may hold together.
    #[serde(default = "default_cache_tokens")]
    pub cache_tokens: usize,
    /// Megabytes a dense f32 copy of the weights may take to read prompts about 6 times
    /// faster (0: never); models bigger than this read prompts with their quantized weights.
    #[serde(default = "default_dense_prefill_mb")]
    pub dense_prefill_mb: usize,
}

impl LocalConfig {
    /// Defaults for the file at `gguf`.
    pub fn new(gguf: impl Into<PathBuf>) -> LocalConfig {
        LocalConfig {
            gguf: gguf.into(),
            tokenizer: None,
            template: None,
            max_tokens: default_max_tokens(),
            temperature: None,
            seed: None,
            cache_slots: default_cache_slots(),
            cache_tokens: default_cache_tokens(),
            dense_prefill_mb: default_dense_prefill_mb(),
        }
    }

    /// Checks values that need no file.
    pub fn validate(&self) -> Result<(), String> {
        if self.gguf.as_os_str().is_empty() {
            return Err("gguf: empty path".into());
        }
        if let Some(t) = &self.template {
            if Template::from_name(t).is_none() {
                return Err(format!("template `{t}`: expected one of {}", Template::NAMES.join(", ")));
            }
        }
        if self.max_tokens == 0 {
            return Err("max_tokens must be at least 1".into());
        }
        if let Some(t) = self.temperature {
            if !(0.0..=5.0).contains(&t) {
                return Err(format!("temperature {t} is outside 0..=5"));
            }
        }
        Ok(())
    }
}

/// Counters of a local model's work since it was loaded.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct LocalStats {
    pub calls: u64,
    /// Prompt tokens of all calls.
    pub prompt_tokens: u64,
    /// Prompt tokens whose keys and values came from an earlier call's cache.
    pub reused_tokens: u64,
    /// Prompt tokens run through the model, and the seconds that took.
    pub prefill_tokens: u64,
    pub prefill_secs: f64,
    /// Answer tokens, and the seconds of generating them (model passes and grammar).
    pub decode_tokens: u64,
    pub decode_secs: f64,
    /// Answer tokens the grammar forced.
    pub forced_tokens: u64,
    /// Of `decode_secs`, the seconds spent in the grammar.
    pub grammar_secs: f64,
    /// Answers cut off by the token budget.
    pub truncated: u64,
}

impl LocalStats {
    /// Prompt tokens read per second.
    pub fn prefill_rate(&self) -> f64 {
        self.prefill_tokens as f64 / self.prefill_secs.max(1e-9)
    }
    /// Answer tokens per second.
    pub fn decode_rate(&self) -> f64 {
        self.decode_tokens as f64 / self.decode_secs.max(1e-9)
    }
}

/// One answer of [`LocalModel::generate`].
#[derive(Debug, Clone, PartialEq)]
pub struct Generation {
    pub text: String,
    pub prompt_tokens: usize,
    pub completion_tokens: usize,
    pub reused_tokens: usize,
    pub stop: Stop,
}

/// The most prompt tokens read in one pass (bounds the attention matrix).
const PREFILL_CHUNK: usize = 512;

/// A GGUF model on the CPU, answering under each request's JSON schema.
pub struct LocalModel {
    name: String,
    config: LocalConfig,
    model: Arc<Transformer>,
    vocab: Arc<Vocab>,
    template: Template,
    constrainer: Constrainer,
    /// Kept conversations and how many of their tokens were prompt, oldest first.
    sessions: Mutex<Vec<(Session, usize)>>,
    stats: Mutex<LocalStats>,
}

impl std::fmt::Debug for LocalModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "LocalModel({}, {}, {})", self.name, self.model.config.arch.as_str(), self.template.as_str())
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

fn common_prefix(a: &[u32], b: &[u32]) -> usize {
    a.iter().zip(b).take_while(|(x, y)| x == y).count()
}

impl LocalModel {
    /// Loads the model, its vocabulary and its template; errors name the file and what was
    /// found in it.
    pub fn load(config: &LocalConfig) -> Result<LocalModel, LocalError> {
        config.validate().map_err(|e| LocalError::format(&config.gguf, e))?;
        let path = &config.gguf;
        let mut file = std::fs::File::open(path).map_err(|e| LocalError::Io { path: path.clone(), source: e })?;
        let ct = candle_core::quantized::gguf_file::Content::read(&mut file)
            .map_err(|e| LocalError::format(path, format!("not a readable GGUF file: {e}")))?;
        let model =
            transformer::load_transformer(&ct, &mut file, path, config.dense_prefill_mb.saturating_mul(1 << 20))?;
        let vocab = Vocab::load(&ct, path, config.tokenizer.as_deref(), model.vocab_size())?;
        let template = match &config.template {
            Some(name) => Template::from_name(name)
                .ok_or_else(|| LocalError::format(path, format!("unknown template `{name}`")))?,
            None => Template::detect(&vocab).ok_or_else(|| LocalError::Unsupported {
                path: path.clone(),
                what: format!("chat template (set template = one of {})", Template::NAMES.join(", ")),
            })?,
        };
        template.check(&vocab).map_err(|e| LocalError::format(path, e))?;
        let constrainer = Constrainer::new(&vocab).map_err(|e| LocalError::format(path, e))?;
        Ok(LocalModel {
            name: LocalModel::name_for(config),
            config: config.clone(),
            model: Arc::new(model),
            vocab: Arc::new(vocab),
            template,
            constrainer,
            sessions: Mutex::new(Vec::new()),
            stats: Mutex::new(LocalStats::default()),
        })
    }

    /// The name a model loaded with `config` answers under (`local:FILE.gguf`), which recorded
    /// answers are filed by.
    pub fn name_for(config: &LocalConfig) -> String {
        format!("local:{}", config.gguf.file_name().map(|n| n.to_string_lossy()).unwrap_or_default())
    }

    /// The transformer (architecture and sizes).
    pub fn transformer(&self) -> &Transformer {
        &self.model
    }

    /// The vocabulary.
    pub fn vocab(&self) -> &Vocab {
        &self.vocab
    }

    /// The chat template in use.
    pub fn template(&self) -> Template {
        self.template
    }

    /// Work done since loading.
    pub fn stats(&self) -> LocalStats {
        *lock(&self.stats)
    }

    /// The tokens of a conversation, ready for the answer.
    pub fn prompt_tokens(&self, messages: &[Message]) -> Result<Vec<u32>, String> {
        self.template.render(&self.vocab, messages)
    }

    /// A session holding the longest cached prefix of `prompt` (at most all but its last token,
    /// whose logits are needed), or a new one. Only prompt tokens are reused: an answer's tokens
    /// were computed as answer tokens ([`Pass`]), so reusing them would make this prompt's
    /// answer depend on what was asked before it.
    fn checkout(&self, prompt: &[u32]) -> (Session, usize) {
        let mut sessions = lock(&self.sessions);
        let reusable = |s: &(Session, usize)| common_prefix(&s.0.tokens[..s.1.min(s.0.tokens.len())], prompt);
        let best =
            sessions.iter().enumerate().map(|(i, s)| (i, reusable(s))).max_by_key(|&(i, n)| (n, std::cmp::Reverse(i)));
        match best {
            Some((i, n)) if n > 0 => (sessions.remove(i).0, n),
            _ => (self.model.session(), 0),
        }
    }

    /// Keeps `session`, whose first `prompt_len` tokens were a prompt, for later prompts,
    /// dropping the oldest beyond the configured bounds.
    fn checkin(&self, session: Session, prompt_len: usize) {
        let mut sessions = lock(&self.sessions);
        sessions.push((session, prompt_len));
        while sessions.len() > self.config.cache_slots.max(1)
            || (sessions.len() > 1
                && sessions.iter().map(|s| s.0.tokens.len()).sum::<usize>() > self.config.cache_tokens)
        {
            sessions.remove(0);
        }
    }

    /// Answers `messages` under `schema`.
    pub fn generate(
        &self,
        messages: &[Message],
        schema: &serde_json::Value,
        sampling: &SamplingParams,
    ) -> Result<Generation, ChatError> {
        self.generate_by(messages, schema, sampling, None)
    }

    /// [`LocalModel::generate`] that gives up at `deadline` (a negotiation's time budget, what
    /// [`ChatRequest::deadline`] carries): nothing is computed once it has passed, and prefill
    /// and decoding stop at the next chunk or token after it, with a [`ChatError::Timeout`]
    /// that says `no answer within the budget`. The session of an abandoned answer is dropped,
    /// not kept for reuse.
    pub fn generate_by(
        &self,
        messages: &[Message],
        schema: &serde_json::Value,
        sampling: &SamplingParams,
        deadline: Option<Instant>,
    ) -> Result<Generation, ChatError> {
        let past = || deadline.is_some_and(|d| Instant::now() >= d);
        let late = |stage: &str| ChatError::Timeout(format!("no answer within the budget (in-process, {stage})"));
        if past() {
            return Err(late("not started"));
        }
        let prompt = self.prompt_tokens(messages).map_err(ChatError::BadResponse)?;
        let max_tokens = (sampling.max_tokens.max(1)).min(self.config.max_tokens) as usize;
        let context = self.model.config.context;
        if prompt.len() + max_tokens > context {
            return Err(ChatError::Refused(format!(
                "{} prompt tokens and {max_tokens} answer tokens exceed the context of {context}",
                prompt.len()
            )));
        }
        let mut matcher = self.constrainer.matcher(schema).map_err(ChatError::Refused)?;
        let temperature = self.config.temperature.unwrap_or(sampling.temperature);
        // The configured seed mixed with the prompt: every request draws its own stream, the
        // same request the same one.
        let seed =
            prompt.iter().fold(self.config.seed.or(sampling.seed).unwrap_or(0) ^ 0xCBF2_9CE4_8422_2325, |h, &t| {
                (h ^ u64::from(t)).wrapping_mul(0x0000_0100_0000_01B3)
            });
        let mut sampler = Sampler::new(temperature, sampling.top_p, seed);
        let infer = |e: candle_core::Error| ChatError::BadResponse(format!("inference failed: {e}"));

        let started = Instant::now();
        let (mut session, cached) = self.checkout(&prompt);
        let reused = cached.min(prompt.len() - 1);
        session.truncate(reused).map_err(infer)?;
        let mut logits = Vec::new();
        // Chunks end at multiples of PREFILL_CHUNK (or the prompt's end) wherever reading
        // starts, so each token's keys and values come out the same either way.
        let mut at = reused;
        while at < prompt.len() {
            if past() {
                return Err(late("reading the prompt"));
            }
            let end = ((at / PREFILL_CHUNK + 1) * PREFILL_CHUNK).min(prompt.len());
            logits = self.model.forward(&mut session, &prompt[at..end], Pass::Prompt).map_err(infer)?;
            at = end;
        }
        let prefilled = Instant::now();
        let model = &self.model;
        let mut out_of_time = false;
        let decoded = constrain::decode(&mut matcher, logits, &mut sampler, max_tokens, self.vocab.eos, |step| {
            if past() {
                out_of_time = true;
                return Err("out of time".to_string());
            }
            model.forward(&mut session, step, Pass::Answer).map_err(|e| format!("inference failed: {e}"))
        });
        let decoded = match decoded {
            Ok(decoded) => decoded,
            Err(_) if out_of_time => return Err(late("writing the answer")),
            Err(e) => return Err(ChatError::BadResponse(e)),
        };
        let done = Instant::now();
        self.checkin(session, prompt.len());

        let mut st = lock(&self.stats);
        st.calls += 1;
        st.prompt_tokens += prompt.len() as u64;
        st.reused_tokens += reused as u64;
        st.prefill_tokens += (prompt.len() - reused) as u64;
        st.prefill_secs += (prefilled - started).as_secs_f64();
        st.decode_tokens += decoded.tokens.len() as u64;
        st.decode_secs += (done - prefilled).as_secs_f64();
        st.forced_tokens += decoded.forced as u64;
        st.grammar_secs += decoded.grammar_secs;
        st.truncated += u64::from(decoded.stop == Stop::MaxTokens);
        Ok(Generation {
            text: self.vocab.decode(&decoded.tokens),
            prompt_tokens: prompt.len(),
            completion_tokens: decoded.tokens.len(),
            reused_tokens: reused,
            stop: decoded.stop,
        })
    }
}

impl ChatModel for LocalModel {
    fn name(&self) -> &str {
        &self.name
    }

    fn constrains_output(&self) -> bool {
        true
    }

    /// Answers under the request's tightest schema (`constraint_schema`, else
    /// `response_schema`, else any JSON object), by the request's deadline if it has one
    /// ([`LocalModel::generate_by`]).
    fn chat(&self, request: &ChatRequest) -> Result<ChatResponse, ChatError> {
        let any_object = serde_json::json!({"type": "object"});
        let schema = request.constraint_schema.as_ref().or(request.response_schema.as_deref()).unwrap_or(&any_object);
        let g = self.generate_by(&request.messages, schema, &request.sampling, request.deadline)?;
        Ok(ChatResponse {
            text: g.text,
            usage: Usage { prompt_tokens: g.prompt_tokens as u64, completion_tokens: g.completion_tokens as u64 },
            usage_source: UsageSource::Server,
            model: self.name.clone(),
        })
    }
}
