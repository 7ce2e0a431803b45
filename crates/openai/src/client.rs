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
//! [`JsonMode::Required`] the rejection is an error. An answer in `json_object` that does not
//! fit its schema is asked again once in `guided_json`, which takes over when its answer fits
//! (a server that reads `json_object` as plain JSON mode; see [`crate::forms`]).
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
use std::sync::atomic::Ordering;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant, SystemTime};

use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use colmin_llm::{
    count_prompt_tokens, count_tokens, estimate_prompt_tokens, estimate_tokens, ChatError, ChatModel, ChatRequest,
    ChatResponse, Speaker, Usage, UsageSource,
};

pub use crate::endpoints::BaseUrls;
use crate::endpoints::Endpoints;
use crate::forms::{fits, format_refused, plausible_usage, FormState, JsonObjectVerdict, Refusal};
pub use crate::forms::{JsonMode, OutputForm};

/// The largest response body a [`ServerModel`] reads (4 MiB).
pub const MAX_RESPONSE_BYTES: u64 = 4 * 1024 * 1024;

/// How much of a server's error body goes into an error message, in characters.
const SNIPPET_CHARS: usize = 300;

/// Where a request's system message goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SystemMode {
    /// Sent as a `system` message.
    #[default]
    Keep,
    /// Folded into the first user turn (system text, a blank line, the user's text), as Gemma's
    /// own template does: for servers whose chat template drops system messages (for instance
    /// llama-cpp-python's `gemma` chat format).
    Fold,
}

/// How to reach an OpenAI-compatible server, and how patiently. It holds the *name* of the
/// environment variable with the API key, never the key.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServerConfig {
    /// The API's base URL, up to and including the version: `http://127.0.0.1:8000/v1`
    /// (a trailing slash is fine), `http` or `https`; or a list of the base URLs of equivalent
    /// servers, which share the load (fewest requests in flight, in turn; a retry fails over to
    /// another one). What the client learns of structured output holds for all of them.
    pub base_url: BaseUrls,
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
    /// Whether, and in which form, to ask for schema-constrained JSON (default
    /// [`JsonMode::Auto`]: the forms in turn, see [`crate::forms`]).
    pub json_mode: JsonMode,
    /// Where the system message goes (default [`SystemMode::Keep`]; `"fold"` for servers whose
    /// template drops system messages).
    pub system: SystemMode,
    /// Whether to ask for a streamed answer (`stream: true`, read as server-sent events; default
    /// false). A server that stops generating only when a *streamed* request's connection closes
    /// (llama-cpp-python) needs it for an abandoned request to be cancelled; a server that
    /// answers with a plain completion anyway is read as usual.
    pub stream: bool,
    /// Whether a request's deadline (the negotiation's time budget) bounds its wait and retries
    /// (default true); false: only `timeout_s` and `max_retries` do.
    pub follow_budget: bool,
}

impl Default for ServerConfig {
    /// `http://127.0.0.1:8000/v1`, no model (it must be set), key in `$OPENAI_API_KEY`, the
    /// request's own sampling, 60 s timeout, 4 retries with backoff 0.5 s doubling to 8 s,
    /// `Retry-After` up to 60 s, 8 requests in flight, JSON mode auto, system messages kept, no
    /// streaming, the request's deadline followed.
    fn default() -> Self {
        ServerConfig {
            base_url: BaseUrls::One("http://127.0.0.1:8000/v1".into()),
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
            system: SystemMode::Keep,
            stream: false,
            follow_budget: true,
        }
    }
}

impl ServerConfig {
    /// The default configuration for `model` at `base_url`.
    pub fn new(base_url: impl Into<String>, model: impl Into<String>) -> Self {
        ServerConfig { base_url: BaseUrls::One(base_url.into()), model: model.into(), ..ServerConfig::default() }
    }

    /// The (first) base URL without trailing slashes.
    pub fn base(&self) -> &str {
        self.base_url.first()
    }

    /// Whether the API key's variable is set to something non-empty (the value is not
    /// returned).
    pub fn api_key_set(&self) -> bool {
        api_key(&self.api_key_env).is_some()
    }

    /// Checks the configuration: an `http`/`https` URL with a host, a model, positive finite
    /// times, at least one request in flight.
    pub fn validate(&self) -> Result<(), String> {
        let urls = self.base_url.all();
        if urls.is_empty() {
            return Err("base_url is an empty list: name at least one server".into());
        }
        for base in urls {
            validate_url(base)?;
        }
        self.validate_settings()
    }

    /// The checks of everything but the URLs.
    fn validate_settings(&self) -> Result<(), String> {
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

/// Checks one base URL: `http`/`https` with a host, no whitespace.
fn validate_url(base: &str) -> Result<(), String> {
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
    Ok(())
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

type Sleep = dyn Fn(Duration) + Send + Sync;

/// A [`ChatModel`] served by an OpenAI-compatible HTTP server (see the [module docs](self)).
/// `Send + Sync`: share one between threads (it bounds their concurrent requests).
pub struct ServerModel {
    config: ServerConfig,
    endpoints: Endpoints,
    agent: ureq::Agent,
    gate: Gate,
    forms: FormState,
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

/// How long one answer took.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timing {
    /// When the first content of a streamed answer came, from the request's start (`None`: the
    /// answer was not streamed).
    pub first_token: Option<Duration>,
    /// The whole exchange.
    pub elapsed: Duration,
    /// The prompt tokens the server says it took from its cache.
    pub cached_tokens: Option<u64>,
}

/// What one attempt of a chat call sends with: its request, the URL, the API key, how many
/// attempts came before, the deadline.
struct Call<'a> {
    request: &'a ChatRequest,
    url: &'a str,
    key: Option<&'a str>,
    retry: u32,
    deadline: Option<Instant>,
}

/// How a request sent again in another form came back ([`ServerModel::unless_ignored`]).
enum Asked {
    /// A chat completion, and whether its text fits the schema.
    Answer(ChatResponse, Timing, bool),
    /// The server refused the form.
    Refused(Refusal),
    /// A 2xx answer that is no chat completion.
    Unreadable,
    /// No answer (unreachable, timed out, out of budget) or another error status.
    Failed,
}

impl Timing {
    /// This exchange's timing as the second of a call whose first exchange took `first`.
    fn after(self, first: &Timing) -> Timing {
        Timing {
            first_token: self.first_token.map(|t| t + first.elapsed),
            elapsed: self.elapsed + first.elapsed,
            cached_tokens: self.cached_tokens,
        }
    }
}

/// `answer` with the tokens of `other`, a second request of the same call, added to its usage
/// (both requests ran on the server). The source is theirs when they agree; else the less
/// exact one (`server_implausible` above `counted`, either above `server`).
fn with_tokens_of(mut answer: ChatResponse, other: &ChatResponse) -> ChatResponse {
    answer.usage.prompt_tokens = answer.usage.prompt_tokens.saturating_add(other.usage.prompt_tokens);
    answer.usage.completion_tokens = answer.usage.completion_tokens.saturating_add(other.usage.completion_tokens);
    let rank = |s: UsageSource| match s {
        UsageSource::Implausible => 3,
        UsageSource::Estimated => 2,
        UsageSource::Counted => 1,
        UsageSource::Server => 0,
    };
    if rank(other.usage_source) > rank(answer.usage_source) {
        answer.usage_source = other.usage_source;
    }
    answer
}

/// The schema a request is sent with: its tightest ([`constraint_schema`](ChatRequest::constraint_schema),
/// else its [`response_schema`](ChatRequest::response_schema)).
fn schema_of(request: &ChatRequest) -> Option<&Value> {
    request.constraint_schema.as_ref().or(request.response_schema.as_deref())
}

/// A chat completion as read from a 2xx body ([`ServerModel::parse_completion`]).
struct Completion {
    response: ChatResponse,
    /// The prompt tokens the server says it read from its cache.
    cached_tokens: Option<u64>,
    /// Whether the answer was cut off at `max_tokens` (`finish_reason` `length`).
    cut_off: bool,
}

/// What came back from one HTTP exchange.
struct HttpAnswer {
    status: u16,
    body: String,
    retry_after: Option<String>,
    location: Option<String>,
    /// When a streamed answer's first content came, from the request's start.
    first_token: Option<Duration>,
    /// How long the exchange took.
    elapsed: Duration,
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
            endpoints: Endpoints::new(&config.base_url),
            agent: agent_config.into(),
            gate: Gate::new(config.max_in_flight.saturating_mul(config.base_url.all().len().max(1))),
            forms: FormState::default(),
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

    /// Whether the server constrains answers to a schema: `None` until a request with a schema
    /// has been answered, then whether the form it was answered in constrains
    /// ([`ServerModel::output_form`]; a form found ignored is never that form).
    pub fn json_mode_supported(&self) -> Option<bool> {
        self.forms.accepted().map(OutputForm::constrains)
    }

    /// The forms the server took without constraining the answer: `json_object` when its
    /// answer did not fit the schema and `guided_json`'s did (see [`crate::forms`]).
    pub fn ignored_forms(&self) -> Vec<OutputForm> {
        self.forms.ignored()
    }

    /// The structured-output form the server last answered a request with a schema in (`None`
    /// until one was; [`OutputForm::None`] when it took none of the forms `json_mode` allows).
    pub fn output_form(&self) -> Option<OutputForm> {
        self.forms.accepted()
    }

    /// The forms the server refused by name.
    pub fn refused_forms(&self) -> Vec<OutputForm> {
        self.forms.refused()
    }

    /// The ids of the models the server lists (`GET {base}/models`), retried like a chat
    /// request.
    pub fn list_models(&self) -> Result<Vec<String>, ChatError> {
        self.list_models_detailed().map_err(ChatError::from)
    }

    /// [`ServerModel::list_models`] with the detailed error.
    pub fn list_models_detailed(&self) -> Result<Vec<String>, ServerError> {
        let key = self.api_key_checked()?;
        let url = format!("{}/models", self.endpoints.url(0));
        let result = self.retry(None, |retry| {
            let answer = {
                let _permit = self.gate.acquire();
                self.exchange(&url, None, key.as_deref(), retry, None)?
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
        let deadline = if self.config.follow_budget { request.deadline } else { None };
        // The endpoints that failed this call: a retry goes elsewhere while one is left.
        let mut failed = Vec::new();
        let result = self.retry(deadline, |retry| {
            let lease = self.endpoints.pick(&failed);
            let url = format!("{}/chat/completions", self.endpoints.url(lease.index));
            let outcome = self.attempt(request, &url, key.as_deref(), retry, deadline);
            if outcome.as_ref().is_err_and(ServerError::is_retryable) && self.endpoints.len() > 1 {
                failed.push(lease.index);
            }
            outcome
        });
        result.map(|(response, _)| response).map_err(|e| e.redacted(key.as_deref()))
    }

    /// [`ServerModel::chat_detailed`] with how long the answer took (`deadline`s are not
    /// followed, nothing is retried): what [`crate::profile()`] measures with (on the first endpoint).
    pub fn chat_timed(&self, request: &ChatRequest) -> Result<(ChatResponse, Timing), ServerError> {
        let key = self.api_key_checked()?;
        let url = format!("{}/chat/completions", self.endpoints.url(0));
        self.attempt(request, &url, key.as_deref(), 0, None).map_err(|e| e.redacted(key.as_deref()))
    }

    /// One attempt of a chat call: in the form the server takes (the next one at once when it
    /// refuses one, see [`crate::forms`]).
    fn attempt(
        &self,
        request: &ChatRequest,
        url: &str,
        key: Option<&str>,
        retry: u32,
        deadline: Option<Instant>,
    ) -> Result<(ChatResponse, Timing), ServerError> {
        let forms = self.config.json_mode.forms();
        // Forms refused in this call without a reason: blamed only once another form works.
        let (mut skip, mut suspects) = (0u8, 0u8);
        loop {
            let form = match &request.response_schema {
                None => OutputForm::None,
                Some(_) => self.forms.next(forms, skip).ok_or_else(|| self.no_form_left(url))?,
            };
            let bytes = serde_json::to_vec(&self.request_body(request, form)).map_err(|e| {
                ServerError::new(ServerErrorKind::InvalidConfig, None, format!("unencodable request: {e}"))
            })?;
            let answer = {
                let _permit = self.gate.acquire();
                self.exchange(url, Some(&bytes), key, retry, deadline)?
            };
            if (200..300).contains(&answer.status) {
                let Completion { response, cached_tokens, cut_off } = self.parse_completion(&answer.body, request)?;
                if request.response_schema.is_some() {
                    self.forms.answered(form, suspects);
                }
                let timing = Timing { first_token: answer.first_token, elapsed: answer.elapsed, cached_tokens };
                if form == OutputForm::JsonObject && !cut_off {
                    let call = Call { request, url, key, retry, deadline };
                    return Ok(self.unless_ignored(&call, (response, timing)));
                }
                return Ok((response, timing));
            }
            let refusal = if form.constrains() { format_refused(answer.status, &answer.body) } else { None };
            let Some(refusal) = refusal else {
                return Err(self.status_error(&answer, url, Endpoint::Chat));
            };
            skip |= FormState::bit(form);
            match refusal {
                Refusal::Named => self.forms.refuse(form),
                Refusal::Suspect => suspects |= FormState::bit(form),
            }
            if self.forms.next(forms, skip).is_none() && self.config.json_mode != JsonMode::Auto {
                return Err(self.form_refused(form, &answer, url));
            }
        }
    }

    /// A `json_object` answer, `first` (not cut off at `max_tokens`), or, when it does not fit the schema
    /// it was sent with and the server may have read `json_object` as plain JSON mode, the
    /// answer to the same request in `guided_json` (see [`crate::forms`]). The first call to
    /// meet an unfitting answer decides, once, whether the server ignores `json_object`: when
    /// the `guided_json` answer fits, `json_object` is ignored from then on; else it is kept.
    /// Calls that meet one meanwhile wait for the verdict and then ask in `guided_json` too, or
    /// keep their answer. An answer cut off at `max_tokens` decides nothing (the caller does
    /// not ask); neither does a `guided_json` request that fails on the way (its call keeps
    /// `first`). Whichever answer
    /// is returned carries the tokens and time of both requests ([`with_tokens_of`]).
    fn unless_ignored(&self, call: &Call<'_>, first: (ChatResponse, Timing)) -> (ChatResponse, Timing) {
        let guided = OutputForm::GuidedJson;
        let Some(schema) = schema_of(call.request) else { return first };
        if !self.config.json_mode.forms().contains(&guided) || self.forms.is_out(guided) || fits(&first.0.text, schema)
        {
            return first;
        }
        let mut verdict = self.forms.json_object_verdict();
        match *verdict {
            JsonObjectVerdict::Kept => first,
            JsonObjectVerdict::Ignored => {
                drop(verdict);
                match self.ask_in(guided, call, schema) {
                    Asked::Answer(response, timing, _) => (with_tokens_of(response, &first.0), timing.after(&first.1)),
                    Asked::Refused(Refusal::Named) => {
                        self.forms.refuse(guided);
                        first
                    }
                    Asked::Refused(Refusal::Suspect) | Asked::Unreadable | Asked::Failed => first,
                }
            }
            JsonObjectVerdict::Untested => match self.ask_in(guided, call, schema) {
                Asked::Answer(response, timing, true) => {
                    self.forms.ignore(OutputForm::JsonObject, guided);
                    *verdict = JsonObjectVerdict::Ignored;
                    (with_tokens_of(response, &first.0), timing.after(&first.1))
                }
                Asked::Answer(response, timing, false) => {
                    // The form's own answer is kept; the guided request's tokens and time were
                    // spent on it too.
                    *verdict = JsonObjectVerdict::Kept;
                    let elapsed = first.1.elapsed + timing.elapsed;
                    (with_tokens_of(first.0, &response), Timing { elapsed, ..first.1 })
                }
                Asked::Refused(Refusal::Suspect) | Asked::Unreadable => {
                    *verdict = JsonObjectVerdict::Kept;
                    first
                }
                Asked::Refused(Refusal::Named) => {
                    self.forms.refuse(guided);
                    *verdict = JsonObjectVerdict::Kept;
                    first
                }
                Asked::Failed => first,
            },
        }
    }

    /// `call`'s request sent once in `form`, its answer checked against `schema`.
    fn ask_in(&self, form: OutputForm, call: &Call<'_>, schema: &Value) -> Asked {
        let Ok(bytes) = serde_json::to_vec(&self.request_body(call.request, form)) else { return Asked::Failed };
        let answer = {
            let _permit = self.gate.acquire();
            match self.exchange(call.url, Some(&bytes), call.key, call.retry, call.deadline) {
                Ok(answer) => answer,
                Err(_) => return Asked::Failed,
            }
        };
        if !(200..300).contains(&answer.status) {
            return format_refused(answer.status, &answer.body).map_or(Asked::Failed, Asked::Refused);
        }
        match self.parse_completion(&answer.body, call.request) {
            Ok(Completion { response, cached_tokens, .. }) => {
                let fitted = fits(&response.text, schema);
                let timing = Timing { first_token: answer.first_token, elapsed: answer.elapsed, cached_tokens };
                Asked::Answer(response, timing, fitted)
            }
            Err(_) => Asked::Unreadable,
        }
    }

    /// The error when `json_mode` allows no form the server has not refused.
    fn no_form_left(&self, url: &str) -> ServerError {
        let refused: Vec<&str> = self.forms.refused().into_iter().map(OutputForm::as_str).collect();
        ServerError::new(
            ServerErrorKind::Rejected,
            None,
            format!(
                "json_mode = \"{}\", and {url} refused every structured-output form it allows ({}); set \
                 json_mode = \"auto\" (which falls back to none) or \"off\"",
                self.config.json_mode.as_str(),
                if refused.is_empty() { "none known".to_string() } else { refused.join(", ") }
            ),
        )
    }

    /// The error when the last form `json_mode` allows was refused.
    fn form_refused(&self, form: OutputForm, answer: &HttpAnswer, url: &str) -> ServerError {
        ServerError::new(
            ServerErrorKind::Rejected,
            Some(answer.status),
            format!(
                "json_mode = \"{}\", so the request carried a schema as {}, and {url} rejected it: {} {}: {}. If \
                 the server cannot constrain output to a JSON schema, set json_mode = \"auto\" or \"off\"",
                self.config.json_mode.as_str(),
                form.as_str(),
                answer.status,
                reason(answer.status),
                snippet(&answer.body)
            ),
        )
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

    /// The JSON body of a chat request, its schema in `form`: the request's tightest schema
    /// (its [`constraint_schema`](ChatRequest::constraint_schema), else its
    /// [`response_schema`](ChatRequest::response_schema)).
    fn request_body(&self, request: &ChatRequest, form: OutputForm) -> Value {
        let c = &self.config;
        let s = &request.sampling;
        let messages: Vec<Value> = self
            .messages(request)
            .into_iter()
            .map(|(role, content)| json!({"role": role.as_str(), "content": content}))
            .collect();
        let mut body = json!({
            "model": c.model,
            "messages": messages,
            "temperature": c.temperature.unwrap_or(s.temperature),
            "top_p": c.top_p.unwrap_or(s.top_p),
            "max_tokens": self.max_tokens(request),
            "stream": c.stream,
        });
        if let Some(seed) = c.seed.or(s.seed) {
            body["seed"] = json!(seed);
        }
        if c.stream {
            body["stream_options"] = json!({"include_usage": true});
        }
        if let Some(schema) = schema_of(request) {
            form.apply(&mut body, request.role.as_str(), schema);
        }
        body
    }

    /// The `max_tokens` a request is sent with.
    fn max_tokens(&self, request: &ChatRequest) -> u32 {
        self.config.max_tokens.unwrap_or(request.sampling.max_tokens)
    }

    /// The messages as sent: with [`SystemMode::Fold`], the system text goes at the head of the
    /// first user turn (a user turn of its own when there is none).
    fn messages<'r>(&self, request: &'r ChatRequest) -> Vec<(Speaker, std::borrow::Cow<'r, str>)> {
        use std::borrow::Cow;
        let all = request.messages.iter().map(|m| (m.role, Cow::Borrowed(m.content.as_str())));
        if self.config.system == SystemMode::Keep {
            return all.collect();
        }
        let system: Vec<&str> =
            request.messages.iter().filter(|m| m.role == Speaker::System).map(|m| m.content.as_str()).collect();
        let mut out: Vec<(Speaker, Cow<str>)> = all.filter(|(role, _)| *role != Speaker::System).collect();
        if system.is_empty() {
            return out;
        }
        let head = system.join("\n\n");
        match out.iter_mut().find(|(role, _)| *role == Speaker::User) {
            Some((_, content)) => *content = Cow::Owned(format!("{head}\n\n{content}")),
            None => out.insert(0, (Speaker::User, Cow::Owned(head))),
        }
        out
    }

    /// One HTTP exchange: GET when `body` is `None`, else POST of JSON; `retry` is how many
    /// attempts of the same call came before (sent as [`RETRY_HEADER`]). It waits at most
    /// `timeout_s`, and never past `deadline`: then the connection is closed, which tells the
    /// server that nobody waits for the answer any more.
    fn exchange(
        &self,
        url: &str,
        body: Option<&[u8]>,
        key: Option<&str>,
        retry: u32,
        deadline: Option<Instant>,
    ) -> Result<HttpAnswer, ServerError> {
        let (wait, budgeted) = self.wait(deadline).ok_or_else(|| out_of_budget(url, None))?;
        let auth = key.map(|k| format!("Bearer {k}"));
        let retry = retry.to_string();
        let started = Instant::now();
        let sent = match body {
            None => {
                let mut req =
                    self.agent.get(url).header("accept", "application/json").header(RETRY_HEADER, retry.as_str());
                if let Some(auth) = &auth {
                    req = req.header("authorization", auth);
                }
                req.config().timeout_global(Some(wait)).build().call()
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
                req.config().timeout_global(Some(wait)).build().send(bytes)
            }
        };
        let timed_out = |e: ServerError| {
            if budgeted && e.kind == ServerErrorKind::Timeout {
                out_of_budget(url, Some(started.elapsed()))
            } else {
                e
            }
        };
        let mut response = sent.map_err(|e| timed_out(self.transport_error(e, url)))?;
        let status = response.status().as_u16();
        let header =
            |name: &str| response.headers().get(name).and_then(|v| v.to_str().ok()).map(|v| v.trim().to_string());
        let (retry_after, location) = (header("retry-after"), header("location"));
        let streamed = header("content-type").is_some_and(|v| v.to_ascii_lowercase().contains("text/event-stream"));
        // A body announced over the limit is refused before it is read: at once, and the same
        // way however fast it would have come (reading it could race with the timeout).
        if header("content-length").and_then(|v| v.parse::<u64>().ok()).is_some_and(|n| n > MAX_RESPONSE_BYTES) {
            return Err(too_large(url));
        }
        let reader = response.body_mut().with_config().limit(MAX_RESPONSE_BYTES).reader();
        let (body, first_token) = if streamed {
            crate::stream::read_events(reader, started).map_err(|e| timed_out(self.io_error(e, url)))?
        } else {
            let mut bytes = Vec::new();
            std::io::Read::read_to_end(&mut { reader }, &mut bytes).map_err(|e| timed_out(self.io_error(e, url)))?;
            (String::from_utf8_lossy(&bytes).into_owned(), None)
        };
        Ok(HttpAnswer { status, body, retry_after, location, first_token, elapsed: started.elapsed() })
    }

    /// How long an exchange may wait: `timeout_s`, cut to what is left before `deadline`
    /// (true then); `None` once the deadline has passed.
    fn wait(&self, deadline: Option<Instant>) -> Option<(Duration, bool)> {
        let timeout = Duration::try_from_secs_f64(self.config.timeout_s).unwrap_or(Duration::from_secs(60));
        match deadline {
            None => Some((timeout, false)),
            Some(d) => {
                let left = d.saturating_duration_since(Instant::now());
                (!left.is_zero()).then_some((timeout.min(left), left <= timeout))
            }
        }
    }

    /// An I/O error reading a body (ureq wraps its own errors in one) as a [`ServerError`].
    fn io_error(&self, e: std::io::Error, url: &str) -> ServerError {
        if e.get_ref().is_some_and(|inner| inner.is::<ureq::Error>()) {
            if let Some(Ok(inner)) = e.into_inner().map(|inner| inner.downcast::<ureq::Error>()) {
                return self.transport_error(*inner, url);
            }
            return ServerError::new(
                ServerErrorKind::Unreachable,
                None,
                format!("reading the answer from {url} failed"),
            );
        }
        self.transport_error(ureq::Error::Io(e), url)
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

    /// Reads a chat completion, the cached prompt tokens its usage reports
    /// (`usage.prompt_tokens_details.cached_tokens`), if any, and whether it was cut off.
    fn parse_completion(&self, body: &str, request: &ChatRequest) -> Result<Completion, ServerError> {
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
        let (usage, usage_source) = self.usage(reported.filter(|u| u.total() > 0), request, &text);
        let model = value
            .get("model")
            .and_then(Value::as_str)
            .filter(|m| !m.trim().is_empty())
            .unwrap_or(&self.config.model)
            .to_string();
        let cached_tokens = value.pointer("/usage/prompt_tokens_details/cached_tokens").and_then(token_count);
        let cut_off = choice.get("finish_reason").and_then(Value::as_str) == Some("length");
        Ok(Completion { response: ChatResponse { text, usage, usage_source, model }, cached_tokens, cut_off })
    }

    /// The usage of an answer: the server's `reported` counts when they can be true of the
    /// request ([`plausible_usage`]), else counted on the client ([`UsageSource::Counted`], or
    /// [`UsageSource::Implausible`] when the server's counts were discarded).
    fn usage(&self, reported: Option<Usage>, request: &ChatRequest, text: &str) -> (Usage, UsageSource) {
        let estimate = estimate_prompt_tokens(&request.messages);
        let discarded = match reported {
            Some(usage) => match plausible_usage(&usage, self.max_tokens(request), estimate) {
                Ok(()) => return (usage, UsageSource::Server),
                Err(_) => true,
            },
            None => false,
        };
        let (usage, source) = match (count_prompt_tokens(&request.messages), count_tokens(text)) {
            (Some(prompt_tokens), Some(completion_tokens)) => {
                (Usage { prompt_tokens, completion_tokens }, UsageSource::Counted)
            }
            _ => (Usage { prompt_tokens: estimate, completion_tokens: estimate_tokens(text) }, UsageSource::Estimated),
        };
        (usage, if discarded { UsageSource::Implausible } else { source })
    }

    /// The wait before the retry after `attempts` attempts that ended with `e`.
    fn delay(&self, e: &ServerError, attempts: u32) -> Duration {
        e.retry_after.unwrap_or_else(|| self.backoff(attempts.saturating_sub(1)))
    }

    /// The delay before retry number `retry` (0 for the first): deterministic, doubling, capped.
    fn backoff(&self, retry: u32) -> Duration {
        let c = &self.config;
        let secs = (c.backoff_initial_s * 2f64.powi(retry.min(60) as i32)).min(c.backoff_max_s);
        Duration::try_from_secs_f64(secs).unwrap_or(Duration::ZERO)
    }

    /// Runs `attempt` (given the number of attempts before it) until it succeeds, fails for
    /// good, the retries are spent, or the next one would start after `deadline`.
    fn retry<T>(
        &self,
        deadline: Option<Instant>,
        mut attempt: impl FnMut(u32) -> Result<T, ServerError>,
    ) -> Result<T, ServerError> {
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
                Err(e)
                    if e.is_retryable()
                        && attempts <= max_retries
                        && deadline.is_none_or(|d| Instant::now() + self.delay(&e, attempts) < d) =>
                {
                    (self.sleep)(self.delay(&e, attempts));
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

    /// True: the server is sent each request's tightest schema (its `constraint_schema`), in
    /// the form it takes.
    fn constrains_output(&self) -> bool {
        true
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

/// The error of a call that cannot be answered before its deadline (the negotiation's time
/// budget): a timeout whose message says so; `waited` is how long the last attempt waited.
fn out_of_budget(url: &str, waited: Option<Duration>) -> ServerError {
    let waited =
        waited.map(|w| format!(" (waited {:.1} s; the connection was closed)", w.as_secs_f64())).unwrap_or_default();
    ServerError::new(ServerErrorKind::Timeout, None, format!("no answer within the budget from {url}{waited}"))
}

/// The error of an answer over [`MAX_RESPONSE_BYTES`] (announced, or found reading it).
fn too_large(url: &str) -> ServerError {
    ServerError::new(
        ServerErrorKind::BadResponse,
        None,
        format!("the answer from {url} is too large (over {} MiB)", MAX_RESPONSE_BYTES / (1024 * 1024)),
    )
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
        req.response_schema = Some(json!({"type": "object"}).into());
        let body = model.request_body(&req, OutputForm::JsonSchema);
        assert_eq!(body["temperature"], json!(0.7));
        assert_eq!(body["top_p"], json!(1.0));
        assert_eq!(body["max_tokens"], json!(256));
        assert_eq!(body["seed"], json!(9));
        assert_eq!(body["messages"], json!([{"role": "user", "content": "q"}]));
        assert_eq!(body["response_format"]["json_schema"]["name"], json!("consensus"));
        assert_eq!(body["response_format"]["json_schema"]["strict"], json!(true));
        let plain = model.request_body(&req, OutputForm::None);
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
