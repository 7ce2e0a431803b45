//! Conflict detection on the planning bank (REFERENCE section 2): pairwise safety
//! s_ij = 1 / (1 + exp(-2 (d_min - 3))) from the minimum distance between same-index waypoints,
//! a conflict edge when s_ij < 0.75, and negotiation groups as connected components.

use crate::planner::Plan;
use colmin_sim::Vec2;
use serde::{Deserialize, Serialize};

/// Conflict-detection constants (REFERENCE section 2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ConflictParams {
    /// An edge when pairwise safety is below 0.75 (d_min below about 3.55 m).
    pub safety_threshold: f64,
    /// A group negotiated less than 1 s ago is not renegotiated.
    pub cooldown_s: f64,
    /// A negotiated plan holds for the time of closest approach plus 1 s.
    pub hold_extra_s: f64,
}

impl Default for ConflictParams {
    fn default() -> Self {
        Self { safety_threshold: 0.75, cooldown_s: 1.0, hold_extra_s: 1.0 }
    }
}

/// Pairwise safety of a minimum distance (REFERENCE section 1 and 2): 1 / (1 + exp(-2 (d - 3))).
pub fn pairwise_safety(d_min: f64) -> f64 {
    1.0 / (1.0 + (-2.0 * (d_min - 3.0)).exp())
}

/// The closest approach of two plans: minimum distance between same-index waypoints.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Approach {
    pub d_min: f64,
    /// Index of the waypoint pair at the minimum.
    pub index: usize,
    /// Midpoint of that pair: the conflict point.
    pub point: Vec2,
}

/// Closest approach of two plans (over their common length); `None` when either is empty.
pub fn closest_approach(a: &Plan, b: &Plan) -> Option<Approach> {
    let n = a.points.len().min(b.points.len());
    let mut best: Option<Approach> = None;
    for k in 0..n {
        let d = a.points[k].dist(b.points[k]);
        if best.is_none_or(|x| d < x.d_min) {
            best = Some(Approach { d_min: d, index: k, point: a.points[k].lerp(b.points[k], 0.5) });
        }
    }
    best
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
    let mut edges = Vec::new();
    for i in 0..n {
        for j in i + 1..n {
            let (Some(a), Some(b)) = (bank[i], bank[j]) else { continue };
            if let Some(ap) = closest_approach(a, b) {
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

    fn line(x0: f64, y0: f64, dx: f64, dy: f64) -> Plan {
        let points: Vec<Vec2> = (1..=20).map(|k| Vec2::new(x0 + dx * k as f64, y0 + dy * k as f64)).collect();
        Plan { speeds: vec![0.0; 20], s: (1..=20).map(|k| k as f64).collect(), points }
    }

    #[test]
    fn safety_is_half_at_three_metres_and_the_edge_threshold_is_about_3_55() {
        assert!((pairwise_safety(3.0) - 0.5).abs() < 1e-12);
        assert!(pairwise_safety(3.5) < 0.75 && pairwise_safety(3.6) > 0.75);
    }

    #[test]
    fn crossing_plans_form_a_group_and_parallel_lanes_do_not() {
        // Car 0 east along y = 0, car 1 north along x = 10: both at (10, 0) at step 10.
        let a = line(0.0, 0.0, 1.0, 0.0);
        let b = line(10.0, -10.0, 0.0, 1.0);
        // Car 2 in the next lane (3.8 m), 10 m behind: it passes car 1's path after it; car 3 far away.
        let c = line(-10.0, 3.8, 1.0, 0.0);
        let d = line(100.0, 100.0, 1.0, 0.0);
        let groups = detect_groups(&[Some(&a), Some(&b), Some(&c), Some(&d), None], &ConflictParams::default());
        assert_eq!(groups.len(), 1);
        assert_eq!(groups[0].members, vec![0, 1]);
        let e = groups[0].worst_edge().unwrap();
        assert_eq!(e.approach.index, 9);
        assert!(e.approach.d_min < 1e-9);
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
