//! Shared observations over an imperfect V2X link: a perfect link is exactly the plain merge,
//! total loss leaves each CAV its own sensor, a delayed message reports the sender where it was
//! (moved on at its reported speed), stale data never replaces the receiver's own sensor, and
//! messages older than the age limit are dropped.

use colmin_sim::observation::{ObservedObject, Perception, SensorParams, V2xLink, V2xParams};
use colmin_sim::{ActorId, Control, Scenario, SimParams, Traffic, World};
use std::path::Path;

fn episode() -> (World, Vec<ActorId>) {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios/interdrive/ic_straight_straight_01.toml");
    let s = Scenario::load(&p).unwrap();
    let e = s.instantiate_with(Traffic::Participants, 3, SimParams::default()).unwrap();
    let ids: Vec<ActorId> = e.cavs.iter().map(|c| c.actor).collect();
    (e.world, ids)
}

/// Drives every CAV on at a gentle throttle for one control period (4 frames).
fn advance(world: &mut World, cavs: &[ActorId]) {
    for &c in cavs {
        world.set_control(c, Control { throttle: 0.4, brake: 0.0, steer: 0.0 });
    }
    for _ in 0..4 {
        world.step();
    }
}

/// Each CAV's merged observation is its own sensor's, nothing from the others.
fn assert_only_own(p: &Perception, cavs: &[ActorId], step: usize) {
    for k in 0..cavs.len() {
        let mut own = p.own(k).to_vec();
        own.sort_unstable_by_key(|o| o.id);
        assert_eq!(p.merged(k), own.as_slice(), "step {step}");
    }
}

fn find(objs: &[ObservedObject], id: ActorId) -> Option<ObservedObject> {
    objs.iter().find(|o| o.id == id).copied()
}

#[test]
fn a_perfect_link_is_exactly_the_plain_merge() {
    let (mut a, cavs) = episode();
    let (mut b, _) = episode();
    let sensor = SensorParams::default();
    let mut link = V2xLink::new(V2xParams::default(), 3, 0.2);
    let (mut pa, mut pb) = (Perception::default(), Perception::default());
    for step in 0..20 {
        pa.update(&mut a, &cavs, &sensor);
        pb.update_over(&mut b, &cavs, &sensor, &mut link, step as f64 * 0.2);
        for k in 0..cavs.len() {
            assert_eq!(pa.merged(k), pb.merged(k), "step {step}");
        }
        advance(&mut a, &cavs);
        advance(&mut b, &cavs);
    }
}

#[test]
fn total_loss_leaves_each_cav_its_own_sensor() {
    let (mut w, cavs) = episode();
    let sensor = SensorParams::default();
    let params = V2xParams { observation_loss: 1.0, ..V2xParams::default() };
    let mut link = V2xLink::new(params, 3, 0.2);
    let mut p = Perception::default();
    for step in 0..10 {
        p.update_over(&mut w, &cavs, &sensor, &mut link, step as f64 * 0.2);
        assert_only_own(&p, &cavs, step);
        advance(&mut w, &cavs);
    }
}

#[test]
fn a_delayed_message_reports_the_sender_where_it_was_moved_on_and_never_replaces_own_data() {
    let (mut w, cavs) = episode();
    // Short sensor range: the two CAVs start out of each other's sight, so what one knows of the
    // other comes over V2X only.
    let sensor = SensorParams { range: 5.0, dropout: 0.0, ..SensorParams::default() };
    let params = V2xParams { observation_delay_s: 0.4, max_age_s: 1.0, ..V2xParams::default() };
    let mut link = V2xLink::new(params, 3, 0.2);
    let mut p = Perception::default();
    let other = cavs[1];
    let mut history = Vec::new();
    let mut delayed = 0;
    for step in 0..12 {
        let now = step as f64 * 0.2;
        let a = w.actor(other);
        history.push((a.pos, a.heading, a.speed));
        p.update_over(&mut w, &cavs, &sensor, &mut link, now);
        let seen = find(p.merged(0), other);
        if step < 2 {
            // Nothing has arrived yet (two control steps of delay).
            assert!(seen.is_none() || find(p.own(0), other).is_some(), "step {step}: {seen:?}");
        } else if find(p.own(0), other).is_none() {
            let (pos, heading, speed) = history[step - 2];
            let seen = seen.expect("the delayed state arrived");
            let expected = pos + colmin_sim::Vec2::from_angle(heading) * (speed * 0.4);
            assert!(seen.pos.dist(expected) < 1e-9, "step {step}: {:?} vs {expected:?}", seen.pos);
            assert_eq!(seen.speed, speed);
            delayed += 1;
        } else {
            // In sight: the own sensor's (fresh) object stays.
            assert_eq!(seen, find(p.own(0), other));
        }
        advance(&mut w, &cavs);
    }
    assert!(delayed >= 5, "only {delayed} steps checked a delayed state");
}

#[test]
fn messages_older_than_the_age_limit_are_dropped() {
    let (mut w, cavs) = episode();
    let sensor = SensorParams { range: 5.0, dropout: 0.0, ..SensorParams::default() };
    // Delay past the age limit: nothing is ever fresh enough to use.
    let params = V2xParams { observation_delay_s: 0.6, max_age_s: 0.4, ..V2xParams::default() };
    let mut link = V2xLink::new(params, 3, 0.2);
    let mut p = Perception::default();
    for step in 0..10 {
        p.update_over(&mut w, &cavs, &sensor, &mut link, step as f64 * 0.2);
        assert_only_own(&p, &cavs, step);
        advance(&mut w, &cavs);
    }
    assert!(V2xParams { observation_loss: -0.1, ..V2xParams::default() }.validate().is_err());
    assert!(V2xParams { max_age_s: f64::NAN, ..V2xParams::default() }.validate().is_err());
}
