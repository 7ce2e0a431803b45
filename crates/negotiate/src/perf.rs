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
}

/// Runs `iterations` negotiations of the `colmin` method (all three modules) for four CAVs that
/// reach the junction's centre together from the four approaches, and times them.
pub fn measure(iterations: u64, candidates: usize) -> NegotiationPerf {
    measure_with(Arc::new(EmbeddedModel::default()), iterations, candidates, 4)
}

/// As [`measure`], with `model` in every role and the first `vehicles` (2 to 4) of the four CAVs
/// (two: from the south and the east).
pub fn measure_with(
    model: Arc<dyn colmin_llm::ChatModel>,
    iterations: u64,
    candidates: usize,
    vehicles: usize,
) -> NegotiationPerf {
    let vehicles = vehicles.clamp(2, 4);
    let m = four_way(&JunctionParams::default()).expect("default four-way junction builds");
    let straight = [RouteCommand::Turn { turn: Turn::Straight }];
    let routes: Vec<Route> = ["s_in_0", "e_in_0", "n_in_0", "w_in_0"][..vehicles]
        .iter()
        .map(|l| Route::build(&m, l, 60.0, &straight, None).expect("straight routes exist on the default junction"))
        .collect();
    let pp = PlannerParams::default();
    let input = PlannerInput { s: 0.0, speed: 8.0, d_min: 30.0, n_objects: 3, leader: None };
    let plans: Vec<_> = routes.iter().map(|r| plan(r, &input, SpeedIntent::Keep, &pp)).collect();
    let names = ["cav1", "cav2", "cav3", "cav4"];
    let intent = Intent { speed: SpeedIntent::Keep, direction: Direction::GoStraight };
    let members: Vec<Member> = (0..vehicles)
        .map(|k| Member::at_route_start(ActorId(k as u32), names[k], &routes[k], &plans[k], input, intent))
        .collect();
    let mut edges = Vec::new();
    for i in 0..vehicles {
        for j in i + 1..vehicles {
            if let Some(ap) = closest_approach(&plans[i], &plans[j]) {
                let safety = pairwise_safety(ap.d_min);
                if safety < 0.75 {
                    edges.push(ConflictEdge { i, j, safety, approach: ap });
                }
            }
        }
    }
    let request = NegotiationRequest { time: 1.0, members, edges, planner: &pp, budget_s: None };
    let mut params = NegotiationParams { candidates, ..Default::default() };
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
