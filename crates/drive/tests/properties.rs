//! Property tests (proptest) of the intent-conditioned planner on the routes of the shipped
//! InterDrive suite (`scenarios/interdrive/`): random routes, start positions, speeds, obstacle
//! distances (NaN, infinite and negative ones included), object counts, intents and planner
//! parameters.
//!
//! The contract these properties pin down (read from `planner::plan_into`):
//! - the acceleration `a = intent_accel(intent, d_min, n)` lies within the intent's
//!   `SpeedIntent::accel_bounds` (a_l, a_h), and is exactly 0 for KEEP;
//! - the start speed is the input speed clipped at 0 from below and *not* at the cap; each
//!   waypoint's speed is the previous one plus `a * step_s`, clipped to [0, speed_cap]. So every
//!   waypoint speed is in [0, cap]; between waypoints the change is exactly `a * step_s` unless a
//!   clip is active (then the speed sits at 0 or at the cap and the change lies between 0 and
//!   `a * step_s`); a vehicle above the cap is brought down to it at the first waypoint whatever
//!   the intent (the one change that can exceed the intent's bounds);
//! - waypoints advance along the route by the trapezoidal distance of the speed profile: their
//!   route arc length never decreases; up to the route's end each waypoint is the route point at
//!   its arc length (on the path), beyond it the route's last heading is continued in a straight
//!   line.
//!
//! Inputs outside the contract, not generated here: a non-finite speed (the world never produces
//! one: see the world property in `colmin-sim`) and a negative or non-finite `speed_cap` (refused
//! by the configuration's validation).

use colmin_drive::planner::{intent_accel, plan, PlannerInput, PlannerParams};
use colmin_drive::SpeedIntent;
use colmin_sim::{Route, Vec2};
use proptest::prelude::*;
use proptest::sample::Index;
use std::sync::LazyLock;

/// `n` cases, or `PROPTEST_CASES` when set (for a longer local run).
fn cases(n: u32) -> u32 {
    std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(n)
}

/// Every CAV route of the shipped suite's 46 scenarios.
static ROUTES: LazyLock<Vec<Route>> = LazyLock::new(|| {
    let suite = colmin_sim::suite::builtin().unwrap_or_else(|e| panic!("{e}"));
    let routes: Vec<Route> = suite.into_iter().flat_map(|s| s.routes).collect();
    assert!(routes.len() > 100, "{} routes", routes.len());
    routes
});

fn intent() -> impl Strategy<Value = SpeedIntent> {
    prop::sample::select(SpeedIntent::ALL.to_vec())
}

/// An obstacle distance: mostly ordinary, sometimes out of the formula's range, negative,
/// infinite or NaN (no obstacle perceived is reported as a large or NaN distance).
fn d_min() -> impl Strategy<Value = f64> {
    prop_oneof![
        6 => 0.0..80.0f64,
        1 => -1e6..0.0f64,
        1 => 80.0..1e9f64,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
    ]
}

#[derive(Debug, Clone)]
struct Case {
    route: Index,
    /// Start as a fraction of the route length (beyond 1: already past its end).
    start: f64,
    input: PlannerInput,
    intent: SpeedIntent,
    params: PlannerParams,
}

fn case() -> impl Strategy<Value = Case> {
    (
        any::<Index>(),
        prop_oneof![8 => 0.0..1.0f64, 1 => Just(0.0), 1 => 1.0..1.3f64],
        prop_oneof![6 => 0.0..8.0f64, 2 => 8.0..25.0f64, 1 => -10.0..0.0f64, 1 => Just(8.0)],
        d_min(),
        prop_oneof![4 => 0..30usize, 1 => Just(usize::MAX)],
        intent(),
        prop_oneof![
            3 => Just(PlannerParams::default()),
            1 => (1..40usize, 0.01..0.5f64, 0.0..20.0f64)
                .prop_map(|(waypoints, step_s, speed_cap)| PlannerParams { waypoints, step_s, speed_cap, ..PlannerParams::default() }),
        ],
    )
        .prop_map(|(route, start, speed, d_min, n_objects, intent, params)| Case {
            route,
            start,
            input: PlannerInput { s: 0.0, speed, d_min, n_objects, leader: None },
            intent,
            params,
        })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(512), failure_persistence: None, ..ProptestConfig::default() })]

    /// The planner's acceleration lies within the intent's bounds (exactly 0 for KEEP), for any
    /// obstacle distance (NaN, infinite, negative) and object count.
    #[test]
    fn intent_accel_lies_within_the_intents_bounds(i in intent(), d in d_min(), n in any::<usize>()) {
        let a = intent_accel(i, d, n);
        let (lo, hi) = i.accel_bounds();
        prop_assert!(a.is_finite() && a >= lo - 1e-12 && a <= hi + 1e-12, "{i:?}: {a} outside [{lo}, {hi}]");
        if i == SpeedIntent::Keep {
            prop_assert_eq!(a, 0.0);
        }
    }

    /// Planned waypoints lie on the route path (within 1e-6 m; on its straight continuation
    /// past the end) and advance monotonically along it, and the speed profile is the intent's
    /// acceleration clipped to [0, cap]: never negative, never above the cap (a start above the
    /// cap is brought to it at the first waypoint), each change exactly a * step_s unless a clip
    /// is active, and never outside [min(a_l, 0), max(a_h, 0)] * step_s between waypoints.
    #[test]
    fn waypoints_follow_the_route_and_speeds_respect_the_intents_bounds_and_the_cap(c in case()) {
        let route = &ROUTES[c.route.index(ROUTES.len())];
        let len = route.length();
        let mut input = c.input;
        input.s = c.start * len;
        let p = &c.params;
        let plan = plan(route, &input, c.intent, p);
        let n = p.waypoints;
        prop_assert_eq!((plan.points.len(), plan.speeds.len(), plan.s.len()), (n, n, n));

        let a = intent_accel(c.intent, input.d_min, input.n_objects);
        let (al, ah) = c.intent.accel_bounds();
        let (dv_lo, dv_hi) = (al.min(0.0) * p.step_s - 1e-9, ah.max(0.0) * p.step_s + 1e-9);
        let cap = p.speed_cap;
        let mut v_prev = input.speed.max(0.0);
        let mut s_prev = input.s;
        // Where a route arc length is: on the path, or on its straight continuation.
        let at = |s: f64| {
            if s <= len {
                route.path.point_at(s)
            } else {
                route.path.end() + Vec2::from_angle(route.path.heading_at(len)) * (s - len)
            }
        };
        let mut p_prev = at(input.s);
        for k in 0..n {
            let (v, s, q) = (plan.speeds[k], plan.s[k], plan.points[k]);
            prop_assert!(v.is_finite() && s.is_finite() && q.is_finite(), "waypoint {k} not finite");
            // Speed: in [0, cap], the clipped step of the intent's acceleration.
            prop_assert!((0.0..=cap).contains(&v), "waypoint {k}: speed {v}, cap {cap}");
            prop_assert_eq!(v, (v_prev + a * p.step_s).clamp(0.0, cap), "waypoint {}", k);
            let dv = v - v_prev;
            if v_prev <= cap {
                prop_assert!(dv >= dv_lo && dv <= dv_hi, "waypoint {k}: change {dv} outside the {:?} bounds", c.intent);
                let clipped = v == 0.0 || v == cap;
                prop_assert!(clipped || (dv - a * p.step_s).abs() < 1e-9, "waypoint {k}: change {dv}, a {a}");
                if clipped {
                    prop_assert!(dv.abs() <= (a * p.step_s).abs() + 1e-9 && dv * a >= 0.0, "waypoint {k}");
                }
            } else {
                // Starting above the cap: brought down to it (or below, braking) at once.
                prop_assert_eq!(k, 0);
                prop_assert!(v <= cap && dv < 0.0);
            }
            // Arc length: the trapezoid of the speeds, never decreasing.
            prop_assert!((s - s_prev - 0.5 * (v_prev + v) * p.step_s).abs() < 1e-9, "waypoint {k}");
            prop_assert!(s >= s_prev, "waypoint {k} went back: {s_prev} -> {s}");
            // Position: on the path at its arc length, or on the continuation past the end.
            if s <= len {
                prop_assert!(q.dist(route.path.point_at(s)) < 1e-9, "waypoint {k} off its arc length");
                let pr = route.path.project(q);
                let on_path = route.path.point_at(pr.s);
                prop_assert!(q.dist(on_path) < 1e-6, "waypoint {k} is {} m off the path", q.dist(on_path));
                prop_assert!((pr.s - s).abs() < 1e-6, "waypoint {k} projects to {} not {s}", pr.s);
            } else {
                prop_assert!(q.dist(at(s)) < 1e-9, "waypoint {k} off the continuation past the end");
            }
            // A chord is never longer than the arc.
            prop_assert!(q.dist(p_prev) <= s - s_prev + 1e-9, "waypoint {k} jumped");
            v_prev = v;
            s_prev = s;
            p_prev = q;
        }
    }
}
