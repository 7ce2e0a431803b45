//! [`profile`]: a server's latency profile, measured: time to first token, prefill and decode
//! rates, and the prefill rate of a cached prompt prefix where the server reports cached
//! tokens, as the fields of the benchmark's `[latency]` section ([`LatencyProfile::to_toml`]).
//!
//! It sends streamed requests (whatever the configuration says), three of each kind, and keeps
//! the median: a short prompt (the fixed cost of a call), a long one of about 1,500 tokens
//! (prefill: the difference in time to first token over the difference in prompt tokens), the
//! long one again (a cached prefix, if the server says it took tokens from its cache), and the
//! decode rate from the tokens after the first over the time after the first.

use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::client::{JsonMode, ServerConfig, ServerError, ServerModel, Timing};
use colmin_llm::{ChatRequest, ChatResponse, Message, Role, SamplingParams};

/// A server's measured latency profile.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LatencyProfile {
    /// Prompt tokens processed per second.
    pub prefill_tokens_per_s: f64,
    /// Completion tokens generated per second, one sequence.
    pub decode_tokens_per_s: f64,
    /// The fixed cost of a call, seconds (its time to first token less the prefill).
    pub per_call_s: f64,
    /// Cached prompt tokens per second; `None` when the server reports no cached tokens.
    pub cached_prefill_tokens_per_s: Option<f64>,
    /// The median time to first token of the short prompt, seconds.
    pub first_token_s: f64,
}

impl LatencyProfile {
    /// The profile as a TOML `[latency]` section (what `--config` reads).
    pub fn to_toml(&self, source: &str) -> String {
        let mut out = format!(
            "# Measured by `colmin doctor --write-latency` against {source}.\n[latency]\n\
             prefill_tokens_per_s = {:.1}\ndecode_tokens_per_s = {:.2}\nper_call_s = {:.4}\n",
            self.prefill_tokens_per_s, self.decode_tokens_per_s, self.per_call_s
        );
        match self.cached_prefill_tokens_per_s {
            Some(c) => out.push_str(&format!("cached_prefill_tokens_per_s = {c:.1}\n")),
            // Not seen, so not assumed: the default (five times the prefill rate) would price a
            // role's system message as cached on a server that may not cache it (llama-cpp-
            // python's one slot holds only the last prompt, and the roles take turns).
            None => out.push_str(&format!(
                "# cached_prefill_tokens_per_s: not measured (the server reports no cached tokens), so no cache is assumed\n\
                 cached_prefill_tokens_per_s = {:.1}\n",
                self.prefill_tokens_per_s
            )),
        }
        out
    }
}

/// A prompt of about `words` words, different for each `salt` from its first word (so that no
/// prefix cache serves it, unless asked again with the same salt).
fn filler(words: usize, salt: u64) -> String {
    let mut text = format!("Record {salt}.");
    let vocabulary = ["vehicle", "junction", "yields", "lane", "merges", "before", "the", "signal", "slowly", "turns"];
    for i in 0..words {
        text.push(' ');
        text.push_str(vocabulary[(i * 7 + (i / 10)) % vocabulary.len()]);
    }
    text
}

fn timed_request(prompt: String, max_tokens: u32) -> ChatRequest {
    ChatRequest::new(
        Role::Negotiator,
        vec![
            Message::system("You count. Answer with the numbers only."),
            Message::user(format!("{prompt}\nNow write the numbers from 1 to 200, separated by spaces.")),
        ],
    )
    .with_sampling(SamplingParams { temperature: 0.0, top_p: 1.0, max_tokens, seed: Some(0) })
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// The first-token time of an answer (its whole time when it was not streamed).
fn first_token(t: &Timing) -> f64 {
    t.first_token.unwrap_or(t.elapsed).as_secs_f64()
}

/// Measures the latency profile of the server `config` points at (see the module docs).
pub fn profile(config: &ServerConfig) -> Result<LatencyProfile, ServerError> {
    let mut c = config.clone();
    (c.stream, c.max_retries, c.json_mode) = (true, 0, JsonMode::Off);
    let model = ServerModel::build(c)?;
    let salt =
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or(Duration::ZERO).as_nanos() as u64;
    let run = |words: usize, salt: u64, max_tokens: u32| -> Result<(ChatResponse, Timing), ServerError> {
        model.chat_timed(&timed_request(filler(words, salt), max_tokens))
    };
    let (mut short, mut long, mut cached, mut decode) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut short_tokens, mut long_tokens, mut cached_tokens) = (0, 0, None);
    for i in 0..3 {
        let (r, t) = run(10, salt + 2 * i, 8)?;
        short_tokens = r.usage.prompt_tokens;
        short.push(first_token(&t));
        let (r, t) = run(1100, salt + 2 * i + 1, 64)?;
        long_tokens = r.usage.prompt_tokens;
        long.push(first_token(&t));
        let after = (t.elapsed.as_secs_f64() - first_token(&t)).max(1e-6);
        decode.push(r.usage.completion_tokens.saturating_sub(1) as f64 / after);
        let (_, again) = run(1100, salt + 2 * i + 1, 8)?;
        cached_tokens = cached_tokens.max(again.cached_tokens.filter(|n| *n > 0));
        cached.push(first_token(&again));
    }
    let (short_s, long_s) = (median(short), median(long));
    let prefill = long_tokens.saturating_sub(short_tokens) as f64 / (long_s - short_s).max(1e-6);
    let per_call = (short_s - short_tokens as f64 / prefill).max(0.0);
    let cached_rate = cached_tokens.map(|n| n as f64 / (median(cached) - per_call).max(1e-6));
    Ok(LatencyProfile {
        prefill_tokens_per_s: prefill,
        decode_tokens_per_s: median(decode),
        per_call_s: per_call,
        cached_prefill_tokens_per_s: cached_rate,
        first_token_s: short_s,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_profile_is_a_latency_section() {
        let p = LatencyProfile {
            prefill_tokens_per_s: 2000.0,
            decode_tokens_per_s: 55.5,
            per_call_s: 0.02,
            cached_prefill_tokens_per_s: None,
            first_token_s: 0.05,
        };
        let text = p.to_toml("x");
        assert!(text
            .contains("[latency]\nprefill_tokens_per_s = 2000.0\ndecode_tokens_per_s = 55.50\nper_call_s = 0.0200\n"));
        // No cached tokens seen: cached prompt tokens cost what the others do.
        assert!(text.contains("no cache is assumed\ncached_prefill_tokens_per_s = 2000.0\n"), "{text}");
        let measured = LatencyProfile { cached_prefill_tokens_per_s: Some(9000.0), ..p };
        assert!(measured.to_toml("x").ends_with("per_call_s = 0.0200\ncached_prefill_tokens_per_s = 9000.0\n"));
        assert_ne!(filler(5, 1), filler(5, 2));
    }
}
