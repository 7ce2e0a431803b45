//! Property tests (proptest) of the model-driven negotiation on random conflict groups.
//!
//! Groups are built as in `tests/negotiation.rs`, from the routes of the shipped InterDrive
//! suite: 2 to 4 CAVs of one scenario at random points of their routes, with random speeds,
//! intents and planner inputs, their plans from the planner and conflict edges from the plans'
//! closest approach. Each is negotiated through `Coordinator::coordinate` (the episode loop's
//! entry point) by a random variant (single, lmin, lmin+esrm, colmin: the CLI's default method
//! is `colmin`, LMin with ESRM and LDRM), with random K, rounds, tau, deep-reflection start and
//! feedback mode, and with (a) the embedded rule-based model and (b) a garbage model drawn from
//! the proptest input, per role: random text, JSON-ish text of the right shape with wrong,
//! missing, out-of-range or unknown contents, wrapped in prose or fences or cut off, and errors.
//!
//! What is checked is read from the transcript the coordination returns (its JSON, as the
//! results record it), see [`check_coordination`].

use colmin_drive::conflict::{closest_approach, pairwise_safety, ConflictEdge};
use colmin_drive::planner::{plan, Plan, PlannerInput, PlannerParams};
use colmin_drive::{Direction, Intent, SpeedIntent};
use colmin_llm::{ChatError, ChatModel, ChatRequest, ChatResponse, Role, Usage, UsageSource};
use colmin_negotiate::params::FeedbackMode;
use colmin_negotiate::protocol::{NamedPlan, Transcript};
use colmin_negotiate::{
    Coordinator, EmbeddedModel, EmbeddedParams, Member, ModelNegotiation, NegotiationParams, NegotiationRequest,
    RoleModels, StopRule, Variant,
};
use colmin_sim::{ActorId, Route};
use proptest::prelude::*;
use proptest::sample::Index;
use serde_json::{json, Value};
use std::collections::BTreeSet;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, LazyLock};

/// `n` cases, or `PROPTEST_CASES` when set (for a longer local run).
fn cases(n: u32) -> u32 {
    std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(n)
}

// ---------------------------------------------------------------------------------------------
// Groups

/// The CAV routes of each scenario of the shipped suite.
static SUITE: LazyLock<Vec<Vec<Route>>> = LazyLock::new(|| {
    colmin_sim::suite::builtin().unwrap_or_else(|e| panic!("{e}")).into_iter().map(|s| s.routes).collect()
});

static PLANNER: LazyLock<PlannerParams> = LazyLock::new(PlannerParams::default);

fn intent() -> impl Strategy<Value = SpeedIntent> {
    prop::sample::select(SpeedIntent::ALL.to_vec())
}

/// One group member: where on its route, how fast, with what intent and planner inputs.
#[derive(Debug, Clone)]
struct MemberSpec {
    start: f64,
    speed: f64,
    intent: SpeedIntent,
    d_min: f64,
    n_objects: usize,
}

fn member_spec() -> impl Strategy<Value = MemberSpec> {
    (0.0..0.9f64, prop_oneof![4 => 0.0..10.0f64, 1 => Just(0.0)], intent(), 2.0..60.0f64, 0..12usize)
        .prop_map(|(start, speed, intent, d_min, n_objects)| MemberSpec { start, speed, intent, d_min, n_objects })
}

#[derive(Debug, Clone)]
struct GroupSpec {
    scenario: Index,
    /// First CAV of the scenario taken; the group is the next `members.len()` ones (cyclically).
    first: Index,
    members: Vec<MemberSpec>,
    time: f64,
}

fn group_spec() -> impl Strategy<Value = GroupSpec> {
    (any::<Index>(), any::<Index>(), prop::collection::vec(member_spec(), 2..=4), 0.0..120.0f64)
        .prop_map(|(scenario, first, members, time)| GroupSpec { scenario, first, members, time })
}

/// The owned data a request borrows.
struct Group {
    routes: Vec<Route>,
    plans: Vec<Plan>,
    names: Vec<String>,
    ids: Vec<ActorId>,
    inputs: Vec<PlannerInput>,
    intents: Vec<Intent>,
    time: f64,
}

impl Group {
    fn build(spec: &GroupSpec) -> Group {
        let cavs = &SUITE[spec.scenario.index(SUITE.len())];
        let n = spec.members.len().min(cavs.len());
        let first = spec.first.index(cavs.len());
        let mut picked: Vec<usize> = (0..n).map(|k| (first + k) % cavs.len()).collect();
        picked.sort_unstable();
        let mut g = Group {
            routes: Vec::new(),
            plans: Vec::new(),
            names: Vec::new(),
            ids: Vec::new(),
            inputs: Vec::new(),
            intents: Vec::new(),
            time: spec.time,
        };
        for (&c, m) in picked.iter().zip(&spec.members) {
            let route = cavs[c].clone();
            let s = m.start * route.length();
            let input = PlannerInput { s, speed: m.speed, d_min: m.d_min, n_objects: m.n_objects, leader: None };
            let intent = Intent { speed: m.intent, direction: Direction::from_maneuver(route.maneuver_near(s, 20.0)) };
            g.plans.push(plan(&route, &input, m.intent, &PLANNER));
            g.routes.push(route);
            g.names.push(format!("cav{}", c + 1));
            g.ids.push(ActorId(c as u32));
            g.inputs.push(input);
            g.intents.push(intent);
        }
        g
    }

    /// The request: members in ascending vehicle id; an edge for every pair whose plans come
    /// within the conflict threshold (pairwise safety < 0.75), and the worst pair's when none
    /// does (a group always has one).
    fn request(&self) -> NegotiationRequest<'_> {
        let members: Vec<Member<'_>> = (0..self.routes.len())
            .map(|k| {
                let route = &self.routes[k];
                let s = self.inputs[k].s;
                Member {
                    vehicle: self.ids[k],
                    name: &self.names[k],
                    pos: route.path.point_at(s),
                    heading: route.path.heading_at(s),
                    speed: self.inputs[k].speed,
                    intent: self.intents[k],
                    route,
                    planner: self.inputs[k],
                    plan: &self.plans[k],
                    observation: &[],
                }
            })
            .collect();
        let mut edges = Vec::new();
        for i in 0..members.len() {
            for j in i + 1..members.len() {
                if let Some(ap) = closest_approach(&self.plans[i], &self.plans[j]) {
                    edges.push(ConflictEdge { i, j, safety: pairwise_safety(ap.d_min), approach: ap });
                }
            }
        }
        let worst = edges.iter().min_by(|a, b| a.safety.total_cmp(&b.safety)).cloned();
        edges.retain(|e| e.safety < 0.75);
        if edges.is_empty() {
            edges.extend(worst);
        }
        NegotiationRequest { time: self.time, members, edges, planner: &PLANNER, budget_s: None, time_limit: None }
    }
}

// ---------------------------------------------------------------------------------------------
// Negotiation settings

#[derive(Debug, Clone)]
struct Settings {
    variant: Variant,
    params: NegotiationParams,
    seed: u64,
    bias: f64,
}

fn settings() -> impl Strategy<Value = Settings> {
    (
        prop::sample::select(vec![Variant::Single, Variant::Lmin, Variant::LminEsrm, Variant::Colmin]),
        1..=8usize,
        prop_oneof![8 => 1..=4usize, 1 => Just(0usize)],
        prop_oneof![3 => Just(0.85), 1 => 0.0..=1.0f64, 1 => Just(1.0)],
        0..=3usize,
        any::<bool>(),
        any::<u64>(),
        0.0..=1.0f64,
        prop::sample::select(vec![StopRule::Exhausted, StopRule::Tau, StopRule::Reachable, StopRule::NoGain]),
    )
        .prop_map(|(variant, k, max_rounds, tau, deep_after, model_feedback, seed, bias, stop)| {
            let params = NegotiationParams {
                candidates: k,
                max_rounds,
                tau,
                deep_after,
                feedback: if model_feedback { FeedbackMode::Model } else { FeedbackMode::Rules },
                stop,
                ..NegotiationParams::default()
            };
            Settings { variant, params, seed, bias }
        })
}

// ---------------------------------------------------------------------------------------------
// A garbage model

/// Vehicle keys a confused model might write: the group's, other cars', mangled ones.
const KEYS: &[&str] = &["cav1", "cav2", "cav3", "cav4", "cav5", "cav9", "CAV 2", "Cav_3", " cav1 ", "obstacle#0", ""];
/// Intent values: legal, legal in odd case, illegal, not strings.
fn intent_value() -> impl Strategy<Value = Value> {
    prop_oneof![
        prop::sample::select(vec!["STOP", "SLOWER", "KEEP", "FASTER"]).prop_map(Value::from),
        prop::sample::select(vec!["faster", " keep ", "Stop", "REVERSE", "FLY", "", "KEEP KEEP"]).prop_map(Value::from),
        Just(json!(3)),
        Just(Value::Null),
        Just(json!(["STOP"])),
    ]
}
fn number_value() -> impl Strategy<Value = Value> {
    prop_oneof![
        (-1000i64..1000).prop_map(Value::from),
        (-1e6..1e6f64).prop_map(Value::from),
        prop::sample::select(vec![0.0, 85.0, 100.0, 100.5, 1e308, -1e308, f64::MIN_POSITIVE]).prop_map(Value::from),
        prop::sample::select(vec!["85", "85%", " 140% ", "NaN", "inf", "-inf", "high", "", "1e999"])
            .prop_map(Value::from),
        Just(Value::Null),
        Just(json!(true)),
        Just(json!({"score": 90})),
    ]
}
fn text_value() -> impl Strategy<Value = Value> {
    prop_oneof![
        "[a-z ]{0,20}".prop_map(Value::from),
        any::<String>().prop_map(Value::from),
        Just(Value::from("cav2 must yield to cav1.")),
        Just(Value::from("cav9 must yield to cav1 and cav1 must yield to cav2")),
        Just(Value::from("x".repeat(700))),
        Just(Value::Null),
        Just(json!(42)),
    ]
}
fn plan_value() -> impl Strategy<Value = Value> {
    prop_oneof![
        8 => prop::collection::vec((prop::sample::select(KEYS.to_vec()), intent_value()), 0..6).prop_map(|kv| {
            Value::Object(kv.into_iter().map(|(k, v)| (k.to_string(), v)).collect())
        }),
        1 => Just(json!("all STOP")),
        1 => Just(json!([["cav1", "STOP"]])),
    ]
}

/// The contents of a shaped answer; rendered as the JSON of whatever role asks.
#[derive(Debug, Clone)]
struct Shaped {
    plans: Vec<Value>,
    intents: Vec<Value>,
    strategies: Vec<Value>,
    texts: Vec<Value>,
    number: Value,
    /// Wrong top-level key names (`message`, `candidate`, ...).
    misnamed: bool,
}

fn shaped() -> impl Strategy<Value = Shaped> {
    (
        prop::collection::vec(plan_value(), 0..6),
        prop::collection::vec(intent_value(), 0..6),
        prop::collection::vec(
            prop_oneof![
                prop::sample::select(vec!["aggressive", "safe", "compromise", "alternative", "cooperative"])
                    .prop_map(Value::from),
                prop::sample::select(vec!["SAFE!", "yield", "", "aggressive-ish"]).prop_map(Value::from),
                Just(Value::Null),
            ],
            0..6,
        ),
        prop::collection::vec(text_value(), 0..4),
        number_value(),
        prop::bool::weighted(0.1),
    )
        .prop_map(|(plans, intents, strategies, texts, number, misnamed)| Shaped {
            plans,
            intents,
            strategies,
            texts,
            number,
            misnamed,
        })
}

impl Shaped {
    fn render(&self, role: Role) -> Value {
        let key = |good: &str, bad: &str| if self.misnamed { bad.to_string() } else { good.to_string() };
        let text = |k: usize| self.texts.get(k).cloned().unwrap_or(Value::Null);
        let n = self.plans.len().max(self.intents.len()).max(self.strategies.len());
        match role {
            Role::Negotiator => {
                let messages: Vec<Value> = (0..n)
                    .map(|k| {
                        json!({
                            "strategy": self.strategies.get(k).cloned().unwrap_or(Value::Null),
                            "my_intent": self.intents.get(k).cloned().unwrap_or(Value::Null),
                            "others": self.plans.get(k).cloned().unwrap_or(Value::Null),
                            "text": text(k),
                        })
                    })
                    .collect();
                json!({ key("messages", "message"): messages })
            }
            Role::Candidates => {
                // Bare plans, and every other one in the older form with its plan under `plan`.
                let c: Vec<Value> = self
                    .plans
                    .iter()
                    .enumerate()
                    .map(|(k, p)| if k % 2 == 0 { p.clone() } else { json!({"plan": p, "reason": text(k)}) })
                    .collect();
                json!({ key("candidates", "plans"): c })
            }
            Role::Consensus => {
                let one = json!({"analysis": text(0), key("score", "rating"): self.number});
                // One score per plan (as many as the answer has plans), or a lone object.
                if self.plans.len().is_multiple_of(2) {
                    json!({ key("scores", "ratings"): vec![one; self.plans.len()] })
                } else {
                    one
                }
            }
            Role::ShallowReflection => {
                if self.texts.len() == 1 {
                    json!({ key("feedback", "feedbacks"): text(0) })
                } else {
                    json!({ key("feedback", "feedbacks"): self.texts })
                }
            }
            Role::DeepReflection => {
                json!({"mistake": text(1), key("new_rule", "rule"): text(0), "trend_analysis": text(2)})
            }
        }
    }
}

/// How a model's text is mangled around (or inside) its JSON.
#[derive(Debug, Clone, Copy)]
enum Wrap {
    Plain,
    Fenced,
    Prose,
    /// Cut after this fraction of the text.
    Truncated(f64),
    TrailingComma,
    SingleQuotes,
}

fn wrap() -> impl Strategy<Value = Wrap> {
    prop_oneof![
        4 => Just(Wrap::Plain),
        1 => Just(Wrap::Fenced),
        1 => Just(Wrap::Prose),
        1 => (0.0..1.0f64).prop_map(Wrap::Truncated),
        1 => Just(Wrap::TrailingComma),
        1 => Just(Wrap::SingleQuotes),
    ]
}

fn apply(w: Wrap, json: &str) -> String {
    match w {
        Wrap::Plain => json.to_string(),
        Wrap::Fenced => format!("```json\n{json}\n```"),
        Wrap::Prose => format!("Sure! Here is my answer:\n{json}\nHope this helps {{not json}}"),
        Wrap::Truncated(f) => {
            let mut cut = (json.len() as f64 * f) as usize;
            while !json.is_char_boundary(cut) {
                cut -= 1;
            }
            json[..cut].to_string()
        }
        Wrap::TrailingComma => json.replacen('}', ",}", 1),
        Wrap::SingleQuotes => json.replace('"', "'"),
    }
}

/// One garbage answer.
#[derive(Debug, Clone)]
enum Answer {
    /// Any text at all.
    Text(String),
    /// JSON of the asking role's shape with random contents, mangled.
    Shaped(Shaped, Wrap),
    /// Some JSON of the wrong shape.
    Json(Value),
    /// The model fails.
    Error(u8),
}

fn answer() -> impl Strategy<Value = Answer> {
    prop_oneof![
        2 => any::<String>().prop_map(Answer::Text),
        1 => prop::sample::select(vec!["", " ", "{", "[", "{}", "[]", "null", "```json\n```", "{\"a\": }", "\u{feff}{}"])
            .prop_map(|s| Answer::Text(s.to_string())),
        1 => prop::sample::select(vec![
            // Over the 64 KiB the reader accepts; deeply nested; nested and cut off.
            format!("{{\"score\": 90, \"pad\": \"{}\"}}", "x".repeat(70 * 1024)),
            format!("{}{}", "[".repeat(5000), "]".repeat(5000)),
            format!("{{\"candidates\": {}", "[{\"plan\": ".repeat(3000)),
        ])
        .prop_map(Answer::Text),
        6 => (shaped(), wrap()).prop_map(|(s, w)| Answer::Shaped(s, w)),
        1 => prop_oneof![Just(json!(null)), Just(json!([1, 2])), Just(json!({"messages": 3})), text_value()]
            .prop_map(Answer::Json),
        1 => (0..4u8).prop_map(Answer::Error),
    ]
}

/// A model that gives the answers it was built with, in turn (cycling), whatever it is asked.
struct Garbage {
    answers: Vec<Answer>,
    next: AtomicUsize,
    /// How many errors it returned, by role.
    errors: std::sync::Mutex<std::collections::BTreeMap<String, u64>>,
}

impl ChatModel for Garbage {
    fn name(&self) -> &str {
        "garbage"
    }
    fn chat(&self, request: &ChatRequest) -> Result<ChatResponse, ChatError> {
        let k = self.next.fetch_add(1, Ordering::Relaxed);
        let text = match &self.answers[k % self.answers.len()] {
            Answer::Text(t) => t.clone(),
            Answer::Shaped(s, w) => apply(*w, &s.render(request.role).to_string()),
            Answer::Json(v) => v.to_string(),
            Answer::Error(e) => {
                *self.errors.lock().expect("not poisoned").entry(request.role.as_str().to_string()).or_default() += 1;
                return Err(match e {
                    0 => ChatError::Timeout("no answer".into()),
                    1 => ChatError::Unavailable("gone".into()),
                    2 => ChatError::Refused("no".into()),
                    _ => ChatError::BadResponse("???".into()),
                });
            }
        };
        let completion_tokens = text.len() as u64 / 4;
        Ok(ChatResponse {
            text,
            usage: Usage { prompt_tokens: 10, completion_tokens },
            usage_source: UsageSource::Estimated,
            model: "garbage".into(),
        })
    }
}

// ---------------------------------------------------------------------------------------------
// The checks

/// What a coordination promises, read from its transcript:
/// - the joint plan gives every member exactly one intent and names no one else, the
///   transcript's `chosen` intent;
/// - `chosen` (with `chosen_scores`) is the best candidate of some round: the first round's
///   best candidate that reaches the highest total of all rounds, so no candidate of any round
///   scores higher (the best so far never decreases: a worse later round never replaces it);
///   with no round at all (max_rounds 0), it is the members' own intents with all-zero scores;
/// - every round: every member speaks (1 to K messages), 1 to K distinct candidates, each an
///   intent for every member and no one else, scores in [0, 1] with total = wS S + wE E + wC C,
///   `best` the first candidate of highest total; a round whose candidate step fell back (a
///   recorded `candidates` fallback) evaluated exactly the all-KEEP plan;
/// - the negotiation stops at the first round whose best so far reaches tau (`converged` iff the
///   chosen total reaches tau), runs at most R_max rounds, and all R_max unless converged (or,
///   for single, no feedback was left);
/// - every fallback is recorded, once, as a repair: the per-role fallback counts equal the
///   fallback repairs.
fn check_coordination(
    group: &Group,
    request: &NegotiationRequest,
    s: &Settings,
    coordination: &colmin_negotiate::Coordination,
) -> Result<Transcript, TestCaseError> {
    let p = &s.params;
    let t: Transcript = serde_json::from_value(coordination.transcript.clone())
        .map_err(|e| TestCaseError::fail(format!("transcript does not read back: {e}")))?;
    let names: BTreeSet<&str> = group.names.iter().map(String::as_str).collect();
    prop_assert_eq!(&t.members, &group.names);
    // The joint plan: every member, valid intents, those of `chosen`.
    let plan_ids: Vec<ActorId> = coordination.plan.0.keys().copied().collect();
    prop_assert_eq!(&plan_ids, &group.ids, "joint plan members");
    for (m, name) in request.members.iter().zip(&group.names) {
        prop_assert_eq!(coordination.plan.get(m.vehicle), t.chosen.get(name).copied(), "{}", name);
    }
    prop_assert_eq!(t.chosen.keys().map(String::as_str).collect::<BTreeSet<_>>(), names.clone());

    let k = if s.variant == Variant::Single { 1 } else { p.candidates };
    let covers = |plan: &NamedPlan| plan.keys().map(String::as_str).collect::<BTreeSet<_>>() == names;
    let mut best_so_far = f64::NEG_INFINITY;
    let mut chosen_round: Option<usize> = None;
    for (r, round) in t.rounds.iter().enumerate() {
        prop_assert_eq!(round.index, r);
        // Every member speaks, in an order that is a permutation of the group.
        prop_assert_eq!(round.order.iter().map(String::as_str).collect::<BTreeSet<_>>(), names.clone());
        prop_assert_eq!(round.order.len(), names.len());
        for name in &group.names {
            let said = round.proposals.iter().filter(|m| &m.vehicle == name).count();
            prop_assert!((1..=k).contains(&said), "round {r}: {name} sent {said} messages, K {k}");
        }
        // Candidates.
        let c = &round.candidates;
        prop_assert!(!c.is_empty() && c.len() <= k, "round {r}: {} candidates, K {k}", c.len());
        for (i, x) in c.iter().enumerate() {
            prop_assert!(covers(&x.plan), "round {r} candidate {i} does not cover the group: {:?}", x.plan);
            prop_assert!(c[..i].iter().all(|y| y.plan != x.plan), "round {r}: duplicate candidate {i}");
            let sc = &x.scores;
            for v in [sc.safety, sc.efficiency, sc.consensus, sc.total] {
                prop_assert!(v.is_finite() && (0.0..=1.0 + 1e-12).contains(&v), "round {r} candidate {i}: {sc:?}");
            }
            prop_assert!((sc.total - p.total(sc.safety, sc.efficiency, sc.consensus)).abs() < 1e-12);
        }
        let top = c.iter().map(|x| x.scores.total).fold(f64::NEG_INFINITY, f64::max);
        prop_assert!(round.best < c.len(), "round {r}: best {} of {}", round.best, c.len());
        prop_assert_eq!(c[round.best].scores.total, top, "round {}: best is not the highest total", r);
        prop_assert!(c[..round.best].iter().all(|x| x.scores.total < top), "round {r}: best is not the first");
        let fell_back = t.repairs.iter().any(|x| x.fallback && x.role == "candidates" && x.round == r);
        if fell_back {
            prop_assert_eq!(c.len(), 1);
            prop_assert!(c[0].plan.values().all(|i| *i == SpeedIntent::Keep), "round {r}: fallback not all KEEP");
        }
        // Best so far and the stopping rule.
        if top > best_so_far {
            best_so_far = top;
            chosen_round = Some(r);
        }
        if r + 1 < t.rounds.len() {
            prop_assert!(best_so_far < p.tau, "round {r} reached tau {} ({best_so_far}) but went on", p.tau);
        }
    }
    prop_assert!(t.rounds.len() <= p.max_rounds);
    match chosen_round {
        Some(r) => {
            let best = &t.rounds[r].candidates[t.rounds[r].best];
            prop_assert_eq!(&t.chosen, &best.plan, "chosen is not the best candidate (round {})", r);
            prop_assert_eq!(&t.chosen_scores, &best.scores);
        }
        None => {
            // No round ran: the recorded fallback is every member's own intent, scored 0.
            prop_assert!(t.rounds.is_empty());
            for (name, i) in group.names.iter().zip(&group.intents) {
                prop_assert_eq!(t.chosen.get(name), Some(&i.speed));
            }
            prop_assert_eq!(t.chosen_scores.total, 0.0);
        }
    }
    prop_assert_eq!(t.converged, t.chosen_scores.total >= p.tau);
    check_bound_and_stop(request, s, &t)?;
    // Every fallback is recorded as a repair, once.
    let mut recorded = std::collections::BTreeMap::<String, u64>::new();
    for x in t.repairs.iter().filter(|x| x.fallback) {
        *recorded.entry(x.role.clone()).or_default() += 1;
    }
    prop_assert_eq!(&recorded, &t.accounting.fallbacks);
    let stats = coordination.stats.as_ref().ok_or_else(|| TestCaseError::fail("no stats"))?;
    prop_assert_eq!(stats.rounds, t.rounds.len() as u64);
    Ok(t)
}

/// No candidate of any round scores above the evaluator's bound on what the best joint plan
/// could (consensus counted 1), and a negotiation that stopped before R_max rounds without
/// reaching tau did so where its stopping rule says.
fn check_bound_and_stop(request: &NegotiationRequest, s: &Settings, t: &Transcript) -> Result<(), TestCaseError> {
    let p = &s.params;
    let bound = colmin_negotiate::evaluator::Evaluator::new(request).best_possible(p).total;
    for round in &t.rounds {
        for x in &round.candidates {
            let perfect = p.total(x.scores.safety, x.scores.efficiency, 1.0);
            prop_assert!(perfect <= bound + 1e-12, "a candidate {perfect} above the bound {bound}");
        }
    }
    if !t.converged && s.variant != Variant::Single && t.rounds.len() < p.max_rounds {
        // Stopped early without reaching tau: only where the stopping rule says so.
        match p.stop {
            StopRule::Exhausted => prop_assert!(t.chosen_scores.total >= bound, "stopped early below the bound"),
            StopRule::Reachable => {
                prop_assert!(bound < p.tau, "stopped early with tau reachable");
                prop_assert!(t.chosen_scores.safety >= p.settled_safety, "stopped early on an unsettled plan");
            }
            StopRule::NoGain => {}
            StopRule::Tau => prop_assert!(false, "stopped early without reaching tau"),
        }
    }
    Ok(())
}

fn negotiation(s: &Settings, models: RoleModels) -> ModelNegotiation {
    ModelNegotiation::new(s.variant, models, s.params.clone(), s.seed)
}

fn embedded(bias: f64) -> Arc<dyn ChatModel> {
    Arc::new(EmbeddedModel::new(EmbeddedParams { self_priority_bias: bias, ..Default::default() }))
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(128), failure_persistence: None, ..ProptestConfig::default() })]

    /// With the embedded model: the executed joint plan is the best candidate some round
    /// evaluated, every member gets a valid intent, the best-so-far total never decreases, the
    /// stopping rule and the records hold (see `check_coordination`), and the embedded model
    /// never needs a fallback.
    #[test]
    fn embedded_negotiation_executes_its_best_candidate_and_gives_every_member_an_intent(
        g in group_spec(),
        s in settings(),
    ) {
        let group = Group::build(&g);
        let request = group.request();
        let mut n = negotiation(&s, RoleModels::all(embedded(s.bias)));
        let c = n.coordinate(&request).ok_or_else(|| TestCaseError::fail("no coordination"))?;
        let t = check_coordination(&group, &request, &s, &c)?;
        prop_assert!(t.repairs.iter().all(|r| !r.fallback), "{:?}", t.repairs);
    }

    /// With a garbage model (random text, mangled JSON of every shape, errors) for some or all
    /// roles, the rest embedded: nothing panics, every promise of `check_coordination` holds
    /// (the executed plan is a candidate some round evaluated, possibly the recorded all-KEEP
    /// fallback, or, with no round, the recorded own-intent fallback), and every model error
    /// was replaced by a recorded fallback of its role.
    #[test]
    fn garbage_model_answers_never_break_the_negotiations_promises(
        g in group_spec(),
        s in settings(),
        answers in prop::collection::vec(answer(), 1..12),
        garbage_roles in prop::collection::vec(prop::bool::weighted(0.7), 5),
    ) {
        let group = Group::build(&g);
        let request = group.request();
        let model = Arc::new(Garbage { answers, next: AtomicUsize::new(0), errors: Default::default() });
        let garbage: Arc<dyn ChatModel> = model.clone();
        let pick = |k: usize| if garbage_roles[k] { garbage.clone() } else { embedded(s.bias) };
        let models = RoleModels {
            negotiator: pick(0),
            candidates: pick(1),
            consensus: pick(2),
            shallow: pick(3),
            deep: pick(4),
        };
        let mut n = negotiation(&s, models);
        let c = n.coordinate(&request).ok_or_else(|| TestCaseError::fail("no coordination"))?;
        let t = check_coordination(&group, &request, &s, &c)?;
        // Every model error was replaced by a recorded fallback.
        for (role, errors) in model.errors.lock().expect("not poisoned").iter() {
            let fallbacks = t.accounting.fallbacks.get(role).copied().unwrap_or(0);
            prop_assert!(fallbacks >= *errors, "{role}: {errors} errors, {fallbacks} fallbacks recorded");
        }
    }
}
