//! # colmin-llm
//!
//! The language-model layer of colmin's negotiation:
//! - [`chat`]: the model interface every backend implements ([`ChatModel`]: a [`ChatRequest`]
//!   for a negotiation [`Role`] in, a [`ChatResponse`] with text and [`Usage`] out), and the
//!   errors a backend may give ([`ChatError`]);
//! - [`tokens`]: token accounting: a deterministic estimate ([`estimate_tokens`]) and exact
//!   `cl100k_base` BPE counts ([`count_tokens`], vocabulary bundled, no network);
//! - [`extract`]: tolerant extraction of the JSON a model meant from the text it wrote (code
//!   fences, surrounding prose, trailing commas, comments, truncation), reporting each repair;
//! - [`scripted`]: [`ScriptedModel`], a model for tests that answers from canned replies and
//!   records the prompts it was sent;
//! - [`openai`]: [`ServerModel`], a blocking client of OpenAI-compatible chat-completions
//!   servers (vLLM, llama.cpp, Ollama, ...) configured by a [`ServerConfig`]: JSON-schema
//!   output when the server supports it, tolerant reading of answers, server-reported or
//!   client-counted usage, retries with deterministic backoff and `Retry-After`, a bound on
//!   requests in flight, and an API key read from an environment variable and never kept;
//! - [`cache`]: [`CachedModel`], which records a model's answers to files keyed by
//!   [`request_key`] and replays them with no model behind it (reproducible runs without a
//!   server);
//! - [`doctor`](mod@doctor): [`doctor()`](doctor()), which lists a server's models, probes every role and
//!   says in one line what is wrong ([`DoctorReport::problem`]);
//! - [`testserver`]: [`FakeServer`](testserver::FakeServer), a scripted HTTP server on the
//!   loopback interface for testing HTTP backends without a model (std only).
//!
//! In-process GGUF inference lives in the `colmin-local` crate and implements the same
//! [`ChatModel`] trait.
//!
//! ```
//! use colmin_llm::{extract_json, repair, ChatModel, ChatRequest, Message, Role, ScriptedModel, UsageSource};
//!
//! let model = ScriptedModel::new("scripted")
//!     .with_reply(Role::Negotiator, "Sure! Here is my plan:\n```json\n{\"cav1\": \"STOP\", \"cav2\": \"FASTER\",}\n```");
//! let request = ChatRequest::new(
//!     Role::Negotiator,
//!     vec![Message::system("You negotiate right of way."), Message::user("cav1 and cav2 conflict at the junction.")],
//! );
//! let response = model.chat(&request)?;
//! assert_eq!(response.usage_source, UsageSource::Estimated);
//! assert!(response.usage.prompt_tokens > 0);
//!
//! let plan = extract_json(&response.text)?;
//! assert_eq!(plan.value["cav2"], "FASTER");
//! assert!(plan.has_repair(repair::CODE_FENCE));
//! assert!(plan.has_repair(repair::TRAILING_COMMA));
//!
//! // The model kept the prompt it was sent.
//! assert_eq!(model.requests()[0].last_user_text(), Some("cav1 and cav2 conflict at the junction."));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#![warn(missing_docs)]

pub mod cache;
pub mod chat;
pub mod doctor;
pub mod extract;
pub mod openai;
pub mod scripted;
pub mod testserver;
pub mod tokens;

pub use cache::{request_key, CacheEntry, CacheMode, CachedModel, RecordedRequest};

pub use chat::{
    ChatError, ChatModel, ChatRequest, ChatResponse, Message, Role, SamplingParams, Speaker, TypedContext, UnknownRole,
    Usage, UsageSource,
};
pub use doctor::{doctor, DoctorReport, Probe, ProbeAnswer};
pub use extract::{extract_json, repair, ExtractError, Extracted, MAX_MODEL_OUTPUT_BYTES};
pub use openai::{JsonMode, ServerConfig, ServerError, ServerErrorKind, ServerModel, MAX_RESPONSE_BYTES, RETRY_HEADER};
pub use scripted::ScriptedModel;
pub use tokens::{count_prompt_tokens, count_tokens, estimate_prompt_tokens, estimate_tokens};
