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
use colmin_drive::SpeedIntent;
use colmin_sim::geometry::wrap_angle;
use colmin_sim::{ActorKind, Vec2};

/// Safety and efficiency of one joint plan.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    pub safety: f64,
    pub efficiency: f64,
    pub pairwise: Vec<PairSafety>,
}

/// [`Evaluator::best_possible`]: bounds on what any joint plan of a group can score.
#[derive(Debug, Clone, PartialEq)]
pub struct BestPossible {
    pub safety: f64,
    pub efficiency: f64,
    /// wS S + wE E + wC, consensus counted 1.
    pub total: f64,
    /// A joint plan that scores it: each member's intent, in the request's member order.
    pub plan: Vec<SpeedIntent>,
}

/// Plans and scores joint plans for one request. A member's plan depends only on its intent
/// and a pair's safety only on the two members' intents, so each is computed once per request
/// and intent (four intents a member, sixteen a pair), however many joint plans are scored.
pub struct Evaluator<'r, 'a> {
    request: &'r NegotiationRequest<'a>,
    /// Per member and intent (`SpeedIntent as usize`): its plan and what it alone scores.
    figures: Vec<[Option<MemberFigures>; 4]>,
    /// Pairwise safety of members i < j under intents a and b, at `pair_index`; NaN when not
    /// computed yet.
    pairs: Vec<f64>,
    /// Each member's intent in the last evaluation.
    last: Vec<usize>,
    /// Perceived objects that are not group members: (position, velocity).
    obstacles: Vec<(Vec2, Vec2)>,
    /// What [`member_plan`](Self::member_plan) gives before any evaluation.
    empty: Plan,
}

/// One member planned under one intent.
struct MemberFigures {
    plan: Plan,
    /// Path length from the member's position over the horizon, m.
    length: f64,
    /// The perceived objects its plan passes closer than [`OBSTACLE_NEAR_MISS_M`]: (index,
    /// pairwise safety on the centre distance), in object order.
    near_misses: Vec<(usize, f64)>,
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
        let n = request.members.len();
        Evaluator {
            request,
            figures: (0..n).map(|_| [None, None, None, None]).collect(),
            pairs: vec![f64::NAN; n * n * 16],
            last: request.members.iter().map(|m| m.intent.speed as usize).collect(),
            obstacles,
            empty: Plan::default(),
        }
    }

    /// Member `k` under intent `a` (`SpeedIntent as usize`), planned the first time it is asked.
    fn member(&mut self, k: usize, a: usize) -> &MemberFigures {
        let (r, obstacles) = (self.request, &self.obstacles);
        self.figures[k][a].get_or_insert_with(|| plan_member(r, obstacles, k, a))
    }

    /// Pairwise safety of members i < j under intents a and b.
    fn pair(&mut self, i: usize, a: usize, j: usize, b: usize) -> f64 {
        let n = self.request.members.len();
        let at = ((i * n + j) * 4 + a) * 4 + b;
        if self.pairs[at].is_nan() {
            let (r, obstacles) = (self.request, &self.obstacles);
            // i < j: member i's figures lie before j's.
            let (before, from_j) = self.figures.split_at_mut(j);
            let x = before[i][a].get_or_insert_with(|| plan_member(r, obstacles, i, a));
            let y = from_j[0][b].get_or_insert_with(|| plan_member(r, obstacles, j, b));
            self.pairs[at] = closest_approach(&x.plan, &y.plan).map_or(1.0, |ap| pairwise_safety(ap.d_min));
        }
        self.pairs[at]
    }

    /// A member's term of the efficiency, from its planned path length: the path over the
    /// planner's horizon as a speed, over the speed that makes it 1, capped at 1.
    fn efficiency_of(&self, length: f64, params: &NegotiationParams) -> f64 {
        let horizon = self.request.planner.step_s * self.request.planner.waypoints as f64;
        ((length / horizon) / params.efficiency_speed).min(1.0)
    }

    /// Scores `plan` (by vehicle name; a member it leaves out keeps its own intent).
    pub fn evaluate(&mut self, plan: &NamedPlan, params: &NegotiationParams) -> Evaluation {
        let r = self.request;
        let mut eff = 0.0;
        for (k, m) in r.members.iter().enumerate() {
            let own = m.intent.speed;
            let a = plan.get(m.name).copied().unwrap_or(own).min(own) as usize;
            self.last[k] = a;
            let length = self.member(k, a).length;
            eff += self.efficiency_of(length, params);
        }
        let efficiency = if r.members.is_empty() { 0.0 } else { eff / r.members.len() as f64 };
        let mut pairwise = Vec::new();
        let mut safety: f64 = 1.0;
        for i in 0..r.members.len() {
            for j in i + 1..r.members.len() {
                let s = self.pair(i, self.last[i], j, self.last[j]);
                safety = safety.min(s);
                pairwise.push(PairSafety {
                    a: r.members[i].name.to_string(),
                    b: r.members[j].name.to_string(),
                    safety: round4(s),
                });
            }
            for &(n, s) in &self.member(i, self.last[i]).near_misses {
                safety = safety.min(s);
                pairwise.push(PairSafety {
                    a: r.members[i].name.to_string(),
                    b: format!("obstacle#{n}"),
                    safety: round4(s),
                });
            }
        }
        Evaluation { safety, efficiency, pairwise }
    }

    /// The highest total any joint plan of this group can score, its consensus counted
    /// perfect (1): what the evaluator's own scoring gives the best of all joint plans. Each
    /// member is planned under each intent it could execute (at most its own, as
    /// [`evaluate`](Self::evaluate) caps it), every pair of members under every pair of those
    /// intents and every member against the perceived objects, each at most once (shared with
    /// `evaluate`, and a pair only where the search needs it); the joint plans are searched
    /// depth-first on those figures, each member's intents fastest first, a branch dropped once
    /// even its best completion cannot beat the best found. A joint plan's safety
    /// and efficiency depend only on these figures, so the result is exact: no round can score
    /// above it, and when it is below tau no round can converge. It reads only what
    /// [`evaluate`](Self::evaluate) reads: the members' states as the negotiation received them
    /// and the objects they perceive.
    pub fn best_possible(&mut self, params: &NegotiationParams) -> BestPossible {
        let r = self.request;
        let n = r.members.len();
        if n == 0 {
            return BestPossible { safety: 1.0, efficiency: 0.0, total: params.total(1.0, 0.0, 1.0), plan: Vec::new() };
        }
        // Per member and intent it could execute (slowest first, so the index is the intent's
        // rank): its efficiency and its lowest safety against the perceived objects.
        let mut alone: Vec<Vec<(f64, f64)>> = Vec::with_capacity(n);
        for (k, m) in r.members.iter().enumerate() {
            let figures = (0..=m.intent.speed as usize)
                .map(|a| {
                    let f = self.member(k, a);
                    let (length, s) = (f.length, f.near_misses.iter().map(|m| m.1).fold(1.0, f64::min));
                    (self.efficiency_of(length, params), s)
                })
                .collect();
            alone.push(figures);
        }
        // The most efficiency the members from k on can add.
        let mut rest = vec![0.0; n + 1];
        for k in (0..n).rev() {
            rest[k] = rest[k + 1] + alone[k].iter().map(|f| f.0).fold(0.0, f64::max);
        }
        let mut search = Search {
            ev: self,
            n,
            alone: &alone,
            rest: &rest,
            params,
            chosen: vec![0; n],
            best: None,
            argmax: vec![0; n],
        };
        search.descend(0, 1.0, 0.0);
        let (safety, eff_sum) = search.best.unwrap_or((0.0, 0.0));
        let efficiency = eff_sum / n as f64;
        let plan = search.argmax.iter().map(|&a| SpeedIntent::ALL[a]).collect();
        BestPossible { safety, efficiency, total: params.total(safety, efficiency, 1.0), plan }
    }

    /// The plan of the `k`-th member from the last evaluation (an empty plan before any).
    pub fn member_plan(&self, k: usize) -> &Plan {
        self.figures[k][self.last[k]].as_ref().map_or(&self.empty, |f| &f.plan)
    }
}

/// Member `k` of `r` planned under intent `a` (`SpeedIntent as usize`), with its path length
/// and its near misses with the perceived `obstacles` (position, velocity).
fn plan_member(r: &NegotiationRequest, obstacles: &[(Vec2, Vec2)], k: usize, a: usize) -> MemberFigures {
    let m = &r.members[k];
    let mut plan = Plan::default();
    plan_into(m.route, &m.planner, SpeedIntent::ALL[a], r.planner, &mut plan);
    let step = r.planner.step_s;
    let near_misses = obstacles
        .iter()
        .enumerate()
        .filter_map(|(n, &(p, v))| {
            let d = plan
                .points
                .iter()
                .enumerate()
                .map(|(k, w)| w.dist(p + v * (step * (k + 1) as f64)))
                .fold(f64::INFINITY, f64::min);
            // Only near misses with non-members count (d < 3 m, s < 0.5): they are not part of
            // the negotiation, and passing them a lane apart is normal traffic.
            (d < OBSTACLE_NEAR_MISS_M).then(|| (n, pairwise_safety(d)))
        })
        .collect();
    MemberFigures { length: plan.length_from(m.planner.s), plan, near_misses }
}

/// The depth-first search of [`Evaluator::best_possible`]: members in order, each one's
/// intents fastest first, so that an efficient safe plan is found early and bounds the rest;
/// a pair's safety is computed (and kept by the evaluator) only where the search needs it.
struct Search<'s, 'r, 'a> {
    ev: &'s mut Evaluator<'r, 'a>,
    n: usize,
    /// Per member and intent: (efficiency, lowest safety against perceived objects).
    alone: &'s [Vec<(f64, f64)>],
    /// `rest[k]`: the most efficiency members k.. can add.
    rest: &'s [f64],
    params: &'s NegotiationParams,
    /// The intent index of each member decided so far.
    chosen: Vec<usize>,
    /// The best (safety, summed efficiency) found, and the intent indices that score it.
    best: Option<(f64, f64)>,
    argmax: Vec<usize>,
}

impl Search<'_, '_, '_> {
    fn value(&self, safety: f64, eff_sum: f64) -> f64 {
        self.params.total(safety, eff_sum / self.n as f64, 1.0)
    }

    /// Whether a plan of this safety and summed efficiency could beat the best found.
    fn promising(&self, safety: f64, eff_sum: f64) -> bool {
        self.best.is_none_or(|(s, e)| self.value(safety, eff_sum) > self.value(s, e))
    }

    /// Members `k..` still to choose, the safety and summed efficiency of members `..k`.
    fn descend(&mut self, k: usize, safety: f64, eff_sum: f64) {
        if k == self.n {
            if self.promising(safety, eff_sum) {
                self.best = Some((safety, eff_sum));
                self.argmax.clone_from(&self.chosen);
            }
            return;
        }
        'intents: for a in (0..self.alone[k].len()).rev() {
            let (eff, obstacle) = self.alone[k][a];
            let mut s = safety.min(obstacle);
            // Dropped once even the most efficient completion at this safety cannot beat the
            // best found.
            let most = eff_sum + eff + self.rest[k + 1];
            if !self.promising(s, most) {
                continue;
            }
            for i in 0..k {
                s = s.min(self.ev.pair(i, self.chosen[i], k, a));
                if !self.promising(s, most) {
                    continue 'intents;
                }
            }
            self.chosen[k] = a;
            self.descend(k + 1, s, eff_sum + eff);
        }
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

    /// The best total with a perfect consensus over every joint plan, by `evaluate`.
    fn brute_force(request: &NegotiationRequest, params: &NegotiationParams) -> f64 {
        let mut ev = Evaluator::new(request);
        let options: Vec<Vec<SpeedIntent>> = request
            .members
            .iter()
            .map(|m| SpeedIntent::ALL.into_iter().filter(|i| *i <= m.intent.speed).collect())
            .collect();
        let mut best = f64::NEG_INFINITY;
        let mut index = vec![0; options.len()];
        loop {
            let plan: NamedPlan =
                request.members.iter().enumerate().map(|(j, m)| (m.name.to_string(), options[j][index[j]])).collect();
            let e = ev.evaluate(&plan, params);
            best = best.max(params.total(e.safety, e.efficiency, 1.0));
            // The next joint plan, like an odometer.
            let mut k = 0;
            loop {
                if k == index.len() {
                    return best;
                }
                index[k] += 1;
                if index[k] < options[k].len() {
                    break;
                }
                index[k] = 0;
                k += 1;
            }
        }
    }

    #[test]
    fn the_best_possible_total_is_the_best_over_every_joint_plan() {
        let params = NegotiationParams::default();
        let mut req = crate::testing::crossing_group();
        let bp = Evaluator::new(&req).best_possible(&params);
        assert_eq!(bp.total, brute_force(&req, &params));
        assert!(bp.total < params.total(1.0, 1.0, 1.0), "a conflict costs something: {bp:?}");
        // With a member that may also go faster (four intents), and another capped at SLOWER.
        req.members[1].intent.speed = SpeedIntent::Faster;
        req.members[2].intent.speed = SpeedIntent::Slower;
        let bp = Evaluator::new(&req).best_possible(&params);
        assert_eq!(bp.total, brute_force(&req, &params));
        assert_eq!(bp.total, params.total(bp.safety, bp.efficiency, 1.0));
    }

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
