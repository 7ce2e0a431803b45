//! Conflict detection on the planning bank (REFERENCE section 2): pairwise safety
//! s_ij = 1 / (1 + exp(-2 (d - 3))), a conflict edge when s_ij < 0.75, and negotiation groups as
//! connected components.
//!
//! The distance `d` is taken between the vehicles' bodies, not their centres: each waypoint is
//! a 4.9 m x 2.1 m box heading along the plan, and `d` is the signed clearance between two boxes
//! (minus the penetration depth where they overlap) plus [`CONTACT_OFFSET_M`] = 2.5 m. On
//! centres, the paper's 0.75 threshold (3.55 m) is a safe pair side by side in neighbouring
//! 3.5 m lanes (1.4 m apart, scored 0.73) and a collision nose to tail. On clearance plus 2.5 m the
//! score no longer depends on the two headings: a conflict edge is a clearance under 1.05 m (the
//! plans follow lane centres, the cars do not quite: a turning car swings out by a few tenths of
//! a metre), neighbouring 3.5 m lanes score 0.86 and are not a conflict, contact scores 0.27,
//! and overlap scores lower the deeper it is (so colliding candidates still differ). Two plans that approach from different
//! directions (first headings more than 30 degrees apart: crossings, turns, oncoming traffic) are
//! compared within a time window of +-[`ConflictParams::window_waypoints`] waypoints (one: 0.2 s),
//! not only at the same index, so a crossing a few tenths of a second apart is found even at
//! speed, where 0.2 s waypoints are metres apart and a corner clipped between two of them would
//! be missed. Plans heading the same way (one behind or beside the
//! other) are compared at the same index only: the one behind passing where the one ahead was is
//! following, the planner's business, not a conflict; and a pair that starts one behind the other
//! in the same lane is not a conflict edge at all ([`same_lane_following`]: each plan stays
//! behind the vehicle ahead it perceives), though [`closest_approach`] still scores it, so that
//! the evaluator sees a candidate that drives a follower into its stopping leader.

use crate::planner::Plan;
use colmin_sim::actor::{VEHICLE_LENGTH, VEHICLE_WIDTH};
use colmin_sim::geometry::{wrap_angle, Obb};
use colmin_sim::Vec2;
use serde::{Deserialize, Serialize};

/// Added to the clearance between two bodies to give the distance the safety score is taken on:
/// the 0.75 threshold is then a clearance of 1.05 m, under the 1.4 m between cars in
/// neighbouring 3.5 m lanes; contact scores 0.27.
pub const CONTACT_OFFSET_M: f64 = 2.5;

/// Plans whose first headings differ by more than this (radians, 30 degrees) approach from
/// different directions and are compared within the time window.
pub const CROSSING_ANGLE_RAD: f64 = std::f64::consts::PI / 6.0;

/// Conflict-detection constants (REFERENCE section 2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ConflictParams {
    /// An edge when pairwise safety is below 0.75 (a clearance between bodies under 1.05 m).
    pub safety_threshold: f64,
    /// A group negotiated less than 1 s ago is not renegotiated.
    pub cooldown_s: f64,
    /// A negotiated plan holds for the time of closest approach plus 1 s.
    pub hold_extra_s: f64,
    /// A held plan whose conflict is not resolved when its hold time ends is kept, re-checked
    /// every control step, for at most this many seconds more.
    pub hold_max_extension_s: f64,
    /// Plans from different directions are compared within +- this many waypoints (1: 0.2 s at
    /// the planner's 0.2 s, so that nothing between two waypoints is missed).
    pub window_waypoints: usize,
    /// How far ahead a conflict worth negotiating is looked for, seconds: beyond the planner's
    /// horizon (20 waypoints at 0.2 s: 4 s), each CAV's shown plan is continued along its
    /// route at its last planned speed, so that a negotiation that takes simulated time can
    /// start early enough for its plan to arrive before the conflict. 0 (the default, the
    /// paper's behaviour): the planner's horizon.
    #[serde(skip_serializing_if = "is_zero")]
    pub lookahead_s: f64,
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

impl Default for ConflictParams {
    fn default() -> Self {
        Self {
            safety_threshold: 0.75,
            cooldown_s: 1.0,
            hold_extra_s: 1.0,
            hold_max_extension_s: 8.0,
            window_waypoints: 1,
            lookahead_s: 0.0,
        }
    }
}

/// Pairwise safety of a distance (REFERENCE section 1 and 2): 1 / (1 + exp(-2 (d - 3))); `d` is
/// [`Approach::d_min`], the clearance between bodies plus [`CONTACT_OFFSET_M`].
pub fn pairwise_safety(d_min: f64) -> f64 {
    1.0 / (1.0 + (-2.0 * (d_min - 3.0)).exp())
}

/// The closest approach of two plans.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Approach {
    /// The distance the safety score is taken on: the signed clearance between the two bodies
    /// (negative where they overlap) plus [`CONTACT_OFFSET_M`].
    pub d_min: f64,
    /// Index of the later waypoint of the pair at the minimum (the conflict is behind both
    /// vehicles once they have passed it).
    pub index: usize,
    /// Midpoint of that pair: the conflict point.
    pub point: Vec2,
}

/// The bodies and the time window of [`closest_approach_with`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bodies {
    /// Length and width of every body, metres (a CAV's 4.9 x 2.1 by default).
    pub length: f64,
    pub width: f64,
    /// Plans from different directions are compared within +- this many waypoints.
    pub window: usize,
}

impl Bodies {
    /// A CAV's body and the comparison window of `params`: what conflict detection compares
    /// plans with.
    pub fn of(params: &ConflictParams) -> Bodies {
        Bodies { window: params.window_waypoints, ..Bodies::default() }
    }
}

impl Default for Bodies {
    fn default() -> Self {
        Bodies { length: VEHICLE_LENGTH, width: VEHICLE_WIDTH, window: ConflictParams::default().window_waypoints }
    }
}

/// The heading of each waypoint of a plan: its own headings where it has them, else the
/// direction to the next waypoint it moves to (from the last one it came from at the end; 0 for a
/// plan that never moves).
pub fn plan_headings(p: &Plan) -> Vec<f64> {
    if p.headings.len() == p.points.len() {
        return p.headings.clone();
    }
    let pts = &p.points;
    let mut h: Vec<Option<f64>> = (0..pts.len())
        .map(|k| pts[k + 1..].iter().find(|q| q.dist_sq(pts[k]) > 1e-6).map(|&q| (q - pts[k]).angle()))
        .collect();
    let mut last = h.iter().rev().find_map(|x| *x).unwrap_or(0.0);
    // Standing still at the end: the heading it arrived with.
    for x in h.iter_mut().rev() {
        match x {
            Some(v) => last = *v,
            None => *x = Some(last),
        }
    }
    h.into_iter().map(|x| x.unwrap_or(0.0)).collect()
}

/// Closest approach of two plans of CAVs (4.9 x 2.1 m bodies, the default time window), over
/// their common length; `None` when either is empty.
pub fn closest_approach(a: &Plan, b: &Plan) -> Option<Approach> {
    closest_approach_with(a, b, &Bodies::default())
}

/// Closest approach of two plans with the given bodies and time window.
pub fn closest_approach_with(a: &Plan, b: &Plan, bodies: &Bodies) -> Option<Approach> {
    let n = a.points.len().min(b.points.len());
    if n == 0 {
        return None;
    }
    let (ha, hb) = (plan_headings(a), plan_headings(b));
    let crossing = wrap_angle(ha[0] - hb[0]).abs() > CROSSING_ANGLE_RAD;
    let window = if crossing { bodies.window as isize } else { 0 };
    let boxes = |p: &Plan, h: &[f64]| -> Vec<Obb> {
        (0..n).map(|k| Obb::new(p.points[k], h[k], bodies.length, bodies.width)).collect()
    };
    let (ba, bb) = (boxes(a, &ha), boxes(b, &hb));
    let reach = 2.0 * (0.25 * bodies.length * bodies.length + 0.25 * bodies.width * bodies.width).sqrt();
    let mut best: Option<Approach> = None;
    // Same index first, then ever larger offsets, so that ties go to the nearest in time.
    let offsets: Vec<isize> = (0..=window).flat_map(|w| if w == 0 { vec![0] } else { vec![-w, w] }).collect();
    let offsets = &offsets;
    let pairs = || {
        (0..n).flat_map(move |k| {
            offsets.iter().filter_map(move |&dl| {
                let l = k as isize + dl;
                (l >= 0 && l < n as isize).then_some((k, l as usize))
            })
        })
    };
    // An upper bound on the closest approach before the search: the pair whose centres come
    // nearest, tested first. A pair whose lower bound (the centres' distance less both bounding
    // radii) exceeds it by more than a rounding error can neither be the closest approach nor
    // tie it, and is passed over without its separating-axis test; the search itself, its order
    // and its ties are what they were without the bound.
    let nearest = pairs().map(|(k, l)| (ba[k].center.dist_sq(bb[l].center), k, l)).min_by(|a, b| a.0.total_cmp(&b.0));
    let bound = nearest.map_or(f64::INFINITY, |(_, k, l)| ba[k].clearance(&bb[l]) + CONTACT_OFFSET_M);
    for (k, l) in pairs() {
        let (box_a, box_b) = (&ba[k], &bb[l]);
        // The clearance is at least the centres' distance less both bounding radii.
        let lower = box_a.center.dist(box_b.center) - reach + CONTACT_OFFSET_M;
        if lower > bound + 1e-9 || best.is_some_and(|x| lower >= x.d_min) {
            continue;
        }
        let d = box_a.clearance(box_b) + CONTACT_OFFSET_M;
        // Ties go to the same-index pair, then the earlier one.
        if best.is_none_or(|x| d < x.d_min - 1e-12) {
            best = Some(Approach { d_min: d, index: k.max(l), point: box_a.center.lerp(box_b.center, 0.5) });
        }
    }
    best
}

/// Whether one plan starts behind the other in the same lane, heading the same way: first
/// headings within 30 degrees, less than a body's width apart across the leading one's heading
/// and more than a body's length apart along it. The car ahead is the planner's business (each
/// plan stays behind the vehicle ahead it perceives), not a conflict to negotiate.
pub fn same_lane_following(a: &Plan, b: &Plan, bodies: &Bodies) -> bool {
    let (Some(&pa), Some(&pb)) = (a.points.first(), b.points.first()) else { return false };
    let (ha, hb) = (plan_headings(a)[0], plan_headings(b)[0]);
    if wrap_angle(ha - hb).abs() > CROSSING_ANGLE_RAD {
        return false;
    }
    let d = pb - pa;
    let along = Vec2::from_angle(ha);
    d.dot(along.perp()).abs() < bodies.width && d.dot(along).abs() > bodies.length
}

/// Whether two plans conflict under `params`, as detection decides it: not one following the
/// other in its lane, and pairwise safety below the threshold.
pub fn in_conflict(a: &Plan, b: &Plan, params: &ConflictParams) -> bool {
    let bodies = Bodies::of(params);
    !same_lane_following(a, b, &bodies)
        && closest_approach_with(a, b, &bodies).is_some_and(|ap| pairwise_safety(ap.d_min) < params.safety_threshold)
}

/// A conflict edge between the `i`-th and `j`-th plans of the bank.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ConflictEdge {
    pub i: usize,
    pub j: usize,
    pub safety: f64,
    pub approach: Approach,
}

/// A negotiation group: bank indices (ascending) and the edges among them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConflictGroup {
    pub members: Vec<usize>,
    pub edges: Vec<ConflictEdge>,
}

impl ConflictGroup {
    /// The edge with the lowest safety (the group's conflict point).
    pub fn worst_edge(&self) -> Option<&ConflictEdge> {
        self.edges.iter().min_by(|a, b| a.safety.total_cmp(&b.safety))
    }
}

/// Detects conflict edges on a planning bank and groups them into connected components.
/// `bank[k]` is `None` for a vehicle not taking part (its route ended).
pub fn detect_groups(bank: &[Option<&Plan>], params: &ConflictParams) -> Vec<ConflictGroup> {
    let n = bank.len();
    let bodies = Bodies::of(params);
    let mut edges = Vec::new();
    for i in 0..n {
        for j in i + 1..n {
            let (Some(a), Some(b)) = (bank[i], bank[j]) else { continue };
            if same_lane_following(a, b, &bodies) {
                continue;
            }
            if let Some(ap) = closest_approach_with(a, b, &bodies) {
                let s = pairwise_safety(ap.d_min);
                if s < params.safety_threshold {
                    edges.push(ConflictEdge { i, j, safety: s, approach: ap });
                }
            }
        }
    }
    // Union-find over the edges.
    let mut parent: Vec<usize> = (0..n).collect();
    fn find(p: &mut [usize], x: usize) -> usize {
        let mut r = x;
        while p[r] != r {
            r = p[r];
        }
        let mut y = x;
        while p[y] != r {
            let next = p[y];
            p[y] = r;
            y = next;
        }
        r
    }
    for e in &edges {
        let (a, b) = (find(&mut parent, e.i), find(&mut parent, e.j));
        if a != b {
            parent[a.max(b)] = a.min(b);
        }
    }
    let mut groups: Vec<ConflictGroup> = Vec::new();
    for e in edges {
        let root = find(&mut parent, e.i);
        match groups.iter_mut().find(|g| g.members[0] == root) {
            Some(g) => g.edges.push(e),
            None => groups.push(ConflictGroup { members: vec![root], edges: vec![e] }),
        }
    }
    for g in &mut groups {
        let mut m: Vec<usize> = g.edges.iter().flat_map(|e| [e.i, e.j]).collect();
        m.sort_unstable();
        m.dedup();
        g.members = m;
    }
    groups.sort_by_key(|g| g.members[0]);
    groups
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 20 waypoints from (x0, y0) moving (dx, dy) per waypoint.
    fn line(x0: f64, y0: f64, dx: f64, dy: f64) -> Plan {
        let points: Vec<Vec2> = (1..=20).map(|k| Vec2::new(x0 + dx * k as f64, y0 + dy * k as f64)).collect();
        Plan { speeds: vec![0.0; 20], s: (1..=20).map(|k| k as f64).collect(), points, headings: Vec::new() }
    }

    fn edge_between(a: &Plan, b: &Plan) -> bool {
        !detect_groups(&[Some(a), Some(b)], &ConflictParams::default()).is_empty()
    }

    #[test]
    fn the_edge_threshold_is_a_clearance_of_about_one_metre_whatever_the_headings() {
        assert!((pairwise_safety(3.0) - 0.5).abs() < 1e-12);
        assert!(pairwise_safety(3.5) < 0.75 && pairwise_safety(3.6) > 0.75);
        // Nose to tail 1.0 m apart scores below the threshold, 1.1 m apart above it.
        let s = |x0: f64| {
            pairwise_safety(closest_approach(&line(0.0, 0.0, 1.0, 0.0), &line(x0, 0.0, 1.0, 0.0)).unwrap().d_min)
        };
        assert!(s(5.9) < 0.75 && s(6.0) > 0.75, "{} {}", s(5.9), s(6.0));
        // Side by side, the same.
        let s = |y0: f64| {
            pairwise_safety(closest_approach(&line(0.0, 0.0, 1.0, 0.0), &line(0.0, y0, 1.0, 0.0)).unwrap().d_min)
        };
        assert!(s(3.0) < 0.75 && s(3.2) > 0.75, "{} {}", s(3.0), s(3.2));
    }

    #[test]
    fn crossing_plans_form_a_group_and_parallel_lanes_do_not() {
        // Car 0 east along y = 0, car 1 north along x = 10: both at (10, 0) at step 10.
        let a = line(0.0, 0.0, 1.0, 0.0);
        let b = line(10.0, -10.0, 0.0, 1.0);
        // Car 2 in the next lane (3.8 m), 15 m behind: it passes car 1's path 0.8 s after its
        // rear has gone (10 m behind, its nose would come within 0.5 m of car 1's side); car 3 far away.
        let c = line(-15.0, 3.8, 1.0, 0.0);
        let d = line(100.0, 100.0, 1.0, 0.0);
        let groups = detect_groups(&[Some(&a), Some(&b), Some(&c), Some(&d), None], &ConflictParams::default());
        assert_eq!(groups.len(), 1);
        assert_eq!(groups[0].members, vec![0, 1], "{:?}", groups[0].edges);
        let e = groups[0].worst_edge().unwrap();
        assert_eq!(e.approach.index, 9);
        // Their bodies overlap by 3.5 m (the half length plus the half width of each).
        assert!((e.approach.d_min - (CONTACT_OFFSET_M - 3.5)).abs() < 1e-9, "{}", e.approach.d_min);
    }

    #[test]
    fn side_by_side_in_neighbouring_3_5_m_lanes_is_not_a_conflict_and_drifting_together_scores_lower() {
        let a = line(0.0, 0.0, 1.0, 0.0);
        let b = line(0.0, 3.5, 1.0, 0.0);
        let ap = closest_approach(&a, &b).unwrap();
        assert!((ap.d_min - (1.4 + CONTACT_OFFSET_M)).abs() < 1e-9);
        assert!(pairwise_safety(ap.d_min) > 0.85 && !edge_between(&a, &b));
        // Plans that merge are told apart by how close they come, down into overlap.
        let s = |dy: f64| pairwise_safety(closest_approach(&a, &line(0.0, 3.5, 1.0, dy)).unwrap().d_min);
        assert!(s(-0.05) < s(0.0) && s(-0.1) < s(-0.05) && s(-0.2) < s(-0.1), "{} {} {}", s(-0.05), s(-0.1), s(-0.2));
        assert!(s(-0.2) < 0.1, "{}", s(-0.2));
    }

    #[test]
    fn a_follower_passing_where_its_leader_was_is_not_a_conflict_but_a_crossing_is() {
        // Same lane, 1.1 m bumper to bumper, the same speed: at the next waypoint the follower is
        // where the leader was; that is following, not a conflict.
        let leader = line(6.0, 0.0, 1.0, 0.0);
        let follower = line(0.0, 0.0, 1.0, 0.0);
        assert!(!edge_between(&leader, &follower));
        // A follower whose plan drives through its slowing leader's is left to the planner, not
        // detection; the evaluator's measure still sees the overlap.
        let slowing = line(6.0, 0.0, 0.5, 0.0);
        assert!(!edge_between(&slowing, &follower));
        assert!(pairwise_safety(closest_approach(&slowing, &follower).unwrap().d_min) < 0.5);
        // Beside it (a lane change half done), it is not following.
        assert!(same_lane_following(&leader, &follower, &Bodies::default()));
        assert!(!same_lane_following(&line(2.0, 1.5, 1.0, 0.0), &follower, &Bodies::default()));
        // A car crossing at right angles 0.85 s after the other at 12 m/s clears its corner by
        // about 2 m at the same time, but one waypoint earlier it would not: a conflict through
        // the window.
        let a = line(0.0, 0.0, 2.4, 0.0);
        let b = line(26.4, -34.2, 0.0, 2.4);
        let same_time = Bodies { window: 0, ..Bodies::default() };
        let ap = closest_approach_with(&a, &b, &same_time).unwrap();
        assert!(pairwise_safety(ap.d_min) > 0.75, "{}", ap.d_min);
        assert!(edge_between(&a, &b));
    }

    #[test]
    fn a_corner_clipped_between_two_waypoints_at_speed_is_found() {
        // 12 m/s (2.4 m per 0.2 s waypoint): car 0 east through (0, 0) at waypoint 10, car 1
        // north through it 0.5 s later. Their bodies clip corners for 0.08 s, between waypoints;
        // at the same index their centres never come within 3.55 m.
        let a = line(-24.0, 0.0, 2.4, 0.0);
        let b = line(0.0, -24.0 - 6.0, 0.0, 2.4);
        let centres = (0..20).map(|k| a.points[k].dist(b.points[k])).fold(f64::INFINITY, f64::min);
        assert!(centres > 3.55, "{centres}");
        // Stepping both in time shows the contact in continuous time.
        let touch = (0..4000).any(|i| {
            let t = i as f64 * 0.001;
            let pa = Obb::new(Vec2::new(-24.0 + 12.0 * t, 0.0), 0.0, VEHICLE_LENGTH, VEHICLE_WIDTH);
            let pb =
                Obb::new(Vec2::new(0.0, -30.0 + 12.0 * t), std::f64::consts::FRAC_PI_2, VEHICLE_LENGTH, VEHICLE_WIDTH);
            pa.intersects(&pb)
        });
        assert!(touch);
        assert!(edge_between(&a, &b));
    }

    #[test]
    fn headings_come_from_the_plan_or_from_successive_waypoints() {
        let mut p = line(0.0, 0.0, 0.0, 1.0);
        assert!(plan_headings(&p).iter().all(|h| (h - std::f64::consts::FRAC_PI_2).abs() < 1e-12));
        // Standing at the end keeps the heading it arrived with.
        for k in 10..20 {
            p.points[k] = p.points[9];
        }
        assert!((plan_headings(&p)[19] - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        p.headings = vec![1.0; 20];
        assert_eq!(plan_headings(&p), vec![1.0; 20]);
    }

    #[test]
    fn groups_are_connected_components() {
        // 0-1 conflict and 1-2 conflict: one group of three, though 0 and 2 are apart.
        let a = line(0.0, 0.0, 1.0, 0.0);
        let b = line(0.0, 2.0, 1.0, 0.0);
        let c = line(0.0, 4.0, 1.0, 0.0);
        let groups = detect_groups(&[Some(&a), Some(&b), Some(&c)], &ConflictParams::default());
        assert_eq!(groups.len(), 1);
        assert_eq!(groups[0].members, vec![0, 1, 2]);
        assert_eq!(groups[0].edges.len(), 2);
    }
}
