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
//! - [`schema`]: a check of a value or an answer against a JSON schema, in the subset that
//!   structured-output schemas use ([`schema::conforms`], [`schema::fits`]);
//! - `scripted` (feature `test-support`): `ScriptedModel`, a model for tests that answers from
//!   canned replies and records the prompts it was sent.
//!
//! The crate speaks no HTTP, reads no files and runs no model: the backends live above it, each
//! implementing [`ChatModel`]: `colmin-openai` (OpenAI-compatible servers), `colmin-local`
//! (in-process GGUF inference), `colmin-models` (the record/replay cache, and building every
//! role's model from the configuration), and the embedded rule-based model of
//! `colmin-negotiate`.
//!
//! (The example uses `ScriptedModel`, so it runs with `test-support`, as the crate's tests do.)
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

pub mod chat;
pub mod extract;
pub mod schema;
#[cfg(any(test, feature = "test-support"))]
pub mod scripted;
pub mod tokens;

pub use chat::{
    ChatError, ChatModel, ChatRequest, ChatResponse, Message, Role, SamplingParams, Speaker, TypedContext, UnknownRole,
    Usage, UsageSource,
};
pub use extract::{extract_json, repair, ExtractError, Extracted, MAX_MODEL_OUTPUT_BYTES};
#[cfg(any(test, feature = "test-support"))]
pub use scripted::{RecordingModel, ScriptedModel};
pub use tokens::{count_prompt_tokens, count_tokens, estimate_prompt_tokens, estimate_tokens};
