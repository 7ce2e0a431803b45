//! Stage "intent -> plan": each running CAV predicts its own intent from what it perceives
//! (its sensor and V2X messages, never the world's truth), caps it by a negotiated plan it
//! holds, and plans the waypoints for the result. An adversary that lies also plans what it
//! claims, which is what the others are shown. A hold whose time is up ends only when the
//! conflict it was made for is resolved: the CAV's own plan, without the hold, must not conflict
//! with the plans the other CAVs show now; until then it is re-checked every control step, up
//! to the hold's limit.

use super::agent::Agent;
use colmin_drive::conflict::in_conflict;
use colmin_drive::planner::{plan_into, Plan};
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
    let mut expiring: Vec<usize> = Vec::new();
    for (slot, &k) in active.iter().enumerate() {
        let a = world.actor(agents[k].actor);
        let ego =
            Ego { pos: a.pos, heading: a.heading, speed: a.speed, length: a.length, width: a.width, s: agents[k].s };
        agents[k].untrusted.retain(|&(_, until)| until > t);
        let seen = agents[k].seen(perception.merged(slot), scratch);
        let pred = predict(&cavs[k].route, &ego, seen, &dp.predictor);
        let ag = &mut agents[k];
        let own = pred.intent.speed;
        // A hold that no longer holds the CAV back ends at once; one whose time is up and
        // that still does is released below if its conflict is resolved.
        if ag.hold.is_some_and(|h| h.until <= t && (h.intent >= own || h.limit <= t)) {
            ag.hold = None;
        }
        if ag.hold.is_some_and(|h| h.until <= t) {
            expiring.push(k);
        }
        let intent = ag.hold.as_ref().map_or(own, |h| h.intent.min(own));
        if super::debug() {
            debug_line(world, &cavs[k].name, (ag.s, ag.lateral), a.speed, &pred, intent, t);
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
    release_resolved(cavs, agents, active, &expiring, dp);
}

/// Releases each of the `expiring` holds (agent indices, in order) whose CAV's own plan would
/// conflict with none of the plans the other `active` CAVs show now, and re-plans that CAV; the
/// others keep their holds, to be checked again at the next control step.
fn release_resolved(cavs: &[CavSlot], agents: &mut [Agent], active: &[usize], expiring: &[usize], dp: &DriveParams) {
    let mut own_plan = Plan::default();
    for &k in expiring {
        let Some(pred) = agents[k].prediction else { continue };
        plan_into(&cavs[k].route, &pred.planner, pred.intent.speed, &dp.planner, &mut own_plan);
        let unresolved = active.iter().any(|&j| j != k && in_conflict(&own_plan, agents[j].shown_plan(), &dp.conflict));
        if unresolved {
            continue;
        }
        let ag = &mut agents[k];
        ag.hold = None;
        ag.intent = pred.intent.speed;
        std::mem::swap(&mut ag.plan, &mut own_plan);
    }
}

/// `COLMIN_DEBUG=1`: the CAV's place on its route (arc length `s` and signed offset `d` from
/// the route, left positive), its own and executed intents and its path obstacle, on stderr.
fn debug_line(
    world: &World,
    name: &str,
    (s, d): (f64, f64),
    speed: f64,
    pred: &colmin_drive::predictor::Prediction,
    intent: colmin_drive::SpeedIntent,
    t: f64,
) {
    eprintln!(
        "t={t:.1} {name} s={s:.1} d={d:.2} v={speed:.2} own={:?} exec={intent:?} obst={:?}",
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
