//! The embedded default model: a rule-based negotiator, **not a language model**. It implements
//! [`ChatModel`] like any backend, so every default run goes through prompt building, parsing,
//! validation and token counting, and it answers from the request's prompt text alone: it
//! decodes the system and user messages with [`prompts::decode`] (a prompt it cannot decode is
//! a [`ChatError::Refused`], which the negotiation records as its usual fallback) and draws from
//! the request's sampling seed ([`SamplingParams::seed`](colmin_llm::SamplingParams), 0 when
//! none), as a language model would. Whatever it uses is therefore written in the prompt a
//! language model gets; the typed context a request may carry is never read.
//!
//! How it decides (its behaviour parameters are [`EmbeddedParams`]):
//! - **Priority** follows the traffic rules the negotiator's and deep reflection's prompts give:
//!   going straight before turning right before changing lane or merging before turning left,
//!   combined with the arrival order at the conflict point the prompt writes: key = ETA + class
//!   penalty (0, 1, 1.5, 2 s), earliest first.
//! - **Stance.** A vehicle that has priority over all the partners the prompt says it conflicts
//!   with wants to go; one that has not wants to yield, except that with probability
//!   `self_priority_bias` it claims priority anyway and keeps doing so round after round (a
//!   stubborn, overconfident vehicle: the behaviour LDRM exists to correct). When the last
//!   feedback names it, it gives in with probability `feedback_compliance` each round. A rule
//!   in the public form the prompts ask for, "cavX must yield to cavY", is followed by a vehicle
//!   it names with probability `rule_compliance` each round; followed, it sets the order of the
//!   two and overrides the stance of both.
//! - **Strategies**: aggressive (me FASTER, partners STOP), safe (me STOP, partners FASTER),
//!   compromise (the side that yields only slows), alternative (the plan the traffic rules
//!   give, greedy over the priority order), listed with the stance's preferred one first.
//! - **Candidates** come from the round's messages only ([`aggregate::candidate_plans`]): the
//!   plan everyone proposed first, then each message's joint plan (every vehicle's first
//!   message, then its second, ...; a vehicle a message does not mention keeps its own first
//!   choice), each followed by its gentler form (SLOWER instead of STOP); the first K distinct,
//!   as bare plans, fewer when the messages give fewer (nothing but their plans and gentler forms).
//! - **Consensus** by rubric, one score per plan of the round: each vehicle scores 1 when the
//!   plan gives it its first-choice intent, 1 - 0.25 i for its i-th alternative, 0.1 for an
//!   intent it did not offer; the mean x 100.
//! - **Messages are short** (at most 60 characters), since later speakers and the candidates
//!   call quote them.
//! - **Reflections** name vehicles and actions: pairs in conflict, and for deep reflection the
//!   vehicle that should yield by the rules, with the rounds it insisted, as "X must yield to Y".
//!
//! Everything it draws comes from the request's seed: it is deterministic.

use crate::aggregate::{self, first_choice};
use crate::context::{RoleContext, RoundSummary};
use crate::esrm::{self, Finding};
use crate::hash::unit;
use crate::prompts;
use crate::protocol::{NamedPlan, Proposal, SelfView};
use colmin_drive::{Direction, SpeedIntent};
use colmin_llm::{
    estimate_prompt_tokens, estimate_tokens, ChatError, ChatModel, ChatRequest, ChatResponse, Speaker, Usage,
    UsageSource,
};
use serde::{Deserialize, Serialize};
use serde_json::json;

/// The embedded model's behaviour parameters: one model, the same in every role.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EmbeddedParams {
    /// Probability that a vehicle without priority claims it anyway, for the whole negotiation
    /// (until feedback or a rule makes it yield). 0 makes every vehicle follow the traffic
    /// rules. Default 0.3: three in ten vehicles that should yield claim priority, often enough
    /// that the reflections have work in many contested negotiations, rarely enough that most
    /// negotiations start from vehicles that follow the rules.
    pub self_priority_bias: f64,
    /// Probability that such a stubborn vehicle gives in, each round, when the last feedback
    /// (ESRM) names it. Default 0.5: ESRM's feedback names both vehicles of a pair and says only
    /// that "one should yield", so a vehicle convinced it has priority has as much reason to
    /// read it as addressed to the other.
    pub feedback_compliance: f64,
    /// Probability that a vehicle named in a deep-reflection rule of the public form "cavX must
    /// yield to cavY" follows it, each round the rule is in its prompt. Default 0.8: the rule
    /// says who yields to whom, after rounds without consensus, so it is harder to misread than
    /// feedback (above 0.5); but no model follows instructions every time, and 1 would make
    /// LDRM's gain over ESRM a constant of this model rather than a measurement.
    pub rule_compliance: f64,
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
            rule_compliance: 0.8,
            right_turn_penalty_s: 1.0,
            lane_change_penalty_s: 1.5,
            left_turn_penalty_s: 2.0,
        }
    }
}

/// The rule-based model.
#[derive(Debug, Clone, Default)]
pub struct EmbeddedModel {
    /// Its behaviour.
    pub params: EmbeddedParams,
}

impl EmbeddedModel {
    /// The model with these parameters.
    pub fn new(params: EmbeddedParams) -> Self {
        Self { params }
    }

    /// The answer to a prompt (its system and user messages), drawing from `seed`, as the JSON
    /// its role asks for; the decoder's error when the prompt is none of the negotiation's.
    pub fn answer_prompt(&self, system: &str, user: &str, seed: u64) -> Result<serde_json::Value, String> {
        prompts::decode(system, user).map(|view| self.answer(&view.context, seed))
    }

    /// The answer to a decoded prompt `ctx` ([`prompts::decode`]'s context), drawing from
    /// `seed`, as the JSON its role asks for.
    pub fn answer(&self, ctx: &RoleContext, seed: u64) -> serde_json::Value {
        match ctx {
            RoleContext::Negotiator { .. } => self.negotiator(ctx, seed),
            RoleContext::Candidates { .. } => Self::candidates(ctx),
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

    /// Whether vehicle `id` follows the rule of its prompt in `round` (a draw of its own).
    fn follows_rule(&self, rule: Option<&str>, id: &str, round: usize, seed: u64) -> bool {
        let names_me = yield_rules(rule).iter().any(|(x, y)| x == id || y == id);
        names_me && unit(seed ^ RULE_DRAWS ^ round as u64, id) < self.params.rule_compliance
    }

    fn negotiator(&self, ctx: &RoleContext, seed: u64) -> serde_json::Value {
        let RoleContext::Negotiator { me, others, conflicts, rule, k, feedback, round, .. } = ctx else {
            return json!({});
        };
        let mut members: Vec<(String, Direction, f64)> = vec![(me.id.clone(), me.direction, me.eta_s)];
        members.extend(others.iter().map(|o| (o.id.clone(), o.direction, o.eta_s)));
        let ruled = self.follows_rule(rule.as_deref(), &me.id, *round, seed);
        let order = self.priority(&members, if ruled { rule.as_deref() } else { None });
        let partners: Vec<&String> =
            others.iter().map(|o| &o.id).filter(|o| in_conflict(conflicts, &me.id, o)).collect();
        let my_rank = order.iter().position(|i| *i == me.id).unwrap_or(0);
        let first = partners.iter().all(|p| order.iter().position(|i| i == *p).unwrap_or(usize::MAX) > my_rank);
        let named = esrm::names(feedback, &me.id);
        let gives_in = named && unit(seed.wrapping_add(1 + *round as u64), &me.id) < self.params.feedback_compliance;
        let stubborn = !first && !ruled && !gives_in && unit(seed, &me.id) < self.params.self_priority_bias;
        let go = first || stubborn;
        let asks = |i: SpeedIntent| -> serde_json::Value {
            partners.iter().map(|p| ((*p).clone(), json!(i.as_str()))).collect::<serde_json::Map<_, _>>().into()
        };
        let greedy = Self::greedy(&order, conflicts, SpeedIntent::Stop);
        let mine_alt = greedy.get(&me.id).copied().unwrap_or(SpeedIntent::Keep);
        let alt_asks: serde_json::Map<String, serde_json::Value> =
            partners.iter().filter_map(|p| greedy.get(*p).map(|i| ((*p).clone(), json!(i.as_str())))).collect();
        let names = partners.iter().map(|s| s.as_str()).collect::<Vec<_>>().join(" and ");
        // What a message says to its partners (`all of you` when their names would make it
        // longer than a message may be), or nothing when it has none (a group the caller sent
        // without conflicts).
        let say = |mine: &str, theirs: &str| {
            if names.is_empty() {
                format!("{mine}.")
            } else {
                let named = format!("{mine}; {names}, {theirs}.");
                if fits(&named) {
                    named
                } else {
                    format!("{mine}; all of you, {theirs}.")
                }
            }
        };
        let aggressive = json!({"strategy": "aggressive", "my_intent": "FASTER", "others": asks(SpeedIntent::Stop),
            "text": say("I go first", "stop")});
        let safe = json!({"strategy": "safe", "my_intent": "STOP", "others": asks(SpeedIntent::Faster),
            "text": say("I stop", "go first")});
        let compromise = if go {
            json!({"strategy": "compromise", "my_intent": "KEEP", "others": asks(SpeedIntent::Slower),
                "text": say("I keep my speed", "slow down")})
        } else {
            json!({"strategy": "compromise", "my_intent": "SLOWER", "others": asks(SpeedIntent::Keep),
                "text": say("I slow down", "keep your speed")})
        };
        let alternative = json!({"strategy": "alternative", "my_intent": mine_alt.as_str(), "others": alt_asks,
            "text": short_text(format!("Rule order: {}.", order.join(", ")), "Rule order as the traffic rules give.")});
        let ordered = if go {
            vec![aggressive, compromise, alternative, safe]
        } else {
            vec![safe, alternative, compromise, aggressive]
        };
        json!({"messages": ordered.into_iter().take((*k).max(1)).collect::<Vec<_>>()})
    }

    /// Up to K distinct joint plans from the round's messages ([`aggregate::candidate_plans`]).
    fn candidates(ctx: &RoleContext) -> serde_json::Value {
        let RoleContext::Candidates { members, round_messages, k, .. } = ctx else { return json!({}) };
        json!({"candidates": aggregate::candidate_plans(members.iter().map(|s| s.id.as_str()), round_messages, *k)})
    }

    /// One score per plan, in order, by the rubric on the round's messages.
    fn consensus(ctx: &RoleContext) -> serde_json::Value {
        let RoleContext::Consensus { plans, round_messages } = ctx else { return json!({}) };
        let scores: Vec<serde_json::Value> = plans.iter().map(|p| consensus_of(&p.plan, round_messages)).collect();
        json!({"scores": scores})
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

/// The rubric's score of one plan: each vehicle 1 when the plan gives it its first-choice
/// intent, 1 - 0.25 i for its i-th alternative, 0.5 when it said nothing, 0.1 otherwise (an
/// intent it did not offer: refused); the mean x 100, with a few words on who would object.
fn consensus_of(plan: &NamedPlan, round_messages: &[Proposal]) -> serde_json::Value {
    let mut total = 0.0;
    let mut objects: Vec<&str> = Vec::new();
    for (id, intent) in plan {
        let mine: Vec<&Proposal> = round_messages.iter().filter(|p| p.vehicle == *id).collect();
        let s = match mine.iter().position(|p| p.my_intent == *intent) {
            Some(0) => 1.0,
            Some(i) => 1.0 - ALTERNATIVE_STEP * i as f64,
            None if mine.is_empty() => 0.5,
            None => 0.1,
        };
        if s < 0.5 {
            objects.push(id);
        }
        total += s;
    }
    // An integer 0..=100, as the schema asks.
    let score: i64 = if plan.is_empty() { 0 } else { (100.0 * total / plan.len() as f64).round() as i64 };
    let analysis = if objects.is_empty() {
        "all proposed or accepted".to_string()
    } else {
        format!("{} object", objects.join(", "))
    };
    json!({"analysis": analysis, "score": score})
}

/// What each later alternative a vehicle proposed costs its consensus score. 0.05 (every
/// proposed intent inside the rubric's 81-100 band) converged more often (58.2 % against
/// 53.7 %, colmin, seeds 0-4, no participants) but let efficiency pick among unsafe plans on
/// the chaos routes: 10 collisions against none; see docs/performance.md.
const ALTERNATIVE_STEP: f64 = 0.25;

/// Whether `text` is no longer than a message may be.
fn fits(text: &str) -> bool {
    text.chars().count() <= crate::parse::MESSAGE_CHARS
}

/// `text`, or `instead` when `text` is longer than a message may be.
fn short_text(text: String, instead: &str) -> String {
    if fits(&text) {
        text
    } else {
        instead.to_string()
    }
}

/// The salt of the rule-following draws.
const RULE_DRAWS: u64 = 0x5255_4C45_5F44_5257;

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
    /// Rules on the calling thread, microseconds a call: a batch runs in order.
    fn concurrent(&self) -> bool {
        false
    }
    /// Answers from the prompt's text (the first system message, the last user message) and
    /// the request's sampling seed; the typed and JSON contexts are not read.
    fn chat(&self, request: &ChatRequest) -> Result<ChatResponse, ChatError> {
        let system = request.messages.iter().find(|m| m.role == Speaker::System).map_or("", |m| m.content.as_str());
        let user = request.last_user_text().unwrap_or_default();
        let value = self
            .answer_prompt(system, user, request.sampling.seed.unwrap_or(0))
            .map_err(|e| ChatError::Refused(format!("the embedded model reads negotiation prompts only: {e}")))?;
        let text = value.to_string();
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
    use crate::protocol::{Strategy, VehicleView};

    #[test]
    fn yield_rules_are_read_from_the_rule_text() {
        assert_eq!(
            yield_rules(Some("CAV2 must yield to cav1 (left turns yield).")),
            vec![("cav2".into(), "cav1".into())]
        );
        assert!(yield_rules(Some("everyone should be nice")).is_empty());
        assert!(yield_rules(None).is_empty());
    }

    fn me(id: &str, direction: Direction, eta_s: f64) -> SelfView {
        SelfView {
            id: id.into(),
            speed: 5.0,
            intent: SpeedIntent::Keep,
            direction,
            distance_to_conflict: 5.0 * eta_s,
            eta_s,
        }
    }

    fn proposal(vehicle: &str, strategy: Strategy, mine: SpeedIntent, other: (&str, SpeedIntent)) -> Proposal {
        let others = [(other.0.to_string(), other.1)].into_iter().collect();
        Proposal { vehicle: vehicle.into(), strategy, my_intent: mine, others, text: String::new() }
    }

    fn plans(answer: &serde_json::Value) -> Vec<NamedPlan> {
        let list = answer["candidates"].as_array().cloned().unwrap_or_default();
        list.iter().map(|c| serde_json::from_value(c.clone()).unwrap()).collect()
    }

    #[test]
    fn candidates_are_the_messages_plans_not_the_rule_priority_plan() {
        use SpeedIntent::*;
        // Both offer to slow for the other: nobody proposed that one goes and the other stops.
        let said = vec![
            proposal("cav1", Strategy::Compromise, Slower, ("cav2", Keep)),
            proposal("cav2", Strategy::Compromise, Slower, ("cav1", Keep)),
        ];
        let ctx = RoleContext::Candidates {
            members: vec![me("cav1", Direction::GoStraight, 2.0), me("cav2", Direction::TurnLeft, 2.0)],
            conflicts: vec![("cav1".into(), "cav2".into())],
            round_messages: said,
            feedback: Vec::new(),
            rule: Some("cav2 must yield to cav1".into()),
            k: 4,
        };
        let got = plans(&EmbeddedModel::default().answer(&ctx, 0));
        let plan = |a, b| -> NamedPlan { [("cav1".to_string(), a), ("cav2".to_string(), b)].into_iter().collect() };
        // The first choices and each message's plan: three, although K is 4.
        assert_eq!(got, [plan(Slower, Slower), plan(Slower, Keep), plan(Keep, Slower)]);
        assert!(!got.contains(&plan(Faster, Stop)), "{got:?}");
        assert!(!got.contains(&plan(Faster, Slower)), "{got:?}");
    }

    /// The negotiator's prompt of cav1 (straight) in a group with cav2 (turning left), both
    /// 2 s from the conflict point.
    fn negotiator_ctx(conflicts: Vec<(String, String)>, round: usize, rule: Option<String>) -> RoleContext {
        let other = me("cav2", Direction::TurnLeft, 2.0);
        RoleContext::Negotiator {
            me: me("cav1", Direction::GoStraight, 2.0),
            others: vec![VehicleView {
                id: other.id,
                distance: 10.0,
                sector: "left".into(),
                heading: crate::protocol::RelHeading::CrossingFromLeft,
                speed: other.speed,
                intent: other.intent,
                direction: other.direction,
                distance_to_conflict: other.distance_to_conflict,
                eta_s: other.eta_s,
            }],
            conflicts,
            round,
            round_messages: Vec::new(),
            best_so_far: None,
            feedback: Vec::new(),
            rule,
            k: 4,
        }
    }

    /// The first strategy cav1 (straight, with priority) proposes under `rule`.
    fn first_strategy(params: EmbeddedParams, rule: &str, seed: u64) -> String {
        let ctx = negotiator_ctx(vec![("cav1".into(), "cav2".into())], 2, Some(rule.into()));
        let a = EmbeddedModel::new(params).answer(&ctx, seed);
        a["messages"][0]["strategy"].as_str().unwrap_or_default().to_string()
    }

    #[test]
    fn a_vehicle_without_a_conflict_partner_says_only_what_it_does() {
        let texts = |c| -> Vec<String> {
            let a = EmbeddedModel::default().answer(&negotiator_ctx(c, 0, None), 0);
            a["messages"].as_array().unwrap().iter().map(|m| m["text"].as_str().unwrap().to_string()).collect()
        };
        let alone = texts(Vec::new());
        assert!(alone.contains(&"I go first.".to_string()), "{alone:?}");
        assert!(alone.iter().all(|t| !t.contains(" ,") && !t.contains("; ,")), "{alone:?}");
        let paired = texts(vec![("cav1".into(), "cav2".into())]);
        assert!(paired.contains(&"I go first; cav2, stop.".to_string()), "{paired:?}");
    }

    #[test]
    fn a_message_to_many_partners_names_them_as_all_of_you_and_fits() {
        // cav1 yields to four partners: named one by one, its messages would be too long.
        let RoleContext::Negotiator { me, others, .. } = negotiator_ctx(Vec::new(), 0, None) else { unreachable!() };
        let mut others = others;
        for id in ["cav3", "cav4", "cav5"] {
            others.push(VehicleView { id: id.into(), ..others[0].clone() });
        }
        let me = SelfView { direction: Direction::TurnLeft, eta_s: 9.0, ..me };
        let conflicts = others.iter().map(|o| ("cav1".to_string(), o.id.clone())).collect();
        let ctx = RoleContext::Negotiator {
            me,
            others,
            conflicts,
            round: 0,
            round_messages: Vec::new(),
            best_so_far: None,
            feedback: Vec::new(),
            rule: None,
            k: 4,
        };
        let a = EmbeddedModel::new(EmbeddedParams { self_priority_bias: 0.0, ..Default::default() }).answer(&ctx, 0);
        let texts: Vec<&str> = a["messages"].as_array().unwrap().iter().map(|m| m["text"].as_str().unwrap()).collect();
        assert!(texts.iter().all(|t| t.chars().count() <= crate::parse::MESSAGE_CHARS), "{texts:?}");
        // "I slow down; cav2 and cav3 and cav4 and cav5, keep your speed." is 62 characters.
        assert!(texts.contains(&"I slow down; all of you, keep your speed."), "{texts:?}");
        // The shorter ones still name them.
        assert!(texts.contains(&"I stop; cav2 and cav3 and cav4 and cav5, go first."), "{texts:?}");
    }

    #[test]
    fn a_rule_in_the_public_form_is_followed_with_the_rule_compliance() {
        let with = |rule_compliance| EmbeddedParams { self_priority_bias: 0.0, rule_compliance, ..Default::default() };
        let rule = "cav1 must yield to cav2 (told so).";
        assert_eq!(first_strategy(with(1.0), rule, 7), "safe");
        assert_eq!(first_strategy(with(0.0), rule, 7), "aggressive");
        // Not in the public form: not a rule the negotiator reads.
        assert_eq!(first_strategy(with(1.0), "cav1 should let cav2 pass", 7), "aggressive");
        // At 0.8, over many negotiations (seeds), about 80 % follow it.
        let followed = (0..400).filter(|&s| first_strategy(with(0.8), rule, s) == "safe").count();
        assert!((280..360).contains(&followed), "{followed} of 400");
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
