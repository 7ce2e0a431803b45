//! Reference negotiators: built-in models that are fixed points for any language model, so a
//! user can place a real model between a model that answers at random and the competent
//! embedded one ([`crate::embedded`]). Each is a [`ChatModel`] that answers from the prompt
//! alone: it reads the request's system and user messages back with [`prompts::decode`] and
//! never looks at a request's typed context. Every answer is valid against its role's JSON
//! schema ([`crate::schemas::schema`]). They are selected like any model, as
//! `builtin:random`, `builtin:aggressive` and `builtin:timid` (`colmin_models`), per role or
//! for every role (`--llm builtin:random`).
//!
//! Each behaviour, role by role (K is the prompt's number of strategies or plans; a plan gives
//! every vehicle of the group an intent):
//!
//! | role | `random` | `aggressive` (always first) | `timid` (always yields) |
//! |---|---|---|---|
//! | negotiator | min(K, 4) messages with distinct strategies in a random order; every intent (its own and each other vehicle's) uniform over STOP, SLOWER, KEEP, FASTER | min(K, 4) messages, one per strategy in the prompt's order, each: me FASTER, every other vehicle STOP | the same, each: me STOP, every other vehicle FASTER |
//! | candidates | K distinct plans, every intent uniform (all the plans there are when fewer) | the first K distinct of: all FASTER; then for KEEP, SLOWER, STOP in turn: each vehicle alone at it (the others FASTER), then all at it | the mirror image: all STOP; then for SLOWER, KEEP, FASTER in turn: each vehicle alone at it (the others STOP), then all at it |
//! | consensus | a uniform integer score, 0 to 100 | 100 x the share of vehicles the plan lets go (KEEP or FASTER) | 100 x the share of vehicles the plan holds back (SLOWER or STOP) |
//! | shallow reflection | 0 to 3 lines, each naming a uniform vehicle and a uniform intent (`cav2 should STOP`) | one line that names no vehicle and asks no one to yield | one line asking every vehicle, by name, to slow down or stop |
//! | deep reflection | uniform over "X must yield to Y" for every ordered pair of vehicles and "keep the current priorities" | a rule that asks no one to give way | a rule that every vehicle gives way |
//!
//! `random` is deterministic: its draws come from [`colmin_sim::rng::Rng`] seeded by an FNV-1a
//! hash ([`crate::hash`]) of the request's sampling seed (0 when unset) and its two messages, so
//! the same prompt and seed give the same answer, and another seed another answer. Token counts
//! are estimated, as the embedded model's are.

use crate::context::RoleContext;
use crate::hash::fnv1a_from;
use crate::prompts::{self, PromptView};
use crate::protocol::{NamedPlan, Strategy};
use crate::schemas::TEXT_CHARS;
use colmin_drive::SpeedIntent;
use colmin_llm::{
    estimate_prompt_tokens, estimate_tokens, ChatError, ChatModel, ChatRequest, ChatResponse, Speaker, Usage,
    UsageSource,
};
use colmin_sim::rng::Rng;
use serde_json::{json, Value};

/// How a reference model answers (see the [module docs](self)).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Behaviour {
    /// Valid, uniformly random answers, seeded.
    Random,
    /// Always first: it goes, the others stop.
    Aggressive,
    /// Always yields: it stops, the others go.
    Timid,
}

impl Behaviour {
    /// Every behaviour.
    pub const ALL: [Behaviour; 3] = [Behaviour::Random, Behaviour::Aggressive, Behaviour::Timid];

    /// Its name: `random`, `aggressive` or `timid` (the model is `builtin:NAME`).
    pub fn as_str(self) -> &'static str {
        match self {
            Behaviour::Random => "random",
            Behaviour::Aggressive => "aggressive",
            Behaviour::Timid => "timid",
        }
    }

    /// The behaviour of that name.
    pub fn parse(name: &str) -> Option<Behaviour> {
        Behaviour::ALL.into_iter().find(|b| b.as_str() == name)
    }
}

/// The intents, in order of how much they let a vehicle go.
const INTENTS: [SpeedIntent; 4] = [SpeedIntent::Stop, SpeedIntent::Slower, SpeedIntent::Keep, SpeedIntent::Faster];

/// A reference model: one [`Behaviour`] for every role.
#[derive(Debug, Clone)]
pub struct ReferenceModel {
    behaviour: Behaviour,
    name: String,
}

impl ReferenceModel {
    /// The model with this behaviour, named `builtin:NAME`.
    pub fn new(behaviour: Behaviour) -> Self {
        ReferenceModel { behaviour, name: format!("builtin:{}", behaviour.as_str()) }
    }

    /// Its behaviour.
    pub fn behaviour(&self) -> Behaviour {
        self.behaviour
    }

    /// The answer to a decoded prompt, as the JSON its role asks for; `seed` seeds `random`.
    pub fn answer(&self, view: &PromptView, seed: u64) -> Value {
        let b = self.behaviour;
        let mut rng = Rng::new(seed);
        let ids = &view.ids;
        match &view.context {
            RoleContext::Negotiator { me, others, k, .. } => {
                let others: Vec<&str> = others.iter().map(|o| o.id.as_str()).filter(|o| *o != me.id).collect();
                negotiator(b, &others, *k, &mut rng)
            }
            RoleContext::Candidates { members, k, .. } => {
                let ids: Vec<&str> = members.iter().map(|m| m.id.as_str()).collect();
                candidates(b, &ids, *k, &mut rng)
            }
            RoleContext::Consensus { plans, .. } => {
                let scores: Vec<Value> = plans.iter().map(|p| consensus(b, &p.plan, &mut rng)).collect();
                json!({ "scores": scores })
            }
            RoleContext::ShallowReflection { .. } => shallow(b, ids, &mut rng),
            RoleContext::DeepReflection { max_chars, .. } => deep(b, ids, *max_chars, &mut rng),
        }
    }
}

/// The seed of a request's draws: its sampling seed and its messages, hashed.
pub fn request_seed(request: &ChatRequest) -> u64 {
    let start = request.sampling.seed.unwrap_or(0) ^ 0x5EED_F00D_2EF0_5EED;
    request
        .messages
        .iter()
        .fold(start, |h, m| fnv1a_from(fnv1a_from(h, m.role.as_str().as_bytes()), m.content.as_bytes()))
}

impl ChatModel for ReferenceModel {
    fn name(&self) -> &str {
        &self.name
    }

    /// Rules on the calling thread, microseconds a call: a batch runs in order.
    fn concurrent(&self) -> bool {
        false
    }

    fn chat(&self, request: &ChatRequest) -> Result<ChatResponse, ChatError> {
        let text_of = |who: Speaker| request.messages.iter().find(|m| m.role == who).map_or("", |m| m.content.as_str());
        let view = prompts::decode(text_of(Speaker::System), request.last_user_text().unwrap_or(""))
            .map_err(|e| ChatError::Refused(format!("{}: cannot read the prompt: {e}", self.name)))?;
        if view.role() != request.role {
            return Err(ChatError::Refused(format!(
                "{}: a {} request with a {} prompt",
                self.name,
                request.role,
                view.role()
            )));
        }
        let text = self.answer(&view, request_seed(request)).to_string();
        let usage = Usage {
            prompt_tokens: estimate_prompt_tokens(&request.messages),
            completion_tokens: estimate_tokens(&text),
        };
        Ok(ChatResponse { text, usage, usage_source: UsageSource::Estimated, model: self.name.clone() })
    }
}

/// `s` cut to the schemas' free-text bound.
fn short(s: String) -> String {
    if s.chars().count() <= TEXT_CHARS {
        s
    } else {
        s.chars().take(TEXT_CHARS).collect()
    }
}

fn pick<T: Copy>(rng: &mut Rng, items: &[T]) -> T {
    items[rng.below(items.len())]
}

fn plan_json<'a>(plan: impl IntoIterator<Item = (&'a str, SpeedIntent)>) -> Value {
    Value::Object(plan.into_iter().map(|(id, i)| (id.to_string(), json!(i.as_str()))).collect())
}

fn negotiator(b: Behaviour, others: &[&str], k: usize, rng: &mut Rng) -> Value {
    let n = k.clamp(1, Strategy::ALL.len());
    let mut strategies = Strategy::ALL.to_vec();
    if b == Behaviour::Random {
        // Fisher-Yates.
        for i in (1..strategies.len()).rev() {
            strategies.swap(i, rng.below(i + 1));
        }
    }
    let names = others.join(", ");
    let messages: Vec<Value> = strategies[..n]
        .iter()
        .map(|s| {
            let (mine, theirs, text) = match b {
                Behaviour::Aggressive => {
                    (SpeedIntent::Faster, vec![SpeedIntent::Stop; others.len()], format!("I go first; {names}, stop."))
                }
                Behaviour::Timid => {
                    (SpeedIntent::Stop, vec![SpeedIntent::Faster; others.len()], format!("I stop; {names}, go first."))
                }
                Behaviour::Random => {
                    let mine = pick(rng, &INTENTS);
                    let theirs: Vec<SpeedIntent> = others.iter().map(|_| pick(rng, &INTENTS)).collect();
                    (mine, theirs, format!("I {}.", mine.as_str()))
                }
            };
            json!({
                "strategy": s.as_str(),
                "my_intent": mine.as_str(),
                "others": plan_json(others.iter().copied().zip(theirs)),
                "text": short(text),
            })
        })
        .collect();
    json!({ "messages": messages })
}

/// The plans `aggressive` (`base` FASTER, lowering through KEEP, SLOWER, STOP) or `timid`
/// (`base` STOP, raising through SLOWER, KEEP, FASTER) lists, in order, the first `k` distinct.
fn ordered_plans(ids: &[&str], base: SpeedIntent, then: [SpeedIntent; 3], k: usize) -> Vec<Vec<SpeedIntent>> {
    let mut out: Vec<Vec<SpeedIntent>> = Vec::new();
    let mut push = |p: Vec<SpeedIntent>| {
        if out.len() < k && !out.contains(&p) {
            out.push(p);
        }
    };
    push(vec![base; ids.len()]);
    for step in then {
        for v in 0..ids.len() {
            let mut p = vec![base; ids.len()];
            p[v] = step;
            push(p);
        }
        push(vec![step; ids.len()]);
    }
    out
}

/// Up to `k` distinct uniformly random plans over `ids` (every plan there is when there are
/// fewer than `k`).
fn random_plans(ids: &[&str], k: usize, rng: &mut Rng) -> Vec<Vec<SpeedIntent>> {
    let possible = if ids.len() >= 4 { usize::MAX } else { 4usize.pow(ids.len() as u32) };
    let want = k.min(possible);
    let mut out: Vec<Vec<SpeedIntent>> = Vec::new();
    // Bounded: with at most 8 plans out of at least `want` possible, a repeat is rare.
    for _ in 0..64 * k.max(1) {
        if out.len() >= want {
            break;
        }
        let p: Vec<SpeedIntent> = ids.iter().map(|_| pick(rng, &INTENTS)).collect();
        if !out.contains(&p) {
            out.push(p);
        }
    }
    out
}

fn candidates(b: Behaviour, ids: &[&str], k: usize, rng: &mut Rng) -> Value {
    let k = k.max(1);
    use SpeedIntent::{Faster, Keep, Slower, Stop};
    let plans = match b {
        Behaviour::Aggressive => ordered_plans(ids, Faster, [Keep, Slower, Stop], k),
        Behaviour::Timid => ordered_plans(ids, Stop, [Slower, Keep, Faster], k),
        Behaviour::Random => random_plans(ids, k, rng),
    };
    let list: Vec<Value> = plans.into_iter().map(|p| plan_json(ids.iter().copied().zip(p))).collect();
    json!({ "candidates": list })
}

/// The score of one plan.
fn consensus(b: Behaviour, plan: &NamedPlan, rng: &mut Rng) -> Value {
    let n = plan.len().max(1) as f64;
    let going = plan.values().filter(|i| matches!(i, SpeedIntent::Keep | SpeedIntent::Faster)).count();
    let held = plan.len() - going;
    let (score, analysis) = match b {
        Behaviour::Random => (rng.below(101), "a random score".to_string()),
        Behaviour::Aggressive => {
            ((100.0 * going as f64 / n).round() as usize, format!("{going} of {} vehicles go", plan.len()))
        }
        Behaviour::Timid => {
            ((100.0 * held as f64 / n).round() as usize, format!("{held} of {} vehicles hold back", plan.len()))
        }
    };
    json!({"analysis": short(analysis), "score": score})
}

fn shallow(b: Behaviour, ids: &[String], rng: &mut Rng) -> Value {
    let lines: Vec<String> = match b {
        Behaviour::Random if ids.is_empty() => Vec::new(),
        Behaviour::Random => (0..rng.below(4))
            .map(|_| format!("{} should {}", ids[rng.below(ids.len())], pick(rng, &INTENTS).as_str()))
            .collect(),
        Behaviour::Aggressive => vec!["no vehicle needs to yield: every vehicle can keep going".into()],
        Behaviour::Timid => vec![format!("every vehicle should slow down or stop: {}", ids.join(", "))],
    };
    json!({"feedback": lines.into_iter().map(short).collect::<Vec<_>>()})
}

fn deep(b: Behaviour, ids: &[String], max_chars: usize, rng: &mut Rng) -> Value {
    let (mistake, rule) = match b {
        Behaviour::Random => {
            let n = ids.len();
            let pairs = n * n.saturating_sub(1);
            let draw = rng.below(pairs + 1);
            let rule = if draw == pairs {
                "keep the current priorities".to_string()
            } else {
                let (x, y) = (draw / (n - 1), draw % (n - 1));
                // y skips x.
                let y = if y >= x { y + 1 } else { y };
                format!("{} must yield to {}", ids[x], ids[y])
            };
            ("a random reflection", rule)
        }
        Behaviour::Aggressive => {
            ("the vehicles held back", "Nobody gives way: every vehicle keeps going at its own speed.".to_string())
        }
        Behaviour::Timid => (
            "the vehicles pushed on",
            "Every vehicle gives way: each one stops until the others have passed.".to_string(),
        ),
    };
    let rule: String = rule.chars().take(max_chars.clamp(20, 300)).collect();
    json!({"mistake": mistake, "new_rule": rule, "trend_analysis": "none"})
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::FeedbackMode;
    use crate::testing::{conforms, crossing_group};
    use crate::{ModelNegotiation, NegotiationParams, RoleModels, Variant};
    use colmin_llm::Role;
    use std::sync::Arc;

    /// Every request of a CoLMIN negotiation of the crossing group (model feedback, deep
    /// reflection after the first round, a tau no plan reaches), answered by `b`, with the
    /// answers and the transcript's fallbacks.
    fn negotiate(b: Behaviour) -> (Vec<(ChatRequest, String)>, usize) {
        let rec = Arc::new(colmin_llm::RecordingModel::new(ReferenceModel::new(b)));
        let params = NegotiationParams {
            tau: 1.0,
            stop: crate::StopRule::Tau,
            deep_after: 1,
            feedback: FeedbackMode::Model,
            // The paper's protocol asks every role, the candidates model included.
            ..NegotiationParams::paper()
        };
        let m: Arc<dyn ChatModel> = rec.clone();
        let t = ModelNegotiation::new(Variant::Colmin, RoleModels::all(m), params, 3).negotiate(&crossing_group());
        let fallbacks = t.repairs.iter().filter(|r| r.fallback).count();
        let seen = rec.seen();
        (seen, fallbacks)
    }

    fn answer(b: Behaviour, req: &ChatRequest) -> Value {
        let text = ReferenceModel::new(b).chat(req).unwrap().text;
        serde_json::from_str(&text).unwrap()
    }

    #[test]
    fn every_role_gets_a_schema_valid_answer_from_every_reference_model() {
        for b in Behaviour::ALL {
            let (seen, fallbacks) = negotiate(b);
            assert_eq!(fallbacks, 0, "{b:?}");
            for role in Role::ALL {
                assert!(seen.iter().any(|(r, _)| r.role == role), "{b:?} was never asked as {role}");
            }
            for (req, text) in &seen {
                let v: Value = serde_json::from_str(text).unwrap();
                conforms(&v, &crate::schemas::schema(req.role), "answer").unwrap_or_else(|e| panic!("{b:?}: {e}"));
            }
        }
    }

    #[test]
    fn answers_come_from_the_prompt_alone() {
        for b in Behaviour::ALL {
            for (req, text) in negotiate(b).0 {
                assert!(req.typed.is_some(), "the negotiation attaches its typed context");
                let bare = ChatRequest { typed: None, context: None, ..req.clone() };
                assert_eq!(ReferenceModel::new(b).chat(&bare).unwrap().text, text, "{b:?} {}", req.role);
            }
        }
        let garbage = ChatRequest::new(Role::Negotiator, vec![colmin_llm::Message::user("hello")]);
        let e = ReferenceModel::new(Behaviour::Random).chat(&garbage).unwrap_err().to_string();
        assert!(e.contains("builtin:random: cannot read the prompt"), "{e}");
    }

    #[test]
    fn random_is_deterministic_for_a_seed_differs_across_seeds_and_draws_every_intent() {
        let (seen, _) = negotiate(Behaviour::Random);
        let with_seed = |r: &ChatRequest, s: u64| {
            let mut r = r.clone();
            r.sampling.seed = Some(s);
            answer(Behaviour::Random, &r)
        };
        let mut differ = 0;
        let mut mine = std::collections::BTreeSet::new();
        for (req, _) in &seen {
            assert_eq!(with_seed(req, 7), with_seed(req, 7));
            differ += usize::from(with_seed(req, 7) != with_seed(req, 8));
            if req.role == Role::Negotiator {
                for s in 0..20 {
                    for m in with_seed(req, s)["messages"].as_array().unwrap() {
                        mine.insert(m["my_intent"].as_str().unwrap().to_string());
                    }
                }
            }
        }
        assert!(differ * 2 > seen.len(), "{differ} of {} answers differ between seeds 7 and 8", seen.len());
        assert_eq!(mine.len(), 4, "{mine:?}");
    }

    #[test]
    fn aggressive_goes_first_and_timid_yields_in_every_role() {
        use SpeedIntent::{Faster, Stop};
        for (b, me, them) in [(Behaviour::Aggressive, Faster, Stop), (Behaviour::Timid, Stop, Faster)] {
            for (req, text) in negotiate(b).0 {
                let v: Value = serde_json::from_str(&text).unwrap();
                match req.role {
                    Role::Negotiator => {
                        for m in v["messages"].as_array().unwrap() {
                            assert_eq!(m["my_intent"], me.as_str(), "{b:?}");
                            let others = m["others"].as_object().unwrap();
                            assert_eq!(others.len(), 2, "{b:?} names both others");
                            assert!(others.values().all(|x| *x == them.as_str()), "{b:?}");
                        }
                    }
                    Role::Candidates => {
                        let first = v["candidates"][0].as_object().unwrap();
                        assert_eq!(first.len(), 3);
                        assert!(first.values().all(|x| *x == me.as_str()), "{b:?} {first:?}");
                        assert_eq!(v["candidates"].as_array().unwrap().len(), 4, "K distinct plans");
                    }
                    Role::ShallowReflection => {
                        let line = v["feedback"][0].as_str().unwrap();
                        assert_eq!(line.contains("cav1"), b == Behaviour::Timid, "{b:?}: {line}");
                    }
                    Role::DeepReflection => {
                        let rule = v["new_rule"].as_str().unwrap();
                        assert!(!rule.contains("cav") && !rule.contains("yield to"), "{b:?}: {rule}");
                    }
                    Role::Consensus => {}
                }
            }
        }
        let plan: NamedPlan = [("cav1".to_string(), Faster), ("cav2".to_string(), Stop)].into_iter().collect();
        let mut rng = Rng::new(0);
        assert_eq!(consensus(Behaviour::Aggressive, &plan, &mut rng)["score"], 50);
        let go: NamedPlan =
            [("cav1".to_string(), Faster), ("cav2".to_string(), SpeedIntent::Keep)].into_iter().collect();
        assert_eq!(consensus(Behaviour::Aggressive, &go, &mut rng)["score"], 100);
        assert_eq!(consensus(Behaviour::Timid, &go, &mut rng)["score"], 0);
    }

    #[test]
    fn candidate_lists_are_distinct_and_as_long_as_possible() {
        let mut rng = Rng::new(1);
        for k in 1..=8 {
            for ids in [vec!["cav1"], vec!["cav1", "cav2"], vec!["cav1", "cav2", "cav3"]] {
                let possible = 4usize.pow(ids.len() as u32);
                for b in Behaviour::ALL {
                    let v = candidates(b, &ids, k, &mut rng);
                    let list = v["candidates"].as_array().unwrap();
                    let distinct: std::collections::BTreeSet<String> = list.iter().map(|c| c.to_string()).collect();
                    assert_eq!(distinct.len(), list.len(), "{b:?} k={k} {ids:?}");
                    assert_eq!(list.len(), k.min(possible), "{b:?} k={k} {ids:?}");
                }
            }
        }
        // A random deep-reflection rule names two different vehicles of the group.
        let ids: Vec<String> = vec!["cav1".into(), "cav2".into(), "cav3".into()];
        for s in 0..50 {
            let rule = deep(Behaviour::Random, &ids, 300, &mut Rng::new(s))["new_rule"].as_str().unwrap().to_string();
            if let Some((x, y)) = rule.split_once(" must yield to ") {
                assert!(x != y && ids.iter().any(|i| i == x) && ids.iter().any(|i| i == y), "{rule}");
            } else {
                assert_eq!(rule, "keep the current priorities");
            }
        }
    }
}
