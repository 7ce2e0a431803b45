//! The server: [`Chaos`], the handler that lists its model, answers chat calls competently or
//! with the fault drawn for them, counts what it did and logs every fault.

use crate::answers::{answer, wrong_ids, Answer, ChatCompletion};
use crate::faults::{draw, Fault};
use colmin_llm::{estimate_tokens, Role, MAX_MODEL_OUTPUT_BYTES};
use colmin_negotiate::hash::fnv1a;
use colmin_openai::testserver::{FakeReply, FakeRequest, FakeServer, FakeServerOptions};
use colmin_openai::{MAX_RESPONSE_BYTES, RETRY_HEADER};
use serde_json::{json, Value};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

#[derive(Default)]
struct Counts {
    requests: u64,
    chat_calls: u64,
    faults: BTreeMap<&'static str, u64>,
    /// Faults by what the client makes of them.
    by_effect: BTreeMap<&'static str, u64>,
    by_role: BTreeMap<&'static str, BTreeMap<&'static str, u64>>,
    /// Calls whose body had been seen more often than their retry header explains.
    duplicates: u64,
    /// Requests for another model.
    wrong_model: u64,
}

struct State {
    counts: Counts,
    /// How many times each body hash was seen.
    seen: HashMap<u64, u32>,
    log: Option<BufWriter<File>>,
}

/// The handler behind `colmin fake-server`: [`Chaos::reply`] answers a request; [`Chaos::serve`]
/// starts a server with it.
pub struct Chaos {
    model: String,
    seed: u64,
    fail_rate: f64,
    kinds: Vec<Fault>,
    /// Draw by the count of bodies seen, whatever the retry header says (a diagnostic: with
    /// episodes in parallel, identical bodies then race for the draws and repeated runs differ).
    pub ignore_retry_header: bool,
    state: Mutex<State>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Bigger than the extractor's limit.
const OVERSIZED_BYTES: usize = MAX_MODEL_OUTPUT_BYTES + 4096;
/// Bigger than the client's limit.
const HUGE_BYTES: usize = MAX_RESPONSE_BYTES as usize + 64 * 1024;

impl Chaos {
    /// A handler serving `model` that fails `fail_rate` of the chat calls with `kinds` (all when
    /// empty), drawn under `seed`; `log` gets a line per fault.
    pub fn new(model: &str, seed: u64, fail_rate: f64, kinds: Vec<Fault>, log: Option<File>) -> Chaos {
        let kinds = if kinds.is_empty() { Fault::ALL.to_vec() } else { kinds };
        Chaos {
            model: model.to_string(),
            seed,
            fail_rate,
            kinds,
            ignore_retry_header: false,
            state: Mutex::new(State { counts: Counts::default(), seen: HashMap::new(), log: log.map(BufWriter::new) }),
        }
    }

    /// Serves this handler on loopback `port` (0: a free one), not recording requests.
    pub fn serve(self: &Arc<Self>, port: u16) -> std::io::Result<FakeServer> {
        let handler = Arc::clone(self);
        let options = FakeServerOptions { port, record_requests: false };
        FakeServer::try_start_with(options, move |r| handler.reply(r))
    }

    /// What to answer `request`.
    pub fn reply(&self, request: &FakeRequest) -> FakeReply {
        lock(&self.state).counts.requests += 1;
        let path = request.path.split('?').next().unwrap_or_default().trim_end_matches('/');
        match (request.method.as_str(), path) {
            ("GET", p) if p.ends_with("/models") => FakeReply::models(&[self.model.as_str()]),
            ("POST", p) if p.ends_with("/chat/completions") => self.chat(request),
            _ => FakeReply::status(404, &format!("no route {} {}", request.method, request.path)),
        }
    }

    /// A chat call: the typed body, the model, the competent answer, the fault drawn, the reply.
    fn chat(&self, request: &FakeRequest) -> FakeReply {
        let body: ChatCompletion = match serde_json::from_str(&request.raw_body) {
            Ok(b) => b,
            Err(e) => {
                return FakeReply::status(400, &format!("the request body is not a chat-completions request: {e}"))
            }
        };
        if body.model != self.model {
            lock(&self.state).counts.wrong_model += 1;
            return model_not_found(&body.model);
        }
        let (system, user) = (body.message("system"), body.message("user"));
        let good = answer(system, user, body.schema_name());
        let hash = fnv1a(request.raw_body.as_bytes());
        let retry = request.header(RETRY_HEADER).and_then(|v| v.trim().parse::<u32>().ok());
        let fault = self.draw_fault(hash, retry, good.role);
        let completion =
            Completion { model: &self.model, hash, prompt_tokens: estimate_tokens(system) + estimate_tokens(user) };
        match fault {
            None => FakeReply::json(completion.body(&good.value.to_string(), "stop")),
            Some(fault) => faulty(fault, &good, &completion),
        }
    }

    /// The fault of this attempt of the call whose body hashes to `hash`, counted and logged.
    fn draw_fault(&self, hash: u64, retry: Option<u32>, role: Option<Role>) -> Option<Fault> {
        let mut state = lock(&self.state);
        state.counts.chat_calls += 1;
        let seen = {
            let n = state.seen.entry(hash).or_insert(0);
            let before = *n;
            *n += 1;
            before
        };
        if retry.is_some_and(|retry| seen > retry) {
            state.counts.duplicates += 1;
        }
        let attempt = if self.ignore_retry_header { seen } else { retry.unwrap_or(seen) };
        let fault = draw(self.seed, hash, attempt, self.fail_rate, &self.kinds)?;
        let role = role_name(role);
        let c = &mut state.counts;
        *c.faults.entry(fault.name()).or_default() += 1;
        *c.by_role.entry(role).or_default().entry(fault.name()).or_default() += 1;
        *c.by_effect.entry(fault.effect().name()).or_default() += 1;
        let line = json!({
            "kind": fault.name(),
            "effect": fault.effect().name(),
            "role": role,
            "retry": retry,
            "seen": seen,
            "body": format!("{hash:016x}"),
        });
        if let Some(log) = state.log.as_mut() {
            let _ = writeln!(log, "{line}").and_then(|_| log.flush());
        }
        Some(fault)
    }

    /// What happened, as JSON: requests, chat calls, faults by kind and by role, duplicates.
    pub fn summary(&self) -> Value {
        let state = lock(&self.state);
        let c = &state.counts;
        let total: u64 = c.faults.values().sum();
        json!({
            "requests": c.requests,
            "chat_calls": c.chat_calls,
            "faults": total,
            "fault_rate": if c.chat_calls > 0 { total as f64 / c.chat_calls as f64 } else { 0.0 },
            "by_kind": c.faults,
            "by_effect": c.by_effect,
            "by_role": c.by_role,
            "duplicate_bodies": c.duplicates,
            "wrong_model": c.wrong_model,
            "distinct_bodies": state.seen.len(),
        })
    }

    /// Writes the summary as the log's last line.
    pub fn finish_log(&self, summary: &Value) {
        let mut state = lock(&self.state);
        if let Some(log) = state.log.as_mut() {
            let _ = writeln!(log, "{}", json!({"summary": summary})).and_then(|_| log.flush());
        }
    }
}

/// The summary in one line for people.
pub fn summary_text(s: &Value) -> String {
    let kinds = s["by_kind"]
        .as_object()
        .map(|m| m.iter().map(|(k, v)| format!("{k} {v}")).collect::<Vec<_>>().join(", "))
        .unwrap_or_default();
    let roles = s["by_role"]
        .as_object()
        .map(|m| {
            m.iter()
                .map(|(role, kinds)| {
                    let n: u64 = kinds.as_object().map(|k| k.values().filter_map(Value::as_u64).sum()).unwrap_or(0);
                    format!("{role} {n}")
                })
                .collect::<Vec<_>>()
                .join(", ")
        })
        .unwrap_or_default();
    format!(
        "fake-server: {} requests, {} chat calls, {} faults ({:.1} %); by kind: {}; by role: {}; {} duplicate bodies",
        s["requests"],
        s["chat_calls"],
        s["faults"],
        100.0 * s["fault_rate"].as_f64().unwrap_or(0.0),
        if kinds.is_empty() { "none".into() } else { kinds },
        if roles.is_empty() { "none".into() } else { roles },
        s["duplicate_bodies"]
    )
}

/// A role's name in the log and the summary (`other` for none).
fn role_name(role: Option<Role>) -> &'static str {
    role.map_or("other", Role::as_str)
}

/// The 404 of a request for a model the server does not serve, as OpenAI words it.
fn model_not_found(model: &str) -> FakeReply {
    FakeReply::Json {
        status: 404,
        body: json!({"error": {
            "message": format!("The model `{model}` does not exist."),
            "type": "invalid_request_error",
            "param": "model",
            "code": "model_not_found"
        }}),
        headers: Vec::new(),
        delay: Duration::ZERO,
    }
}

/// The chat completion around an answer's text.
struct Completion<'a> {
    model: &'a str,
    /// The body's hash (the completion's id).
    hash: u64,
    prompt_tokens: u64,
}

impl Completion<'_> {
    fn body(&self, content: &str, finish: &str) -> Value {
        // (The estimate of a huge answer would take long enough in a debug build to race with
        // the client's timeout: a quarter of its bytes is as good a count.)
        let completion_tokens = if content.len() <= MAX_MODEL_OUTPUT_BYTES {
            estimate_tokens(content).max(1)
        } else {
            content.len() as u64 / 4
        };
        json!({
            "id": format!("chatcmpl-{:016x}", self.hash),
            "object": "chat.completion",
            "created": 0,
            "model": self.model,
            "choices": [{"index": 0, "message": {"role": "assistant", "content": content}, "finish_reason": finish}],
            "usage": {
                "prompt_tokens": self.prompt_tokens,
                "completion_tokens": completion_tokens,
                "total_tokens": self.prompt_tokens + completion_tokens
            }
        })
    }
}

/// What a call that draws `fault` gets instead of the `good` answer.
fn faulty(fault: Fault, good: &Answer, completion: &Completion) -> FakeReply {
    let text = good.value.to_string();
    let reply = |content: &str, finish: &str| FakeReply::json(completion.body(content, finish));
    match fault {
        Fault::Http500 => FakeReply::status(500, "injected fault: internal server error"),
        Fault::Http503 => FakeReply::status(503, "injected fault: the model is loading"),
        Fault::RateLimitedNow => {
            FakeReply::status(429, "injected fault: rate limit reached").with_header("Retry-After", "0")
        }
        Fault::RateLimitedOneSecond => {
            FakeReply::status(429, "injected fault: rate limit reached").with_header("Retry-After", "1")
        }
        Fault::ConnectionClosed => FakeReply::Close,
        Fault::BodyCutOff => {
            let whole = completion.body(&text, "stop").to_string();
            let sent = whole.len() / 2;
            FakeReply::Truncated { body: whole, sent }
        }
        Fault::Hang => FakeReply::Stall,
        Fault::Prose => reply(
            "I have looked at the situation carefully. The vehicles should be careful at the junction: \
             the one nearest the conflict point may go first while the others wait for it.",
            "stop",
        ),
        Fault::FencedJson => {
            let pretty = serde_json::to_string_pretty(&good.value).unwrap_or_else(|_| text.clone());
            reply(
                &format!(
                    "Sure! Here is my answer:\n\n```json\n{pretty}\n```\n\nLet me know if you need anything else."
                ),
                "stop",
            )
        }
        Fault::TruncatedJson => {
            let mut cut = text.len() / 2;
            while !text.is_char_boundary(cut) {
                cut -= 1;
            }
            reply(&text[..cut], "length")
        }
        Fault::EmptyAnswer => reply("", "stop"),
        Fault::WrongIds => reply(&wrong_ids(good.role, &good.value).to_string(), "stop"),
        Fault::OversizedAnswer => {
            let mut long = format!("{text}\n\nLet me explain my reasoning in detail.\n");
            let filler = "The vehicles must consider every possible interaction at the junction. ";
            while long.len() <= OVERSIZED_BYTES {
                long.push_str(filler);
            }
            reply(&long, "length")
        }
        Fault::HugeBody => reply(&"x".repeat(HUGE_BYTES), "length"),
        Fault::NotOpenai => FakeReply::json(json!({
            "status": "ok",
            "output": text,
            "note": "this body is not an OpenAI chat completion"
        })),
    }
}
