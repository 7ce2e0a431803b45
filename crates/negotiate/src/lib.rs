//! # colmin-negotiate
//!
//! The seam where a conflict group goes in and a joint plan comes out, and the methods that fill
//! it. A [`Coordinator`] gets a [`NegotiationRequest`] (the group's members with their
//! states, initial intents, routes, plans and observations, and the conflict edges among them)
//! and answers with a [`Coordination`]: a [`JointPlan`] and a transcript of how it came about.
//!
//! Methods so far (the negotiation methods of CoLMIN plug in here next):
//! - `none`: no coordination; every CAV keeps its own intent.
//! - `rule`: CoLMDriver's rule-based baseline: in each group the CAV nearest the conflict point
//!   gets FASTER, the others STOP.
//!
//! ```
//! let m = colmin_negotiate::coordinator("rule").unwrap();
//! assert_eq!(m.name(), "rule");
//! assert!(colmin_negotiate::coordinator("telepathy").is_err());
//! ```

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
}

/// A coordination method: a group goes in, a joint plan (or nothing: keep own intents) comes out.
pub trait Coordinator: Send {
    /// The method's name, as on the command line.
    fn name(&self) -> &str;
    /// Coordinates a group; `None` leaves every member with its own intent.
    fn coordinate(&mut self, request: &NegotiationRequest) -> Option<Coordination>;
}

/// Every CAV keeps its own intent.
#[derive(Debug, Default)]
pub struct NoCoordination;

impl Coordinator for NoCoordination {
    fn name(&self) -> &str {
        "none"
    }
    fn coordinate(&mut self, _request: &NegotiationRequest) -> Option<Coordination> {
        None
    }
}

/// CoLMDriver's rule-based baseline (REFERENCE section 2): the CAV nearest the conflict point
/// gets FASTER, the others STOP.
#[derive(Debug, Default)]
pub struct NearestGoesFirst;

/// Distance along a member's route from where it is to the point of its route nearest `p`
/// (zero once past it).
pub fn distance_to_point(m: &Member, p: Vec2) -> f64 {
    (m.route.path.project(p).s - m.planner.s).max(0.0)
}

impl Coordinator for NearestGoesFirst {
    fn name(&self) -> &str {
        "rule"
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
        Some(Coordination { plan, transcript })
    }
}

/// The methods known to this build.
pub const METHODS: &[&str] = &["none", "rule"];

/// Why a method name was refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnknownMethod(pub String);

impl std::fmt::Display for UnknownMethod {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "unknown method `{}` (known methods: {})", self.0, METHODS.join(", "))
    }
}

impl std::error::Error for UnknownMethod {}

/// A coordinator by method name.
pub fn coordinator(method: &str) -> Result<Box<dyn Coordinator>, UnknownMethod> {
    match method {
        "none" => Ok(Box::new(NoCoordination)),
        "rule" => Ok(Box::new(NearestGoesFirst)),
        other => Err(UnknownMethod(other.to_string())),
    }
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
        let inp = PlannerInput { s: 0.0, speed: 8.0, d_min: 50.0, n_objects: 1 };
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
        };
        let out = NearestGoesFirst.coordinate(&req).unwrap();
        assert_eq!(out.plan.get(ActorId(0)), Some(SpeedIntent::Faster));
        assert_eq!(out.plan.get(ActorId(1)), Some(SpeedIntent::Stop));
        assert_eq!(out.transcript["first"], "cav1");
        assert!(NoCoordination.coordinate(&req).is_none());
    }
}
