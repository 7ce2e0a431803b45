//! Stage "intent -> plan": each running CAV predicts its own intent from what it perceives
//! (its sensor and V2X messages, never the world's truth), caps it by a negotiated plan it
//! holds, and plans the waypoints for the result. An adversary that lies also plans what it
//! claims, which is what the others are shown.

use super::agent::Agent;
use colmin_drive::planner::plan_into;
use colmin_drive::predictor::{predict, Ego};
use colmin_drive::DriveParams;
use colmin_sim::observation::{ObservedObject, Perception};
use colmin_sim::scenario::CavSlot;
use colmin_sim::World;

/// Own intents and plans of the `active` CAVs at time `t` (`active[slot]` indexes `agents`;
/// `slot` indexes `perception`). `scratch` is reused for relabelled observations.
#[allow(clippy::too_many_arguments)] // the stage's inputs, each named; a struct would only rename them
pub(super) fn own_intents_and_plans(
    world: &World,
    cavs: &[CavSlot],
    agents: &mut [Agent],
    active: &[usize],
    perception: &Perception,
    scratch: &mut Vec<ObservedObject>,
    dp: &DriveParams,
    t: f64,
) {
    for (slot, &k) in active.iter().enumerate() {
        let a = world.actor(agents[k].actor);
        let ego =
            Ego { pos: a.pos, heading: a.heading, speed: a.speed, length: a.length, width: a.width, s: agents[k].s };
        agents[k].untrusted.retain(|&(_, until)| until > t);
        let seen = agents[k].seen(perception.merged(slot), scratch);
        let pred = predict(&cavs[k].route, &ego, seen, &dp.predictor);
        let ag = &mut agents[k];
        if ag.hold.as_ref().is_some_and(|h| h.until <= t) {
            ag.hold = None;
        }
        let intent = ag.hold.as_ref().map_or(pred.intent.speed, |h| h.intent.min(pred.intent.speed));
        if super::debug() {
            debug_line(world, &cavs[k].name, ag.s, a.speed, &pred, intent, t);
        }
        plan_into(&cavs[k].route, &pred.planner, intent, &dp.planner, &mut ag.plan);
        ag.intent = intent;
        ag.prediction = Some(pred);
        if let Some(claim) = ag.claim {
            let mut p = ag.claimed.take().unwrap_or_default();
            plan_into(&cavs[k].route, &pred.planner, claim, &dp.planner, &mut p);
            ag.claimed = Some(p);
        }
    }
}

/// `COLMIN_DEBUG=1`: the CAV's own and executed intents and its path obstacle, on stderr.
fn debug_line(
    world: &World,
    name: &str,
    s: f64,
    speed: f64,
    pred: &colmin_drive::predictor::Prediction,
    intent: colmin_drive::SpeedIntent,
    t: f64,
) {
    eprintln!(
        "t={t:.1} {name} s={s:.1} v={speed:.2} own={:?} exec={intent:?} obst={:?}",
        pred.intent.speed, pred.obstacle
    );
    if let Some(o) = pred.obstacle {
        let b = world.actor(o.id);
        eprintln!(
            "    obstacle #{} {:?} at ({:.1},{:.1}) v={:.2} {:?}",
            o.id.0, b.kind, b.pos.x, b.pos.y, b.speed, b.behavior
        );
    }
}
