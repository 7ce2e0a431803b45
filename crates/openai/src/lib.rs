//! # colmin-openai
//!
//! colmin's client of OpenAI-compatible chat-completions servers (vLLM, SGLang, llama.cpp's
//! server, Ollama, a hosted API), as a [`colmin_llm::ChatModel`]:
//! - [`client`] holds [`ServerModel`], a blocking client configured by a [`ServerConfig`]:
//!   JSON-schema output when the server supports it, tolerant reading of answers,
//!   server-reported or client-counted usage, retries with deterministic backoff and
//!   `Retry-After`, a bound on requests in flight, and an API key read from an environment
//!   variable and never kept;
//! - [`doctor`](mod@doctor) holds [`doctor()`](doctor()), which lists a server's models, probes every
//!   role and says in one line what is wrong ([`DoctorReport::problem`]);
//! - `testserver` (feature `test-support`): `FakeServer`, a scripted HTTP server on the loopback
//!   interface for testing HTTP backends without a model (std only).
//!
//! This is the only crate of colmin that speaks HTTP (with `ureq` and rustls).
//!
//! ```no_run
//! use colmin_llm::{ChatModel, ChatRequest, Message, Role};
//! use colmin_openai::{ServerConfig, ServerModel};
//!
//! let model = ServerModel::new(ServerConfig::new("http://127.0.0.1:8000/v1", "Qwen/Qwen2.5-3B-Instruct"))?;
//! let answer = model.chat(&ChatRequest::new(Role::Consensus, vec![Message::user("Score this plan.")]))?;
//! println!("{} ({} tokens)", answer.text, answer.usage.completion_tokens);
//! # Ok::<(), colmin_llm::ChatError>(())
//! ```

#![warn(missing_docs)]

pub mod client;
pub mod doctor;
pub mod endpoints;
pub mod forms;
pub mod profile;
mod stream;
#[cfg(any(test, feature = "test-support"))]
pub mod testserver;

pub use client::{
    BaseUrls, JsonMode, OutputForm, ServerConfig, ServerError, ServerErrorKind, ServerModel, SystemMode, Timing,
    FAIL_FAST_AFTER, MAX_RESPONSE_BYTES, RETRY_HEADER,
};
pub use doctor::{doctor, doctor_roles, probe_request, DoctorReport, Probe, ProbeAnswer, PROBE_MARKER};
pub use profile::{profile, LatencyProfile};
