//! The negotiation's own overhead, without a language model: prompt building, the embedded
//! model's answers, parsing, planning and scoring every candidate. `colmin perf --negotiation`
//! reports it for a group of four CAVs meeting at a four-way junction, K = 4, and how much of it
//! is the model's own time (its `chat` calls, timed) and how much the negotiation's outside it.

use crate::lmin::{ModelNegotiation, RoleModels, Variant};
use crate::params::NegotiationParams;
use crate::{EmbeddedModel, Member, NegotiationRequest};
use colmin_drive::conflict::{closest_approach, pairwise_safety, ConflictEdge};
use colmin_drive::planner::{plan, PlannerInput, PlannerParams};
use colmin_drive::{Direction, Intent, SpeedIntent};
use colmin_sim::builders::{four_way, JunctionParams};
use colmin_sim::map::Turn;
use colmin_sim::route::RouteCommand;
use colmin_sim::{ActorId, Route};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// What a measurement found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NegotiationPerf {
    pub negotiations: u64,
    pub rounds: u64,
    pub seconds: f64,
    /// Of `seconds`, the time spent inside the model's `chat` calls.
    pub model_seconds: f64,
    pub vehicles: usize,
    pub candidates: usize,
}

impl NegotiationPerf {
    pub fn us_per_round(&self) -> f64 {
        1e6 * self.seconds / self.rounds.max(1) as f64
    }

    /// Microseconds per round inside the model's calls.
    pub fn model_us_per_round(&self) -> f64 {
        1e6 * self.model_seconds / self.rounds.max(1) as f64
    }

    /// Microseconds per round outside the model: the negotiation's own overhead (prompts,
    /// parsing, planning and scoring the candidates, the bookkeeping of the calls).
    pub fn outside_model_us_per_round(&self) -> f64 {
        (self.us_per_round() - self.model_us_per_round()).max(0.0)
    }
}

/// A model whose `chat` calls are timed (two clock reads a call, tens of nanoseconds).
struct Timed {
    inner: Arc<dyn colmin_llm::ChatModel>,
    nanos: AtomicU64,
}

impl colmin_llm::ChatModel for Timed {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn chat(&self, request: &colmin_llm::ChatRequest) -> Result<colmin_llm::ChatResponse, colmin_llm::ChatError> {
        let t0 = Instant::now();
        let out = self.inner.chat(request);
        self.nanos.fetch_add(t0.elapsed().as_nanos() as u64, Ordering::Relaxed);
        out
    }
    fn constrains_output(&self) -> bool {
        self.inner.constrains_output()
    }
    fn concurrent(&self) -> bool {
        self.inner.concurrent()
    }
}

/// The workload's CAVs: the first `vehicles` (2 to 4) of four that reach the junction's centre
/// together from the four approaches at 8 m/s, their routes and plans.
fn workload(vehicles: usize, pp: &PlannerParams) -> (Vec<Route>, Vec<colmin_drive::planner::Plan>) {
    let m = four_way(&JunctionParams::default()).expect("default four-way junction builds");
    let straight = [RouteCommand::Turn { turn: Turn::Straight }];
    let routes: Vec<Route> = ["s_in_0", "e_in_0", "n_in_0", "w_in_0"][..vehicles]
        .iter()
        .map(|l| Route::build(&m, l, 60.0, &straight, None).expect("straight routes exist on the default junction"))
        .collect();
    let plans = routes.iter().map(|r| plan(r, &WORKLOAD_INPUT, SpeedIntent::Keep, pp)).collect();
    (routes, plans)
}

const WORKLOAD_INPUT: PlannerInput = PlannerInput { s: 0.0, speed: 8.0, d_min: 30.0, n_objects: 3, leader: None };

/// The workload's group request over its routes and plans, with the conflict edges among them.
fn workload_request<'a>(
    routes: &'a [Route],
    plans: &'a [colmin_drive::planner::Plan],
    pp: &'a PlannerParams,
) -> NegotiationRequest<'a> {
    let names = ["cav1", "cav2", "cav3", "cav4"];
    let intent = Intent { speed: SpeedIntent::Keep, direction: Direction::GoStraight };
    let members: Vec<Member> = (0..routes.len())
        .map(|k| Member::at_route_start(ActorId(k as u32), names[k], &routes[k], &plans[k], WORKLOAD_INPUT, intent))
        .collect();
    let mut edges = Vec::new();
    for i in 0..routes.len() {
        for j in i + 1..routes.len() {
            if let Some(ap) = closest_approach(&plans[i], &plans[j]) {
                let safety = pairwise_safety(ap.d_min);
                if safety < 0.75 {
                    edges.push(ConflictEdge { i, j, safety, approach: ap });
                }
            }
        }
    }
    NegotiationRequest { time: 1.0, members, edges, planner: pp, budget_s: None, time_limit: None }
}

/// One negotiation of the workload's two CAVs with `models` in their roles and `params`, made
/// to run all its rounds (tau above 1: deep reflection included): every role's real prompts
/// and schemas, for `colmin doctor --negotiate` to try a run's models on. The transcript says
/// what each role's calls, fallbacks and repairs were.
pub fn trial(models: RoleModels, params: &NegotiationParams) -> crate::protocol::Transcript {
    let pp = PlannerParams::default();
    let (routes, plans) = workload(2, &pp);
    let request = workload_request(&routes, &plans, &pp);
    let mut params = params.clone();
    params.tau = 1.01;
    params.stop = crate::StopRule::Tau;
    ModelNegotiation::new(Variant::Colmin, models, params, 1).negotiate(&request)
}

/// Runs `iterations` negotiations of the `colmin` method (all three modules) for four CAVs that
/// reach the junction's centre together from the four approaches, and times them.
pub fn measure(iterations: u64, candidates: usize) -> NegotiationPerf {
    measure_with(Arc::new(EmbeddedModel::default()), iterations, candidates, 4)
}

/// As [`measure`], with `model` in every role and the first `vehicles` (2 to 4) of the four CAVs
/// (two: from the south and the east), under the paper's protocol (in turn, candidates by the
/// model), which calls every role.
pub fn measure_with(
    model: Arc<dyn colmin_llm::ChatModel>,
    iterations: u64,
    candidates: usize,
    vehicles: usize,
) -> NegotiationPerf {
    measure_protocol(model, iterations, candidates, vehicles, &NegotiationParams::paper())
}

/// As [`measure_with`], with the protocol of `protocol` (its speaking order and candidate step;
/// its other parameters are the workload's: K = `candidates`, tau out of reach).
pub fn measure_protocol(
    model: Arc<dyn colmin_llm::ChatModel>,
    iterations: u64,
    candidates: usize,
    vehicles: usize,
    protocol: &NegotiationParams,
) -> NegotiationPerf {
    let vehicles = vehicles.clamp(2, 4);
    let pp = PlannerParams::default();
    let (routes, plans) = workload(vehicles, &pp);
    let request = workload_request(&routes, &plans, &pp);
    let mut params = NegotiationParams {
        candidates,
        speaking: protocol.speaking,
        candidate_plans: protocol.candidate_plans,
        ..NegotiationParams::paper()
    };
    // No early stop, so every negotiation runs R_max rounds with LDRM: the worst case. Under
    // the default `exhausted` the evaluator's bound is still computed once per negotiation
    // (its best plan gets a perfect consensus) but never ends one here; `reachable` would end
    // it after round 1 (no plan reaches a tau above 1, and this group's plans are safe).
    params.tau = 1.01;
    params.stop = crate::StopRule::Exhausted;
    let timed = Arc::new(Timed { inner: model, nanos: AtomicU64::new(0) });
    let n = ModelNegotiation::new(Variant::Colmin, RoleModels::all(timed.clone()), params.clone(), 1);
    let mut rounds = 0;
    let t0 = Instant::now();
    for _ in 0..iterations {
        rounds += n.negotiate(&request).rounds.len() as u64;
    }
    let seconds = t0.elapsed().as_secs_f64();
    let model_seconds = timed.nanos.load(Ordering::Relaxed) as f64 * 1e-9;
    NegotiationPerf { negotiations: iterations, rounds, seconds, model_seconds, vehicles, candidates }
}

#[cfg(test)]
mod tests {
    use crate::lmin::RoleModels;
    use std::sync::Arc;

    #[test]
    fn the_trial_runs_every_round_and_role_and_records_what_fell_back() {
        let params = crate::params::NegotiationParams {
            feedback: crate::params::FeedbackMode::Model,
            ..crate::params::NegotiationParams::paper()
        };
        let t = super::trial(RoleModels::all(Arc::new(crate::EmbeddedModel::default())), &params);
        assert_eq!(t.rounds.len(), 3, "tau above 1: R_max rounds");
        for role in ["negotiator", "candidates", "consensus", "shallow_reflection", "deep_reflection"] {
            assert!(t.accounting.calls.get(role).is_some_and(|&n| n > 0), "{role}: {:?}", t.accounting.calls);
        }
        // By default the candidates are made by rules: the trial does not ask that role.
        let by_rules =
            crate::params::NegotiationParams { feedback: crate::params::FeedbackMode::Model, ..Default::default() };
        let t = super::trial(RoleModels::all(Arc::new(crate::EmbeddedModel::default())), &by_rules);
        assert_eq!(t.rounds.len(), 3);
        assert!(!t.accounting.calls.contains_key("candidates"), "{:?}", t.accounting.calls);
        assert!(t.accounting.fallbacks.is_empty() && !t.repairs.iter().any(|r| r.fallback), "{:?}", t.repairs);
        // A deep-reflection model that is down: its one call falls back and says why, the rest
        // answer.
        let down = Arc::new(colmin_llm::ScriptedModel::from_fn("down", |_| {
            Err(colmin_llm::ChatError::Unavailable("connection refused".into()))
        }));
        let mut models = RoleModels::all(Arc::new(crate::EmbeddedModel::default()));
        models.deep = down;
        let t = super::trial(models, &params);
        assert_eq!(t.accounting.fallbacks.get("deep_reflection"), Some(&1), "{:?}", t.accounting.fallbacks);
        let fell: Vec<_> = t.repairs.iter().filter(|r| r.fallback).collect();
        assert!(
            fell.len() == 1 && fell[0].role == "deep_reflection" && fell[0].reason.contains("connection refused"),
            "{fell:?}"
        );
    }

    #[test]
    fn the_workload_runs_r_max_rounds() {
        let p = super::measure(2, 4);
        assert_eq!(p.rounds, 6);
        // The model's share is measured, and is part of the whole.
        assert!(p.model_seconds > 0.0 && p.model_seconds <= p.seconds);
        let sum = p.model_us_per_round() + p.outside_model_us_per_round();
        assert!((sum - p.us_per_round()).abs() < 1e-6);
    }
}
