//! [`ServerModel`]: a [`ChatModel`] that talks to an OpenAI-compatible chat-completions server
//! (vLLM, llama.cpp's `llama-server`, Ollama, LM Studio, SGLang, TGI, OpenAI itself, ...).
//!
//! The client is blocking (it is called from rayon worker threads, one request per thread) and
//! built on `ureq`, with `http://` and `https://` (rustls) URLs.
//!
//! # The request
//! `POST {base_url}/chat/completions` with `model`, `messages` (`role`, `content`),
//! `temperature`, `top_p`, `max_tokens`, `stream: false` and `seed` (when one is set): the
//! request's [`SamplingParams`](colmin_llm::SamplingParams), each overridden by the
//! [`ServerConfig`] value where that is set. When the request has a
//! [`response_schema`](ChatRequest::response_schema) and [`JsonMode`] allows it, it also sends
//! `response_format: {"type": "json_schema", "json_schema": {"name": <role>, "schema": <schema>,
//! "strict": true}}`. In [`JsonMode::Auto`], a server that rejects that (400 or 422, or another
//! 4xx whose body mentions `response_format`, `json_schema` or "not supported") is asked again
//! at once without it, and once that works the model instance remembers that the server does
//! not support it and stops sending it ([`ServerModel::json_mode_supported`]). In
//! [`JsonMode::Required`] the rejection is an error.
//!
//! Every attempt carries [`RETRY_HEADER`] (`x-colmin-retry: N`, the number of attempts of the
//! same call before it), so that a retry is told apart from another call with the same body.
//!
//! # The answer
//! Read tolerantly: the text is `choices[0].message.content` (a `null` or missing content is
//! the empty string, which is an answer; an array of content parts is joined); extra fields and
//! an empty or missing `finish_reason` are ignored. Usage comes from `usage.prompt_tokens` and
//! `usage.completion_tokens` ([`UsageSource::Server`]); when the server reports none (or both
//! are 0) the tokens are counted on the client with the `cl100k_base` BPE
//! ([`count_tokens`], [`UsageSource::Counted`]), falling back to
//! [`estimate_tokens`] ([`UsageSource::Estimated`]) if that tokenizer
//! were ever unavailable. [`ChatResponse::model`] is the answer's `model`, or the configured
//! model. Bodies over [`MAX_RESPONSE_BYTES`] (4 MiB) are not read: one whose `Content-Length`
//! says so is refused before its first byte, one without is cut off at the limit.
//!
//! # Errors and retries
//! | what happened | error | retried |
//! |---|---|---|
//! | connection refused, reset or closed, DNS failure | [`ChatError::Unavailable`] | yes |
//! | no complete answer within `timeout_s` | [`ChatError::Timeout`] | yes |
//! | 429 | [`ChatError::Unavailable`] | yes, after `Retry-After` (seconds or an HTTP date, at most `retry_after_max_s`) or the backoff |
//! | 5xx (503 honours `Retry-After` too), 408 | [`ChatError::Unavailable`], [`ChatError::Timeout`] | yes, after the backoff |
//! | 401, 403 | [`ChatError::Refused`] naming the key's variable | no |
//! | 404 | [`ChatError::Refused`]: unknown model or wrong base URL | no |
//! | other 4xx | [`ChatError::Refused`] with the server's reason (at most 300 characters) | no |
//! | 3xx (redirects are not followed) | [`ChatError::Refused`] naming the new location | no |
//! | 2xx that is not a chat completion, body too large | [`ChatError::BadResponse`] | no |
//!
//! The backoff is deterministic: `backoff_initial_s`, doubling, at most `backoff_max_s`. After
//! `max_retries` retries the last error is returned, saying how many attempts were made.
//! [`ServerModel::with_sleep`] replaces the sleeping (tests). At most `max_in_flight` requests
//! of one [`ServerModel`] are on the wire at once (a counting semaphore; waiting for a backoff
//! does not hold a slot).
//!
//! # The API key
//! [`ServerConfig::api_key_env`] is the *name* of an environment variable; its value is read
//! for each request, sent as `Authorization: Bearer ...` when it is set and not empty, and
//! never stored: not in the configuration, a [`ServerModel`], its `Debug` output, errors
//! (which are scrubbed of it even where a server echoes it back) or caches.

use std::fmt;
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, SystemTime};

use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use colmin_llm::{
    count_prompt_tokens, count_tokens, estimate_prompt_tokens, estimate_tokens, ChatError, ChatModel, ChatRequest,
    ChatResponse, Usage, UsageSource,
};

/// The largest response body a [`ServerModel`] reads (4 MiB).
pub const MAX_RESPONSE_BYTES: u64 = 4 * 1024 * 1024;

/// How much of a server's error body goes into an error message, in characters.
const SNIPPET_CHARS: usize = 300;

/// Whether to ask the server for schema-constrained JSON (`response_format` with a JSON schema).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JsonMode {
    /// Send it with requests that have a schema; if the server rejects it, stop sending it.
    #[default]
    Auto,
    /// Never send it (the prompt still asks for JSON in words).
    Off,
    /// Always send it; a server that rejects it is an error.
    Required,
}

impl JsonMode {
    /// The configuration name: `auto`, `off` or `required`.
    pub fn as_str(self) -> &'static str {
        match self {
            JsonMode::Auto => "auto",
            JsonMode::Off => "off",
            JsonMode::Required => "required",
        }
    }
}

/// How to reach an OpenAI-compatible server, and how patiently. It holds the *name* of the
/// environment variable with the API key, never the key.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServerConfig {
    /// The API's base URL, up to and including the version: `http://127.0.0.1:8000/v1`
    /// (a trailing slash is fine). `http` or `https`.
    pub base_url: String,
    /// The model id the server knows, e.g. `Qwen/Qwen2.5-3B-Instruct`.
    pub model: String,
    /// The name of the environment variable holding the API key (default `OPENAI_API_KEY`);
    /// unset or empty: no `Authorization` header.
    pub api_key_env: String,
    /// Overrides the request's temperature when set.
    pub temperature: Option<f64>,
    /// Overrides the request's top_p when set.
    pub top_p: Option<f64>,
    /// Overrides the request's max_tokens when set.
    pub max_tokens: Option<u32>,
    /// Overrides the request's seed when set.
    pub seed: Option<u64>,
    /// The longest a whole request (connecting, sending, reading the answer) may take, in
    /// seconds (default 60).
    pub timeout_s: f64,
    /// How many times a retryable failure is retried (default 4: five attempts in all).
    pub max_retries: u32,
    /// The first backoff, in seconds (default 0.5); it doubles after each retry.
    pub backoff_initial_s: f64,
    /// The longest backoff, in seconds (default 8).
    pub backoff_max_s: f64,
    /// The longest `Retry-After` honoured, in seconds (default 60); longer ones wait this long.
    pub retry_after_max_s: f64,
    /// The most requests of one [`ServerModel`] on the wire at once (default 8).
    pub max_in_flight: usize,
    /// Whether to ask for schema-constrained JSON (default [`JsonMode::Auto`]).
    pub json_mode: JsonMode,
}

impl Default for ServerConfig {
    /// `http://127.0.0.1:8000/v1`, no model (it must be set), key in `$OPENAI_API_KEY`, the
    /// request's own sampling, 60 s timeout, 4 retries with backoff 0.5 s doubling to 8 s,
    /// `Retry-After` up to 60 s, 8 requests in flight, JSON mode auto.
    fn default() -> Self {
        ServerConfig {
            base_url: "http://127.0.0.1:8000/v1".into(),
            model: String::new(),
            api_key_env: "OPENAI_API_KEY".into(),
            temperature: None,
            top_p: None,
            max_tokens: None,
            seed: None,
            timeout_s: 60.0,
            max_retries: 4,
            backoff_initial_s: 0.5,
            backoff_max_s: 8.0,
            retry_after_max_s: 60.0,
            max_in_flight: 8,
            json_mode: JsonMode::Auto,
        }
    }
}

impl ServerConfig {
    /// The default configuration for `model` at `base_url`.
    pub fn new(base_url: impl Into<String>, model: impl Into<String>) -> Self {
        ServerConfig { base_url: base_url.into(), model: model.into(), ..ServerConfig::default() }
    }

    /// The base URL without trailing slashes.
    pub fn base(&self) -> &str {
        self.base_url.trim().trim_end_matches('/')
    }

    /// Whether the API key's variable is set to something non-empty (the value is not
    /// returned).
    pub fn api_key_set(&self) -> bool {
        api_key(&self.api_key_env).is_some()
    }

    /// Checks the configuration: an `http`/`https` URL with a host, a model, positive finite
    /// times, at least one request in flight.
    pub fn validate(&self) -> Result<(), String> {
        let base = self.base();
        let lower = base.to_ascii_lowercase();
        let rest = if let Some(rest) = lower.strip_prefix("http://") {
            rest
        } else if let Some(rest) = lower.strip_prefix("https://") {
            rest
        } else {
            return Err(format!("base_url `{base}` must start with http:// or https://"));
        };
        let host = rest.split(['/', '?', '#']).next().unwrap_or_default();
        if host.is_empty() || host.starts_with(':') {
            return Err(format!("base_url `{base}` has no host"));
        }
        if base.chars().any(|c| c.is_whitespace() || c.is_control()) {
            return Err(format!("base_url `{base}` contains whitespace"));
        }
        if self.model.trim().is_empty() {
            return Err("model is empty: name the model id the server serves".into());
        }
        if !(self.timeout_s.is_finite() && self.timeout_s > 0.0 && self.timeout_s <= 1e6) {
            return Err(format!("timeout_s = {} must be a positive number of seconds", self.timeout_s));
        }
        for (name, value) in [
            ("backoff_initial_s", self.backoff_initial_s),
            ("backoff_max_s", self.backoff_max_s),
            ("retry_after_max_s", self.retry_after_max_s),
        ] {
            if !(value.is_finite() && (0.0..=1e6).contains(&value)) {
                return Err(format!("{name} = {value} must be a non-negative number of seconds"));
            }
        }
        if self.max_in_flight == 0 {
            return Err("max_in_flight must be at least 1".into());
        }
        for (name, value) in [("temperature", self.temperature), ("top_p", self.top_p)] {
            if value.is_some_and(|v| !v.is_finite()) {
                return Err(format!("{name} must be a finite number"));
            }
        }
        Ok(())
    }
}

/// The API key in `$name`, if set and not empty.
fn api_key(name: &str) -> Option<String> {
    if name.is_empty() {
        return None;
    }
    std::env::var(name).ok().filter(|k| !k.trim().is_empty())
}

/// What kind of failure a [`ServerError`] is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ServerErrorKind {
    /// The configuration is not usable (no request was made).
    InvalidConfig,
    /// No connection: refused, reset, closed early, name not resolved, TLS failure.
    Unreachable,
    /// No complete answer in time.
    Timeout,
    /// 401 or 403: the API key is missing or wrong.
    Unauthorized,
    /// 404: unknown model or wrong base URL.
    NotFound,
    /// 429: too many requests.
    RateLimited,
    /// 5xx.
    ServerFault,
    /// The server declined the request (another 4xx; JSON mode required but rejected; a
    /// redirect).
    Rejected,
    /// A 2xx answer that could not be read, or one too large.
    BadResponse,
}

/// A failed request to a server, in more detail than [`ChatError`] (which it converts into).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ServerError {
    /// What kind of failure.
    pub kind: ServerErrorKind,
    /// The HTTP status, when there was an answer.
    pub status: Option<u16>,
    /// What happened, for people (never containing the API key).
    pub message: String,
    #[serde(skip)]
    retry_after: Option<Duration>,
}

impl ServerError {
    fn new(kind: ServerErrorKind, status: Option<u16>, message: impl Into<String>) -> Self {
        ServerError { kind, status, message: message.into(), retry_after: None }
    }

    /// Whether the same request may succeed later (unreachable, timeout, 429, 5xx).
    pub fn is_retryable(&self) -> bool {
        matches!(
            self.kind,
            ServerErrorKind::Unreachable
                | ServerErrorKind::Timeout
                | ServerErrorKind::RateLimited
                | ServerErrorKind::ServerFault
        )
    }

    /// The same error with every occurrence of `secret` replaced.
    fn redacted(mut self, secret: Option<&str>) -> Self {
        if let Some(secret) = secret.filter(|s| !s.is_empty()) {
            if self.message.contains(secret) {
                self.message = self.message.replace(secret, "[redacted]");
            }
        }
        self
    }
}

impl fmt::Display for ServerError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for ServerError {}

impl From<ServerError> for ChatError {
    fn from(e: ServerError) -> ChatError {
        match e.kind {
            ServerErrorKind::Unreachable | ServerErrorKind::RateLimited | ServerErrorKind::ServerFault => {
                ChatError::Unavailable(e.message)
            }
            ServerErrorKind::Timeout => ChatError::Timeout(e.message),
            ServerErrorKind::BadResponse => ChatError::BadResponse(e.message),
            ServerErrorKind::InvalidConfig
            | ServerErrorKind::Unauthorized
            | ServerErrorKind::NotFound
            | ServerErrorKind::Rejected => ChatError::Refused(e.message),
        }
    }
}

/// A counting semaphore bounding the requests in flight.
struct Gate {
    max: usize,
    used: Mutex<usize>,
    freed: Condvar,
}

struct Permit<'a>(&'a Gate);

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

impl Gate {
    fn new(max: usize) -> Gate {
        Gate { max: max.max(1), used: Mutex::new(0), freed: Condvar::new() }
    }

    fn acquire(&self) -> Permit<'_> {
        let mut used = lock(&self.used);
        while *used >= self.max {
            used = self.freed.wait(used).unwrap_or_else(|poisoned| poisoned.into_inner());
        }
        *used += 1;
        Permit(self)
    }
}

impl Drop for Permit<'_> {
    fn drop(&mut self) {
        let mut used = lock(&self.0.used);
        *used = used.saturating_sub(1);
        self.0.freed.notify_one();
    }
}

const JSON_UNKNOWN: u8 = 0;
const JSON_SUPPORTED: u8 = 1;
const JSON_UNSUPPORTED: u8 = 2;

type Sleep = dyn Fn(Duration) + Send + Sync;

/// A [`ChatModel`] served by an OpenAI-compatible HTTP server (see the [module docs](self)).
/// `Send + Sync`: share one between threads (it bounds their concurrent requests).
pub struct ServerModel {
    config: ServerConfig,
    base: String,
    agent: ureq::Agent,
    gate: Gate,
    json_support: AtomicU8,
    sleep: Arc<Sleep>,
    /// Calls in a row that ended with the server unreachable (see [`FAIL_FAST_AFTER`]).
    unreachable_streak: std::sync::atomic::AtomicU32,
}

/// The request header that says how many attempts of the same call came before this one (`0`
/// on the first): a retry is the same body again, and this tells a server (or a proxy's log)
/// that it is a retry and not another call that happens to ask the same thing. The test
/// server of `colmin fake-server` draws its faults from it, so that identical requests of
/// episodes running at the same time get the same faults in any order.
pub const RETRY_HEADER: &str = "x-colmin-retry";

/// After this many calls in a row found the server unreachable, later calls try once without
/// retrying until one gets through: a dead server costs one connection attempt per call, not
/// the whole backoff, so a long benchmark against it ends in minutes with recorded fallbacks.
pub const FAIL_FAST_AFTER: u32 = 3;

impl fmt::Debug for ServerModel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ServerModel")
            .field("config", &self.config)
            .field("json_mode_supported", &self.json_mode_supported())
            .finish_non_exhaustive()
    }
}

/// What came back from one HTTP exchange.
struct HttpAnswer {
    status: u16,
    body: String,
    retry_after: Option<String>,
    location: Option<String>,
}

#[derive(Clone, Copy, PartialEq)]
enum Endpoint {
    Models,
    Chat,
}

impl ServerModel {
    /// A model for `config`, after checking it ([`ServerConfig::validate`]): an invalid
    /// configuration is [`ChatError::Refused`]. Nothing is sent yet.
    pub fn new(config: ServerConfig) -> Result<ServerModel, ChatError> {
        ServerModel::build(config).map_err(ChatError::from)
    }

    /// [`ServerModel::new`] with the detailed error.
    pub fn build(config: ServerConfig) -> Result<ServerModel, ServerError> {
        config.validate().map_err(|e| {
            ServerError::new(ServerErrorKind::InvalidConfig, None, format!("invalid server configuration: {e}"))
        })?;
        let timeout = Duration::try_from_secs_f64(config.timeout_s).unwrap_or(Duration::from_secs(60));
        let agent_config = ureq::Agent::config_builder()
            .timeout_global(Some(timeout))
            .http_status_as_error(false)
            .user_agent(format!("colmin/{}", env!("CARGO_PKG_VERSION")))
            // A redirect is reported, not followed (a POST cannot follow one anyway).
            .max_redirects(0)
            .max_redirects_will_error(false)
            .build();
        Ok(ServerModel {
            base: config.base().to_string(),
            agent: agent_config.into(),
            gate: Gate::new(config.max_in_flight),
            json_support: AtomicU8::new(JSON_UNKNOWN),
            sleep: Arc::new(std::thread::sleep),
            unreachable_streak: std::sync::atomic::AtomicU32::new(0),
            config,
        })
    }

    /// The same model waiting with `sleep` instead of `std::thread::sleep` between retries
    /// (tests record the delays instead of waiting them).
    pub fn with_sleep<F: Fn(Duration) + Send + Sync + 'static>(mut self, sleep: F) -> Self {
        self.sleep = Arc::new(sleep);
        self
    }

    /// The configuration.
    pub fn config(&self) -> &ServerConfig {
        &self.config
    }

    /// Whether the server accepted `response_format` with a JSON schema: `None` until a request
    /// with a schema has been answered, then `Some(true)` or `Some(false)`.
    pub fn json_mode_supported(&self) -> Option<bool> {
        match self.json_support.load(Ordering::SeqCst) {
            JSON_SUPPORTED => Some(true),
            JSON_UNSUPPORTED => Some(false),
            _ => None,
        }
    }

    /// The ids of the models the server lists (`GET {base}/models`), retried like a chat
    /// request.
    pub fn list_models(&self) -> Result<Vec<String>, ChatError> {
        self.list_models_detailed().map_err(ChatError::from)
    }

    /// [`ServerModel::list_models`] with the detailed error.
    pub fn list_models_detailed(&self) -> Result<Vec<String>, ServerError> {
        let key = self.api_key_checked()?;
        let url = format!("{}/models", self.base);
        let result = self.retry(|retry| {
            let answer = {
                let _permit = self.gate.acquire();
                self.exchange(&url, None, key.as_deref(), retry)?
            };
            if !(200..300).contains(&answer.status) {
                return Err(self.status_error(&answer, &url, Endpoint::Models));
            }
            parse_model_list(&answer.body)
        });
        result.map_err(|e| e.redacted(key.as_deref()))
    }

    /// [`ChatModel::chat`] with the detailed error.
    pub fn chat_detailed(&self, request: &ChatRequest) -> Result<ChatResponse, ServerError> {
        let key = self.api_key_checked()?;
        let url = format!("{}/chat/completions", self.base);
        let mode = self.config.json_mode;
        let mut use_schema = request.response_schema.is_some()
            && match mode {
                JsonMode::Off => false,
                JsonMode::Required => true,
                JsonMode::Auto => self.json_mode_supported() != Some(false),
            };
        // A 400/422 that did not name the schema: it is the schema's fault only if the request
        // then succeeds without it.
        let mut suspect_schema = false;
        let result = self.retry(|retry| loop {
            let body = self.request_body(request, use_schema);
            let bytes = serde_json::to_vec(&body).map_err(|e| {
                ServerError::new(ServerErrorKind::InvalidConfig, None, format!("unencodable request: {e}"))
            })?;
            let answer = {
                let _permit = self.gate.acquire();
                self.exchange(&url, Some(&bytes), key.as_deref(), retry)?
            };
            if (200..300).contains(&answer.status) {
                let response = self.parse_completion(&answer.body, request)?;
                if use_schema {
                    self.json_support.store(JSON_SUPPORTED, Ordering::SeqCst);
                } else if suspect_schema {
                    self.json_support.store(JSON_UNSUPPORTED, Ordering::SeqCst);
                }
                return Ok(response);
            }
            if use_schema && schema_rejected(answer.status, &answer.body) {
                if mode == JsonMode::Required {
                    if mentions_schema(&answer.body) {
                        self.json_support.store(JSON_UNSUPPORTED, Ordering::SeqCst);
                    }
                    return Err(ServerError::new(
                        ServerErrorKind::Rejected,
                        Some(answer.status),
                        format!(
                            "json_mode = \"required\", so the request carried response_format (json_schema), and {url} \
                             rejected it: {} {}: {}. If the server cannot constrain output to a JSON schema, set \
                             json_mode = \"auto\" or \"off\"",
                            answer.status,
                            reason(answer.status),
                            snippet(&answer.body)
                        ),
                    ));
                }
                use_schema = false;
                if mentions_schema(&answer.body) {
                    self.json_support.store(JSON_UNSUPPORTED, Ordering::SeqCst);
                } else {
                    suspect_schema = true;
                }
                continue;
            }
            return Err(self.status_error(&answer, &url, Endpoint::Chat));
        });
        result.map_err(|e| e.redacted(key.as_deref()))
    }

    /// The API key, if set; an error if it cannot go into a header.
    fn api_key_checked(&self) -> Result<Option<String>, ServerError> {
        let key = api_key(&self.config.api_key_env);
        if let Some(k) = &key {
            if !k.bytes().all(|b| (0x20..0x7f).contains(&b)) {
                return Err(ServerError::new(
                    ServerErrorKind::InvalidConfig,
                    None,
                    format!(
                        "the API key in ${} contains characters that cannot go into an HTTP header",
                        self.config.api_key_env
                    ),
                ));
            }
        }
        Ok(key.map(|k| k.trim().to_string()))
    }

    /// The JSON body of a chat request.
    fn request_body(&self, request: &ChatRequest, with_schema: bool) -> Value {
        let c = &self.config;
        let s = &request.sampling;
        let messages: Vec<Value> =
            request.messages.iter().map(|m| json!({"role": m.role.as_str(), "content": m.content})).collect();
        let mut body = json!({
            "model": c.model,
            "messages": messages,
            "temperature": c.temperature.unwrap_or(s.temperature),
            "top_p": c.top_p.unwrap_or(s.top_p),
            "max_tokens": c.max_tokens.unwrap_or(s.max_tokens),
            "stream": false,
        });
        if let Some(seed) = c.seed.or(s.seed) {
            body["seed"] = json!(seed);
        }
        if with_schema {
            if let Some(schema) = &request.response_schema {
                body["response_format"] = json!({
                    "type": "json_schema",
                    "json_schema": {"name": request.role.as_str(), "schema": schema, "strict": true}
                });
            }
        }
        body
    }

    /// One HTTP exchange: GET when `body` is `None`, else POST of JSON; `retry` is how many
    /// attempts of the same call came before (sent as [`RETRY_HEADER`]).
    fn exchange(
        &self,
        url: &str,
        body: Option<&[u8]>,
        key: Option<&str>,
        retry: u32,
    ) -> Result<HttpAnswer, ServerError> {
        let auth = key.map(|k| format!("Bearer {k}"));
        let retry = retry.to_string();
        let sent = match body {
            None => {
                let mut req =
                    self.agent.get(url).header("accept", "application/json").header(RETRY_HEADER, retry.as_str());
                if let Some(auth) = &auth {
                    req = req.header("authorization", auth);
                }
                req.call()
            }
            Some(bytes) => {
                let mut req = self
                    .agent
                    .post(url)
                    .header("accept", "application/json")
                    .header("content-type", "application/json")
                    .header(RETRY_HEADER, retry.as_str());
                if let Some(auth) = &auth {
                    req = req.header("authorization", auth);
                }
                req.send(bytes)
            }
        };
        let mut response = sent.map_err(|e| self.transport_error(e, url))?;
        let status = response.status().as_u16();
        let header =
            |name: &str| response.headers().get(name).and_then(|v| v.to_str().ok()).map(|v| v.trim().to_string());
        let (retry_after, location) = (header("retry-after"), header("location"));
        // A body announced over the limit is refused before it is read: at once, and the same
        // way however fast it would have come (reading it could race with the timeout).
        if header("content-length").and_then(|v| v.parse::<u64>().ok()).is_some_and(|n| n > MAX_RESPONSE_BYTES) {
            return Err(too_large(url));
        }
        let bytes = response
            .body_mut()
            .with_config()
            .limit(MAX_RESPONSE_BYTES)
            .read_to_vec()
            .map_err(|e| self.transport_error(e, url))?;
        Ok(HttpAnswer { status, body: String::from_utf8_lossy(&bytes).into_owned(), retry_after, location })
    }

    /// A ureq error as a [`ServerError`].
    fn transport_error(&self, e: ureq::Error, url: &str) -> ServerError {
        use ServerErrorKind::*;
        let timeout = self.config.timeout_s;
        match e {
            ureq::Error::Timeout(_) => {
                ServerError::new(Timeout, None, format!("no answer from {url} within {timeout} s"))
            }
            ureq::Error::BodyExceedsLimit(_) => too_large(url),
            ureq::Error::HostNotFound => {
                ServerError::new(Unreachable, None, format!("cannot resolve the host of {url}"))
            }
            ureq::Error::Io(io) => match io.kind() {
                std::io::ErrorKind::TimedOut | std::io::ErrorKind::WouldBlock => {
                    ServerError::new(Timeout, None, format!("no answer from {url} within {timeout} s ({io})"))
                }
                std::io::ErrorKind::ConnectionRefused => {
                    ServerError::new(Unreachable, None, format!("connection refused by {url}: is the server running?"))
                }
                _ => ServerError::new(Unreachable, None, format!("connection to {url} failed: {io}")),
            },
            ureq::Error::BadUri(u) => ServerError::new(InvalidConfig, None, format!("bad URL {u}")),
            ureq::Error::Http(h) => {
                ServerError::new(InvalidConfig, None, format!("cannot build the request to {url}: {h}"))
            }
            ureq::Error::Protocol(p) => {
                ServerError::new(Unreachable, None, format!("the connection to {url} broke off mid-answer: {p}"))
            }
            other => ServerError::new(Unreachable, None, format!("request to {url} failed: {other}")),
        }
    }

    /// The error for a non-2xx answer.
    fn status_error(&self, answer: &HttpAnswer, url: &str, endpoint: Endpoint) -> ServerError {
        use ServerErrorKind::*;
        let status = answer.status;
        let head = format!("{status} {}", reason(status)).trim_end().to_string();
        let detail = snippet(&answer.body);
        let (kind, message) = match status {
            401 | 403 => {
                let env = &self.config.api_key_env;
                let state = if api_key(env).is_some() {
                    "it is set, but the server did not accept it"
                } else {
                    "it is not set"
                };
                (Unauthorized, format!("{head}: check the API key in ${env} ({state})"))
            }
            404 => match endpoint {
                Endpoint::Chat => (
                    NotFound,
                    format!(
                        "{head} from {url}: unknown model `{}` or wrong base URL (it usually ends in /v1): {detail}",
                        self.config.model
                    ),
                ),
                Endpoint::Models => (NotFound, format!("{head} from {url}: wrong base URL (it usually ends in /v1)?")),
            },
            408 => (Timeout, format!("{head} from {url}: {detail}")),
            429 => (RateLimited, format!("{head} from {url}: {detail}")),
            500..=599 => (ServerFault, format!("{head} from {url}: {detail}")),
            400..=499 => (Rejected, format!("{head} from {url}: {detail}")),
            300..=399 => (
                Rejected,
                format!(
                    "{head}: {url} redirects to {}; set base_url to where the API is",
                    answer.location.as_deref().unwrap_or("(no Location given)")
                ),
            ),
            _ => (BadResponse, format!("unexpected status {head} from {url}: {detail}")),
        };
        let mut error = ServerError::new(kind, Some(status), message);
        if matches!(status, 429 | 503) {
            let cap = self.config.retry_after_max_s;
            error.retry_after =
                answer.retry_after.as_deref().and_then(|v| parse_retry_after(v, SystemTime::now(), cap));
        }
        error
    }

    /// Reads a chat completion.
    fn parse_completion(&self, body: &str, request: &ChatRequest) -> Result<ChatResponse, ServerError> {
        let bad = |msg: String| ServerError::new(ServerErrorKind::BadResponse, None, msg);
        let value: Value =
            serde_json::from_str(body).map_err(|e| bad(format!("the answer is not JSON ({e}): {}", snippet(body))))?;
        let choice = value.get("choices").and_then(Value::as_array).and_then(|c| c.first());
        let Some(choice) = choice else {
            if let Some(message) = error_message(&value) {
                return Err(bad(format!("the server answered with an error: {}", truncate(&message))));
            }
            return Err(bad(format!("the answer has no choices: {}", snippet(body))));
        };
        if !choice.is_object() {
            return Err(bad(format!("choices[0] is not an object: {}", snippet(body))));
        }
        let content = choice.get("message").and_then(|m| m.get("content"));
        let text = match content {
            Some(Value::String(s)) => s.clone(),
            Some(Value::Array(parts)) => parts
                .iter()
                .filter_map(|p| p.as_str().or_else(|| p.get("text").and_then(Value::as_str)))
                .collect::<Vec<_>>()
                .join(""),
            Some(Value::Null) | None => choice.get("text").and_then(Value::as_str).unwrap_or_default().to_string(),
            Some(other) => {
                return Err(bad(format!("message content is neither text nor null: {}", truncate(&other.to_string()))))
            }
        };
        let reported = value.get("usage").and_then(|u| {
            let prompt_tokens = token_count(u.get("prompt_tokens")?)?;
            let completion_tokens = token_count(u.get("completion_tokens")?)?;
            Some(Usage { prompt_tokens, completion_tokens })
        });
        let (usage, usage_source) = match reported.filter(|u| u.total() > 0) {
            Some(usage) => (usage, UsageSource::Server),
            None => match (count_prompt_tokens(&request.messages), count_tokens(&text)) {
                (Some(prompt_tokens), Some(completion_tokens)) => {
                    (Usage { prompt_tokens, completion_tokens }, UsageSource::Counted)
                }
                _ => (
                    Usage {
                        prompt_tokens: estimate_prompt_tokens(&request.messages),
                        completion_tokens: estimate_tokens(&text),
                    },
                    UsageSource::Estimated,
                ),
            },
        };
        let model = value
            .get("model")
            .and_then(Value::as_str)
            .filter(|m| !m.trim().is_empty())
            .unwrap_or(&self.config.model)
            .to_string();
        Ok(ChatResponse { text, usage, usage_source, model })
    }

    /// The delay before retry number `retry` (0 for the first): deterministic, doubling, capped.
    fn backoff(&self, retry: u32) -> Duration {
        let c = &self.config;
        let secs = (c.backoff_initial_s * 2f64.powi(retry.min(60) as i32)).min(c.backoff_max_s);
        Duration::try_from_secs_f64(secs).unwrap_or(Duration::ZERO)
    }

    /// Runs `attempt` (given the number of attempts before it) until it succeeds, fails for
    /// good, or the retries are spent.
    fn retry<T>(&self, mut attempt: impl FnMut(u32) -> Result<T, ServerError>) -> Result<T, ServerError> {
        let mut attempts = 0u32;
        let dead = self.unreachable_streak.load(Ordering::SeqCst) >= FAIL_FAST_AFTER;
        let max_retries = if dead { 0 } else { self.config.max_retries };
        loop {
            attempts += 1;
            match attempt(attempts - 1) {
                Ok(value) => {
                    self.unreachable_streak.store(0, Ordering::SeqCst);
                    return Ok(value);
                }
                Err(e) if e.is_retryable() && attempts <= max_retries => {
                    let delay = e.retry_after.unwrap_or_else(|| self.backoff(attempts - 1));
                    (self.sleep)(delay);
                }
                Err(mut e) => {
                    if e.kind == ServerErrorKind::Unreachable {
                        self.unreachable_streak.fetch_add(1, Ordering::SeqCst);
                        if dead {
                            e.message.push_str(" (not retried: the server has been unreachable for several calls)");
                        }
                    } else {
                        self.unreachable_streak.store(0, Ordering::SeqCst);
                    }
                    if attempts > 1 {
                        e.message.push_str(&format!(" (gave up after {attempts} attempts)"));
                    }
                    return Err(e);
                }
            }
        }
    }
}

impl ChatModel for ServerModel {
    /// The configured model id.
    fn name(&self) -> &str {
        &self.config.model
    }

    fn chat(&self, request: &ChatRequest) -> Result<ChatResponse, ChatError> {
        self.chat_detailed(request).map_err(ChatError::from)
    }
}

/// A token count: a non-negative integer (or an integral float, as some servers send).
fn token_count(v: &Value) -> Option<u64> {
    v.as_u64().or_else(|| v.as_f64().filter(|f| f.is_finite() && *f >= 0.0 && f.fract() == 0.0).map(|f| f as u64))
}

/// Reads `GET /models`: `{"data": [{"id": ...}]}` (or `{"models": [...]}`, or a bare list).
fn parse_model_list(body: &str) -> Result<Vec<String>, ServerError> {
    let bad = |msg: String| ServerError::new(ServerErrorKind::BadResponse, None, msg);
    let value: Value =
        serde_json::from_str(body).map_err(|e| bad(format!("the model list is not JSON ({e}): {}", snippet(body))))?;
    let list = value
        .get("data")
        .or_else(|| value.get("models"))
        .or(if value.is_array() { Some(&value) } else { None })
        .and_then(Value::as_array)
        .ok_or_else(|| bad(format!("the model list has no `data` array: {}", snippet(body))))?;
    Ok(list
        .iter()
        .filter_map(|m| m.as_str().or_else(|| m.get("id").or_else(|| m.get("name")).and_then(Value::as_str)))
        .map(str::to_string)
        .collect())
}

/// The error of an answer over [`MAX_RESPONSE_BYTES`] (announced, or found reading it).
fn too_large(url: &str) -> ServerError {
    ServerError::new(
        ServerErrorKind::BadResponse,
        None,
        format!("the answer from {url} is too large (over {} MiB)", MAX_RESPONSE_BYTES / (1024 * 1024)),
    )
}

/// Whether a 4xx answer to a request with `response_format` may be the server rejecting it.
fn schema_rejected(status: u16, body: &str) -> bool {
    match status {
        400 | 422 => true,
        401 | 403 | 404 | 408 | 429 => false,
        400..=499 => mentions_schema(body),
        _ => false,
    }
}

/// Whether an error body talks about `response_format` or JSON schemas.
fn mentions_schema(body: &str) -> bool {
    let lower = body.to_ascii_lowercase();
    ["response_format", "json_schema", "not supported", "unsupported"].iter().any(|w| lower.contains(w))
}

/// The message of an OpenAI-style (or FastAPI-style) error body.
fn error_message(value: &Value) -> Option<String> {
    let error = value.get("error");
    let message = error
        .and_then(|e| e.get("message"))
        .and_then(Value::as_str)
        .or_else(|| error.and_then(Value::as_str))
        .or_else(|| value.get("message").and_then(Value::as_str))
        .map(str::to_string);
    message.or_else(|| value.get("detail").map(|d| d.as_str().map(str::to_string).unwrap_or_else(|| d.to_string())))
}

/// The reason an error body gives: its message when it is JSON with one, else the body;
/// whitespace collapsed, at most [`SNIPPET_CHARS`] characters.
fn snippet(body: &str) -> String {
    let message = serde_json::from_str::<Value>(body).ok().and_then(|v| error_message(&v));
    let text = message.unwrap_or_else(|| body.to_string());
    let text = text.split_whitespace().collect::<Vec<_>>().join(" ");
    if text.is_empty() {
        "(empty body)".into()
    } else {
        truncate(&text)
    }
}

/// `text` cut to [`SNIPPET_CHARS`] characters, with an ellipsis when cut.
fn truncate(text: &str) -> String {
    match text.char_indices().nth(SNIPPET_CHARS) {
        Some((i, _)) => format!("{}...", &text[..i]),
        None => text.to_string(),
    }
}

/// A `Retry-After` value (seconds, or an HTTP date) as a delay from `now`, at most `cap_s`.
fn parse_retry_after(value: &str, now: SystemTime, cap_s: f64) -> Option<Duration> {
    let value = value.trim();
    let cap = Duration::try_from_secs_f64(cap_s).unwrap_or(Duration::ZERO);
    if let Ok(secs) = value.parse::<f64>() {
        if !secs.is_finite() || secs < 0.0 {
            return None;
        }
        return Some(Duration::try_from_secs_f64(secs.min(cap_s)).unwrap_or(cap));
    }
    let when = httpdate::parse_http_date(value).ok()?;
    Some(when.duration_since(now).unwrap_or(Duration::ZERO).min(cap))
}

/// The standard reason phrase of an HTTP status ("" for one not listed); the test server's
/// status lines use it too.
pub(crate) fn reason(status: u16) -> &'static str {
    match status {
        200 => "OK",
        201 => "Created",
        204 => "No Content",
        301 => "Moved Permanently",
        302 => "Found",
        303 => "See Other",
        307 => "Temporary Redirect",
        308 => "Permanent Redirect",
        400 => "Bad Request",
        401 => "Unauthorized",
        403 => "Forbidden",
        404 => "Not Found",
        405 => "Method Not Allowed",
        408 => "Request Timeout",
        409 => "Conflict",
        413 => "Payload Too Large",
        415 => "Unsupported Media Type",
        422 => "Unprocessable Entity",
        429 => "Too Many Requests",
        500 => "Internal Server Error",
        501 => "Not Implemented",
        502 => "Bad Gateway",
        503 => "Service Unavailable",
        504 => "Gateway Timeout",
        _ => "",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_defaults_and_serde() {
        let c = ServerConfig::default();
        assert_eq!((c.timeout_s, c.max_retries, c.max_in_flight), (60.0, 4, 8));
        assert_eq!((c.backoff_initial_s, c.backoff_max_s, c.retry_after_max_s), (0.5, 8.0, 60.0));
        assert_eq!(c.api_key_env, "OPENAI_API_KEY");
        assert_eq!(c.json_mode, JsonMode::Auto);
        let parsed: ServerConfig =
            serde_json::from_value(json!({"model": "m", "json_mode": "required", "max_tokens": 64})).unwrap();
        assert_eq!(parsed.json_mode, JsonMode::Required);
        assert_eq!(parsed.max_tokens, Some(64));
        assert_eq!(parsed.base_url, "http://127.0.0.1:8000/v1");
        assert!(serde_json::from_value::<ServerConfig>(json!({"model": "m", "api_key": "x"})).is_err());
        assert_eq!(serde_json::to_value(JsonMode::Off).unwrap(), json!("off"));
        assert_eq!(JsonMode::Required.as_str(), "required");
    }

    #[test]
    fn validation() {
        let ok = ServerConfig::new("https://api.example.com/v1/", "m");
        assert_eq!(ok.validate(), Ok(()));
        assert_eq!(ok.base(), "https://api.example.com/v1");
        assert!(ServerConfig::new("HTTP://127.0.0.1:8000/v1", "m").validate().is_ok());
        for bad in ["ftp://x/v1", "127.0.0.1:8000/v1", "http:///v1", "http://:80/v1", "http://a b/v1"] {
            assert!(ServerConfig::new(bad, "m").validate().is_err(), "{bad}");
        }
        assert!(ServerConfig::new("http://x/v1", " ").validate().unwrap_err().contains("model"));
        let mut c = ServerConfig::new("http://x/v1", "m");
        c.timeout_s = 0.0;
        assert!(c.validate().unwrap_err().contains("timeout_s"));
        c.timeout_s = 1.0;
        c.max_in_flight = 0;
        assert!(c.validate().unwrap_err().contains("max_in_flight"));
        c.max_in_flight = 1;
        c.backoff_max_s = f64::NAN;
        assert!(c.validate().is_err());
        assert!(
            matches!(ServerModel::new(ServerConfig::new("nope", "m")), Err(ChatError::Refused(m)) if m.contains("http://"))
        );
    }

    #[test]
    fn backoff_doubles_and_caps() {
        let mut c = ServerConfig::new("http://x/v1", "m");
        c.backoff_initial_s = 0.5;
        c.backoff_max_s = 3.0;
        let model = ServerModel::new(c).unwrap();
        let delays: Vec<f64> = (0..5).map(|r| model.backoff(r).as_secs_f64()).collect();
        assert_eq!(delays, [0.5, 1.0, 2.0, 3.0, 3.0]);
        assert_eq!(model.backoff(1000), Duration::from_secs(3));
    }

    #[test]
    fn retry_after_values() {
        let now = SystemTime::UNIX_EPOCH + Duration::from_secs(784_111_777); // Sun, 06 Nov 1994 08:49:37 GMT
        assert_eq!(parse_retry_after("1", now, 60.0), Some(Duration::from_secs(1)));
        assert_eq!(parse_retry_after(" 2.5 ", now, 60.0), Some(Duration::from_millis(2500)));
        assert_eq!(parse_retry_after("3600", now, 60.0), Some(Duration::from_secs(60)));
        assert_eq!(parse_retry_after("1e300", now, 60.0), Some(Duration::from_secs(60)));
        assert_eq!(parse_retry_after("-1", now, 60.0), None);
        assert_eq!(parse_retry_after("soon", now, 60.0), None);
        assert_eq!(parse_retry_after("Sun, 06 Nov 1994 08:49:47 GMT", now, 60.0), Some(Duration::from_secs(10)));
        assert_eq!(parse_retry_after("Sun, 06 Nov 1994 08:49:00 GMT", now, 60.0), Some(Duration::ZERO));
        assert_eq!(parse_retry_after("Sun, 06 Nov 1994 10:00:00 GMT", now, 60.0), Some(Duration::from_secs(60)));
    }

    #[test]
    fn snippets_and_schema_rejections() {
        assert_eq!(snippet(r#"{"error": {"message": "bad   thing\nhere"}}"#), "bad thing here");
        assert_eq!(snippet(r#"{"detail": [{"msg": "x"}]}"#), r#"[{"msg":"x"}]"#);
        assert_eq!(snippet(""), "(empty body)");
        let long = "é".repeat(1000);
        let cut = snippet(&long);
        assert_eq!(cut.chars().count(), SNIPPET_CHARS + 3);
        assert!(schema_rejected(400, "context too long"));
        assert!(schema_rejected(422, ""));
        assert!(schema_rejected(409, "response_format is not supported"));
        assert!(!schema_rejected(409, "busy"));
        assert!(!schema_rejected(401, "response_format"));
        assert!(!schema_rejected(500, "response_format"));
    }

    #[test]
    fn model_lists() {
        assert_eq!(parse_model_list(r#"{"data": [{"id": "a"}, {"id": "b"}]}"#).unwrap(), ["a", "b"]);
        assert_eq!(parse_model_list(r#"{"models": [{"name": "c"}]}"#).unwrap(), ["c"]);
        assert_eq!(parse_model_list(r#"["d"]"#).unwrap(), ["d"]);
        assert_eq!(parse_model_list("nope").unwrap_err().kind, ServerErrorKind::BadResponse);
        assert_eq!(parse_model_list("{}").unwrap_err().kind, ServerErrorKind::BadResponse);
    }

    #[test]
    fn request_body_overrides() {
        let mut c = ServerConfig::new("http://x/v1", "m");
        c.temperature = Some(0.7);
        c.seed = Some(9);
        let model = ServerModel::new(c).unwrap();
        let mut req = ChatRequest::new(colmin_llm::Role::Consensus, vec![colmin_llm::Message::user("q")]);
        req.response_schema = Some(json!({"type": "object"}));
        let body = model.request_body(&req, true);
        assert_eq!(body["temperature"], json!(0.7));
        assert_eq!(body["top_p"], json!(1.0));
        assert_eq!(body["max_tokens"], json!(256));
        assert_eq!(body["seed"], json!(9));
        assert_eq!(body["messages"], json!([{"role": "user", "content": "q"}]));
        assert_eq!(body["response_format"]["json_schema"]["name"], json!("consensus"));
        assert_eq!(body["response_format"]["json_schema"]["strict"], json!(true));
        let plain = model.request_body(&req, false);
        assert!(plain.get("response_format").is_none());
    }

    #[test]
    fn redaction() {
        let e = ServerError::new(ServerErrorKind::Rejected, Some(400), "bad key sk-abc here sk-abc")
            .redacted(Some("sk-abc"));
        assert_eq!(e.message, "bad key [redacted] here [redacted]");
        let e: ChatError = e.into();
        assert!(matches!(e, ChatError::Refused(_)));
    }
}
