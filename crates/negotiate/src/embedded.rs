//! The embedded default model: a rule-based negotiator, **not a language model**. It implements
//! [`ChatModel`] like any backend, so every default run goes through prompt building, parsing,
//! validation and token counting, but it answers from the typed context attached to each
//! request ([`RoleContext`]) rather than from the prompt's text, in the same JSON a real model
//! is asked for.
//!
//! How it decides:
//! - **Priority** follows the traffic rules given to the models: going straight before turning
//!   right before changing lane or merging before turning left, combined with the arrival order
//!   at the conflict point: key = ETA + class penalty (0, 1, 1.5, 2 s), earliest first.
//! - **Stance.** A vehicle that has priority over all its conflict partners wants to go; one that
//!   has not wants to yield, except that with probability `self_priority_bias` it claims
//!   priority anyway and keeps doing so round after round (a stubborn, overconfident vehicle:
//!   the behaviour LDRM exists to correct). When the last feedback (ESRM) names it, it gives in
//!   with probability `feedback_compliance` each round. A deep-reflection rule of the form
//!   "cavX must yield to cavY" overrides the stance of both.
//! - **Strategies**: aggressive (me FASTER, partners STOP), safe (me STOP, partners FASTER),
//!   compromise (the side that yields only slows), alternative (the rule-priority plan), listed
//!   with the stance's preferred one first.
//! - **Candidates**: the plan everyone prefers, the rule-priority plan (greedy over the priority
//!   order: FASTER unless in conflict with a vehicle already given FASTER, else STOP), its gentler
//!   form (SLOWER instead of STOP), each vehicle's aggressive proposal, the reversed priority plan,
//!   each vehicle's compromise, everyone slower; the first K distinct.
//! - **Consensus** by rubric: each vehicle scores 1 when the plan gives it its first-choice
//!   intent, 1 - 0.25 i for its i-th alternative, 0.1 otherwise; the mean x 100.
//! - **Reflections** name vehicles and actions: pairs in conflict, and for deep reflection the
//!   vehicle that should yield by the rules, with the rounds it insisted.
//!
//! Everything it draws comes from the request's seed: it is deterministic.

use crate::context::{RoleContext, RoundSummary};
use crate::esrm::{self, Finding};
use crate::hash::unit;
use crate::protocol::{NamedPlan, Proposal, SelfView, Strategy};
use colmin_drive::{Direction, SpeedIntent};
use colmin_llm::{
    estimate_prompt_tokens, estimate_tokens, ChatError, ChatModel, ChatRequest, ChatResponse, Usage, UsageSource,
};
use serde::{Deserialize, Serialize};
use serde_json::json;

/// The embedded model's behaviour parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EmbeddedParams {
    /// Probability that a vehicle without priority claims it anyway, for the whole negotiation
    /// (until a deep-reflection rule tells it to yield). 0 makes every vehicle follow the rules.
    pub self_priority_bias: f64,
    /// Probability that such a stubborn vehicle gives in, each round, when the last feedback
    /// (ESRM) names it; the others stay overconfident until a deep-reflection rule.
    pub feedback_compliance: f64,
    /// Seconds of ETA that a manoeuvre class is worth when ordering vehicles: turning right,
    /// changing lane, turning left.
    pub right_turn_penalty_s: f64,
    pub lane_change_penalty_s: f64,
    pub left_turn_penalty_s: f64,
}

impl Default for EmbeddedParams {
    fn default() -> Self {
        Self {
            self_priority_bias: 0.3,
            feedback_compliance: 0.5,
            right_turn_penalty_s: 1.0,
            lane_change_penalty_s: 1.5,
            left_turn_penalty_s: 2.0,
        }
    }
}

/// The rule-based model.
#[derive(Debug, Clone, Default)]
pub struct EmbeddedModel {
    pub params: EmbeddedParams,
}

impl EmbeddedModel {
    pub fn new(params: EmbeddedParams) -> Self {
        Self { params }
    }

    /// The answer to a request with context `ctx`, as the JSON its role asks for.
    pub fn answer(&self, ctx: &RoleContext) -> serde_json::Value {
        match ctx {
            RoleContext::Negotiator { .. } => self.negotiator(ctx),
            RoleContext::Candidates { .. } => self.candidates(ctx),
            RoleContext::Consensus { .. } => Self::consensus(ctx),
            RoleContext::ShallowReflection { .. } => Self::shallow(ctx),
            RoleContext::DeepReflection { .. } => self.deep(ctx),
        }
    }

    fn key(&self, direction: Direction, eta: f64) -> f64 {
        let p = &self.params;
        eta + match direction {
            Direction::GoStraight | Direction::FollowLane => 0.0,
            Direction::TurnRight => p.right_turn_penalty_s,
            Direction::ChangeLaneLeft | Direction::ChangeLaneRight => p.lane_change_penalty_s,
            Direction::TurnLeft => p.left_turn_penalty_s,
        }
    }

    /// Members ordered by priority (first goes first), with any "X must yield to Y" rule applied.
    fn priority(&self, members: &[(String, Direction, f64)], rule: Option<&str>) -> Vec<String> {
        let mut m: Vec<(f64, &String)> = members.iter().map(|(id, d, eta)| (self.key(*d, *eta), id)).collect();
        m.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(b.1)));
        let mut order: Vec<String> = m.into_iter().map(|(_, id)| id.clone()).collect();
        for (x, y) in yield_rules(rule) {
            if let (Some(px), Some(py)) = (order.iter().position(|i| *i == x), order.iter().position(|i| *i == y)) {
                if px < py {
                    let v = order.remove(px);
                    let py = order.iter().position(|i| *i == y).unwrap_or(order.len() - 1);
                    order.insert(py + 1, v);
                }
            }
        }
        order
    }

    fn greedy(order: &[String], conflicts: &[(String, String)], yield_as: SpeedIntent) -> NamedPlan {
        let mut plan = NamedPlan::new();
        for v in order {
            let blocked = plan.iter().any(|(u, i)| *i == SpeedIntent::Faster && in_conflict(conflicts, u, v));
            plan.insert(v.clone(), if blocked { yield_as } else { SpeedIntent::Faster });
        }
        plan
    }

    fn negotiator(&self, ctx: &RoleContext) -> serde_json::Value {
        let RoleContext::Negotiator { me, others, conflicts, rule, k, seed, feedback, round, .. } = ctx else {
            return json!({});
        };
        let mut members: Vec<(String, Direction, f64)> = vec![(me.id.clone(), me.direction, me.eta_s)];
        members.extend(others.iter().map(|o| (o.id.clone(), o.direction, o.eta_s)));
        let order = self.priority(&members, rule.as_deref());
        let partners: Vec<&String> =
            others.iter().map(|o| &o.id).filter(|o| in_conflict(conflicts, &me.id, o)).collect();
        let my_rank = order.iter().position(|i| *i == me.id).unwrap_or(0);
        let first = partners.iter().all(|p| order.iter().position(|i| i == *p).unwrap_or(usize::MAX) > my_rank);
        let ruled = yield_rules(rule.as_deref()).iter().any(|(x, y)| *x == me.id || *y == me.id);
        let named = esrm::names(feedback, &me.id);
        let gives_in = named && unit(seed.wrapping_add(1 + *round as u64), &me.id) < self.params.feedback_compliance;
        let stubborn = !first && !ruled && !gives_in && unit(*seed, &me.id) < self.params.self_priority_bias;
        let go = first || stubborn;
        let asks = |i: SpeedIntent| -> serde_json::Value {
            partners.iter().map(|p| ((*p).clone(), json!(i.as_str()))).collect::<serde_json::Map<_, _>>().into()
        };
        let greedy = Self::greedy(&order, conflicts, SpeedIntent::Stop);
        let mine_alt = greedy.get(&me.id).copied().unwrap_or(SpeedIntent::Keep);
        let alt_asks: serde_json::Map<String, serde_json::Value> =
            partners.iter().filter_map(|p| greedy.get(*p).map(|i| ((*p).clone(), json!(i.as_str())))).collect();
        let names = partners.iter().map(|s| s.as_str()).collect::<Vec<_>>().join(" and ");
        let aggressive = json!({"strategy": "aggressive", "my_intent": "FASTER", "others": asks(SpeedIntent::Stop),
            "text": format!("I will go first through the conflict point; {names}, please stop.")});
        let safe = json!({"strategy": "safe", "my_intent": "STOP", "others": asks(SpeedIntent::Faster),
            "text": format!("I will yield and stop; {names}, go ahead.")});
        let compromise = if go {
            json!({"strategy": "compromise", "my_intent": "KEEP", "others": asks(SpeedIntent::Slower),
                "text": format!("I keep my speed; {names}, please slow down a little.")})
        } else {
            json!({"strategy": "compromise", "my_intent": "SLOWER", "others": asks(SpeedIntent::Keep),
                "text": format!("I will slow down; {names}, keep your speed.")})
        };
        let alternative = json!({"strategy": "alternative", "my_intent": mine_alt.as_str(), "others": alt_asks,
            "text": format!("By the traffic rules the order is {}.", order.join(", "))});
        let ordered = if go {
            vec![aggressive, compromise, alternative, safe]
        } else {
            vec![safe, alternative, compromise, aggressive]
        };
        json!({"messages": ordered.into_iter().take((*k).max(1)).collect::<Vec<_>>()})
    }

    fn candidates(&self, ctx: &RoleContext) -> serde_json::Value {
        let RoleContext::Candidates { members, conflicts, round_messages, rule, k, .. } = ctx else { return json!({}) };
        let m: Vec<(String, Direction, f64)> = members.iter().map(|s| (s.id.clone(), s.direction, s.eta_s)).collect();
        let order = self.priority(&m, rule.as_deref());
        let mut pool: Vec<(NamedPlan, String)> = Vec::new();
        let preferred: NamedPlan = members
            .iter()
            .map(|s| (s.id.clone(), first_choice(round_messages, &s.id).unwrap_or(SpeedIntent::Keep)))
            .collect();
        pool.push((preferred, "what every vehicle proposed first".into()));
        pool.push((
            Self::greedy(&order, conflicts, SpeedIntent::Stop),
            format!("traffic-rule order {}", order.join(", ")),
        ));
        pool.push((
            Self::greedy(&order, conflicts, SpeedIntent::Slower),
            "rule order, yielding vehicles only slow down".into(),
        ));
        for p in round_messages.iter().filter(|p| p.strategy == Strategy::Aggressive) {
            let mut plan: NamedPlan = members.iter().map(|s| (s.id.clone(), SpeedIntent::Keep)).collect();
            plan.extend(p.others.clone());
            plan.insert(p.vehicle.clone(), SpeedIntent::Faster);
            pool.push((plan, format!("{} goes first", p.vehicle)));
        }
        let reversed: Vec<String> = order.iter().rev().cloned().collect();
        pool.push((Self::greedy(&reversed, conflicts, SpeedIntent::Stop), "reversed order".into()));
        for p in round_messages.iter().filter(|p| p.strategy == Strategy::Compromise) {
            let mut plan: NamedPlan = members.iter().map(|s| (s.id.clone(), SpeedIntent::Keep)).collect();
            plan.extend(p.others.clone());
            plan.insert(p.vehicle.clone(), p.my_intent);
            pool.push((plan, format!("{}'s compromise", p.vehicle)));
        }
        pool.push((
            members.iter().map(|s| (s.id.clone(), SpeedIntent::Slower)).collect(),
            "everyone slows down".into(),
        ));
        let mut out: Vec<serde_json::Value> = Vec::new();
        let mut seen: Vec<NamedPlan> = Vec::new();
        for (plan, reason) in pool {
            if seen.contains(&plan) {
                continue;
            }
            seen.push(plan.clone());
            let plan_json: serde_json::Map<String, serde_json::Value> =
                plan.iter().map(|(k, v)| (k.clone(), json!(v.as_str()))).collect();
            out.push(json!({"plan": plan_json, "reason": reason}));
            if out.len() >= (*k).max(1) {
                break;
            }
        }
        json!({"candidates": out})
    }

    fn consensus(ctx: &RoleContext) -> serde_json::Value {
        let RoleContext::Consensus { plan, round_messages, .. } = ctx else { return json!({}) };
        let mut total = 0.0;
        let mut notes = Vec::new();
        for (id, intent) in plan {
            let mine: Vec<&Proposal> = round_messages.iter().filter(|p| p.vehicle == *id).collect();
            let s = match mine.iter().position(|p| p.my_intent == *intent) {
                Some(0) => 1.0,
                Some(i) => 1.0 - 0.25 * i as f64,
                None if mine.is_empty() => 0.5,
                None => 0.1,
            };
            if s < 0.5 {
                notes.push(format!("{id} is given {} but did not propose it", intent.as_str()));
            }
            total += s;
        }
        // An integer 0..=100, as the schema asks.
        let score: i64 = if plan.is_empty() { 0 } else { (100.0 * total / plan.len() as f64).round() as i64 };
        let analysis =
            if notes.is_empty() { "every vehicle proposed or accepted its part".to_string() } else { notes.join("; ") };
        json!({"analysis": analysis, "score": score})
    }

    fn shallow(ctx: &RoleContext) -> serde_json::Value {
        let RoleContext::ShallowReflection { pairwise, efficiency, pair_threshold, efficiency_threshold, plan, .. } =
            ctx
        else {
            return json!({});
        };
        let intent = |id: &str| plan.get(id).map_or("?", |i| i.as_str());
        let out: Vec<String> = esrm::findings(pairwise, *efficiency, *pair_threshold, *efficiency_threshold)
            .into_iter()
            .map(|f| match f {
                Finding::Obstacle { vehicle, .. } => {
                    format!("{vehicle} ({}) may hit an obstacle: it should slow down or stop", intent(vehicle))
                }
                Finding::Conflict { a, b } => format!(
                    "vehicles {a} ({}) and {b} ({}) may conflict: one should yield, the other pass faster",
                    intent(a),
                    intent(b)
                ),
                Finding::TooSlow => {
                    let stopped: Vec<&str> =
                        plan.iter().filter(|(_, i)| **i == SpeedIntent::Stop).map(|(k, _)| k.as_str()).collect();
                    format!("some vehicles can go faster ({} stop)", stopped.join(", "))
                }
            })
            .collect();
        json!({"feedback": out})
    }

    fn deep(&self, ctx: &RoleContext) -> serde_json::Value {
        let RoleContext::DeepReflection { members, conflicts, history, max_chars, pair_threshold } = ctx else {
            return json!({});
        };
        let m: Vec<(String, Direction, f64)> = members.iter().map(|s| (s.id.clone(), s.direction, s.eta_s)).collect();
        let order = self.priority(&m, None);
        let totals: Vec<String> = history.iter().map(|r| format!("{:.2}", best_total(r))).collect();
        // The worst pair of the last round's best plan, and who should yield in it.
        let last = history.last();
        let worst = last.and_then(|r| {
            r.candidates.get(r.best).and_then(|c| {
                c.scores
                    .pairwise
                    .iter()
                    .filter(|p| !esrm::is_obstacle(&p.b))
                    .min_by(|a, b| a.safety.total_cmp(&b.safety))
                    .cloned()
            })
        });
        let repeated = history.windows(2).any(|w| {
            w[0].candidates.get(w[0].best).map(|c| &c.plan) == w[1].candidates.get(w[1].best).map(|c| &c.plan)
        });
        let (mistake, rule) = match worst {
            Some(p) if in_conflict(conflicts, &p.a, &p.b) || p.safety < *pair_threshold => {
                let ra = order.iter().position(|i| *i == p.a).unwrap_or(0);
                let rb = order.iter().position(|i| *i == p.b).unwrap_or(0);
                let (first, second) = if ra <= rb { (p.a.clone(), p.b.clone()) } else { (p.b.clone(), p.a.clone()) };
                let insisted: Vec<String> = history
                    .iter()
                    .filter(|r| first_choice(&r.proposals, &second) == Some(SpeedIntent::Faster))
                    .map(|r| (r.index + 1).to_string())
                    .collect();
                let why = members.iter().find(|s| s.id == second).map_or("", |s| direction_reason(s));
                (
                    format!(
                        "{second} kept claiming priority over {first}{} although the feedback said one of them must yield; {}",
                        if insisted.is_empty() { String::new() } else { format!(" in round(s) {}", insisted.join(", ")) },
                        if repeated { "the same plan came back round after round" } else { "the plans did not become safe" }
                    ),
                    format!("{second} must yield to {first}{why}."),
                )
            }
            _ => (
                "the group keeps rejecting its safest plan".to_string(),
                "all vehicles must accept the plan with the highest safety.".to_string(),
            ),
        };
        let rule: String = rule.chars().take(*max_chars).collect();
        json!({"mistake": mistake, "new_rule": rule, "trend_analysis": format!("best total per round: {}", totals.join(" -> "))})
    }
}

fn direction_reason(s: &SelfView) -> &'static str {
    match s.direction {
        Direction::TurnLeft => " (a left turn yields to straight and right-turning traffic)",
        Direction::ChangeLaneLeft | Direction::ChangeLaneRight => {
            " (a merging vehicle yields to the one going straight)"
        }
        _ => " (it reaches the conflict point later)",
    }
}

fn best_total(r: &RoundSummary) -> f64 {
    r.candidates.get(r.best).map_or(0.0, |c| c.scores.total)
}

fn first_choice(messages: &[Proposal], id: &str) -> Option<SpeedIntent> {
    messages.iter().find(|p| p.vehicle == id).map(|p| p.my_intent)
}

fn in_conflict(conflicts: &[(String, String)], a: &str, b: &str) -> bool {
    conflicts.iter().any(|(x, y)| (x == a && y == b) || (x == b && y == a))
}

/// "cavX must yield to cavY" pairs in a rule text.
pub fn yield_rules(rule: Option<&str>) -> Vec<(String, String)> {
    let Some(rule) = rule else { return Vec::new() };
    let words: Vec<String> = rule
        .split(|c: char| !(c.is_alphanumeric()))
        .filter(|w| !w.is_empty())
        .map(|w| w.to_ascii_lowercase())
        .collect();
    let mut out = Vec::new();
    for w in words.windows(5) {
        if w[0].starts_with("cav") && w[1] == "must" && w[2] == "yield" && w[3] == "to" && w[4].starts_with("cav") {
            out.push((w[0].clone(), w[4].clone()));
        }
    }
    out
}

impl ChatModel for EmbeddedModel {
    fn name(&self) -> &str {
        "embedded-rules"
    }
    fn chat(&self, request: &ChatRequest) -> Result<ChatResponse, ChatError> {
        // The in-process value when there is one; else the JSON form (a recorded request).
        let owned: RoleContext;
        let ctx: &RoleContext = match request.typed.as_ref().and_then(|t| t.get::<RoleContext>()) {
            Some(c) => c,
            None => {
                owned = request
                    .context
                    .clone()
                    .ok_or_else(|| {
                        ChatError::Refused("the embedded model needs the typed context of the request".into())
                    })
                    .and_then(|c| {
                        serde_json::from_value(c)
                            .map_err(|e| ChatError::BadResponse(format!("unreadable context: {e}")))
                    })?;
                &owned
            }
        };
        let text = self.answer(ctx).to_string();
        let usage = Usage {
            prompt_tokens: estimate_prompt_tokens(&request.messages),
            completion_tokens: estimate_tokens(&text),
        };
        Ok(ChatResponse { text, usage, usage_source: UsageSource::Estimated, model: "embedded-rules".into() })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yield_rules_are_read_from_the_rule_text() {
        assert_eq!(
            yield_rules(Some("CAV2 must yield to cav1 (left turns yield).")),
            vec![("cav2".into(), "cav1".into())]
        );
        assert!(yield_rules(Some("everyone should be nice")).is_empty());
        assert!(yield_rules(None).is_empty());
    }

    #[test]
    fn priority_puts_straight_before_left_turns_at_equal_arrival() {
        let m = EmbeddedModel::default();
        let members =
            vec![("cav1".to_string(), Direction::TurnLeft, 3.0), ("cav2".to_string(), Direction::GoStraight, 3.5)];
        assert_eq!(m.priority(&members, None), vec!["cav2", "cav1"]);
        // A rule reverses it.
        assert_eq!(m.priority(&members, Some("cav2 must yield to cav1")), vec!["cav1", "cav2"]);
        // Much earlier arrival wins over the class.
        let members =
            vec![("cav1".to_string(), Direction::TurnLeft, 1.0), ("cav2".to_string(), Direction::GoStraight, 4.0)];
        assert_eq!(m.priority(&members, None), vec!["cav1", "cav2"]);
    }
}
