//! The evaluator's scoring (REFERENCE section 1): every candidate joint plan is planned into
//! waypoints for every group member by the driving stack's planner, so safety and efficiency
//! come from trajectories, not from text.
//! - pairwise safety s_ij = 1 / (1 + exp(-2 (d - 3))) of the members' planned bodies, with the
//!   conflict detection's distance d (`colmin_drive::conflict::closest_approach`: body clearance
//!   plus 2.5 m, crossing plans also compared a waypoint apart); members are also checked
//!   against the objects the group perceives (at constant velocity, as points), where a plan
//!   passes one's centre closer than 3 m, with the sigmoid on that centre distance; S = the
//!   minimum;
//! - efficiency E = mean over members of (path length / horizon) / 8 m/s, capped at 1.
//!
//! A member executes the more careful of its planned and its own intent (see the episode loop),
//! so that is what is planned here, from the member's state as the negotiation received it. The
//! episode's judge scores what then happened the same way (`colmin_bench`'s evaluator check).

use crate::params::NegotiationParams;
use crate::protocol::{NamedPlan, PairSafety, RelHeading, SelfView, VehicleView};
use crate::NegotiationRequest;
use colmin_drive::conflict::{closest_approach, pairwise_safety};
use colmin_drive::planner::{plan_into, Plan};
use colmin_sim::geometry::wrap_angle;
use colmin_sim::{ActorKind, Vec2};

/// Safety and efficiency of one joint plan.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    pub safety: f64,
    pub efficiency: f64,
    pub pairwise: Vec<PairSafety>,
}

/// Plans and scores joint plans for one request; reuses its plan buffers.
pub struct Evaluator<'r, 'a> {
    request: &'r NegotiationRequest<'a>,
    plans: Vec<Plan>,
    /// Perceived objects that are not group members: (position, velocity).
    obstacles: Vec<(Vec2, Vec2)>,
}

impl<'r, 'a> Evaluator<'r, 'a> {
    pub fn new(request: &'r NegotiationRequest<'a>) -> Self {
        let members: Vec<_> = request.members.iter().map(|m| m.vehicle).collect();
        let mut obstacles: Vec<(Vec2, Vec2)> = Vec::new();
        let mut seen = Vec::new();
        for m in &request.members {
            for o in m.observation {
                if members.contains(&o.id) || seen.contains(&o.id) || o.pos.dist(m.pos) > OBSTACLE_RANGE_M {
                    continue;
                }
                seen.push(o.id);
                let v =
                    if o.kind == ActorKind::Static { Vec2::default() } else { Vec2::from_angle(o.heading) * o.speed };
                obstacles.push((o.pos, v));
            }
        }
        Evaluator { request, plans: vec![Plan::default(); request.members.len()], obstacles }
    }

    /// Scores `plan` (by vehicle name; a member it leaves out keeps its own intent).
    pub fn evaluate(&mut self, plan: &NamedPlan, params: &NegotiationParams) -> Evaluation {
        let r = self.request;
        let step = r.planner.step_s;
        let horizon = step * r.planner.waypoints as f64;
        let mut eff = 0.0;
        for (k, m) in r.members.iter().enumerate() {
            let own = m.intent.speed;
            let intent = plan.get(m.name).copied().unwrap_or(own).min(own);
            plan_into(m.route, &m.planner, intent, r.planner, &mut self.plans[k]);
            let len = self.plans[k].length_from(m.planner.s);
            eff += ((len / horizon) / params.efficiency_speed).min(1.0);
        }
        let efficiency = if r.members.is_empty() { 0.0 } else { eff / r.members.len() as f64 };
        let mut pairwise = Vec::new();
        let mut safety: f64 = 1.0;
        for i in 0..r.members.len() {
            for j in i + 1..r.members.len() {
                let s = closest_approach(&self.plans[i], &self.plans[j]).map_or(1.0, |a| pairwise_safety(a.d_min));
                safety = safety.min(s);
                pairwise.push(PairSafety {
                    a: r.members[i].name.to_string(),
                    b: r.members[j].name.to_string(),
                    safety: round4(s),
                });
            }
            for (n, &(p, v)) in self.obstacles.iter().enumerate() {
                let d = self.plans[i]
                    .points
                    .iter()
                    .enumerate()
                    .map(|(k, w)| w.dist(p + v * (step * (k + 1) as f64)))
                    .fold(f64::INFINITY, f64::min);
                // Only near misses with non-members count (d < 3 m, s < 0.5): they are not part
                // of the negotiation, and passing them a lane apart is normal traffic.
                let s = pairwise_safety(d);
                if d < OBSTACLE_NEAR_MISS_M {
                    safety = safety.min(s);
                    pairwise.push(PairSafety {
                        a: r.members[i].name.to_string(),
                        b: format!("obstacle#{n}"),
                        safety: round4(s),
                    });
                }
            }
        }
        Evaluation { safety, efficiency, pairwise }
    }

    /// The plan of the `k`-th member from the last evaluation.
    pub fn member_plan(&self, k: usize) -> &Plan {
        &self.plans[k]
    }
}

/// How far from a member a perceived non-member object may be and still be checked against the
/// group's plans, metres.
pub const OBSTACLE_RANGE_M: f64 = 40.0;

/// Distance below which a member's plan passing a perceived non-member object counts against
/// the plan's safety.
pub const OBSTACLE_NEAR_MISS_M: f64 = 3.0;

fn round4(x: f64) -> f64 {
    (x * 1e4).round() / 1e4
}

/// Sector names, counter-clockwise from straight ahead.
const SECTORS: [&str; 8] = ["front", "front-left", "left", "rear-left", "rear", "rear-right", "right", "front-right"];

/// The 8-sector direction of `p` seen from a vehicle at `from` heading `heading`.
pub fn sector(from: Vec2, heading: f64, p: Vec2) -> &'static str {
    let a = wrap_angle((p - from).angle() - heading);
    let k =
        ((a + std::f64::consts::PI / 8.0).rem_euclid(std::f64::consts::TAU) / (std::f64::consts::PI / 4.0)) as usize;
    SECTORS[k.min(7)]
}

/// The relative heading bin of a vehicle heading `other` seen from one heading `me`.
pub fn rel_heading(me: f64, other: f64) -> RelHeading {
    let d = wrap_angle(other - me);
    let q = std::f64::consts::FRAC_PI_4;
    if d.abs() <= q {
        RelHeading::Same
    } else if d.abs() >= 3.0 * q {
        RelHeading::Opposite
    } else if d > 0.0 {
        // Heading to our left: it comes from our right.
        RelHeading::CrossingFromRight
    } else {
        RelHeading::CrossingFromLeft
    }
}

/// The group's conflict point: the worst edge's point of closest approach.
pub fn conflict_point(request: &NegotiationRequest) -> Vec2 {
    request
        .worst_edge()
        .map_or_else(|| request.members.first().map_or(Vec2::default(), |m| m.pos), |e| e.approach.point)
}

/// What each member knows of itself, and of every other member.
pub fn views(request: &NegotiationRequest) -> (Vec<SelfView>, Vec<Vec<VehicleView>>) {
    let cp = conflict_point(request);
    let selves: Vec<SelfView> = request
        .members
        .iter()
        .map(|m| {
            let d = crate::distance_to_point(m, cp);
            SelfView {
                id: m.name.to_string(),
                speed: round2(m.speed),
                intent: m.intent.speed,
                direction: m.intent.direction,
                distance_to_conflict: round2(d),
                eta_s: round2(d / m.speed.max(1.0)),
            }
        })
        .collect();
    let others = request
        .members
        .iter()
        .map(|me| {
            request
                .members
                .iter()
                .zip(&selves)
                .filter(|(o, _)| o.vehicle != me.vehicle)
                .map(|(o, sv)| VehicleView {
                    id: o.name.to_string(),
                    distance: round2(o.pos.dist(me.pos)),
                    sector: sector(me.pos, me.heading, o.pos).to_string(),
                    heading: rel_heading(me.heading, o.heading),
                    speed: round2(o.speed),
                    intent: o.intent.speed,
                    direction: o.intent.direction,
                    distance_to_conflict: sv.distance_to_conflict,
                    eta_s: sv.eta_s,
                })
                .collect()
        })
        .collect();
    (selves, others)
}

fn round2(x: f64) -> f64 {
    (x * 100.0).round() / 100.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sectors_and_heading_bins() {
        let o = Vec2::new(0.0, 0.0);
        assert_eq!(sector(o, 0.0, Vec2::new(10.0, 0.5)), "front");
        assert_eq!(sector(o, 0.0, Vec2::new(0.0, 10.0)), "left");
        assert_eq!(sector(o, 0.0, Vec2::new(-10.0, -10.0)), "rear-right");
        assert_eq!(sector(o, std::f64::consts::FRAC_PI_2, Vec2::new(10.0, 0.0)), "right");
        assert_eq!(rel_heading(0.0, 0.1), RelHeading::Same);
        assert_eq!(rel_heading(0.0, 3.0), RelHeading::Opposite);
        assert_eq!(rel_heading(0.0, std::f64::consts::FRAC_PI_2), RelHeading::CrossingFromRight);
        assert_eq!(rel_heading(0.0, -std::f64::consts::FRAC_PI_2), RelHeading::CrossingFromLeft);
    }
}
