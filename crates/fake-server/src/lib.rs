//! # colmin-fake-server
//!
//! Test support: the server behind `colmin fake-server`, an OpenAI-compatible chat-completions
//! server on loopback that answers every role of the negotiation competently and fails a chosen
//! fraction of the calls in every way the client is tested against, reproducibly.
//!
//! It is [`FakeServer`](colmin_openai::testserver::FakeServer) (colmin-openai's scripted test
//! server) with a handler, [`Chaos`], that
//! - lists its one model on `GET /v1/models` and answers a request for any other model with a
//!   404, as real servers do;
//! - reads each chat request as typed data ([`ChatCompletion`]) and answers as the embedded
//!   model does on its messages (it decodes the prompt with the negotiation's own decoder, as in
//!   process), every vehicle following the traffic rules, feedback and rules
//!   ([`answer`], [`competent_params`]): the priority of ETA plus a manoeuvre-class penalty,
//!   ESRM's rule set, K distinct candidates; a 0 % fail rate gives a run without a fallback or
//!   a repair;
//! - for a fraction `--fail-rate` of the chat calls injects one of the [`Fault`]s instead.
//!
//! # The draw
//! Whether a call fails, and how, is a function of `--seed`, a hash of the request body
//! (FNV-1a over its bytes, [`colmin_negotiate::hash::fnv1a`]) and the attempt: the client's
//! `x-colmin-retry` header ([`colmin_openai::RETRY_HEADER`]) when it sends one, otherwise the
//! number of times this exact body was seen before. A retry gets a fresh draw; the same run
//! repeated gets the same faults whatever the order in which episodes and threads send their
//! calls. (The header is what makes this hold with parallel episodes: two episodes can send the
//! same body at the same time, the consensus prompt names no position, and a count of bodies
//! seen would give the second episode's first attempt the draw of the first episode's retry. The
//! log counts such duplicates.)
//!
//! # The log
//! With `--log FILE`, one JSON line per injected fault (`kind`, `effect`: what the client makes
//! of it, `role`, `retry`, `seen`, `body`: the body's hash) as it happens, and a last line
//! `{"summary": ...}` when the server stops; the summary is also printed on stderr: requests,
//! chat calls, faults by kind and by role, duplicates.

#![warn(missing_docs)]

pub mod answers;
pub mod faults;
pub mod server;

pub use answers::{answer, competent_params, wrong_ids, Answer, ChatCompletion};
pub use faults::{draw, Effect, Fault};
pub use server::{summary_text, Chaos};

#[cfg(test)]
mod tests;
