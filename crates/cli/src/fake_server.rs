//! `colmin fake-server`: an OpenAI-compatible chat-completions server on loopback that answers
//! every role of the negotiation competently and fails a chosen fraction of the calls in every
//! way the client is tested against, reproducibly.
//!
//! It is [`FakeServer`] (colmin-llm's scripted test server) with a handler that
//! - lists its one model on `GET /v1/models` and answers a request for any other model with a
//!   404, as real servers do;
//! - reads each chat request's prompt (the role from its instructions, the vehicle ids, the
//!   asking vehicle, the distances to the conflict point, the candidate plan, the messages of
//!   the round) and answers in the role's JSON: the vehicle nearest the conflict point goes
//!   first (FASTER) and the others stop, ties broken by the order the prompt lists the ids
//!   (see [`answer`]); a 0 % fail rate gives a run without a fallback or a repair;
//! - for a fraction `--fail-rate` of the chat calls injects one of the [`Fault`]s instead.
//!
//! # The draw
//! Whether a call fails, and how, is a function of `--seed`, a hash of the request body
//! (FNV-1a over its bytes) and the attempt: the client's `x-colmin-retry` header
//! ([`colmin_llm::RETRY_HEADER`]) when it sends one, otherwise the number of times this exact
//! body was seen before. A retry gets a fresh draw; the same run repeated gets the same faults
//! whatever the order in which episodes and threads send their calls. (The header is what makes
//! this hold with parallel episodes: two episodes can send the same body at the same time, the
//! consensus prompt names no position, and a count of bodies seen would give the second
//! episode's first attempt the draw of the first episode's retry. The log counts such
//! duplicates.)
//!
//! # The log
//! With `--log FILE`, one JSON line per injected fault (`kind`, `effect`: what the client makes
//! of it, `role`, `retry`, `seen`, `body`: the body's hash) as it happens, and a last line `{"summary": ...}` when the server
//! stops; the summary is also printed on stderr: requests, chat calls, faults by kind and by
//! role, duplicates.

use anyhow::{bail, Context, Result};
use colmin_llm::testserver::{FakeReply, FakeRequest, FakeServer, FakeServerOptions};
use serde_json::{json, Map, Value};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Read, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

/// The arguments of `colmin fake-server`.
#[derive(clap::Args, Clone, Debug)]
pub struct FakeServerArgs {
    /// Loopback port to listen on (0: a free one; the URL printed names it).
    #[arg(long, default_value_t = 0)]
    pub port: u16,
    /// The model id served (`/v1/models` lists it; a request for another model gets a 404).
    #[arg(long, default_value = "fake-model")]
    pub model: String,
    /// Fraction of chat calls answered with a fault, 0 to 1.
    #[arg(long, default_value_t = 0.0)]
    pub fail_rate: f64,
    /// Seed of the fault draw.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Append a JSON line per injected fault to this file, and a summary line when stopping.
    #[arg(long)]
    pub log: Option<PathBuf>,
    /// Inject only these fault kinds (comma list; default: every kind).
    #[arg(long, value_delimiter = ',')]
    pub faults: Vec<String>,
    /// Serve until SIGINT or SIGTERM only; by default the server also stops when its stdin
    /// closes (a background job of a script has /dev/null as stdin: use this flag there).
    #[arg(long)]
    pub ignore_stdin: bool,
    /// Draw by the number of times a body was seen even when the client's `x-colmin-retry`
    /// header says which attempt it is (a diagnostic: with episodes in parallel, identical
    /// bodies then race for the draws and repeated runs differ).
    #[arg(long)]
    pub ignore_retry_header: bool,
}

/// What the client does with a fault, as the README's client section describes it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Effect {
    /// A status or transport failure: retried; a fallback only when every attempt fails.
    Retried,
    /// A 2xx the client cannot read as a chat completion: not retried, a fallback
    /// (`model error`).
    ModelError,
    /// A chat completion whose text the negotiation cannot use: a fallback (`unusable answer`).
    Unusable,
    /// A chat completion whose text the negotiation repairs (recorded repairs, no fallback).
    Repaired,
}

impl Effect {
    /// The name in the log.
    pub fn name(self) -> &'static str {
        match self {
            Effect::Retried => "retried",
            Effect::ModelError => "model_error",
            Effect::Unusable => "unusable",
            Effect::Repaired => "repaired",
        }
    }
}

/// The ways a call fails.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Fault {
    /// `500 Internal Server Error`.
    Http500,
    /// `503 Service Unavailable`.
    Http503,
    /// `429 Too Many Requests` with `Retry-After: 0`.
    RateLimitedNow,
    /// `429 Too Many Requests` with `Retry-After: 1`.
    RateLimitedOneSecond,
    /// The connection closed without an answer.
    ConnectionClosed,
    /// A `200` whose body stops half-way (the connection closes before `Content-Length`).
    BodyCutOff,
    /// No answer at all until the client gives up (its `timeout_s`).
    Hang,
    /// Prose, no JSON.
    Prose,
    /// The right JSON inside prose and a markdown code fence.
    FencedJson,
    /// The JSON cut off half-way (`finish_reason: length`).
    TruncatedJson,
    /// An empty answer.
    EmptyAnswer,
    /// Unknown vehicle ids, illegal intents, out-of-range values.
    WrongIds,
    /// An answer over the extractor's 64 KiB limit.
    OversizedAnswer,
    /// A body over the client's 4 MiB limit.
    HugeBody,
    /// A `200` JSON body that is not a chat completion.
    NotOpenai,
}

impl Fault {
    /// Every kind, in the order of the draw.
    pub const ALL: [Fault; 15] = [
        Fault::Http500,
        Fault::Http503,
        Fault::RateLimitedNow,
        Fault::RateLimitedOneSecond,
        Fault::ConnectionClosed,
        Fault::BodyCutOff,
        Fault::Hang,
        Fault::Prose,
        Fault::FencedJson,
        Fault::TruncatedJson,
        Fault::EmptyAnswer,
        Fault::WrongIds,
        Fault::OversizedAnswer,
        Fault::HugeBody,
        Fault::NotOpenai,
    ];

    /// The name in the log and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Fault::Http500 => "http_500",
            Fault::Http503 => "http_503",
            Fault::RateLimitedNow => "http_429_retry_after_0",
            Fault::RateLimitedOneSecond => "http_429_retry_after_1",
            Fault::ConnectionClosed => "connection_closed",
            Fault::BodyCutOff => "body_cut_off",
            Fault::Hang => "hang",
            Fault::Prose => "prose",
            Fault::FencedJson => "fenced_json",
            Fault::TruncatedJson => "truncated_json",
            Fault::EmptyAnswer => "empty_answer",
            Fault::WrongIds => "wrong_ids",
            Fault::OversizedAnswer => "oversized_answer",
            Fault::HugeBody => "huge_body",
            Fault::NotOpenai => "not_openai",
        }
    }

    /// The kind called `name`.
    pub fn parse(name: &str) -> Option<Fault> {
        Fault::ALL.into_iter().find(|f| f.name() == name.trim())
    }

    /// What the client makes of it.
    pub fn effect(self) -> Effect {
        match self {
            Fault::Http500
            | Fault::Http503
            | Fault::RateLimitedNow
            | Fault::RateLimitedOneSecond
            | Fault::ConnectionClosed
            | Fault::BodyCutOff
            | Fault::Hang => Effect::Retried,
            Fault::HugeBody | Fault::NotOpenai => Effect::ModelError,
            Fault::Prose | Fault::TruncatedJson | Fault::EmptyAnswer | Fault::OversizedAnswer => Effect::Unusable,
            Fault::FencedJson | Fault::WrongIds => Effect::Repaired,
        }
    }
}

/// A role as the prompt shows it (the names of `colmin_llm::Role::as_str`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PromptRole {
    Negotiator,
    Candidates,
    Consensus,
    ShallowReflection,
    DeepReflection,
    /// Anything else (`colmin doctor`'s probes, a person with curl).
    Other,
}

impl PromptRole {
    pub fn name(self) -> &'static str {
        match self {
            PromptRole::Negotiator => "negotiator",
            PromptRole::Candidates => "candidates",
            PromptRole::Consensus => "consensus",
            PromptRole::ShallowReflection => "shallow_reflection",
            PromptRole::DeepReflection => "deep_reflection",
            PromptRole::Other => "other",
        }
    }

    /// The role of a request, from the instructions of `prompts/` (so it works without the
    /// JSON schema too), else from the schema's name; `colmin doctor`'s probes are
    /// [`PromptRole::Other`].
    pub fn of(system: &str, user: &str, schema_name: Option<&str>) -> PromptRole {
        if user.contains(PROBE_MARKER) {
            PromptRole::Other
        } else if system.contains("You are a connected autonomous vehicle negotiating") {
            PromptRole::Negotiator
        } else if system.contains("You are the evaluator of a negotiation") {
            PromptRole::Candidates
        } else if system.contains("You judge whether connected autonomous vehicles") {
            PromptRole::Consensus
        } else if system.contains("You give feedback to connected autonomous vehicles") {
            PromptRole::ShallowReflection
        } else if system.contains("You review a whole negotiation") {
            PromptRole::DeepReflection
        } else {
            match schema_name {
                Some("negotiator") => PromptRole::Negotiator,
                Some("candidates") => PromptRole::Candidates,
                Some("consensus") => PromptRole::Consensus,
                Some("shallow_reflection") => PromptRole::ShallowReflection,
                Some("deep_reflection") => PromptRole::DeepReflection,
                _ => PromptRole::Other,
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The draw.

/// FNV-1a, 64 bits.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h = (h ^ u64::from(*b)).wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// SplitMix64's finaliser: a bijective mix of 64 bits.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The fault of the attempt `attempt` of a call whose body hashes to `body`, under `seed`, with
/// `rate` of the calls failing and `kinds` to choose from; `None`: a good answer.
pub fn draw(seed: u64, body: u64, attempt: u32, rate: f64, kinds: &[Fault]) -> Option<Fault> {
    if kinds.is_empty() {
        return None;
    }
    let h = mix(seed ^ mix(body ^ mix(u64::from(attempt))));
    let u = (h >> 11) as f64 / (1u64 << 53) as f64;
    if u < rate {
        Some(kinds[(mix(h) % kinds.len() as u64) as usize])
    } else {
        None
    }
}

// ---------------------------------------------------------------------------------------------
// Reading the prompts.

/// The text of the first message with `role` (`system`, `user`).
fn message(body: &Value, role: &str) -> String {
    body.get("messages")
        .and_then(Value::as_array)
        .and_then(|ms| ms.iter().find(|m| m.get("role").and_then(Value::as_str) == Some(role)))
        .and_then(|m| m.get("content"))
        .and_then(Value::as_str)
        .unwrap_or_default()
        .to_string()
}

/// The vehicle ids listed after `marker` on its line (`cav1, cav2.`).
fn ids_after(text: &str, marker: &str) -> Vec<String> {
    let Some(start) = text.find(marker) else { return Vec::new() };
    let rest = &text[start + marker.len()..];
    let line = rest.lines().next().unwrap_or_default();
    let list = match line.find(". ") {
        Some(end) => &line[..end],
        None => line.trim_end().trim_end_matches('.'),
    };
    list.split(',').map(str::trim).filter(|s| !s.is_empty()).map(str::to_string).collect()
}

/// The number written just before `marker` in `line` (`12.3 m to the conflict point`).
fn number_before(line: &str, marker: &str) -> Option<f64> {
    let end = line.find(marker)?;
    let head = line[..end].trim_end();
    let token = head.rsplit([' ', ',', '(']).next()?;
    token.parse().ok().filter(|v: &f64| v.is_finite())
}

/// The integer after `prefix` and before `suffix` in `text` (`propose 4 different`).
fn count_between(text: &str, prefix: &str, suffix: &str) -> Option<usize> {
    let start = text.find(prefix)? + prefix.len();
    let rest = &text[start..];
    let end = rest.find(suffix)?;
    rest[..end].trim().parse().ok()
}

/// The lines of the section that starts after the line `title` (up to the next blank line).
fn section<'a>(text: &'a str, title: &str) -> Vec<&'a str> {
    let mut lines = text.lines();
    for line in lines.by_ref() {
        if line.trim() == title {
            break;
        }
    }
    lines.take_while(|l| !l.trim().is_empty()).collect()
}

/// The id of a `- id: ...` line.
fn line_id(line: &str) -> Option<&str> {
    let rest = line.trim_start().strip_prefix("- ")?;
    rest.split_once(':').map(|(id, _)| id.trim())
}

/// `ids` in priority order: nearest the conflict point first (unknown distances last), ties in
/// the order the prompt lists them.
fn priority(ids: &[String], distance: &HashMap<String, f64>) -> Vec<String> {
    let mut order: Vec<(usize, &String)> = ids.iter().enumerate().collect();
    order.sort_by(|(a, x), (b, y)| {
        let dx = distance.get(*x).copied().unwrap_or(f64::INFINITY);
        let dy = distance.get(*y).copied().unwrap_or(f64::INFINITY);
        dx.total_cmp(&dy).then(a.cmp(b))
    });
    order.into_iter().map(|(_, id)| id.clone()).collect()
}

const INTENTS: [&str; 4] = ["STOP", "SLOWER", "KEEP", "FASTER"];

fn plan_json(plan: &[(String, &str)]) -> Value {
    Value::Object(plan.iter().map(|(id, i)| (id.clone(), json!(i))).collect())
}

/// A joint plan over `order` (priority order): `first` for the first vehicle, `rest` for the
/// others.
fn split_plan(order: &[String], first: &str, rest: &str) -> Vec<(String, &'static str)> {
    order.iter().enumerate().map(|(i, id)| (id.clone(), intent_static(if i == 0 { first } else { rest }))).collect()
}

fn intent_static(i: &str) -> &'static str {
    INTENTS.into_iter().find(|x| *x == i).unwrap_or("KEEP")
}

// ---------------------------------------------------------------------------------------------
// Competent answers.

/// The answer to a request with instructions `system` and state `user`, as the JSON its role
/// asks for.
pub fn answer(role: PromptRole, system: &str, user: &str) -> Value {
    match role {
        PromptRole::Negotiator => negotiator(system, user),
        PromptRole::Candidates => candidates(system, user),
        PromptRole::Consensus => consensus(user),
        PromptRole::ShallowReflection => shallow(user),
        PromptRole::DeepReflection => deep(user),
        PromptRole::Other => other(system, user),
    }
}

fn negotiator(system: &str, user: &str) -> Value {
    let me = user
        .strip_prefix("You are ")
        .and_then(|r| r.split_once(". Vehicle ids:"))
        .map(|(me, _)| me.trim().to_string())
        .unwrap_or_default();
    let mut ids = ids_after(user, "Vehicle ids: ");
    if !me.is_empty() && !ids.contains(&me) {
        ids.push(me.clone());
    }
    let k = count_between(system, "propose ", " different strategies").unwrap_or(4).clamp(1, 4);
    let mut distance = HashMap::new();
    if let Some(line) = user.lines().find(|l| l.starts_with("Your state:")) {
        if let Some(d) = number_before(line, " m to the conflict point") {
            distance.insert(me.clone(), d);
        }
    }
    for line in section(user, "Other vehicles in the group:") {
        if let (Some(id), Some(d)) = (line_id(line), number_before(line, " m to the conflict point")) {
            distance.insert(id.to_string(), d);
        }
    }
    let order = priority(&ids, &distance);
    let first = order.first().cloned().unwrap_or_else(|| me.clone());
    let others: Vec<String> = order.iter().filter(|id| **id != me).cloned().collect();
    let next = others.first().cloned().unwrap_or_default();
    // (strategy, my intent, each other's intent, text), the preferred message first.
    let message = |strategy: &str, mine: &str, theirs: &dyn Fn(&str) -> &'static str, text: String| {
        let asks: Map<String, Value> = others.iter().map(|o| (o.clone(), json!(theirs(o)))).collect();
        json!({"strategy": strategy, "my_intent": mine, "others": asks, "text": text})
    };
    let list = others.join(", ");
    let messages: Vec<Value> = if me == first {
        vec![
            message(
                "aggressive",
                "FASTER",
                &|_| "STOP",
                format!("I am nearest the conflict point and go first; {list}, please stop."),
            ),
            message("compromise", "KEEP", &|_| "SLOWER", format!("I keep my speed; {list}, please slow down.")),
            message("alternative", "FASTER", &|_| "SLOWER", format!("I pass quickly; {list}, slowing down is enough.")),
            message(
                "safe",
                "STOP",
                &|o| if o == next { "FASTER" } else { "STOP" },
                format!("I can stop instead; {next} goes first."),
            ),
        ]
    } else {
        vec![
            message(
                "safe",
                "STOP",
                &|o| if o == first { "FASTER" } else { "STOP" },
                format!("{first} is nearest the conflict point: I stop and it goes first."),
            ),
            message(
                "alternative",
                "SLOWER",
                &|o| if o == first { "FASTER" } else { "SLOWER" },
                format!("I slow down while {first} passes."),
            ),
            message(
                "compromise",
                "SLOWER",
                &|o| if o == first { "KEEP" } else { "SLOWER" },
                format!("{first} keeps its speed and the rest of us slow down."),
            ),
            message("aggressive", "FASTER", &|_| "STOP", "I could go first if the others stop.".to_string()),
        ]
    };
    json!({"messages": messages.into_iter().take(k).collect::<Vec<_>>()})
}

fn candidates(system: &str, user: &str) -> Value {
    let ids = ids_after(user, "The vehicles: ");
    let k = count_between(system, "produce ", " distinct joint plans").unwrap_or(4).clamp(1, 64);
    let mut distance = HashMap::new();
    for line in section(user, "Situation:") {
        if let (Some(id), Some(d)) = (line_id(line), number_before(line, " m to the conflict point")) {
            distance.insert(id.to_string(), d);
        }
    }
    let order = priority(&ids, &distance);
    let mut plans: Vec<(Vec<(String, &'static str)>, String)> = Vec::new();
    let first = order.first().cloned().unwrap_or_default();
    let push =
        |plans: &mut Vec<(Vec<(String, &'static str)>, String)>, plan: Vec<(String, &'static str)>, reason: String| {
            let mut sorted = plan;
            sorted.sort();
            if !sorted.is_empty() && !plans.iter().any(|(p, _)| *p == sorted) {
                plans.push((sorted, reason));
            }
        };
    push(
        &mut plans,
        split_plan(&order, "FASTER", "STOP"),
        format!("{first} is nearest the conflict point and goes first."),
    );
    push(&mut plans, split_plan(&order, "FASTER", "SLOWER"), format!("{first} goes first; the others only slow down."));
    push(&mut plans, split_plan(&order, "KEEP", "SLOWER"), format!("{first} keeps its speed; the others slow down."));
    if order.len() > 1 {
        let mut swapped = order.clone();
        swapped.swap(0, 1);
        let reason = format!("{} goes first instead.", swapped[0]);
        push(&mut plans, split_plan(&swapped, "FASTER", "STOP"), reason);
    }
    push(&mut plans, split_plan(&order, "SLOWER", "SLOWER"), "everyone slows down.".to_string());
    push(&mut plans, split_plan(&order, "FASTER", "KEEP"), format!("{first} speeds up, the others keep their speed."));
    push(&mut plans, split_plan(&order, "KEEP", "KEEP"), "everyone keeps their speed.".to_string());
    // More, if K asks for them: every other combination in turn.
    let combinations = 4u64.checked_pow(order.len() as u32).unwrap_or(u64::MAX);
    let mut c = 0u64;
    while plans.len() < k && c < combinations {
        let mut x = c;
        let plan: Vec<(String, &'static str)> = order
            .iter()
            .map(|id| {
                let i = INTENTS[(x % 4) as usize];
                x /= 4;
                (id.clone(), i)
            })
            .collect();
        push(&mut plans, plan, "another combination.".to_string());
        c += 1;
    }
    let list: Vec<Value> =
        plans.into_iter().take(k).map(|(plan, reason)| json!({"plan": plan_json(&plan), "reason": reason})).collect();
    json!({"candidates": list})
}

/// The plan of a `id INTENT, id INTENT` text.
fn read_plan(text: &str) -> Vec<(String, String)> {
    text.split(',')
        .filter_map(|part| part.trim().rsplit_once(' ').map(|(id, i)| (id.trim().to_string(), i.trim().to_string())))
        .collect()
}

fn consensus(user: &str) -> Value {
    let ids = ids_after(user, "The vehicles: ");
    let plan = user.lines().find_map(|l| l.strip_prefix("Joint plan to judge: ")).map(read_plan).unwrap_or_default();
    // Each vehicle's own intents this round, in the order it proposed them.
    let mut proposed: HashMap<String, Vec<String>> = HashMap::new();
    for line in section(user, "The vehicles said:") {
        let Some(rest) = line.trim_start().strip_prefix("- ") else { continue };
        let Some((vehicle, rest)) = rest.split_once(" [") else { continue };
        let Some((_, rest)) = rest.split_once("]: ") else { continue };
        let intent = rest.split([',', ':']).next().unwrap_or_default().trim().to_string();
        proposed.entry(vehicle.trim().to_string()).or_default().push(intent);
    }
    let scores: Vec<f64> = ids
        .iter()
        .map(|id| {
            let planned = plan.iter().find(|(v, _)| v == id).map(|(_, i)| i.as_str());
            match (proposed.get(id), planned) {
                (Some(list), Some(p)) => match list.iter().position(|i| i == p) {
                    Some(0) => 1.0,
                    Some(i) => (1.0 - 0.25 * i as f64).max(0.25),
                    None => 0.1,
                },
                _ => 0.5,
            }
        })
        .collect();
    let score = if scores.is_empty() { 50.0 } else { 100.0 * scores.iter().sum::<f64>() / scores.len() as f64 };
    let happy = scores.iter().filter(|s| **s >= 1.0).count();
    json!({
        "analysis": format!("{happy} of {} vehicles get what they proposed first.", scores.len()),
        "score": score.round().clamp(0.0, 100.0) as i64
    })
}

/// Feedback as ESRM's rules give it, at the default thresholds (a pair below the pair safety
/// threshold may conflict; below the efficiency threshold some vehicles can go faster), and
/// nothing to say when neither holds (an empty list ends CoLMDriver's single-intent
/// negotiation).
fn shallow(user: &str) -> Value {
    let p = colmin_negotiate::NegotiationParams::default();
    let mut feedback = Vec::new();
    for line in user.lines() {
        let Some(rest) = line.trim_start().strip_prefix("- ") else { continue };
        let Some((pair, value)) = rest.rsplit_once(": ") else { continue };
        let (Some((a, b)), Ok(safety)) = (pair.split_once(" and "), value.trim().parse::<f64>()) else { continue };
        if safety < p.esrm_pair_threshold {
            feedback.push(format!("vehicles {a} and {b} may conflict: one should yield, the other pass faster"));
        }
    }
    let efficiency = user
        .lines()
        .find(|l| l.starts_with("Scores: "))
        .and_then(|l| l.split_once("efficiency "))
        .and_then(|(_, rest)| rest.split(',').next())
        .and_then(|v| v.trim().parse::<f64>().ok());
    if efficiency.is_some_and(|e| e < p.esrm_efficiency_threshold) {
        feedback.push("some vehicles can go faster".to_string());
    }
    json!({"feedback": feedback})
}

fn deep(user: &str) -> Value {
    let ids = ids_after(user, "The vehicles: ");
    let first = ids.first().cloned().unwrap_or_else(|| "the first vehicle".into());
    let rest = if ids.len() > 1 { ids[1..].join(", ") } else { "the others".into() };
    json!({
        "mistake": format!("the vehicles kept asking for the same right of way; {rest} did not yield to {first}"),
        "new_rule": format!("{rest} must yield to {first} until {first} has passed the conflict point."),
        "trend_analysis": "the scores stayed below the threshold"
    })
}

/// What `colmin doctor`'s probes say before the JSON they ask for.
const PROBE_MARKER: &str = "Reply with exactly this JSON object and nothing else:";

/// `colmin doctor`'s probe asks for an exact JSON object: that; anything else gets `{"ok": true}`.
fn other(system: &str, user: &str) -> Value {
    [user, system]
        .iter()
        .find_map(|t| t.split_once(PROBE_MARKER).and_then(|(_, rest)| serde_json::from_str(rest.trim()).ok()))
        .unwrap_or_else(|| json!({"ok": true}))
}

/// The competent answer spoilt as [`Fault::WrongIds`]: unknown vehicles, illegal intents,
/// out-of-range values, in a form the negotiation can still repair.
fn wrong_ids(role: PromptRole, answer: &Value) -> Value {
    let mut v = answer.clone();
    let ghost = "ghost9";
    match role {
        PromptRole::Negotiator => {
            if let Some(list) = v.get_mut("messages").and_then(Value::as_array_mut) {
                let n = list.len();
                for (i, m) in list.iter_mut().enumerate() {
                    if let Some(others) = m.get_mut("others").and_then(Value::as_object_mut) {
                        if i == 0 {
                            if let Some((_, x)) = others.iter_mut().next() {
                                *x = json!("FLY");
                            }
                        }
                        others.insert(ghost.into(), json!("STOP"));
                    }
                    if n > 1 && i == n - 1 {
                        m["my_intent"] = json!("REVERSE");
                    }
                }
            }
        }
        PromptRole::Candidates => {
            if let Some(list) = v.get_mut("candidates").and_then(Value::as_array_mut) {
                for (i, c) in list.iter_mut().enumerate() {
                    if let Some(plan) = c.get_mut("plan").and_then(Value::as_object_mut) {
                        if i == 0 {
                            if let Some((_, x)) = plan.iter_mut().next() {
                                *x = json!("TELEPORT");
                            }
                        }
                        plan.insert(ghost.into(), json!("FASTER"));
                    }
                }
            }
        }
        PromptRole::Consensus => {
            v["score"] = json!("140");
        }
        PromptRole::ShallowReflection => {
            v = json!({"feedback": [format!("vehicles {ghost} and cav0 may conflict: one should yield"), 7]});
        }
        PromptRole::DeepReflection => {
            let rule = v.get("new_rule").and_then(Value::as_str).unwrap_or_default().to_string();
            v["new_rule"] = json!(format!("{ghost} must yield to everyone. {rule} {}", "Repeat it. ".repeat(40)));
        }
        PromptRole::Other => {
            v = json!({"ok": "maybe", ghost: true});
        }
    }
    v
}

// ---------------------------------------------------------------------------------------------
// The server.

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

/// The handler behind `colmin fake-server` (public for the tests: [`Chaos::reply`]).
pub struct Chaos {
    model: String,
    seed: u64,
    fail_rate: f64,
    kinds: Vec<Fault>,
    /// Draw by the count of bodies seen, whatever the retry header says.
    ignore_retry_header: bool,
    state: Mutex<State>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Bigger than the extractor's limit.
const OVERSIZED_BYTES: usize = colmin_llm::MAX_MODEL_OUTPUT_BYTES + 4096;
/// Bigger than the client's limit.
const HUGE_BYTES: usize = colmin_llm::MAX_RESPONSE_BYTES as usize + 64 * 1024;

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

    fn chat(&self, request: &FakeRequest) -> FakeReply {
        let body = &request.body;
        if !body.is_object() {
            return FakeReply::status(400, "the request body is not a JSON object");
        }
        let model = body.get("model").and_then(Value::as_str).unwrap_or_default();
        if model != self.model {
            lock(&self.state).counts.wrong_model += 1;
            return FakeReply::Json {
                status: 404,
                body: json!({"error": {
                    "message": format!("The model `{model}` does not exist."),
                    "type": "invalid_request_error",
                    "param": "model",
                    "code": "model_not_found"
                }}),
                headers: Vec::new(),
                delay: Duration::ZERO,
            };
        }
        let system = message(body, "system");
        let user = message(body, "user");
        let schema_name = body.pointer("/response_format/json_schema/name").and_then(Value::as_str);
        let role = PromptRole::of(&system, &user, schema_name);
        let hash = fnv1a(request.raw_body.as_bytes());
        let header = request.header(colmin_llm::RETRY_HEADER).and_then(|v| v.trim().parse::<u32>().ok());
        let fault = {
            let mut state = lock(&self.state);
            state.counts.chat_calls += 1;
            let seen = {
                let n = state.seen.entry(hash).or_insert(0);
                let before = *n;
                *n += 1;
                before
            };
            if header.is_some_and(|retry| seen > retry) {
                state.counts.duplicates += 1;
            }
            let attempt = if self.ignore_retry_header { seen } else { header.unwrap_or(seen) };
            let fault = draw(self.seed, hash, attempt, self.fail_rate, &self.kinds);
            if let Some(f) = fault {
                *state.counts.faults.entry(f.name()).or_default() += 1;
                *state.counts.by_role.entry(role.name()).or_default().entry(f.name()).or_default() += 1;
                *state.counts.by_effect.entry(f.effect().name()).or_default() += 1;
                let line = json!({
                    "kind": f.name(),
                    "effect": f.effect().name(),
                    "role": role.name(),
                    "retry": header,
                    "seen": seen,
                    "body": format!("{hash:016x}"),
                });
                if let Some(log) = state.log.as_mut() {
                    let _ = writeln!(log, "{line}").and_then(|_| log.flush());
                }
            }
            fault
        };
        let good = answer(role, &system, &user);
        let text = good.to_string();
        let completion = |content: &str, finish: &str| {
            let prompt_tokens = colmin_llm::estimate_tokens(&system) + colmin_llm::estimate_tokens(&user);
            // (The estimate of a huge answer would take long enough in a debug build to race with
            // the client's timeout: a quarter of its bytes is as good a count.)
            let completion_tokens = if content.len() <= colmin_llm::MAX_MODEL_OUTPUT_BYTES {
                colmin_llm::estimate_tokens(content).max(1)
            } else {
                content.len() as u64 / 4
            };
            json!({
                "id": format!("chatcmpl-{hash:016x}"),
                "object": "chat.completion",
                "created": 0,
                "model": self.model,
                "choices": [{"index": 0, "message": {"role": "assistant", "content": content}, "finish_reason": finish}],
                "usage": {
                    "prompt_tokens": prompt_tokens,
                    "completion_tokens": completion_tokens,
                    "total_tokens": prompt_tokens + completion_tokens
                }
            })
        };
        let Some(fault) = fault else { return FakeReply::json(completion(&text, "stop")) };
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
                let whole = completion(&text, "stop").to_string();
                let sent = whole.len() / 2;
                FakeReply::Truncated { body: whole, sent }
            }
            Fault::Hang => FakeReply::Stall,
            Fault::Prose => FakeReply::json(completion(
                "I have looked at the situation carefully. The vehicles should be careful at the junction: \
                 the one nearest the conflict point may go first while the others wait for it.",
                "stop",
            )),
            Fault::FencedJson => {
                let pretty = serde_json::to_string_pretty(&good).unwrap_or_else(|_| text.clone());
                FakeReply::json(completion(
                    &format!(
                        "Sure! Here is my answer:\n\n```json\n{pretty}\n```\n\nLet me know if you need anything else."
                    ),
                    "stop",
                ))
            }
            Fault::TruncatedJson => {
                let mut cut = text.len() / 2;
                while !text.is_char_boundary(cut) {
                    cut -= 1;
                }
                FakeReply::json(completion(&text[..cut], "length"))
            }
            Fault::EmptyAnswer => FakeReply::json(completion("", "stop")),
            Fault::WrongIds => FakeReply::json(completion(&wrong_ids(role, &good).to_string(), "stop")),
            Fault::OversizedAnswer => {
                let mut long = format!("{text}\n\nLet me explain my reasoning in detail.\n");
                let filler = "The vehicles must consider every possible interaction at the junction. ";
                while long.len() <= OVERSIZED_BYTES {
                    long.push_str(filler);
                }
                FakeReply::json(completion(&long, "length"))
            }
            Fault::HugeBody => {
                let content = "x".repeat(HUGE_BYTES);
                FakeReply::json(completion(&content, "length"))
            }
            Fault::NotOpenai => FakeReply::json(json!({
                "status": "ok",
                "output": text,
                "note": "this body is not an OpenAI chat completion"
            })),
        }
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
    fn finish_log(&self, summary: &Value) {
        let mut state = lock(&self.state);
        if let Some(log) = state.log.as_mut() {
            let _ = writeln!(log, "{}", json!({"summary": summary})).and_then(|_| log.flush());
        }
    }
}

/// The summary in one line for people.
fn summary_text(s: &Value) -> String {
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

static STOP: AtomicBool = AtomicBool::new(false);

#[cfg(unix)]
extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::SeqCst);
}

/// Runs `colmin fake-server` until SIGINT/SIGTERM or, unless `--ignore-stdin`, until stdin
/// closes; then prints the summary on stderr (and into the log).
pub fn run(args: FakeServerArgs) -> Result<()> {
    if !(args.fail_rate.is_finite() && (0.0..=1.0).contains(&args.fail_rate)) {
        bail!("--fail-rate {}: must be between 0 and 1", args.fail_rate);
    }
    if args.model.trim().is_empty() {
        bail!("--model must not be empty");
    }
    let mut kinds = Vec::new();
    for name in &args.faults {
        let Some(f) = Fault::parse(name) else {
            let all: Vec<&str> = Fault::ALL.iter().map(|f| f.name()).collect();
            bail!("--faults {name}: unknown kind (the kinds: {})", all.join(", "));
        };
        if !kinds.contains(&f) {
            kinds.push(f);
        }
    }
    let log = match &args.log {
        Some(path) => Some(
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(path)
                .with_context(|| format!("cannot open the log {}", path.display()))?,
        ),
        None => None,
    };
    #[cfg(unix)]
    // SAFETY: installing signal dispositions before the server's threads start; the handler
    // only stores to an atomic, which is async-signal-safe.
    unsafe {
        // A client that hangs up mid-answer must not kill the server.
        libc::signal(libc::SIGPIPE, libc::SIG_IGN);
        libc::signal(libc::SIGINT, on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t);
    }
    let mut chaos = Chaos::new(&args.model, args.seed, args.fail_rate, kinds, log);
    chaos.ignore_retry_header = args.ignore_retry_header;
    let chaos = Arc::new(chaos);
    let handler = Arc::clone(&chaos);
    let options = FakeServerOptions { port: args.port, record_requests: false };
    let mut server = FakeServer::try_start_with(options, move |r| handler.reply(r))
        .with_context(|| format!("cannot listen on 127.0.0.1:{}", args.port))?;
    {
        let mut out = std::io::stdout().lock();
        writeln!(out, "{}", server.url()).and_then(|_| out.flush()).context("writing the URL on stdout")?;
    }
    eprintln!(
        "fake-server: serving `{}` at {}, fail rate {}, seed {}{}",
        args.model,
        server.url(),
        args.fail_rate,
        args.seed,
        if args.ignore_stdin { "; stop with SIGTERM" } else { "; stops when stdin closes" }
    );
    let (tx, rx) = std::sync::mpsc::channel::<()>();
    if !args.ignore_stdin {
        let tx = tx.clone();
        std::thread::Builder::new()
            .name("fake-server-stdin".into())
            .spawn(move || {
                let mut sink = [0u8; 256];
                let mut stdin = std::io::stdin().lock();
                while matches!(stdin.read(&mut sink), Ok(n) if n > 0) {}
                let _ = tx.send(());
            })
            .context("starting the stdin thread")?;
    }
    while !STOP.load(Ordering::SeqCst) {
        match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(()) => break,
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
        }
    }
    drop(tx);
    server.stop();
    let summary = chaos.summary();
    chaos.finish_log(&summary);
    eprintln!("{}", summary_text(&summary));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use colmin_negotiate::parse;
    use colmin_negotiate::prompts::{render, split, template};

    fn ids(n: usize) -> Vec<String> {
        (1..=n).map(|i| format!("cav{i}")).collect()
    }

    /// A rendered prompt of `role` (the instructions and the state).
    fn prompt(role: colmin_llm::Role, vars: &[(&str, String)]) -> (String, String) {
        let text = render(template(role), vars);
        let (system, user) = split(&text);
        (
            format!("You negotiate for connected autonomous vehicles. Answer with JSON only.\n\n{system}"),
            user.to_string(),
        )
    }

    fn role_of(r: colmin_llm::Role) -> PromptRole {
        PromptRole::of(&prompt(r, &[]).0, "", None)
    }

    #[test]
    fn roles_are_read_from_the_instructions_or_the_schema() {
        use colmin_llm::Role;
        assert_eq!(role_of(Role::Negotiator), PromptRole::Negotiator);
        assert_eq!(role_of(Role::Candidates), PromptRole::Candidates);
        assert_eq!(role_of(Role::Consensus), PromptRole::Consensus);
        assert_eq!(role_of(Role::ShallowReflection), PromptRole::ShallowReflection);
        assert_eq!(role_of(Role::DeepReflection), PromptRole::DeepReflection);
        assert_eq!(PromptRole::of("hello", "", Some("consensus")), PromptRole::Consensus);
        assert_eq!(PromptRole::of("hello", "", None), PromptRole::Other);
        assert_eq!(PromptRole::of("", &format!("{PROBE_MARKER} {{}}"), Some("consensus")), PromptRole::Other);
    }

    #[test]
    fn answers_parse_without_repairs_for_any_group() {
        use colmin_llm::Role;
        for n in [2usize, 3, 5, 8] {
            let ids = ids(n);
            let list = ids.join(", ");
            for k in [1usize, 2, 4] {
                for me in &ids {
                    let others: String = ids
                        .iter()
                        .filter(|o| *o != me)
                        .enumerate()
                        .map(|(i, o)| {
                            format!(
                                "- {o}: 10.0 m away (front), heading Opposite, 5.0 m/s, intent KEEP, go straight, {}.5 m to the conflict point",
                                20 - i
                            )
                        })
                        .collect::<Vec<_>>()
                        .join("\n");
                    let (system, user) = prompt(
                        Role::Negotiator,
                        &[
                            ("vehicle", me.clone()),
                            ("ids", list.clone()),
                            ("k", k.to_string()),
                            ("speed", "5.0".into()),
                            ("intent", "KEEP".into()),
                            ("direction", "turn left, 17.0 m to the conflict point".into()),
                            ("others", others),
                        ],
                    );
                    let a = answer(PromptRole::Negotiator, &system, &user).to_string();
                    let p = parse::proposals(&a, me, &ids, k).unwrap();
                    assert!(p.repairs.is_empty(), "{:?}", p.repairs);
                    assert_eq!(p.value.len(), k.min(4));
                    for proposal in &p.value {
                        assert_eq!(proposal.others.len(), n - 1, "{a}");
                    }
                }
                let situation: String = ids
                    .iter()
                    .enumerate()
                    .map(|(i, id)| format!("- {id}: 5.0 m/s, KEEP, go straight, {}.0 m to the conflict point", 30 - i))
                    .collect::<Vec<_>>()
                    .join("\n");
                let (system, user) =
                    prompt(Role::Candidates, &[("ids", list.clone()), ("k", k.to_string()), ("situation", situation)]);
                let a = answer(PromptRole::Candidates, &system, &user).to_string();
                let c = parse::candidates(&a, &ids, k).unwrap();
                assert!(c.repairs.is_empty(), "{:?}", c.repairs);
                assert_eq!(c.value.len(), k);
                // The nearest vehicle (the last listed) goes first in the first plan.
                assert_eq!(c.value[0].0.get(&ids[n - 1]).map(|i| i.as_str()), Some("FASTER"));
            }
            let said =
                ids.iter().map(|id| format!("- {id} [safe]: STOP, asks cav1 FASTER: \"ok\"")).collect::<Vec<_>>();
            let plan = ids.iter().map(|id| format!("{id} STOP")).collect::<Vec<_>>().join(", ");
            let (_, user) = prompt(
                Role::Consensus,
                &[
                    ("ids", list.clone()),
                    ("round_messages", said.join("\n")),
                    ("plan", plan),
                    ("safety", "1.00".into()),
                    ("efficiency", "0.50".into()),
                ],
            );
            let a = answer(PromptRole::Consensus, "", &user).to_string();
            let c = parse::consensus(&a).unwrap();
            assert!(c.repairs.is_empty());
            assert_eq!(c.value.0, 1.0, "every vehicle gets its first choice: {a}");
            let (_, user) = prompt(
                Role::ShallowReflection,
                &[("ids", list.clone()), ("pairwise", format!("- {} and {}: 0.42", ids[0], ids[1]))],
            );
            let f = parse::feedback(&answer(PromptRole::ShallowReflection, "", &user).to_string()).unwrap();
            assert_eq!(
                f.value,
                vec![format!(
                    "vehicles {} and {} may conflict: one should yield, the other pass faster",
                    ids[0], ids[1]
                )]
            );
            for (efficiency, pair, expected) in [("0.30", "0.90", 1), ("0.90", "0.90", 0)] {
                let (_, user) = prompt(
                    Role::ShallowReflection,
                    &[
                        ("ids", list.clone()),
                        ("efficiency", efficiency.into()),
                        ("pairwise", format!("- {} and {}: {pair}", ids[0], ids[1])),
                    ],
                );
                let f = parse::feedback(&answer(PromptRole::ShallowReflection, "", &user).to_string()).unwrap();
                assert_eq!(f.value.len(), expected, "{:?}", f.value);
            }
            let (_, user) = prompt(Role::DeepReflection, &[("ids", list.clone()), ("rounds", "2".into())]);
            let g = parse::guidance(&answer(PromptRole::DeepReflection, "", &user).to_string(), 300).unwrap();
            assert!(g.repairs.is_empty());
            assert!(g.value.new_rule.contains(&format!("must yield to {}", ids[0])), "{}", g.value.new_rule);
        }
    }

    #[test]
    fn spoilt_answers_are_repaired_not_fallen_back_from() {
        use colmin_llm::Role;
        let ids = ids(2);
        for k in [1usize, 4] {
            let (system, user) = prompt(
                Role::Negotiator,
                &[("vehicle", "cav2".into()), ("ids", "cav1, cav2".into()), ("k", k.to_string())],
            );
            let a = wrong_ids(PromptRole::Negotiator, &answer(PromptRole::Negotiator, &system, &user)).to_string();
            let p = parse::proposals(&a, "cav2", &ids, k).unwrap();
            assert!(p.repairs.iter().any(|r| r.contains("unknown vehicle `ghost9`")), "{:?}", p.repairs);
            let (system, user) = prompt(Role::Candidates, &[("ids", "cav1, cav2".into()), ("k", k.to_string())]);
            let a = wrong_ids(PromptRole::Candidates, &answer(PromptRole::Candidates, &system, &user)).to_string();
            let c = parse::candidates(&a, &ids, k).unwrap();
            assert!(c.repairs.iter().any(|r| r.contains("illegal intent")), "{:?}", c.repairs);
        }
        let c = parse::consensus(&wrong_ids(PromptRole::Consensus, &json!({"analysis": "a", "score": 50})).to_string())
            .unwrap();
        assert_eq!(c.repairs.len(), 2);
        let g = parse::guidance(
            &wrong_ids(PromptRole::DeepReflection, &json!({"mistake": "m", "new_rule": "r", "trend_analysis": "t"}))
                .to_string(),
            300,
        )
        .unwrap();
        assert!(g.repairs.iter().any(|r| r.contains("rule cut")));
    }

    #[test]
    fn the_draw_is_a_function_of_seed_body_and_attempt_at_the_rate_asked() {
        let kinds = Fault::ALL.to_vec();
        let n = 20_000u64;
        let faults: Vec<Option<Fault>> = (0..n).map(|b| draw(1, mix(b), 0, 0.3, &kinds)).collect();
        let rate = faults.iter().filter(|f| f.is_some()).count() as f64 / n as f64;
        assert!((rate - 0.3).abs() < 0.02, "{rate}");
        for kind in Fault::ALL {
            assert!(faults.contains(&Some(kind)), "{kind:?} never drawn");
        }
        assert_eq!(faults, (0..n).map(|b| draw(1, mix(b), 0, 0.3, &kinds)).collect::<Vec<_>>());
        // A retry is a fresh draw; another seed another run.
        let retried: Vec<Option<Fault>> = (0..n).map(|b| draw(1, mix(b), 1, 0.3, &kinds)).collect();
        assert_ne!(faults, retried);
        assert!((0..n).all(|b| draw(1, mix(b), 0, 0.0, &kinds).is_none()));
        assert!((0..n).all(|b| draw(1, mix(b), 0, 1.0, &kinds).is_some()));
        assert_eq!(draw(1, 5, 0, 1.0, &[Fault::Hang]), Some(Fault::Hang));
        for f in Fault::ALL {
            assert_eq!(Fault::parse(f.name()), Some(f));
        }
    }

    #[test]
    fn prompt_readers_tolerate_odd_text() {
        assert_eq!(ids_after("The vehicles: a, b. Rounds so far: 2.", "The vehicles: "), ["a", "b"]);
        assert_eq!(ids_after("The vehicles: x.\n", "The vehicles: "), ["x"]);
        assert!(ids_after("nothing", "The vehicles: ").is_empty());
        assert_eq!(number_before("go straight, 12.5 m to the conflict point", " m to the conflict point"), Some(12.5));
        assert_eq!(number_before("nan m to the conflict point", " m to the conflict point"), None);
        let plan = read_plan("cav1 FASTER, cav2 STOP");
        assert_eq!(plan, vec![("cav1".to_string(), "FASTER".to_string()), ("cav2".to_string(), "STOP".to_string())]);
        // Empty prompts still get answers of the role's shape.
        for role in [PromptRole::Negotiator, PromptRole::Candidates, PromptRole::Consensus, PromptRole::DeepReflection]
        {
            assert!(answer(role, "", "").is_object());
        }
        assert_eq!(
            other("", "Reply with exactly this JSON object and nothing else: {\"ok\": true}"),
            json!({"ok": true})
        );
    }
}
