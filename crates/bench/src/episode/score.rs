//! Stage "score": after each world step the leaderboard monitors of the running CAVs are fed
//! (progress, deviation, speed, lanes, collisions), finished CAVs leave the world, and at the end
//! the route's score is assembled. The only stage besides the world's step that reads the
//! world's truth: it is the judge, not a participant.

use super::agent::Agent;
use super::CavResult;
use colmin_sim::metrics::{route_score, CavOutcome, CollisionTarget, Infraction, LeaderboardParams, RouteScore};
use colmin_sim::scenario::CavSlot;
use colmin_sim::{ActorKind, World};

fn collision_target(kind: ActorKind) -> CollisionTarget {
    match kind {
        ActorKind::Pedestrian => CollisionTarget::Pedestrian,
        ActorKind::Static => CollisionTarget::Static,
        ActorKind::Cav | ActorKind::Vehicle | ActorKind::Cyclist => CollisionTarget::Vehicle,
    }
}

/// Feeds every `active` CAV's monitor with the step that just ended (`dt` long), including its
/// contacts; returns the CAVs (agent indices) with a newly counted collision.
pub(super) fn monitor_step(
    world: &World,
    cavs: &[CavSlot],
    agents: &mut [Agent],
    active: &[usize],
    lb: &LeaderboardParams,
    dt: f64,
) -> Vec<usize> {
    let t = world.time();
    let mut collided = Vec::new();
    for &k in active {
        let ag = &mut agents[k];
        let a = world.actor(ag.actor);
        let route = &cavs[k].route;
        let pr = ag.tracker.project(route, a.pos);
        (ag.s, ag.lateral) = (pr.s, pr.lateral);
        let foot = route.path.point_at(pr.s);
        let moved = a.pos.dist(ag.last_pos);
        ag.last_pos = a.pos;
        let in_lanes = route.contains(&world.map, a.pos);
        ag.monitor.step(lb, t, dt, pr.s, foot.dist(a.pos), a.pos.dist(route.target()), a.speed, moved, in_lanes);
    }
    for c in world.contacts() {
        for (me, other) in [(c.a, c.b), (c.b, c.a)] {
            if let Some(k) = active.iter().copied().find(|&k| agents[k].actor == me) {
                let o = world.actor(other);
                let p = world.actor(me).pos.lerp(o.pos, 0.5);
                if agents[k].monitor.collision(lb, t, other.0, collision_target(o.kind), p.x, p.y) {
                    collided.push(k);
                }
            }
        }
    }
    collided
}

/// Takes the CAVs whose routes have ended out of the world.
pub(super) fn remove_finished(world: &mut World, agents: &[Agent], active: &[usize]) {
    for &k in active {
        if !agents[k].running() {
            world.remove(agents[k].actor);
        }
    }
}

/// Marks every `active` CAV as timed out at `t`.
pub(super) fn time_out(agents: &mut [Agent], active: &[usize], t: f64) {
    for &k in active {
        agents[k].monitor.timeout(t);
    }
}

/// The route's score, each CAV's outcome and the number of counted collisions.
pub(super) fn outcomes(
    agents: &[Agent],
    cavs: &[CavSlot],
    lb: &LeaderboardParams,
) -> (RouteScore, Vec<CavResult>, usize) {
    let outcomes: Vec<CavOutcome> = agents.iter().map(|a| a.monitor.outcome()).collect();
    let profiles = agents.iter().map(|a| a.monitor.profile().to_vec());
    let score = route_score(&outcomes, lb);
    let collisions = outcomes
        .iter()
        .map(|o| o.infractions.iter().filter(|i| matches!(i, Infraction::Collision { .. })).count())
        .sum();
    let results = outcomes
        .into_iter()
        .zip(cavs)
        .zip(profiles)
        .map(|((o, c), profile)| CavResult {
            name: c.name.clone(),
            penalty: o.penalty(lb),
            outcome: o,
            time_loss_s: None,
            profile,
        })
        .collect();
    (score, results, collisions)
}
