//! `search`: the best joint plan under the evaluator's safety and efficiency, found by
//! enumeration, with consensus set aside: an upper bound for the evaluator, and a baseline no
//! language model can beat on it. Since a member executes the more careful of its planned and
//! its own intent, only intents up to its own are distinct; over those, the search is
//! exhaustive for groups of up to 4, over {STOP, SLOWER, own} for 5 or 6, and over
//! {STOP, own} beyond (at most 4^4, 3^6 and 2^8 plans).

use crate::evaluator::{views, Evaluator};
use crate::params::NegotiationParams;
use crate::protocol::NamedPlan;
use crate::{Coordination, Coordinator, NegotiationRequest};
use colmin_drive::{JointPlan, SpeedIntent};
use serde_json::json;

/// The search method.
#[derive(Debug, Clone)]
pub struct Search {
    pub params: NegotiationParams,
    /// The name in results (`search`, or with a latency suffix).
    pub name: String,
}

fn choices(own: SpeedIntent, n: usize) -> Vec<SpeedIntent> {
    let all: Vec<SpeedIntent> = SpeedIntent::ALL.into_iter().filter(|i| *i <= own).collect();
    match n {
        0..=4 => all,
        5 | 6 => {
            all.into_iter().filter(|i| *i == SpeedIntent::Stop || *i == SpeedIntent::Slower || *i == own).collect()
        }
        _ => all.into_iter().filter(|i| *i == SpeedIntent::Stop || *i == own).collect(),
    }
}

impl Coordinator for Search {
    fn name(&self) -> &str {
        &self.name
    }
    fn calls_models(&self) -> bool {
        false
    }
    fn coordinate(&mut self, request: &NegotiationRequest) -> Option<Coordination> {
        let (selves, _) = views(request);
        let n = selves.len();
        let options: Vec<Vec<SpeedIntent>> = selves.iter().map(|s| choices(s.intent, n)).collect();
        let mut ev = Evaluator::new(request);
        let p = &self.params;
        let wsum = (p.w_safety + p.w_efficiency).max(1e-9);
        let mut idx = vec![0usize; n];
        let mut best: Option<(f64, f64, f64, NamedPlan)> = None;
        let mut evaluated = 0u64;
        loop {
            let plan: NamedPlan =
                selves.iter().zip(&idx).zip(&options).map(|((s, &k), o)| (s.id.clone(), o[k])).collect();
            let e = ev.evaluate(&plan, p);
            evaluated += 1;
            let score = (p.w_safety * e.safety + p.w_efficiency * e.efficiency) / wsum;
            if best.as_ref().is_none_or(|b| score > b.0 + 1e-12) {
                best = Some((score, e.safety, e.efficiency, plan));
            }
            // Next combination (odometer).
            let mut d = 0;
            while d < n {
                idx[d] += 1;
                if idx[d] < options[d].len() {
                    break;
                }
                idx[d] = 0;
                d += 1;
            }
            if d == n {
                break;
            }
        }
        let (score, safety, efficiency, plan) = best?;
        let mut joint = JointPlan::default();
        for m in &request.members {
            if let Some(i) = plan.get(m.name) {
                joint.0.insert(m.vehicle, *i);
            }
        }
        let transcript = json!({
            "method": "search",
            "evaluated": evaluated,
            "chosen": plan,
            "score": score,
            "safety": safety,
            "efficiency": efficiency,
        });
        Some(Coordination { plan: joint, transcript, stats: None, rounds: Vec::new() })
    }
}
