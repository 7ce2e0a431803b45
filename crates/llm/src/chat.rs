//! The model interface: chat messages and requests in, text and token usage out.
//!
//! Every backend (OpenAI-compatible servers, in-process GGUF inference, the record/replay cache,
//! the embedded rule-based model, the scripted test model) implements [`ChatModel`]. A [`ChatRequest`] names the negotiation [`Role`] it is made for, so
//! a deployment can route each role to its own model, and may carry the typed data behind its
//! prompt, which no model reads (every model, the embedded one included, answers from the
//! messages): test instruments label what they record with it.

use std::fmt;
use std::ops::{Add, AddAssign};
use std::str::FromStr;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

/// Who speaks in a chat message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Speaker {
    /// Instructions that frame the conversation.
    System,
    /// The caller's turn (the negotiation state, the question).
    User,
    /// The model's turn (earlier answers, when a conversation is replayed).
    Assistant,
}

impl Speaker {
    /// The lowercase name chat templates and HTTP APIs use: `system`, `user`, `assistant`.
    pub fn as_str(self) -> &'static str {
        match self {
            Speaker::System => "system",
            Speaker::User => "user",
            Speaker::Assistant => "assistant",
        }
    }
}

impl fmt::Display for Speaker {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One message of a chat: who says it and what.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Message {
    /// Who speaks.
    pub role: Speaker,
    /// What is said.
    pub content: String,
}

impl Message {
    /// A message from `role`.
    pub fn new(role: Speaker, content: impl Into<String>) -> Self {
        Message { role, content: content.into() }
    }

    /// A system message.
    pub fn system(content: impl Into<String>) -> Self {
        Message::new(Speaker::System, content)
    }

    /// A user message.
    pub fn user(content: impl Into<String>) -> Self {
        Message::new(Speaker::User, content)
    }

    /// An assistant message.
    pub fn assistant(content: impl Into<String>) -> Self {
        Message::new(Speaker::Assistant, content)
    }
}

/// The negotiation role a request is made for (one model per role can be configured).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// A vehicle's negotiator: states its intent and answers the others.
    Negotiator,
    /// Proposes candidate joint plans for a conflict group.
    Candidates,
    /// Judges whether the group has reached consensus and on what.
    Consensus,
    /// Quick critique of a round (what to change next round).
    ShallowReflection,
    /// Slower critique across rounds or episodes.
    DeepReflection,
}

impl Role {
    /// Every role, in declaration order.
    pub const ALL: [Role; 5] =
        [Role::Negotiator, Role::Candidates, Role::Consensus, Role::ShallowReflection, Role::DeepReflection];

    /// The snake_case name used in configuration files and serialised requests:
    /// `negotiator`, `candidates`, `consensus`, `shallow_reflection`, `deep_reflection`.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Negotiator => "negotiator",
            Role::Candidates => "candidates",
            Role::Consensus => "consensus",
            Role::ShallowReflection => "shallow_reflection",
            Role::DeepReflection => "deep_reflection",
        }
    }
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A role name that [`Role::from_str`] does not know.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown role `{0}` (expected one of negotiator, candidates, consensus, shallow_reflection, deep_reflection)")]
pub struct UnknownRole(pub String);

impl FromStr for Role {
    type Err = UnknownRole;

    /// Parses the name [`Role::as_str`] gives (exactly; no case folding).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Role::ALL.into_iter().find(|r| r.as_str() == s).ok_or_else(|| UnknownRole(s.to_string()))
    }
}

/// How the model samples its answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SamplingParams {
    /// Softmax temperature; 0 asks for greedy decoding.
    pub temperature: f64,
    /// Nucleus sampling mass; 1 keeps the whole distribution.
    pub top_p: f64,
    /// The most tokens the answer may have.
    pub max_tokens: u32,
    /// Sampling seed, for backends that honour one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
}

impl Default for SamplingParams {
    /// Greedy, whole distribution, 256 tokens, no seed.
    fn default() -> Self {
        SamplingParams { temperature: 0.0, top_p: 1.0, max_tokens: 256, seed: None }
    }
}

/// A chat request: messages, the role, sampling, and optionally the typed data behind the
/// prompt (for test instruments; no model answers from it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChatRequest {
    /// The negotiation role this request is made for.
    pub role: Role,
    /// The conversation so far, oldest first.
    pub messages: Vec<Message>,
    /// How to sample the answer.
    #[serde(default)]
    pub sampling: SamplingParams,
    /// Typed data behind the prompt, as JSON (no model reads it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub context: Option<serde_json::Value>,
    /// The same data as an in-process value, shared without copying or serialising (what test
    /// instruments read to label a request); never serialised.
    #[serde(skip)]
    pub typed: Option<TypedContext>,
    /// The JSON schema the answer must follow, for servers that constrain their output to one
    /// (`response_format` with a JSON schema); the prompt asks for the same format in words.
    /// Shared: a role's schema is the same in every request of the role.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub response_schema: Option<std::sync::Arc<serde_json::Value>>,
    /// The tightest schema of this request's answer (the group's own vehicle ids, the round's
    /// number of candidates), for backends that compile a schema per request (the embedded
    /// GGUF backend); derived from the prompt's data, so never serialised.
    #[serde(skip)]
    pub constraint_schema: Option<serde_json::Value>,
    /// When the answer stops being useful (the negotiation's time budget, counted from its
    /// start): a backend that cannot answer by then gives up, retries nothing past it and
    /// cancels what it sent ([`ChatError::Timeout`]). `None`: only the backend's own timeouts.
    /// An in-process instant, never serialised.
    #[serde(skip)]
    pub deadline: Option<std::time::Instant>,
}

/// Typed data attached to a request in-process: any `Send + Sync` value, shared by reference
/// count. Two are equal when they are the same allocation.
#[derive(Clone)]
pub struct TypedContext(pub std::sync::Arc<dyn std::any::Any + Send + Sync>);

impl TypedContext {
    /// Wraps a value.
    pub fn new<T: std::any::Any + Send + Sync>(value: T) -> Self {
        TypedContext(std::sync::Arc::new(value))
    }
    /// The value, if it is a `T`.
    pub fn get<T: std::any::Any>(&self) -> Option<&T> {
        self.0.downcast_ref::<T>()
    }
}

impl std::fmt::Debug for TypedContext {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("TypedContext(..)")
    }
}

impl PartialEq for TypedContext {
    fn eq(&self, other: &Self) -> bool {
        std::sync::Arc::ptr_eq(&self.0, &other.0)
    }
}

impl ChatRequest {
    /// A request for `role` with default sampling and no context.
    pub fn new(role: Role, messages: Vec<Message>) -> Self {
        ChatRequest {
            role,
            messages,
            sampling: SamplingParams::default(),
            context: None,
            typed: None,
            response_schema: None,
            constraint_schema: None,
            deadline: None,
        }
    }

    /// The same request with `sampling`.
    pub fn with_sampling(mut self, sampling: SamplingParams) -> Self {
        self.sampling = sampling;
        self
    }

    /// The same request with a typed `context`.
    pub fn with_context(mut self, context: serde_json::Value) -> Self {
        self.context = Some(context);
        self
    }

    /// The same request answering by `deadline` at the latest.
    pub fn with_deadline(mut self, deadline: Option<std::time::Instant>) -> Self {
        self.deadline = deadline;
        self
    }

    /// The time left until the deadline (zero once it has passed); `None` without one.
    pub fn time_left(&self) -> Option<std::time::Duration> {
        self.deadline.map(|d| d.saturating_duration_since(std::time::Instant::now()))
    }

    /// The content of the last user message, if any.
    pub fn last_user_text(&self) -> Option<&str> {
        self.messages.iter().rev().find(|m| m.role == Speaker::User).map(|m| m.content.as_str())
    }
}

/// Tokens a request consumed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Usage {
    /// Tokens of the prompt (messages and chat template).
    pub prompt_tokens: u64,
    /// Tokens of the answer.
    pub completion_tokens: u64,
}

impl Usage {
    /// Prompt and completion tokens together.
    pub fn total(&self) -> u64 {
        self.prompt_tokens.saturating_add(self.completion_tokens)
    }
}

impl AddAssign for Usage {
    fn add_assign(&mut self, rhs: Usage) {
        self.prompt_tokens = self.prompt_tokens.saturating_add(rhs.prompt_tokens);
        self.completion_tokens = self.completion_tokens.saturating_add(rhs.completion_tokens);
    }
}

impl Add for Usage {
    type Output = Usage;

    fn add(mut self, rhs: Usage) -> Usage {
        self += rhs;
        self
    }
}

impl std::iter::Sum for Usage {
    fn sum<I: Iterator<Item = Usage>>(iter: I) -> Usage {
        iter.fold(Usage::default(), Add::add)
    }
}

/// How token counts were obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum UsageSource {
    /// Reported by the server or inference engine (exact for its tokenizer).
    Server,
    /// Computed with [`crate::tokens::estimate_tokens`] (deterministic, approximate).
    Estimated,
    /// Counted with a real BPE tokenizer on the client (the server reported none).
    Counted,
    /// The server reported counts that cannot be true (more completion tokens than
    /// `max_tokens`, a prompt count far from the prompt's own): they were discarded and the
    /// tokens counted on the client instead.
    #[serde(rename = "server_implausible")]
    Implausible,
}

impl UsageSource {
    /// The name used in results: `server`, `estimated`, `counted` or `server_implausible`.
    pub fn as_str(self) -> &'static str {
        match self {
            UsageSource::Server => "server",
            UsageSource::Estimated => "estimated",
            UsageSource::Counted => "counted",
            UsageSource::Implausible => "server_implausible",
        }
    }
}

/// A model's answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChatResponse {
    /// The generated text, as the model wrote it.
    pub text: String,
    /// Tokens consumed.
    pub usage: Usage,
    /// Whether `usage` is exact or estimated.
    pub usage_source: UsageSource,
    /// The name of the model that answered.
    pub model: String,
}

/// Why a chat request produced no answer.
#[derive(Debug, thiserror::Error)]
pub enum ChatError {
    /// The model could not be reached or is not loaded.
    #[error("model unavailable: {0}")]
    Unavailable(String),
    /// The model did not answer in time.
    #[error("model timed out: {0}")]
    Timeout(String),
    /// The model answered with something that could not be read.
    #[error("bad response from model: {0}")]
    BadResponse(String),
    /// The model or server declined the request (content policy, context too long, ...).
    #[error("model refused the request: {0}")]
    Refused(String),
}

impl ChatError {
    /// Whether trying the same request again might succeed (unavailable or timed out).
    pub fn is_retryable(&self) -> bool {
        matches!(self, ChatError::Unavailable(_) | ChatError::Timeout(_))
    }
}

/// A chat model: messages in, text and token usage out. Send + Sync so episodes can share one.
pub trait ChatModel: Send + Sync {
    /// The model's name, as reported in [`ChatResponse::model`] and results files.
    fn name(&self) -> &str;

    /// Answers one request.
    fn chat(&self, request: &ChatRequest) -> Result<ChatResponse, ChatError>;

    /// Whether this model compiles each request's [`ChatRequest::constraint_schema`] (callers
    /// only build one for a model that does).
    fn constrains_output(&self) -> bool {
        false
    }

    /// Whether requests sent together (a round's negotiator calls spoken at once) should each
    /// run on a thread of their own: true (the default) for a model that waits on something
    /// else, a server or an engine; false for one that answers in microseconds on the calling
    /// thread (the embedded and reference models), where starting threads costs more than the
    /// calls. The answers are the same either way: each call depends only on its request.
    fn concurrent(&self) -> bool {
        true
    }
}

impl<T: ChatModel + ?Sized> ChatModel for &T {
    fn name(&self) -> &str {
        (**self).name()
    }

    fn chat(&self, request: &ChatRequest) -> Result<ChatResponse, ChatError> {
        (**self).chat(request)
    }

    fn constrains_output(&self) -> bool {
        (**self).constrains_output()
    }

    fn concurrent(&self) -> bool {
        (**self).concurrent()
    }
}

impl<T: ChatModel + ?Sized> ChatModel for Box<T> {
    fn name(&self) -> &str {
        (**self).name()
    }

    fn chat(&self, request: &ChatRequest) -> Result<ChatResponse, ChatError> {
        (**self).chat(request)
    }

    fn constrains_output(&self) -> bool {
        (**self).constrains_output()
    }

    fn concurrent(&self) -> bool {
        (**self).concurrent()
    }
}

impl<T: ChatModel + ?Sized> ChatModel for Arc<T> {
    fn name(&self) -> &str {
        (**self).name()
    }

    fn chat(&self, request: &ChatRequest) -> Result<ChatResponse, ChatError> {
        (**self).chat(request)
    }

    fn constrains_output(&self) -> bool {
        (**self).constrains_output()
    }

    fn concurrent(&self) -> bool {
        (**self).concurrent()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn role_names_round_trip() {
        for role in Role::ALL {
            assert_eq!(role.as_str().parse::<Role>(), Ok(role));
            assert_eq!(serde_json::to_value(role).ok(), Some(json!(role.as_str())));
            assert_eq!(role.to_string(), role.as_str());
        }
        assert_eq!("Negotiator".parse::<Role>(), Err(UnknownRole("Negotiator".into())));
        let names: Vec<&str> = Role::ALL.iter().map(|r| r.as_str()).collect();
        assert_eq!(names, ["negotiator", "candidates", "consensus", "shallow_reflection", "deep_reflection"]);
    }

    #[test]
    fn message_constructors_and_serde() {
        let m = Message::system("rules");
        assert_eq!(m.role, Speaker::System);
        assert_eq!(Message::user("u").role, Speaker::User);
        assert_eq!(Message::assistant("a").role, Speaker::Assistant);
        assert_eq!(serde_json::to_value(&m).ok(), Some(json!({"role": "system", "content": "rules"})));
        assert_eq!(Speaker::Assistant.to_string(), "assistant");
    }

    #[test]
    fn sampling_defaults() {
        let s = SamplingParams::default();
        assert_eq!((s.temperature, s.top_p, s.max_tokens, s.seed), (0.0, 1.0, 256, None));
        let parsed: SamplingParams = serde_json::from_value(json!({"max_tokens": 64})).unwrap_or_default();
        assert_eq!(parsed.max_tokens, 64);
        assert_eq!(parsed.top_p, 1.0);
    }

    #[test]
    fn request_serde_round_trip() {
        let req =
            ChatRequest::new(Role::Consensus, vec![Message::system("s"), Message::user("first"), Message::user("q")])
                .with_context(json!({"members": 2}))
                .with_sampling(SamplingParams { seed: Some(3), ..SamplingParams::default() });
        assert_eq!(req.last_user_text(), Some("q"));
        let text = serde_json::to_string(&req).unwrap_or_default();
        assert!(text.contains("\"role\":\"consensus\""));
        let back: Result<ChatRequest, _> = serde_json::from_str(&text);
        assert_eq!(back.ok(), Some(req));
        // Sampling and context may be left out.
        let minimal: Result<ChatRequest, _> = serde_json::from_str(r#"{"role":"negotiator","messages":[]}"#);
        assert_eq!(minimal.ok(), Some(ChatRequest::new(Role::Negotiator, vec![])));
    }

    #[test]
    fn usage_arithmetic() {
        let mut u = Usage { prompt_tokens: 10, completion_tokens: 5 };
        assert_eq!(u.total(), 15);
        u += Usage { prompt_tokens: 1, completion_tokens: 2 };
        assert_eq!(u, Usage { prompt_tokens: 11, completion_tokens: 7 });
        let sum: Usage = [u, u].into_iter().sum();
        assert_eq!(sum.total(), 36);
        assert_eq!(Usage { prompt_tokens: u64::MAX, completion_tokens: 1 }.total(), u64::MAX);
        assert_eq!(serde_json::to_value(UsageSource::Estimated).ok(), Some(json!("estimated")));
    }

    #[test]
    fn errors_display_and_retry() {
        assert_eq!(ChatError::Timeout("30 s".into()).to_string(), "model timed out: 30 s");
        assert!(ChatError::Unavailable("down".into()).is_retryable());
        assert!(!ChatError::Refused("policy".into()).is_retryable());
        assert!(!ChatError::BadResponse("empty".into()).is_retryable());
    }
}
