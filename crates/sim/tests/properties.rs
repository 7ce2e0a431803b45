//! Property tests (proptest) of the world and of the leaderboard metrics.
//!
//! The world: random scenarios of the shipped InterDrive suite (`scenarios/interdrive/`), with
//! and without traffic participants, random seeds, optional extra parked obstacles of any size a
//! scenario file may declare, and random controls (extreme, infinite and NaN ones included) held
//! on random CAVs for random numbers of steps, with CAVs removed at random as the episode loop
//! does when a route ends. After every step: every actor's state is finite and within the limits
//! the world enforces, and `World::contacts` is exactly the set of overlapping pairs.
//!
//! The metrics: random step sequences fed to `RouteMonitor`, random collisions and
//! infractions, and the route and category aggregation, keep their documented bounds; route
//! completion and the driving score never drop when the same CAV makes more progress.
//!
//! Case counts are small (the whole file runs in a few seconds in a debug build); raise them
//! locally with `PROPTEST_CASES=1000 cargo test -p colmin-sim --test properties`.

use colmin_sim::actor::{Actor, ActorKind, Behavior, Control, VEHICLE_WHEELBASE};
use colmin_sim::geometry::Vec2;
use colmin_sim::metrics::{
    category_figures, route_score, CavOutcome, CollisionTarget, Infraction, LeaderboardParams, RouteMonitor,
    RouteStatus, RouteStep,
};
use colmin_sim::scenario::Scenario;
use colmin_sim::{ActorId, Traffic};
use proptest::prelude::*;
use proptest::sample::Index;
use std::sync::LazyLock;

/// `n` cases, or `PROPTEST_CASES` when set (for a longer local run).
fn cases(n: u32) -> u32 {
    std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(n)
}

// ---------------------------------------------------------------------------------------------
// The shipped suite

/// The 46 scenarios of `scenarios/interdrive/`, loaded once, in name order, as the benchmark
/// loads them.
static SUITE: LazyLock<Vec<Scenario>> = LazyLock::new(|| {
    let suite = colmin_sim::suite::builtin().unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(suite.len(), 46, "the shipped suite");
    suite
});

// ---------------------------------------------------------------------------------------------
// The world

/// A control value: anything a buggy controller might emit.
fn control_value() -> impl Strategy<Value = f64> {
    prop_oneof![
        4 => 0.0..=1.0f64,
        2 => -1.0..=1.0f64,
        1 => -1e9..1e9f64,
        1 => any::<f64>(), // every class: subnormal, huge, infinite, NaN
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(0.0),
        1 => Just(1.0),
    ]
}

/// One stretch of the episode: a control for one CAV, held for `steps` steps.
#[derive(Debug, Clone)]
struct Stretch {
    cav: Index,
    control: Control,
    steps: usize,
    /// Remove this CAV from the world first (its route ended).
    remove: bool,
}

fn stretch() -> impl Strategy<Value = Stretch> {
    (any::<Index>(), control_value(), control_value(), control_value(), 1..40usize, prop::bool::weighted(0.08))
        .prop_map(|(cav, throttle, brake, steer, steps, remove)| Stretch {
            cav,
            control: Control { throttle, brake, steer },
            steps,
            remove,
        })
}

/// A parked obstacle put on a CAV's route `ahead` metres in front of its spawn, `lateral` to the
/// side, of any size a scenario file accepts (`[[static]]`: length below 50 m, width below 20 m).
#[derive(Debug, Clone)]
struct Obstacle {
    cav: Index,
    ahead: f64,
    lateral: f64,
    length: f64,
    width: f64,
}

fn obstacle() -> impl Strategy<Value = Obstacle> {
    (any::<Index>(), 0.0..40.0f64, -4.0..4.0f64, prop_oneof![0.3..6.0f64, 6.0..49.9f64], 0.3..19.9f64)
        .prop_map(|(cav, ahead, lateral, length, width)| Obstacle { cav, ahead, lateral, length, width })
}

/// What the world promises of one actor's change over one step of `dt` seconds.
fn check_actor_step(before: &Actor, after: &Actor, world: &colmin_sim::World) -> Result<(), TestCaseError> {
    let p = &world.params;
    let dt = p.dt;
    let id = after.id.0;
    // Finite state, heading in (-pi, pi] with its unit vector.
    prop_assert!(after.pos.is_finite(), "actor {id}: position {:?}", after.pos);
    prop_assert!(after.heading.is_finite() && after.heading.abs() <= std::f64::consts::PI + 1e-12, "actor {id}");
    prop_assert!(after.dir.is_finite() && (after.dir.norm() - 1.0).abs() < 1e-9, "actor {id}: dir {:?}", after.dir);
    prop_assert!(after.dir.dist(Vec2::from_angle(after.heading)) < 1e-6, "actor {id}: dir does not match heading");
    prop_assert!(after.speed.is_finite() && after.accel.is_finite(), "actor {id}: speed {}", after.speed);
    prop_assert!(after.speed >= 0.0, "actor {id}: negative speed {}", after.speed);
    if !before.active {
        // A removed actor (or one that left the map) stays where it was and never comes back.
        prop_assert!(!after.active, "actor {id} came back");
        prop_assert_eq!(before.pos, after.pos);
        return Ok(());
    }
    if !after.active {
        return Ok(());
    }
    let dv = after.speed - before.speed;
    match (&before.behavior, &after.behavior) {
        (Behavior::Controlled(c), Behavior::Controlled(_)) => {
            // The stored control is always sanitised (set_control clamps and zeroes NaN).
            prop_assert!((0.0..=1.0).contains(&c.throttle) && (0.0..=1.0).contains(&c.brake), "{c:?}");
            prop_assert!((-1.0..=1.0).contains(&c.steer), "{c:?}");
            // Speed within [0, 30 m/s], the world's hard clamp for CAVs.
            prop_assert!(after.speed <= 30.0, "CAV {id}: speed {}", after.speed);
            // Acceleration: at most full throttle, at least full brake plus rolling and air
            // resistance (0.1 + drag v^2); the recorded accel is the speed change over the step.
            let a = dv / dt;
            let resist = 0.1 + p.drag * before.speed * before.speed;
            prop_assert!(a <= c.throttle * p.max_throttle_accel + 1e-9, "CAV {id}: accel {a} under {c:?}");
            prop_assert!(a >= -(c.brake * p.max_brake_decel + resist) - 1e-9, "CAV {id}: accel {a} under {c:?}");
            prop_assert!((after.accel - a).abs() < 1e-6, "CAV {id}: accel {} recorded, {a} happened", after.accel);
            // It moves by its mean speed, and turns no faster than full steer allows.
            let vm = 0.5 * (before.speed + after.speed);
            prop_assert!((after.pos.dist(before.pos) - vm * dt).abs() < 1e-9, "CAV {id} jumped");
            let beta_max = (0.5 * p.max_steer_angle.tan()).atan();
            let yaw_max = vm / (0.5 * VEHICLE_WHEELBASE) * beta_max.sin() * dt;
            let turned = colmin_sim::geometry::wrap_angle(after.heading - before.heading).abs();
            prop_assert!(turned <= yaw_max + 1e-9, "CAV {id}: turned {turned} rad, at most {yaw_max}");
        }
        (Behavior::Lane(f), Behavior::Lane(_)) => {
            // IDM followers: never faster than their desired speed (nor their spawn speed),
            // acceleration within IDM's [-max_brake, a_max].
            prop_assert!(
                after.speed <= f.desired_speed.max(before.speed) + 1e-9,
                "follower {id}: speed {} over desired {}",
                after.speed,
                f.desired_speed
            );
            let a = dv / dt;
            prop_assert!(a <= p.idm.a_max + 1e-9 && a >= -p.idm.max_brake - 1e-9, "follower {id}: accel {a}");
            prop_assert!((after.accel - a).abs() < 1e-6, "follower {id}");
            // No teleporting: the mean speed's distance, plus a little where a laterally offset
            // follower (a cyclist) goes round a polyline vertex or onto the next lane.
            let vm = 0.5 * (before.speed + after.speed);
            prop_assert!(after.pos.dist(before.pos) <= vm * dt + 0.5, "follower {id} jumped");
        }
        (Behavior::Walk(w), Behavior::Walk(_)) => {
            // Walkers start and stop at once (no acceleration limit): their speed is 0 or
            // their walking speed.
            prop_assert!(after.speed == 0.0 || after.speed == w.speed, "walker {id}: speed {}", after.speed);
            prop_assert!(after.pos.dist(before.pos) <= w.speed * dt + 1e-9, "walker {id} jumped");
        }
        (Behavior::Parked, Behavior::Parked) => {
            prop_assert_eq!(after.speed, 0.0);
            prop_assert_eq!(before.pos, after.pos);
        }
        _ => prop_assert!(false, "actor {id} changed behaviour"),
    }
    Ok(())
}

/// What `World::contacts` promises: the pairs (a < b, sorted, each once, never an actor with
/// itself) of active actors, not both static, whose oriented boxes overlap by
/// `Obb::intersects` (touching counts); every such pair, whatever the kinds (CAVs, background
/// traffic, pedestrians, obstacles).
fn check_contacts(world: &colmin_sim::World) -> Result<(), TestCaseError> {
    let contacts = world.contacts();
    for w in contacts.windows(2) {
        prop_assert!((w[0].a, w[0].b) < (w[1].a, w[1].b), "contacts not sorted or duplicated: {contacts:?}");
    }
    let actors = world.actors();
    let mut expected = Vec::new();
    for (i, a) in actors.iter().enumerate() {
        for b in &actors[i + 1..] {
            if a.active && b.active && !(a.kind == ActorKind::Static && b.kind == ActorKind::Static) {
                if a.obb().intersects(&b.obb()) {
                    expected.push((a.id, b.id));
                }
                // The geometry itself is symmetric.
                prop_assert_eq!(a.obb().intersects(&b.obb()), b.obb().intersects(&a.obb()));
            }
        }
    }
    let got: Vec<(ActorId, ActorId)> = contacts.iter().map(|c| (c.a, c.b)).collect();
    for c in contacts {
        prop_assert!(c.a < c.b, "contact {c:?}: not a < b");
    }
    if got != expected {
        let missed: Vec<_> = expected.iter().filter(|e| !got.contains(e)).collect();
        let extra: Vec<_> = got.iter().filter(|g| !expected.contains(g)).collect();
        let describe = |&&(a, b): &&(ActorId, ActorId)| {
            let (x, y) = (world.actor(a), world.actor(b));
            format!(
                "({:?} {:?} {:.1}x{:.1} at {:?}, {:?} {:?} {:.1}x{:.1} at {:?})",
                a, x.kind, x.length, x.width, x.pos, b, y.kind, y.length, y.width, y.pos
            )
        };
        let missed: Vec<String> = missed.iter().map(describe).collect();
        let extra: Vec<String> = extra.iter().map(describe).collect();
        prop_assert!(false, "contacts differ from the overlapping pairs: missed {missed:?}, extra {extra:?}");
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(64), max_shrink_iters: 256, failure_persistence: None, ..ProptestConfig::default() })]

    /// World invariants under random suite scenarios, traffic, seeds, obstacles and controls
    /// (NaN and infinite ones included): after every step every actor's position, heading and
    /// speed are finite; speeds lie in [0, the actor's maximum] (30 m/s for a CAV, the desired
    /// speed for a lane follower, the walking speed for a pedestrian, 0 for an obstacle);
    /// consecutive speeds differ by no more than the limits the world enforces (CAV: full
    /// throttle up, full brake plus resistance down; IDM follower: [-9, 6] m/s^2); and the
    /// contacts are exactly the overlapping pairs of active actors (both ways round, no
    /// duplicates, never an actor with itself).
    #[test]
    fn world_state_stays_finite_bounded_and_its_contacts_are_exactly_the_overlapping_pairs(
        scenario in any::<Index>(),
        participants in any::<bool>(),
        seed in any::<u64>(),
        obstacles in prop::collection::vec(obstacle(), 0..3),
        stretches in prop::collection::vec(stretch(), 1..10),
    ) {
        let scenario = &SUITE[scenario.index(SUITE.len())];
        let traffic = if participants { Traffic::Participants } else { Traffic::None };
        let mut episode = scenario.instantiate(traffic, seed).expect("a suite scenario instantiates");
        for o in &obstacles {
            let route = &episode.cavs[o.cav.index(episode.cavs.len())].route;
            let s = o.ahead.min(route.length());
            let (pos, h) = route.path.pose_at(s, o.lateral);
            episode.world.spawn(ActorKind::Static, pos, h, 0.0, (o.length, o.width), Behavior::Parked);
        }
        let cavs: Vec<ActorId> = episode.cavs.iter().map(|c| c.actor).collect();
        let world = &mut episode.world;
        for s in &stretches {
            let cav = cavs[s.cav.index(cavs.len())];
            if s.remove {
                world.remove(cav);
            }
            world.set_control(cav, s.control);
            for _ in 0..s.steps {
                let before: Vec<Actor> = world.actors().to_vec();
                world.step();
                for (b, a) in before.iter().zip(world.actors()) {
                    check_actor_step(b, a, world)?;
                }
                check_contacts(world)?;
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The metrics

/// Any f64 a caller might pass: mostly ordinary, sometimes negative, huge, infinite or NaN.
fn loose(lo: f64, hi: f64) -> impl Strategy<Value = f64> {
    prop_oneof![8 => lo..hi, 1 => any::<f64>(), 1 => Just(f64::NAN), 1 => Just(-1.0), 1 => Just(f64::INFINITY)]
}

/// One monitor step, with `progress` the CAV's distance along its route.
#[derive(Debug, Clone)]
struct MonitorStep {
    step: RouteStep,
    /// Extra progress of the "better" CAV at this step (>= 0).
    extra_progress: f64,
    collision: Option<(u32, CollisionTarget, f64, f64)>,
    red_light: bool,
    stop_sign: bool,
}

fn target() -> impl Strategy<Value = CollisionTarget> {
    prop_oneof![Just(CollisionTarget::Pedestrian), Just(CollisionTarget::Vehicle), Just(CollisionTarget::Static)]
}

fn monitor_step() -> impl Strategy<Value = MonitorStep> {
    (
        (0.0..0.5f64, -20.0..140.0f64, loose(0.0, 40.0), loose(0.0, 120.0), loose(0.0, 12.0), loose(0.0, 2.0)),
        any::<bool>(),
        prop_oneof![3 => Just(0.0), 1 => 0.0..30.0f64],
        prop::option::weighted(0.15, (0..6u32, target(), -50.0..50.0f64, -50.0..50.0f64)),
        prop::bool::weighted(0.03),
        prop::bool::weighted(0.03),
    )
        .prop_map(
            |((dt_s, progress_m, d_route, d_target, speed, moved), in_lanes, extra, collision, red, stop)| {
                MonitorStep {
                    step: RouteStep {
                        time_s: 0.0,
                        dt_s,
                        progress_m,
                        distance_to_route_m: d_route,
                        distance_to_target_m: d_target,
                        speed_mps: speed,
                        moved_m: moved,
                        in_route_lanes: in_lanes,
                    },
                    extra_progress: extra,
                    collision,
                    red_light: red,
                    stop_sign: stop,
                }
            },
        )
}

/// Feeds `steps` to a monitor for a route of `length` metres; `better` adds each step's extra
/// progress. The timeout (if any) comes after `timeout_after` steps.
fn run_monitor(
    p: &LeaderboardParams,
    length: f64,
    steps: &[MonitorStep],
    better: bool,
    timeout_after: Option<usize>,
) -> Result<RouteMonitor, TestCaseError> {
    let mut m = RouteMonitor::new(length);
    let mut t = 0.0;
    let mut ended: Option<RouteStatus> = None;
    let mut last_rc = m.route_completion();
    for (k, s) in steps.iter().enumerate() {
        if timeout_after == Some(k) {
            m.timeout(t);
        }
        t += s.step.dt_s;
        let mut step = s.step;
        step.time_s = t;
        if better {
            step.progress_m += s.extra_progress;
        }
        if let Some((other, target, x, y)) = s.collision {
            m.collision(p, t, other, target, x, y);
        }
        if s.red_light {
            m.red_light(t);
        }
        if s.stop_sign {
            m.stop_sign(t);
        }
        let status = m.observe(p, &step);
        // An ended route stays ended with the same status; RC never goes down.
        if let Some(e) = ended {
            prop_assert_eq!(status, e);
        } else if status != RouteStatus::Running {
            ended = Some(status);
            prop_assert!(m.end_time_s().is_some());
        }
        let rc = m.route_completion();
        prop_assert!((0.0..=100.0).contains(&rc), "RC {rc}");
        prop_assert!(rc >= last_rc, "RC fell from {last_rc} to {rc}");
        last_rc = rc;
    }
    Ok(m)
}

/// Whether an infraction costs points (collisions, red lights, stop signs, outside lanes).
fn penalising(i: &Infraction) -> bool {
    !matches!(i, Infraction::RouteTimeout { .. } | Infraction::AgentBlocked { .. } | Infraction::RouteDeviation { .. })
}

fn check_score_bounds(outcomes: &[CavOutcome], p: &LeaderboardParams) -> Result<(), TestCaseError> {
    let s = route_score(outcomes, p);
    prop_assert!((0.0..=100.0).contains(&s.rc), "RC {}", s.rc);
    prop_assert!((0.0..=1.0).contains(&s.is), "IS {}", s.is);
    prop_assert!((0.0..=100.0).contains(&s.ds), "DS {}", s.ds);
    prop_assert!((s.ds - s.rc * s.is).abs() < 1e-9);
    // IS is 0 only when some CAV drove its whole route length (or more) outside its lanes
    // (factor 1 - 100/100; a non-finite percentage counts as 0); otherwise it is in (0, 1] (every other factor is at least 0.5 and
    // these tests record at most a few hundred).
    let zero_factor = outcomes
        .iter()
        .flat_map(|o| &o.infractions)
        .any(|i| matches!(i, Infraction::OutsideRouteLanes { pct } if pct.is_finite() && *pct >= 100.0));
    prop_assert_eq!(s.is == 0.0, zero_factor, "IS {}", s.is);
    // Success is DS > 99.95 exactly; it needs no penalising infraction at all (the mildest
    // factor short of outside-lanes is 0.8) and a mean RC over 99.95.
    prop_assert_eq!(s.success, s.ds > p.success_ds);
    if s.success {
        // (Outside the lanes for under 0.05 % of the route, or a non-finite percentage, which
        // counts as 0, costs less than the 0.05 points a success may lose.)
        let costly = |i: &Infraction| match i {
            Infraction::OutsideRouteLanes { pct } => pct.is_finite() && *pct >= 0.05,
            other => penalising(other),
        };
        let clean = outcomes.iter().all(|o| !o.infractions.iter().any(costly));
        prop_assert!(clean, "a success with a penalising infraction: {:?}", outcomes);
        prop_assert!(s.rc > p.success_ds);
    }
    // Every CAV at 100 % (what a Completed status reports) with no penalising infraction:
    // DS 100, a success.
    if !outcomes.is_empty()
        && outcomes.iter().all(|o| o.route_completion == 100.0 && !o.infractions.iter().any(penalising))
    {
        prop_assert!(s.success && (s.ds - 100.0).abs() < 1e-9, "{s:?}");
    }
    Ok(())
}

/// A CAV outcome as a results file may hold one: mostly plausible (often a clean completion),
/// sometimes with out-of-range or NaN completion and outside-lanes percentages.
fn cav_outcome() -> impl Strategy<Value = CavOutcome> {
    let infraction = prop_oneof![
        (target(), 0..4u32).prop_map(|(target, other_id)| Infraction::Collision {
            time_s: 1.0,
            other_id,
            target,
            x: 0.0,
            y: 0.0
        }),
        Just(Infraction::RedLight { time_s: 1.0 }),
        Just(Infraction::StopSign { time_s: 1.0 }),
        Just(Infraction::RouteTimeout { time_s: 1.0 }),
        Just(Infraction::AgentBlocked { time_s: 1.0 }),
        Just(Infraction::RouteDeviation { time_s: 1.0 }),
        prop_oneof![0.0..0.05f64, 0.0..100.0f64, Just(100.0), loose(100.0, 1e6)]
            .prop_map(|pct| Infraction::OutsideRouteLanes { pct }),
    ];
    (
        prop_oneof![3 => Just(100.0), 2 => 99.9..=100.0f64, 2 => 0.0..=100.0f64, 1 => loose(-50.0, 200.0)],
        prop_oneof![
            Just(RouteStatus::Completed),
            Just(RouteStatus::Running),
            Just(RouteStatus::Timeout),
            Just(RouteStatus::Blocked),
            Just(RouteStatus::OffRoute)
        ],
        prop_oneof![2 => Just(Vec::new()), 1 => prop::collection::vec(infraction, 0..4)],
    )
        .prop_map(|(route_completion, status, infractions)| CavOutcome {
            route_length_m: 100.0,
            route_completion,
            status,
            end_time_s: None,
            infractions,
            progress_m: route_completion,
            mean_speed_mps: 0.0,
            stops: 0,
            halted_s: 0.0,
        })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(256), failure_persistence: None, ..ProptestConfig::default() })]

    /// Metrics bounds and monotonicity: for random step sequences (NaN, infinite and negative
    /// inputs included), collisions, red lights, stop signs and timeouts, a monitor's status
    /// ends at most once and then never changes, its RC is in [0, 100] and never decreases;
    /// the route score has 0 <= RC <= 100, 0 <= IS <= 1 (IS = 0 only through a 100 %
    /// outside-lanes factor), DS = RC x IS in [0, 100], success exactly when DS > 99.95 (and
    /// then no penalising infraction); and the same CAV with more progress at every step (same
    /// inputs otherwise) never gets a lower RC, nor a lower DS.
    #[test]
    fn metrics_stay_in_bounds_and_more_progress_never_lowers_rc_or_ds(
        routes in prop::collection::vec(
            (prop_oneof![8 => 1.0..300.0f64, 1 => Just(0.0), 1 => loose(0.0, 1.0)],
             prop::collection::vec(monitor_step(), 0..120),
             prop::option::of(0..150usize)),
            1..5),
    ) {
        let p = LeaderboardParams::default();
        let mut base = Vec::new();
        let mut improved = Vec::new();
        for (length, steps, timeout_after) in &routes {
            let a = run_monitor(&p, *length, steps, false, *timeout_after)?;
            let b = run_monitor(&p, *length, steps, true, *timeout_after)?;
            let (oa, ob) = (a.outcome(), b.outcome());
            // A completed route reports 100 %.
            for o in [&oa, &ob] {
                if o.status == RouteStatus::Completed {
                    prop_assert_eq!(o.route_completion, 100.0);
                }
            }
            prop_assert!(ob.route_completion >= oa.route_completion,
                "more progress lowered RC: {} -> {}", oa.route_completion, ob.route_completion);
            prop_assert!(ob.penalty(&p) >= oa.penalty(&p), "more progress lowered the penalty factor");
            check_score_bounds(std::slice::from_ref(&oa), &p)?;
            base.push(oa);
            improved.push(ob);
        }
        check_score_bounds(&base, &p)?;
        check_score_bounds(&improved, &p)?;
        let (sa, sb) = (route_score(&base, &p), route_score(&improved, &p));
        prop_assert!(sb.rc >= sa.rc - 1e-9 && sb.ds >= sa.ds - 1e-9, "{sa:?} -> {sb:?}");
    }

    /// The route score of any CAV outcomes (as a results file may hold them: RC and
    /// outside-lanes percentages out of range, negative or NaN), and the category figures over
    /// such routes: RC in [0, 100], IS in [0, 1], DS = RC x IS in [0, 100], success exactly when
    /// DS > 99.95 (every CAV completed without a penalising infraction is one; a success has no
    /// penalising infraction); category n = routes, DS, RC, IS the means (within the same
    /// bounds, DS at most the best route's), SR the share of successful routes, in [0, 1].
    #[test]
    fn route_scores_and_category_figures_stay_in_bounds_and_sr_is_the_share_of_successes(
        routes in prop::collection::vec(prop::collection::vec(cav_outcome(), 0..5), 0..20),
    ) {
        let p = LeaderboardParams::default();
        for cavs in &routes {
            check_score_bounds(cavs, &p)?;
        }
        let scores: Vec<_> = routes.iter().map(|cavs| route_score(cavs, &p)).collect();
        let f = category_figures(&scores);
        prop_assert_eq!(f.n, scores.len());
        prop_assert!((0.0..=100.0).contains(&f.ds) && (0.0..=100.0).contains(&f.rc), "{f:?}");
        prop_assert!((0.0..=1.0).contains(&f.is) && (0.0..=1.0).contains(&f.sr), "{f:?}");
        let successes = scores.iter().filter(|s| s.success).count();
        if scores.is_empty() {
            prop_assert_eq!(f.sr, 0.0);
        } else {
            prop_assert!((f.sr - successes as f64 / scores.len() as f64).abs() < 1e-12, "{f:?}");
            let mean = |g: fn(&colmin_sim::metrics::RouteScore) -> f64| {
                scores.iter().map(g).sum::<f64>() / scores.len() as f64
            };
            prop_assert!((f.ds - mean(|s| s.ds)).abs() < 1e-9 && (f.rc - mean(|s| s.rc)).abs() < 1e-9);
            prop_assert!((f.is - mean(|s| s.is)).abs() < 1e-12);
            let max_ds = scores.iter().map(|s| s.ds).fold(0.0, f64::max);
            prop_assert!(f.ds <= max_ds + 1e-9);
        }
    }
}

/// The case the world property found: an obstacle longer than a vehicle (a scenario's
/// `[[static]]` may be up to 50 m long) touched near its far end by a vehicle whose centre is
/// more than two vehicle half-diagonals away from the obstacle's centre. The contact broad phase
/// assumed no actor is larger than a vehicle and missed it.
#[test]
fn a_vehicle_touching_the_end_of_a_long_obstacle_is_in_contact_with_it() {
    let map = colmin_sim::builders::highway(&colmin_sim::builders::HighwayParams::default()).expect("highway");
    let mut world =
        colmin_sim::World::new(std::sync::Arc::new(map), Default::default(), colmin_sim::Rng::derived(0, "t"));
    let cav = world.spawn(
        ActorKind::Cav,
        Vec2::new(0.0, 0.0),
        0.0,
        0.0,
        (4.9, 2.1),
        Behavior::Controlled(Control::default()),
    );
    // A 40 m barrier from x = -3 to x = 37: its rear 2.45 m overlap the CAV's front half.
    let wall = world.spawn(ActorKind::Static, Vec2::new(17.0, 0.0), 0.0, 0.0, (40.0, 0.5), Behavior::Parked);
    world.step();
    assert!(world.actor(cav).obb().intersects(&world.actor(wall).obb()));
    assert_eq!(world.contacts(), &[colmin_sim::world::Contact { a: cav, b: wall }]);
}
