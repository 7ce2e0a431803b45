//! The judge's check of the evaluator: what a negotiated plan was predicted to do beside what
//! then happened. When a group is coordinated, the evaluator's scores of the executed joint plan
//! (its safety among the members and its efficiency, from the states the negotiation received)
//! are the prediction; from the same moment, the members' true positions are sampled every
//! control step over the planner's horizon (20 waypoints at 0.2 s), and the same safety measure
//! (`colmin_drive::conflict::closest_approach` and the paper's sigmoid) and the same efficiency
//! are computed on those realised tracks. Like the score stage, this reads the world's truth: it
//! is the judge, and nothing it computes reaches a CAV.
//!
//! The paper validates its evaluator the same way (closed-loop rollout against the evaluator's
//! score on the final plans) and reports an absolute gap of 0.031 in safety and 0.043 in
//! efficiency.

use colmin_drive::conflict::{closest_approach, pairwise_safety};
use colmin_drive::planner::Plan;
use colmin_sim::{ActorId, Vec2, World};
use serde::{Deserialize, Serialize};

/// Safety (the lowest pairwise safety among the members, 0 to 1) and efficiency (the members'
/// mean distance over the horizon, over the efficiency speed, capped at 1) of a joint plan.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlanScores {
    pub safety: f64,
    pub efficiency: f64,
}

impl PlanScores {
    /// The evaluator's prediction of `plan` from what the negotiation received (`request`): the
    /// lowest pairwise safety among the members (near misses with other objects left out, as
    /// the realised check sees members only) and the efficiency, to four decimals.
    pub fn predicted(
        request: &colmin_negotiate::NegotiationRequest,
        plan: &colmin_negotiate::protocol::NamedPlan,
        params: &colmin_negotiate::NegotiationParams,
    ) -> PlanScores {
        let e = colmin_negotiate::evaluator::Evaluator::new(request).evaluate(plan, params);
        PlanScores {
            safety: colmin_negotiate::esrm::members_safety(&e.pairwise),
            efficiency: (e.efficiency * 1e4).round() / 1e4,
        }
    }
}

/// An episode's evaluator check: over its negotiations that had both, the mean predicted and
/// realised scores of the executed plans and the mean absolute difference of each pair.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EvaluatorCheck {
    /// Negotiations with a prediction and a realised outcome.
    pub n: usize,
    pub predicted_safety: f64,
    pub realised_safety: f64,
    /// Mean over negotiations of |predicted - realised| safety.
    pub safety_abs_gap: f64,
    pub predicted_efficiency: f64,
    pub realised_efficiency: f64,
    pub efficiency_abs_gap: f64,
}

impl EvaluatorCheck {
    /// The check over `(predicted, realised)` pairs; `None` when there are none.
    pub fn over(pairs: impl IntoIterator<Item = (PlanScores, PlanScores)>) -> Option<EvaluatorCheck> {
        let singles: Vec<EvaluatorCheck> = pairs
            .into_iter()
            .map(|(p, r)| {
                EvaluatorCheck::from_means(
                    1,
                    [
                        p.safety,
                        r.safety,
                        (p.safety - r.safety).abs(),
                        p.efficiency,
                        r.efficiency,
                        (p.efficiency - r.efficiency).abs(),
                    ],
                )
            })
            .collect();
        EvaluatorCheck::merge(&singles)
    }

    /// Several checks as one, each weighted by its number of negotiations.
    pub fn merge<'a>(checks: impl IntoIterator<Item = &'a EvaluatorCheck>) -> Option<EvaluatorCheck> {
        let mut sums = [0.0f64; 6];
        let mut n = 0usize;
        for c in checks {
            n += c.n;
            for (acc, x) in sums.iter_mut().zip(c.means()) {
                *acc += c.n as f64 * x;
            }
        }
        (n > 0).then(|| EvaluatorCheck::from_means(n, sums.map(|s| round4(s / n as f64))))
    }

    /// The six means, in field order.
    fn means(&self) -> [f64; 6] {
        [
            self.predicted_safety,
            self.realised_safety,
            self.safety_abs_gap,
            self.predicted_efficiency,
            self.realised_efficiency,
            self.efficiency_abs_gap,
        ]
    }

    fn from_means(n: usize, m: [f64; 6]) -> EvaluatorCheck {
        let [predicted_safety, realised_safety, safety_abs_gap, predicted_efficiency, realised_efficiency, efficiency_abs_gap] =
            m;
        EvaluatorCheck {
            n,
            predicted_safety,
            realised_safety,
            safety_abs_gap,
            predicted_efficiency,
            realised_efficiency,
            efficiency_abs_gap,
        }
    }
}

/// A negotiation whose outcome is being watched.
struct Watch {
    /// Index of its record among the episode's negotiation records.
    record: usize,
    /// The members' actors and their true poses (position, heading) so far, the first at
    /// the time the negotiation's scores are for.
    members: Vec<(ActorId, Vec<(Vec2, f64)>)>,
    /// That time, simulated seconds: the negotiation's start, or with `negotiation.states =
    /// "arrival"` the time its states were predicted for; no pose is taken before it.
    from_s: f64,
}

/// The negotiations being watched, and the results of those that are done.
pub(super) struct Realised {
    /// Samples per watch: the planner's waypoints.
    samples: usize,
    /// The planner's horizon, seconds, and the efficiency speed, m/s.
    horizon_s: f64,
    efficiency_speed: f64,
    watching: Vec<Watch>,
    /// (record index, realised scores), in the order the watches ended.
    pub done: Vec<(usize, PlanScores)>,
}

impl Realised {
    pub fn new(waypoints: usize, step_s: f64, efficiency_speed: f64) -> Self {
        Realised {
            samples: waypoints,
            horizon_s: waypoints as f64 * step_s,
            efficiency_speed,
            watching: Vec::new(),
            done: Vec::new(),
        }
    }

    /// Starts watching the members of negotiation record `record`, from their true positions now.
    /// With `from_s` later than now, the watch starts then (the states the negotiation scored
    /// its plans on were predicted for that time).
    pub fn watch(&mut self, world: &World, record: usize, members: &[ActorId], from_s: f64) {
        let started = world.time() >= from_s - 1e-9;
        let members = members
            .iter()
            .filter(|&&id| present(world, id))
            .map(|&id| (id, if started { vec![pose(world, id)] } else { Vec::new() }))
            .collect();
        self.watching.push(Watch { record, members, from_s });
    }

    /// Samples every watched member still in the world (call once per control step, before the
    /// stages), and closes the watches that have their horizon's worth.
    pub fn sample(&mut self, world: &World) {
        if self.watching.is_empty() {
            return;
        }
        let now = world.time();
        for w in &mut self.watching {
            if now < w.from_s - 1e-9 {
                continue;
            }
            for (id, track) in &mut w.members {
                // A member that has left the world (its route ended) keeps the track it has.
                if present(world, *id) && track.len() <= self.samples {
                    track.push(pose(world, *id));
                }
            }
        }
        let samples = self.samples;
        let (full, open): (Vec<Watch>, Vec<Watch>) = std::mem::take(&mut self.watching)
            .into_iter()
            .partition(|w| w.members.iter().all(|(id, t)| t.len() > samples || !present(world, *id)));
        self.watching = open;
        for w in full {
            self.close(w);
        }
    }

    /// Closes every watch still open (the episode has ended), with the samples it has.
    pub fn finish(&mut self) {
        for w in std::mem::take(&mut self.watching) {
            self.close(w);
        }
        self.done.sort_by_key(|(r, _)| *r);
    }

    /// The poses taken so far of each member of record `record`'s open watch.
    #[cfg(test)]
    pub fn samples_of(&self, record: usize) -> Option<Vec<usize>> {
        self.watching.iter().find(|w| w.record == record).map(|w| w.members.iter().map(|m| m.1.len()).collect())
    }

    fn close(&mut self, w: Watch) {
        // A track's waypoints are its samples after the first (the position at the time the
        // scores are for; a member that left before that time has none).
        let plans: Vec<Plan> = w
            .members
            .iter()
            .map(|(_, t)| {
                let after = t.get(1..).unwrap_or(&[]);
                Plan {
                    points: after.iter().map(|p| p.0).collect(),
                    headings: after.iter().map(|p| p.1).collect(),
                    speeds: vec![0.0; after.len()],
                    s: Vec::new(),
                }
            })
            .collect();
        let mut safety: f64 = 1.0;
        for i in 0..plans.len() {
            for j in i + 1..plans.len() {
                if let Some(a) = closest_approach(&plans[i], &plans[j]) {
                    safety = safety.min(pairwise_safety(a.d_min));
                }
            }
        }
        let eff: f64 = w
            .members
            .iter()
            .map(|(_, t)| {
                let d: f64 = t.windows(2).map(|p| p[0].0.dist(p[1].0)).sum();
                ((d / self.horizon_s) / self.efficiency_speed).min(1.0)
            })
            .sum();
        let efficiency = if w.members.is_empty() { 0.0 } else { eff / w.members.len() as f64 };
        self.done.push((w.record, PlanScores { safety: round4(safety), efficiency: round4(efficiency) }));
    }
}

/// The true position and heading of actor `id`.
fn pose(world: &World, id: ActorId) -> (Vec2, f64) {
    let a = world.actor(id);
    (a.pos, a.heading)
}

/// Whether actor `id` is still in the world (its route has not ended).
fn present(world: &World, id: ActorId) -> bool {
    world.actors().get(id.0 as usize).is_some_and(|a| a.active)
}

fn round4(x: f64) -> f64 {
    (x * 1e4).round() / 1e4
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scores(tracks: Vec<Vec<Vec2>>) -> PlanScores {
        let mut r = Realised::new(20, 0.2, 8.0);
        r.close(Watch {
            record: 0,
            members: tracks
                .into_iter()
                .enumerate()
                .map(|(i, t)| (ActorId(i as u32), t.into_iter().map(|p| (p, 0.0)).collect()))
                .collect(),
            from_s: 0.0,
        });
        r.done[0].1
    }

    #[test]
    fn the_check_averages_scores_and_absolute_gaps() {
        let p = |safety, efficiency| PlanScores { safety, efficiency };
        let c = EvaluatorCheck::over([(p(0.9, 0.5), p(1.0, 0.4)), (p(0.5, 0.5), p(0.3, 0.7))]).unwrap();
        assert_eq!(c.n, 2);
        assert!((c.predicted_safety - 0.7).abs() < 1e-9 && (c.realised_safety - 0.65).abs() < 1e-9);
        // |0.9 - 1.0| and |0.5 - 0.3|: a mean gap of 0.15, though the means differ by 0.05.
        assert!((c.safety_abs_gap - 0.15).abs() < 1e-9);
        assert!((c.efficiency_abs_gap - 0.15).abs() < 1e-9);
        assert!(EvaluatorCheck::over([]).is_none());
        // Merging weighs each episode by its negotiations: 2 at gap 0.15 and 1 at gap 0.
        let one = EvaluatorCheck::over([(p(1.0, 1.0), p(1.0, 1.0))]).unwrap();
        let m = EvaluatorCheck::merge([&c, &one]).unwrap();
        assert_eq!(m.n, 3);
        assert!((m.safety_abs_gap - 0.1).abs() < 1e-9, "{m:?}");
    }

    #[test]
    fn two_cars_far_apart_at_full_speed_score_safe_and_efficient() {
        // 21 samples 1.6 m apart: 8 m/s over the 4 s horizon.
        let a: Vec<Vec2> = (0..21).map(|k| Vec2::new(1.6 * k as f64, 0.0)).collect();
        let b: Vec<Vec2> = (0..21).map(|k| Vec2::new(1.6 * k as f64, 100.0)).collect();
        let s = scores(vec![a, b]);
        assert!(s.safety > 0.999, "{s:?}");
        assert!((s.efficiency - 1.0).abs() < 1e-9, "{s:?}");
    }

    #[test]
    fn a_member_that_left_before_the_watch_started_has_no_track_and_the_others_are_scored() {
        let a: Vec<Vec2> = (0..21).map(|k| Vec2::new(1.6 * k as f64, 0.0)).collect();
        let s = scores(vec![a, Vec::new()]);
        assert!(s.safety > 0.999 && (s.efficiency - 0.5).abs() < 1e-9, "{s:?}");
    }

    #[test]
    fn two_cars_meeting_score_unsafe_and_a_standing_car_scores_no_efficiency() {
        let a: Vec<Vec2> = (0..21).map(|k| Vec2::new(k as f64, 0.0)).collect();
        let b: Vec<Vec2> = (0..21).map(|_| Vec2::new(10.0, 0.0)).collect();
        let s = scores(vec![a, b]);
        assert!(s.safety < 0.01, "{s:?}");
        // a drives 20 m in 4 s (5 m/s of 8: 0.625), b stands: mean 0.3125.
        assert!((s.efficiency - 0.3125).abs() < 1e-4, "{s:?}");
    }
}
