//! # colmin-negotiate
//!
//! The seam where a conflict group goes in and a joint plan comes out, and the methods that fill
//! it. A [`Coordinator`] gets a [`NegotiationRequest`] (the group's members with their
//! states, initial intents, routes, plans and observations, and the conflict edges among them)
//! and answers with a [`Coordination`]: a [`JointPlan`] and a transcript of how it came about.
//!
//! Methods:
//! - `none`: no coordination; every CAV keeps its own intent.
//! - `rule`: CoLMDriver's rule-based baseline: in each group the CAV nearest the conflict point
//!   gets FASTER, the others STOP.
//! - `single`, `lmin`, `lmin+esrm`, `colmin`: the model-driven negotiation ([`lmin`]), from
//!   CoLMDriver's single-intent negotiation to the full CoLMIN (LMin + ESRM + LDRM);
//! - `search`: enumeration of joint intents under the evaluator ([`search`]).
//!
//! The model-driven methods talk to a [`colmin_llm::ChatModel`] per role ([`Backends`]); the
//! default is the embedded rule-based model ([`embedded`]), which is not a language model; the
//! reference negotiators `random`, `aggressive` and `timid` ([`reference`](mod@reference)) answer from the
//! prompt alone, as fixed points to place a language model against. The
//! crate speaks no HTTP, reads no files and runs no inference engine: servers, GGUF models and
//! the record/replay cache are built from the configuration by `colmin-models`. Inside, the
//! prompts are built and read back in [`prompts`], ESRM's rules are [`esrm`], and every
//! deterministic draw hashes with [`hash`].
//!
//! ```
//! let m = colmin_negotiate::coordinator("rule").unwrap();
//! assert_eq!(m.name(), "rule");
//! assert!(colmin_negotiate::coordinator("telepathy").is_err());
//! ```

pub mod aggregate;
pub mod context;
pub mod embedded;
pub mod esrm;
pub mod evaluator;
pub mod hash;
pub mod lmin;
pub mod params;
pub mod parse;
pub mod perf;
pub mod prompts;
pub mod protocol;
pub mod reference;
pub mod schemas;
pub mod search;
#[cfg(any(test, feature = "test-support"))]
pub mod testing;

pub use embedded::{EmbeddedModel, EmbeddedParams};
pub use lmin::{ModelNegotiation, RoleModels, Variant};
pub use params::{
    ApplyMode, CandidatePlans, Interim, LateHold, LateReversal, LateRounds, NegotiateOn, NegotiationParams, Speaking,
    StopRule,
};

use colmin_drive::conflict::ConflictEdge;
use colmin_drive::planner::{Plan, PlannerInput, PlannerParams};
use colmin_drive::{Intent, JointPlan, SpeedIntent};
use colmin_sim::observation::ObservedObject;
use colmin_sim::{ActorId, Route, Vec2};
use serde::Serialize;

/// One member of a conflict group, as the negotiation sees it.
#[derive(Debug, Clone)]
pub struct Member<'a> {
    pub vehicle: ActorId,
    /// `cav1`, `cav2`, ...
    pub name: &'a str,
    pub pos: Vec2,
    pub heading: f64,
    pub speed: f64,
    /// The initial intent from its own observation.
    pub intent: Intent,
    pub route: &'a Route,
    /// The planner's inputs for this vehicle now (so candidates can be re-planned).
    pub planner: PlannerInput,
    /// Its plan in the planning bank.
    pub plan: &'a Plan,
    /// Its (V2X-merged) observation.
    pub observation: &'a [ObservedObject],
}

impl<'a> Member<'a> {
    /// A member standing at the start of its route with the planner's speed and no observation
    /// (for tests and benchmarks of the negotiation on hand-built groups).
    pub fn at_route_start(
        vehicle: ActorId,
        name: &'a str,
        route: &'a Route,
        plan: &'a Plan,
        planner: PlannerInput,
        intent: Intent,
    ) -> Self {
        Member {
            vehicle,
            name,
            pos: route.path.start(),
            heading: route.path.heading_at(0.0),
            speed: planner.speed,
            intent,
            route,
            planner,
            plan,
            observation: &[],
        }
    }
}

/// A conflict group to coordinate.
#[derive(Debug, Clone)]
pub struct NegotiationRequest<'a> {
    /// Simulated time, seconds.
    pub time: f64,
    /// Members, in ascending vehicle id.
    pub members: Vec<Member<'a>>,
    /// Conflict edges, with `i` and `j` indexing `members`.
    pub edges: Vec<ConflictEdge>,
    pub planner: &'a PlannerParams,
    /// How long the plan stays useful, seconds from `time` (the loop sets it to the time left
    /// to the worst conflict's closest approach): a model call that cannot answer within it is
    /// not waited for. `None`: no limit beyond the backends' own timeouts.
    pub budget_s: Option<f64>,
    /// How long the plan stays of use in the negotiation's own time, and how that time passes
    /// (`negotiation.late_rounds`): a round whose plan could not arrive within it is not
    /// started. `None` (ideal latency, or a caller without a clock): every round runs.
    pub time_limit: Option<TimeLimit>,
}

/// How long a negotiation's plan stays of use, seconds from the negotiation's start (the loop
/// sets it to the worst conflict's closest approach), and the clock its rounds are timed by.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimeLimit {
    pub useful_s: f64,
    pub clock: RoundClock,
}

/// How a negotiation's time passes: the clock the loop times its plans' arrivals by, and the
/// one its time limit is counted on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoundClock {
    /// How long its model calls take.
    pub calls: CallTime,
    /// A fixed cost per round, seconds (the V2X link's delay, there and back).
    pub per_round_s: f64,
}

/// How long a negotiation's model calls take in its time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CallTime {
    /// No time (`ideal` latency).
    None,
    /// The wall time they took (`realtime` latency, `colmin serve`'s budget).
    Wall,
    /// Modelled from the negotiation's figures (`modelled` latency).
    Modelled(LatencyModel),
}

impl RoundClock {
    /// Whether any time passes on it: a clock of no call time and no cost per round keeps every
    /// negotiation at 0 s.
    pub fn passes_time(&self) -> bool {
        self.calls != CallTime::None || self.per_round_s > 0.0
    }

    /// Seconds of a negotiation whose figures so far are `stats` (none: no round ran) and
    /// that has taken `wall_s` of wall time: its calls' time, and the fixed cost of each of its
    /// rounds (at least one: a negotiation's messages go out once even when no round ran).
    pub fn seconds(&self, stats: Option<&NegotiationStats>, wall_s: f64) -> f64 {
        let calls = match (self.calls, stats) {
            (CallTime::Wall, _) => wall_s,
            (CallTime::Modelled(model), Some(st)) => model.calls_s(st),
            (CallTime::Modelled(_), None) | (CallTime::None, _) => 0.0,
        };
        if self.per_round_s > 0.0 {
            calls + self.per_round_s * stats.map_or(1, |st| st.rounds.max(1)) as f64
        } else {
            calls
        }
    }
}

/// Simulated seconds of a negotiation's model calls from its figures: the `[latency]`
/// profile's rates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LatencyModel {
    /// Prompt tokens per second (prefill).
    pub prefill_tokens_per_s: f64,
    /// Prompt tokens per second of a prefix the server's cache holds.
    pub cached_prefill_tokens_per_s: f64,
    /// Completion tokens per second (decode).
    pub decode_tokens_per_s: f64,
    /// Fixed cost of one model call, seconds.
    pub per_call_s: f64,
}

impl LatencyModel {
    /// Seconds of the model calls on a negotiation's critical path: its prompt tokens at the
    /// prefill rate, the cached prefix among them at the cached rate, its completion tokens at
    /// the decode rate, and the fixed cost of each call.
    pub fn calls_s(&self, st: &NegotiationStats) -> f64 {
        let cached = st.critical_cached_prompt_tokens.min(st.critical_prompt_tokens);
        (st.critical_prompt_tokens - cached) as f64 / self.prefill_tokens_per_s.max(1e-9)
            + cached as f64 / self.cached_prefill_tokens_per_s.max(1e-9)
            + st.critical_completion_tokens as f64 / self.decode_tokens_per_s.max(1e-9)
            + st.critical_calls as f64 * self.per_call_s
    }
}

impl NegotiationRequest<'_> {
    /// The edge with the lowest pairwise safety.
    pub fn worst_edge(&self) -> Option<&ConflictEdge> {
        self.edges.iter().min_by(|a, b| a.safety.total_cmp(&b.safety))
    }
}

/// A coordination result.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Coordination {
    pub plan: JointPlan,
    /// How the plan came about (method-specific, recorded in the results).
    pub transcript: serde_json::Value,
    /// Process figures of a model-driven negotiation.
    pub stats: Option<NegotiationStats>,
    /// The best plan so far at the end of each round, with the figures accumulated up to then
    /// (what an anytime negotiation applies round by round); empty for methods without rounds.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub rounds: Vec<RoundPlan>,
}

/// The best plan so far when one round of a negotiation ended.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RoundPlan {
    /// The round's index (0 for the first).
    pub round: usize,
    pub plan: JointPlan,
    /// The negotiation's figures from its start to this round's end (its critical path gives
    /// the round's arrival time in modelled latency).
    pub stats: NegotiationStats,
    /// Wall seconds from the negotiation's start to this round's end (realtime latency; not
    /// reproducible, never written to results).
    #[serde(skip)]
    pub wall_s: f64,
}

/// Process figures of one negotiation (summed over an episode's negotiations in its results).
#[derive(Debug, Clone, PartialEq, Default, Serialize, serde::Deserialize)]
pub struct NegotiationStats {
    pub negotiations: u64,
    pub rounds: u64,
    /// Negotiations whose best-so-far reached tau.
    pub converged: u64,
    /// Vehicles that kept their decision although the last feedback said to change it.
    pub overconfident: u64,
    pub prompt_tokens: u64,
    pub completion_tokens: u64,
    pub calls: u64,
    /// Tokens and calls on the critical path (concurrent calls counted once, as their longest).
    #[serde(default)]
    pub critical_prompt_tokens: u64,
    #[serde(default)]
    pub critical_completion_tokens: u64,
    #[serde(default)]
    pub critical_calls: u64,
    /// Prompt tokens a prefix cache holds, of every call and of the critical path's (part of
    /// the prompt tokens above; which calls count as hitting: [`lmin`]).
    #[serde(default)]
    pub cached_prompt_tokens: u64,
    #[serde(default)]
    pub critical_cached_prompt_tokens: u64,
    /// Fallbacks by role.
    pub fallbacks: std::collections::BTreeMap<String, u64>,
    /// Repairs (fixed answers, not fallbacks).
    pub repairs: u64,
    /// Negotiations by how their token counts were obtained (`server`, `counted`, `estimated`).
    #[serde(default)]
    pub usage_sources: std::collections::BTreeMap<String, u64>,
    /// Fallbacks by role and reason (`negotiator: model error: timed out`; numbers and quoted
    /// details left out, so that alike failures count together).
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub fallback_reasons: std::collections::BTreeMap<String, u64>,
    /// Negotiations in which every model call fell back (their answers could not be used).
    #[serde(default, skip_serializing_if = "is_zero_u64")]
    pub all_failed: u64,
    /// Negotiations that ended before R_max rounds and short of tau because their next round
    /// could not have ended while the plan was still of use (`negotiation.late_rounds`).
    #[serde(default, skip_serializing_if = "is_zero_u64")]
    pub out_of_time: u64,
}

fn is_zero_u64(x: &u64) -> bool {
    *x == 0
}

/// A fallback's reason with its details left out: the text before the first `(`, quote or
/// `{`, with every run of digits written `N` (`model error: timed out after 3.2 s` becomes
/// `model error: timed out after N.N s`) except inside a URL, which names the server and is
/// kept, at most 80 characters, so that alike failures are counted together.
pub fn reason_class(reason: &str) -> String {
    let end = reason.find(['(', '"', '`', '{']).unwrap_or(reason.len());
    let mut s = String::new();
    for (i, word) in reason[..end].split(' ').enumerate() {
        if i > 0 {
            s.push(' ');
        }
        if word.contains("://") {
            s.push_str(word);
            continue;
        }
        for c in word.chars() {
            if !c.is_ascii_digit() {
                s.push(c);
            } else if !s.ends_with('N') {
                s.push('N');
            }
        }
    }
    let s: String = s.chars().take(80).collect();
    let s = s.trim_end_matches([' ', ':', ',', ';', '-']).trim_start();
    if s.is_empty() {
        "unknown".into()
    } else {
        s.to_string()
    }
}

#[cfg(test)]
mod reason_class_tests {
    use super::reason_class;

    #[test]
    fn a_reason_class_counts_alike_failures_together_and_keeps_the_server_url() {
        assert_eq!(
            reason_class("model error: timed out after 3.2 s (attempt 2)"),
            "model error: timed out after N.N s"
        );
        assert_eq!(
            reason_class("model error: no answer within the budget from http://127.0.0.1:8766/v1/chat"),
            "model error: no answer within the budget from http://127.0.0.1:8766/v1/chat"
        );
        assert_eq!(reason_class("unusable answer {\"x\": 1}"), "unusable answer");
        assert_eq!(reason_class("(nothing)"), "unknown");
    }
}

impl NegotiationStats {
    /// Adds another negotiation's figures.
    pub fn add(&mut self, o: &NegotiationStats) {
        self.negotiations += o.negotiations;
        self.rounds += o.rounds;
        self.converged += o.converged;
        self.overconfident += o.overconfident;
        self.prompt_tokens += o.prompt_tokens;
        self.completion_tokens += o.completion_tokens;
        self.calls += o.calls;
        self.critical_prompt_tokens += o.critical_prompt_tokens;
        self.critical_completion_tokens += o.critical_completion_tokens;
        self.critical_calls += o.critical_calls;
        self.cached_prompt_tokens += o.cached_prompt_tokens;
        self.critical_cached_prompt_tokens += o.critical_cached_prompt_tokens;
        self.repairs += o.repairs;
        for (k, v) in &o.fallbacks {
            *self.fallbacks.entry(k.clone()).or_default() += v;
        }
        for (k, v) in &o.usage_sources {
            *self.usage_sources.entry(k.clone()).or_default() += v;
        }
        for (k, v) in &o.fallback_reasons {
            *self.fallback_reasons.entry(k.clone()).or_default() += v;
        }
        self.all_failed += o.all_failed;
        self.out_of_time += o.out_of_time;
    }
}

/// A coordination method: a group goes in, a joint plan (or nothing: keep own intents) comes out.
pub trait Coordinator: Send {
    /// The method's name, as on the command line.
    fn name(&self) -> &str;
    /// Coordinates a group; `None` leaves every member with its own intent.
    fn coordinate(&mut self, request: &NegotiationRequest) -> Option<Coordination>;
    /// Whether the method exchanges messages at all (false for no coordination, whose groups
    /// are neither negotiated nor subject to V2X loss).
    fn negotiates(&self) -> bool {
        true
    }
    /// Whether its plans come from model calls, which take time where time passes (false for
    /// the rule-based methods, whose plans arrive at once): a negotiation on the states at
    /// arrival (`negotiation.states`) predicts them this far ahead only for such a method.
    fn calls_models(&self) -> bool {
        true
    }
}

/// Every CAV keeps its own intent.
#[derive(Debug)]
pub struct NoCoordination {
    /// The name in results (`none`).
    pub name: String,
}

impl Default for NoCoordination {
    fn default() -> Self {
        NoCoordination { name: "none".into() }
    }
}

impl Coordinator for NoCoordination {
    fn name(&self) -> &str {
        &self.name
    }
    fn coordinate(&mut self, _request: &NegotiationRequest) -> Option<Coordination> {
        None
    }
    fn negotiates(&self) -> bool {
        false
    }
    fn calls_models(&self) -> bool {
        false
    }
}

/// CoLMDriver's rule-based baseline (REFERENCE section 2): the CAV nearest the conflict point
/// gets FASTER, the others STOP.
#[derive(Debug)]
pub struct NearestGoesFirst {
    /// The name in results (`rule`).
    pub name: String,
}

impl Default for NearestGoesFirst {
    fn default() -> Self {
        NearestGoesFirst { name: "rule".into() }
    }
}

/// Distance along a member's route from where it is to the point of its route nearest `p`
/// (zero once past it).
pub fn distance_to_point(m: &Member, p: Vec2) -> f64 {
    (m.route.path.project(p).s - m.planner.s).max(0.0)
}

impl Coordinator for NearestGoesFirst {
    fn name(&self) -> &str {
        &self.name
    }
    fn calls_models(&self) -> bool {
        false
    }
    fn coordinate(&mut self, request: &NegotiationRequest) -> Option<Coordination> {
        let edge = request.worst_edge()?;
        let point = edge.approach.point;
        let dists: Vec<f64> = request.members.iter().map(|m| distance_to_point(m, point)).collect();
        let first = (0..dists.len()).min_by(|&a, &b| dists[a].total_cmp(&dists[b]).then(a.cmp(&b)))?;
        let mut plan = JointPlan::default();
        for (k, m) in request.members.iter().enumerate() {
            plan.0.insert(m.vehicle, if k == first { SpeedIntent::Faster } else { SpeedIntent::Stop });
        }
        let transcript = serde_json::json!({
            "method": "rule",
            "conflict_point": [point.x, point.y],
            "distances": request.members.iter().zip(&dists).map(|(m, d)| serde_json::json!({"vehicle": m.name, "distance_m": (d * 100.0).round() / 100.0})).collect::<Vec<_>>(),
            "first": request.members[first].name,
        });
        Some(Coordination { plan, transcript, stats: None, rounds: Vec::new() })
    }
}

/// The methods known to this build.
pub const METHODS: &[&str] = &["none", "rule", "single", "lmin", "lmin+esrm", "colmin", "search"];

/// What the methods are configured with (the models of the roles are built apart: the run's
/// [`Backends`], which `colmin-models` builds from the configuration).
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MethodConfig {
    pub negotiation: NegotiationParams,
    pub embedded: EmbeddedParams,
}

/// The models of a run, built once and shared by every episode (so a server's bound on
/// requests in flight, and what it was found to support, hold across the whole benchmark).
/// [`Backends::embedded`] is the default; `colmin_models::ModelsConfig::build` builds any other.
#[derive(Clone)]
pub struct Backends {
    pub models: RoleModels,
}

impl std::fmt::Debug for Backends {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Backends {{ negotiator: {}, candidates: {}, consensus: {}, shallow: {}, deep: {} }}",
            self.models.negotiator.name(),
            self.models.candidates.name(),
            self.models.consensus.name(),
            self.models.shallow.name(),
            self.models.deep.name(),
        )
    }
}

impl Backends {
    /// The embedded model for every role.
    pub fn embedded(params: &EmbeddedParams) -> Backends {
        let m: std::sync::Arc<dyn colmin_llm::ChatModel> = std::sync::Arc::new(EmbeddedModel::new(params.clone()));
        Backends { models: RoleModels::all(m) }
    }
}

/// Why a method name was refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnknownMethod(pub String);

impl std::fmt::Display for UnknownMethod {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "unknown method `{}` (known methods: {}; model-driven ones also as NAME/k=1..8)",
            self.0,
            METHODS.join(", ")
        )
    }
}

impl std::error::Error for UnknownMethod {}

/// A coordinator by method name, with default parameters and the embedded model.
pub fn coordinator(method: &str) -> Result<Box<dyn Coordinator>, UnknownMethod> {
    let config = MethodConfig::default();
    coordinator_with(method, &config, 0, &Backends::embedded(&config.embedded))
}

/// How long a negotiation takes in simulated time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LatencyMode {
    /// No simulated time passes (the paper's default).
    #[default]
    Ideal,
    /// The negotiation's measured wall time passes while the vehicles keep their previous plans
    /// (not reproducible run to run).
    Realtime,
    /// Time from the negotiation's token counts and a throughput profile.
    Modelled,
}

impl LatencyMode {
    pub fn as_str(self) -> &'static str {
        match self {
            LatencyMode::Ideal => "ideal",
            LatencyMode::Realtime => "realtime",
            LatencyMode::Modelled => "modelled",
        }
    }
    pub fn parse(s: &str) -> Option<LatencyMode> {
        [LatencyMode::Ideal, LatencyMode::Realtime, LatencyMode::Modelled].into_iter().find(|m| m.as_str() == s)
    }
    /// Whether no simulated time passes (the default, left out of results files).
    pub fn is_ideal(&self) -> bool {
        *self == LatencyMode::Ideal
    }
}

/// Splits a method name with a candidate-count suffix, `colmin/k=2`, into the method and K.
pub fn split_method(method: &str) -> (&str, Option<usize>) {
    match method.split_once("/k=") {
        Some((m, k)) => match k.parse::<usize>() {
            Ok(k) if (1..=8).contains(&k) => (m, Some(k)),
            _ => (method, None),
        },
        None => (method, None),
    }
}

/// A coordinator by method name; `seed` seeds the models' draws (the episode's seed). A
/// model-driven method may carry a candidate count, `colmin/k=2` (the candidate ablation).
pub fn coordinator_with(
    method: &str,
    config: &MethodConfig,
    seed: u64,
    backends: &Backends,
) -> Result<Box<dyn Coordinator>, UnknownMethod> {
    let (base, k) = split_method(method);
    let mut config = config.clone();
    if let Some(k) = k {
        if !matches!(base, "single" | "lmin" | "lmin+esrm" | "colmin") {
            return Err(UnknownMethod(method.to_string()));
        }
        config.negotiation.candidates = k;
    }
    let variant = match base {
        "none" => return Ok(Box::new(NoCoordination { name: method.to_string() })),
        "rule" => return Ok(Box::new(NearestGoesFirst { name: method.to_string() })),
        "search" => {
            return Ok(Box::new(search::Search { params: config.negotiation.clone(), name: method.to_string() }))
        }
        "single" => Variant::Single,
        "lmin" => Variant::Lmin,
        "lmin+esrm" => Variant::LminEsrm,
        "colmin" => Variant::Colmin,
        other => return Err(UnknownMethod(other.to_string())),
    };
    let mut n = ModelNegotiation::new(variant, backends.models.clone(), config.negotiation.clone(), seed);
    n.name = method.to_string();
    Ok(Box::new(n))
}

#[cfg(test)]
mod tests {
    use super::*;
    use colmin_drive::conflict::closest_approach;
    use colmin_drive::planner::plan;
    use colmin_drive::Direction;
    use colmin_sim::builders::{four_way, JunctionParams};
    use colmin_sim::map::Turn;
    use colmin_sim::route::RouteCommand;

    #[test]
    fn rule_lets_the_vehicle_nearest_the_conflict_point_go_first() {
        let m = four_way(&JunctionParams::default()).unwrap();
        let straight = [RouteCommand::Turn { turn: Turn::Straight }];
        // Distances to the crossing at (5.25, 5.25): 15 + 10 + 5.25 = 30.25 m from the south, 30 + 10 - 5.25 = 34.75 m from the east.
        let r1 = Route::build(&m, "s_in_0", 65.0, &straight, None).unwrap();
        let r2 = Route::build(&m, "e_in_0", 50.0, &straight, None).unwrap();
        let pp = PlannerParams::default();
        let inp = PlannerInput { s: 0.0, speed: 8.0, d_min: 50.0, n_objects: 1, leader: None };
        let (p1, p2) = (plan(&r1, &inp, SpeedIntent::Keep, &pp), plan(&r2, &inp, SpeedIntent::Keep, &pp));
        let ap = closest_approach(&p1, &p2).unwrap();
        let edge = ConflictEdge { i: 0, j: 1, safety: colmin_drive::conflict::pairwise_safety(ap.d_min), approach: ap };
        let intent = Intent { speed: SpeedIntent::Keep, direction: Direction::GoStraight };
        let member = |id, name, route: &'static Route, p: &'static Plan| Member {
            vehicle: ActorId(id),
            name,
            pos: route.path.start(),
            heading: 0.0,
            speed: 8.0,
            intent,
            route,
            planner: inp,
            plan: p,
            observation: &[],
        };
        let (r1, r2, p1, p2) =
            (Box::leak(Box::new(r1)), Box::leak(Box::new(r2)), Box::leak(Box::new(p1)), Box::leak(Box::new(p2)));
        let req = NegotiationRequest {
            time: 0.0,
            members: vec![member(0, "cav1", r1, p1), member(1, "cav2", r2, p2)],
            edges: vec![edge],
            planner: &pp,
            budget_s: None,
            time_limit: None,
        };
        let out = NearestGoesFirst::default().coordinate(&req).unwrap();
        assert_eq!(out.plan.get(ActorId(0)), Some(SpeedIntent::Faster));
        assert_eq!(out.plan.get(ActorId(1)), Some(SpeedIntent::Stop));
        assert_eq!(out.transcript["first"], "cav1");
        assert!(NoCoordination::default().coordinate(&req).is_none());
    }
}
