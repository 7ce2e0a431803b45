//! Designing benchmark routes: the conflict-point search that the InterDrive suite's generator
//! (`cargo run --release -p colmin-bench --example gen_interdrive`) times its routes at, and a
//! kinematic arrival-time estimate that the suite's tests check them by. The estimate accelerates
//! at 3 m/s^2 to the driving stack's 8 m/s cruise speed (5 m/s from 15 m before a junction
//! turn); the generator itself times each CAV by driving it alone through the closed loop, which
//! the estimate only approximates (left turners arrive 0.7 to 1.5 s earlier in the loop).

use crate::geometry::{wrap_angle, Polyline};
use crate::route::{ManeuverKind, Route};
use crate::Vec2;

/// Cruise speed of the driving stack, m/s.
pub const CRUISE: f64 = 8.0;
/// Speed through junction turns, m/s.
pub const TURN_SPEED: f64 = 5.0;
/// The turn speed applies from this many metres before a turn.
pub const TURN_LOOKAHEAD: f64 = 15.0;
/// Acceleration (and deceleration) of the estimate, m/s^2.
pub const ACCEL: f64 = 3.0;
/// Distance between route centre lines under which two routes conflict, metres.
pub const CONFLICT_DIST: f64 = 1.5;
/// Minimum heading difference of a crossing, degrees.
pub const CROSSING_ANGLE_DEG: f64 = 30.0;

/// The speed the estimate drives at route arc length `s`.
pub fn speed_limit(route: &Route, s: f64) -> f64 {
    let turning = route.maneuvers.iter().any(|m| {
        matches!(m.kind, ManeuverKind::TurnLeft | ManeuverKind::TurnRight) && s >= m.s0 - TURN_LOOKAHEAD && s <= m.s1
    });
    if turning {
        TURN_SPEED
    } else {
        CRUISE
    }
}

/// Estimated time for a CAV spawned at speed `v0` to reach arc length `s_target` of its route.
pub fn arrival_time(route: &Route, v0: f64, s_target: f64) -> f64 {
    let dt = 0.005;
    let (mut s, mut v, mut t) = (0.0_f64, v0, 0.0_f64);
    while s < s_target && t < 600.0 {
        let lim = speed_limit(route, s);
        let v1 = if v < lim { (v + ACCEL * dt).min(lim) } else { (v - ACCEL * dt).max(lim) };
        let ds = 0.5 * (v + v1) * dt;
        if s + ds >= s_target {
            return t + (s_target - s) / (0.5 * (v + v1)).max(1e-6);
        }
        s += ds;
        v = v1;
        t += dt;
    }
    t
}

/// How two routes meet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Paths crossing at more than 30 degrees.
    Crossing,
    /// One path coming within 1.5 m of the other (merging, lane changes).
    Approach,
}

/// Where two routes meet: arc lengths on each.
#[derive(Debug, Clone, Copy)]
pub struct Conflict {
    pub s_a: f64,
    pub s_b: f64,
    pub point: Vec2,
}

pub fn distance_to(path: &Polyline, p: Vec2) -> (f64, f64) {
    let pr = path.project(p);
    (path.point_at(pr.s).dist(p), pr.s)
}

/// The first conflict of route `a` with route `b` (scanning `a` from its start), or `None`.
/// Routes where one starts on the other's path (a follower behind its leader) have none.
pub fn first_conflict(a: &Polyline, b: &Polyline, mode: Mode) -> Option<Conflict> {
    if distance_to(b, a.start()).0 < CONFLICT_DIST || distance_to(a, b.start()).0 < CONFLICT_DIST {
        return None;
    }
    let angle_ok = |sa: f64, sb: f64| {
        mode == Mode::Approach
            || wrap_angle(a.heading_at(sa) - b.heading_at(sb)).abs().to_degrees() > CROSSING_ANGLE_DEG
    };
    let len = a.length();
    let (mut s, mut prev) = (0.0_f64, 0.0_f64);
    while s <= len {
        let p = a.point_at(s);
        let (d, sb) = distance_to(b, p);
        if d < CONFLICT_DIST && angle_ok(s, sb) {
            return Some(match mode {
                Mode::Approach => {
                    // Refine the entry into the 1.5 m band.
                    let (mut lo, mut hi) = (prev, s);
                    for _ in 0..40 {
                        let mid = 0.5 * (lo + hi);
                        if distance_to(b, a.point_at(mid)).0 < CONFLICT_DIST {
                            hi = mid;
                        } else {
                            lo = mid;
                        }
                    }
                    let q = a.point_at(hi);
                    Conflict { s_a: hi, s_b: distance_to(b, q).1, point: q }
                }
                Mode::Crossing => {
                    // The closest approach within this stretch.
                    let mut best = (d, s, sb);
                    let mut t = s;
                    loop {
                        t += 0.05;
                        if t > len {
                            break;
                        }
                        let (d2, sb2) = distance_to(b, a.point_at(t));
                        if !(d2 < CONFLICT_DIST && angle_ok(t, sb2)) {
                            break;
                        }
                        if d2 < best.0 {
                            best = (d2, t, sb2);
                        }
                    }
                    Conflict { s_a: best.1, s_b: best.2, point: a.point_at(best.1) }
                }
            });
        }
        prev = s;
        // The distance to `b` changes by at most the distance moved along `a`.
        s += if d > CONFLICT_DIST { (d - CONFLICT_DIST).max(0.1) } else { 0.1 };
    }
    None
}
