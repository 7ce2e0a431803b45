//! Test support (feature `test-support`): a hand-built conflict group and a check of answers
//! against the role schemas, for the tests of this crate and of the crates that build models
//! (whose constrained decoders must produce what the negotiation reads).

use crate::{Member, NegotiationRequest};
use colmin_drive::conflict::{closest_approach, pairwise_safety, ConflictEdge};
use colmin_drive::planner::{plan, Plan, PlannerInput, PlannerParams};
use colmin_drive::{Direction, Intent, SpeedIntent};
use colmin_sim::builders::{four_way, JunctionParams};
use colmin_sim::map::Turn;
use colmin_sim::route::RouteCommand;
use colmin_sim::{ActorId, Route};

/// Three CAVs: cav1 from the south and cav2 from the east meet at the crossing (5.25, 5.25)
/// 30 m ahead of both; cav3 follows far behind cav1.
pub fn crossing_group() -> NegotiationRequest<'static> {
    let m = four_way(&JunctionParams::default()).unwrap();
    let straight = [RouteCommand::Turn { turn: Turn::Straight }];
    let routes: Vec<&'static Route> = [("s_in_0", 65.25), ("e_in_0", 54.75), ("s_in_0", 20.0)]
        .iter()
        .map(|(l, o)| &*Box::leak(Box::new(Route::build(&m, l, *o, &straight, None).unwrap())))
        .collect();
    let pp: &'static PlannerParams = Box::leak(Box::new(PlannerParams::default()));
    let input = PlannerInput { s: 0.0, speed: 8.0, d_min: 50.0, n_objects: 2, leader: None };
    let plans: Vec<&'static Plan> =
        routes.iter().map(|r| &*Box::leak(Box::new(plan(r, &input, SpeedIntent::Keep, pp)))).collect();
    let names = ["cav1", "cav2", "cav3"];
    let intent = Intent { speed: SpeedIntent::Keep, direction: Direction::GoStraight };
    let members: Vec<Member<'static>> = (0..3)
        .map(|k| Member::at_route_start(ActorId(k as u32), names[k], routes[k], plans[k], input, intent))
        .collect();
    let ap = closest_approach(plans[0], plans[1]).unwrap();
    let edges = vec![ConflictEdge { i: 0, j: 1, safety: pairwise_safety(ap.d_min), approach: ap }];
    NegotiationRequest { time: 3.0, members, edges, planner: pp, budget_s: None, time_limit: None }
}

/// A JSON-schema check (the subset the role schemas use, `colmin_llm::schema`): `Err` names
/// the first place under `path` where `v` does not fit `s`.
pub fn conforms(v: &serde_json::Value, s: &serde_json::Value, path: &str) -> Result<(), String> {
    colmin_llm::schema::conforms_at(v, s, path)
}
