//! Constrained decoding: every answer is generated under its JSON schema with llguidance, so it
//! always parses and follows the schema (the group's vehicle ids, the legal intents, bounded
//! lengths). The decoder asks the grammar for the tokens allowed next, picks one of them from
//! the model's logits, and stops as soon as the JSON is complete.

use std::sync::Arc;

use llguidance::api::TopLevelGrammar;
use llguidance::{Matcher, ParserFactory};
use serde_json::Value;
use toktrie::{TokEnv, TokRxInfo, TokTrie, TokenizerEnv};

use crate::vocab::{Encoder, Vocab};

struct Env {
    trie: TokTrie,
    tokenizer: Arc<Encoder>,
}

impl TokenizerEnv for Env {
    fn tok_trie(&self) -> &TokTrie {
        &self.trie
    }
    fn tokenize_bytes(&self, s: &[u8]) -> Vec<u32> {
        let text = String::from_utf8_lossy(s);
        match self.tokenizer.encode_bare(text.as_ref()) {
            Ok(ids) => ids,
            // The trie's greedy split is a valid (if not canonical) tokenisation.
            Err(_) => self.trie.greedy_tokenize(s),
        }
    }
}

fn trie(token_bytes: &[Vec<u8>], eos: u32) -> TokTrie {
    TokTrie::from(&TokRxInfo::new(token_bytes.len() as u32, eos), token_bytes)
}

/// Compiles schemas into matchers for one vocabulary (built once per model).
pub struct Constrainer {
    factory: ParserFactory,
    eos: u32,
}

impl Constrainer {
    /// The constrainer of `vocab` (its end-of-sequence token ends every answer).
    pub fn new(vocab: &Vocab) -> Result<Constrainer, String> {
        let trie = trie(&vocab.token_bytes, vocab.eos);
        Constrainer::with_env(Arc::new(Env { trie, tokenizer: vocab.tokenizer.clone() }), vocab.eos)
    }

    /// A constrainer over a bare list of token bytes (tests, and vocabularies without a
    /// tokenizer): tokenisation is the trie's greedy one.
    pub fn from_token_bytes(token_bytes: &[Vec<u8>], eos: u32) -> Result<Constrainer, String> {
        Constrainer::with_env(Arc::new(toktrie::ApproximateTokEnv::new(trie(token_bytes, eos))), eos)
    }

    fn with_env(env: TokEnv, eos: u32) -> Result<Constrainer, String> {
        let mut factory = ParserFactory::new_simple(&env).map_err(|e| format!("constrained decoder: {e}"))?;
        factory.quiet();
        Ok(Constrainer { factory, eos })
    }

    /// A matcher for answers following `schema`; an unusable schema is an error here, never a
    /// broken answer later.
    ///
    /// Unless the schema says otherwise (`x-guidance`), answers are compact JSON with `", "` and
    /// `": "` separators and no other whitespace: a model cannot spend its budget on blanks.
    pub fn matcher(&self, schema: &Value) -> Result<Matcher, String> {
        let mut schema = schema.clone();
        if let Some(obj) = schema.as_object_mut() {
            obj.entry("x-guidance").or_insert_with(
                || serde_json::json!({"whitespace_flexible": false, "item_separator": ", ", "key_separator": ": "}),
            );
        }
        let grammar = TopLevelGrammar::from_json_schema(schema);
        let parser = self.factory.create_parser(grammar).map_err(|e| format!("schema does not compile: {e}"))?;
        let m = Matcher::new(Ok(parser));
        match m.get_error() {
            Some(e) => Err(format!("schema does not compile: {e}")),
            None => Ok(m),
        }
    }

    /// The vocabulary's end-of-sequence token.
    pub fn eos(&self) -> u32 {
        self.eos
    }
}

/// How tokens are picked among those the grammar allows.
#[derive(Debug, Clone, PartialEq)]
pub struct Sampler {
    /// 0: greedy (the most likely allowed token; deterministic).
    pub temperature: f64,
    /// Nucleus mass kept when sampling.
    pub top_p: f64,
    state: u64,
}

impl Sampler {
    /// A sampler; `seed` fixes its draws.
    pub fn new(temperature: f64, top_p: f64, seed: u64) -> Sampler {
        Sampler { temperature, top_p, state: seed ^ 0x9E37_79B9_7F4A_7C15 }
    }

    fn next_f64(&mut self) -> f64 {
        // splitmix64
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }

    /// A token among `allowed` (non-empty), from `logits`.
    pub fn pick(&mut self, logits: &[f32], allowed: &[u32]) -> u32 {
        let logit = |t: u32| logits.get(t as usize).copied().filter(|x| x.is_finite()).unwrap_or(f32::MIN);
        if self.temperature <= 0.0 || allowed.len() == 1 {
            let mut best = allowed[0];
            for &t in &allowed[1..] {
                if logit(t) > logit(best) {
                    best = t;
                }
            }
            return best;
        }
        let max = allowed.iter().map(|&t| logit(t)).fold(f32::MIN, f32::max) as f64;
        let mut weighted: Vec<(u32, f64)> =
            allowed.iter().map(|&t| (t, ((logit(t) as f64 - max) / self.temperature).exp())).collect();
        weighted.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        let total: f64 = weighted.iter().map(|w| w.1).sum();
        let mut kept = 0.0;
        let mut cut = weighted.len();
        for (i, w) in weighted.iter().enumerate() {
            kept += w.1;
            if kept >= self.top_p.clamp(0.0, 1.0) * total {
                cut = i + 1;
                break;
            }
        }
        weighted.truncate(cut.max(1));
        let mass: f64 = weighted.iter().map(|w| w.1).sum();
        let mut r = self.next_f64() * mass;
        for &(t, w) in &weighted {
            if r < w {
                return t;
            }
            r -= w;
        }
        weighted[weighted.len() - 1].0
    }
}

/// Why decoding ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stop {
    /// The JSON is complete.
    Complete,
    /// The token budget ran out first (the text is a cut-off JSON).
    MaxTokens,
}

/// What [`decode`] produced.
#[derive(Debug, Clone, PartialEq)]
pub struct Decoded {
    pub tokens: Vec<u32>,
    pub stop: Stop,
    /// Tokens the grammar forced (no choice; read by the model in one pass).
    pub forced: usize,
    /// Seconds spent in the grammar (masks, forced tokens, consuming), the rest being the model.
    pub grammar_secs: f64,
}

/// Decodes under `matcher`: `logits` are the model's after the prompt, `advance` feeds tokens
/// to the model and returns its logits after them (it is never called after the last token).
pub fn decode(
    matcher: &mut Matcher,
    mut logits: Vec<f32>,
    sampler: &mut Sampler,
    max_tokens: usize,
    eos: u32,
    mut advance: impl FnMut(&[u32]) -> Result<Vec<f32>, String>,
) -> Result<Decoded, String> {
    let mut out = Vec::new();
    let mut forced = 0;
    let mut allowed = Vec::new();
    let mut grammar = std::time::Duration::ZERO;
    loop {
        let g0 = std::time::Instant::now();
        let done = |tokens, stop, forced, grammar: std::time::Duration| {
            Ok(Decoded { tokens, stop, forced, grammar_secs: grammar.as_secs_f64() })
        };
        if matcher.is_stopped() {
            return done(out, Stop::Complete, forced, grammar);
        }
        if out.len() >= max_tokens {
            return done(out, Stop::MaxTokens, forced, grammar);
        }
        // The tokens the grammar forces, up to the budget, consumed (none if it has stopped).
        let take_forced = |matcher: &mut Matcher, budget: usize| -> Result<Vec<u32>, String> {
            if matcher.is_stopped() {
                return Ok(Vec::new());
            }
            let mut ff = matcher.compute_ff_tokens();
            ff.truncate(budget);
            matcher.consume_tokens(&ff).map_err(|e| format!("constrained decoder: {e}"))?;
            Ok(ff)
        };
        let mut step = take_forced(matcher, max_tokens - out.len())?;
        if step.is_empty() {
            let mask = matcher.compute_mask().map_err(|e| format!("constrained decoder: {e}"))?;
            allowed.clear();
            mask.iter_set_entries(|t| allowed.push(t as u32));
            let only_eos = allowed.iter().all(|&t| t == eos);
            if allowed.is_empty() || only_eos {
                if matcher.is_accepting().unwrap_or(false) || only_eos {
                    return done(out, Stop::Complete, forced, grammar + g0.elapsed());
                }
                return Err(matcher.get_error().unwrap_or_else(|| "constrained decoder: no token allowed".into()));
            }
            allowed.retain(|&t| t != eos);
            let t = sampler.pick(&logits, &allowed);
            matcher.consume_token(t).map_err(|e| format!("constrained decoder: {e}"))?;
            // The tokens the grammar forces after this one go to the model in the same pass.
            let after = take_forced(matcher, max_tokens.saturating_sub(out.len() + 1))?;
            forced += after.len();
            step = std::iter::once(t).chain(after).collect();
        } else {
            forced += step.len();
        }
        out.extend_from_slice(&step);
        grammar += g0.elapsed();
        if matcher.is_stopped() || out.len() >= max_tokens {
            continue;
        }
        logits = advance(&step)?;
    }
}
