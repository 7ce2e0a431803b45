//! The emergency-braking layer: the last check between the plan and the wheels, and the one part
//! of the stack that trusts no message. It reads only the CAV's own sensor: not the V2X-merged
//! observation, not a partner's broadcast intent, not the negotiated plan. Every object it sees
//! is assumed to keep its current velocity and the ego to follow the plan it is about to drive;
//! if the two footprints, each grown by a margin, would overlap sooner than the ego could stop
//! (its speed over the braking deceleration, plus a reaction allowance), it brakes fully for
//! this control period. Objects that would strike the ego from behind are left alone: braking
//! does not help against those.
//!
//! It is deliberately late (a last-moment brake, as production AEB is): the predictor and the
//! negotiation handle the ordinary cases, and an early brake would stop CAVs for every partner
//! that is slowing down to give way.

use crate::planner::Plan;
use colmin_sim::geometry::{Obb, Polyline, Vec2};
use colmin_sim::observation::ObservedObject;
use colmin_sim::ActorId;
use serde::{Deserialize, Serialize};

/// Emergency-braking settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AebParams {
    /// Whether the layer is on. Off by default, as in the paper's driving stack, so that the
    /// benchmark compares the coordination methods alone; the robustness study turns it on.
    pub enabled: bool,
    /// Deceleration the layer counts on when braking fully, m/s^2 (the world's full brake is 8).
    pub brake_decel: f64,
    /// Added to the stopping time: the control period and actuation, seconds.
    pub reaction_s: f64,
    /// Margin around each footprint, metres.
    pub margin_m: f64,
    /// Longest look-ahead, seconds.
    pub horizon_s: f64,
}

impl Default for AebParams {
    fn default() -> Self {
        Self { enabled: false, brake_decel: 8.0, reaction_s: 0.3, margin_m: 0.3, horizon_s: 3.0 }
    }
}

impl AebParams {
    /// Checks the ranges, naming the field.
    pub fn validate(&self) -> Result<(), String> {
        use colmin_sim::check_range;
        check_range("drive.aeb.brake_decel", self.brake_decel, 0.0, 50.0, true)?;
        check_range("drive.aeb.reaction_s", self.reaction_s, 0.0, 10.0, false)?;
        check_range("drive.aeb.margin_m", self.margin_m, 0.0, 10.0, false)?;
        check_range("drive.aeb.horizon_s", self.horizon_s, 0.0, 60.0, false)
    }
}

/// Why the layer braked: the object and the predicted time to contact, seconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trigger {
    pub id: ActorId,
    pub ttc: f64,
}

/// The ego as the layer needs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EgoPose {
    pub pos: Vec2,
    pub heading: f64,
    pub speed: f64,
    pub length: f64,
    pub width: f64,
}

/// Half-steps between plan waypoints: contacts are looked for every `step_s / SUBSTEPS`.
const SUBSTEPS: usize = 2;

/// Above this speed, m/s, the layer brakes even when braking cannot avoid the contact (it
/// lowers the impact speed); below it, a brake that avoids nothing would only hold the CAV in
/// the way (standing in a junction while a car creeps into it), so it lets the plan go on.
/// Braking "avoids" a contact when, braking, the bare footprints would not touch within the
/// window: inside the margins, a slow CAV is held rather than let creep into the other.
const MITIGATION_SPEED: f64 = 2.0;

/// Whether to brake now: the first object of the CAV's own `sensed` objects whose footprint
/// would overlap the ego's within the stopping time, following `plan` (waypoints every
/// `step_s`), when braking fully avoids that contact or the ego is fast enough for braking to
/// lessen it.
pub fn emergency_brake(
    ego: &EgoPose,
    plan: &Plan,
    step_s: f64,
    sensed: &[ObservedObject],
    p: &AebParams,
) -> Option<Trigger> {
    if !p.enabled || step_s.is_nan() || step_s <= 0.0 || !ego.speed.is_finite() || plan.points.is_empty() {
        return None;
    }
    let decel = p.brake_decel.max(0.1);
    let window = (ego.speed / decel + p.reaction_s).min(p.horizon_s);
    let reach = ego.speed * window + 2.0 * (ego.length + ego.width);
    let near: Vec<&ObservedObject> = sensed
        .iter()
        .filter(|o| {
            o.pos.is_finite() && o.speed.is_finite() && o.pos.dist(ego.pos) < reach + o.speed * window + o.length
        })
        .collect();
    if near.is_empty() {
        return None;
    }
    let dt = step_s / SUBSTEPS as f64;
    let steps = ((window / dt).ceil() as usize).min(plan.points.len() * SUBSTEPS);
    let along_plan = |i: usize| ego_pose_at(ego, plan, i);
    let threat = first_contact(ego, &near, p.margin_m, dt, steps, along_plan)?;
    // The same path, braking fully from now on.
    let path = Polyline::new(std::iter::once(ego.pos).chain(plan.points.iter().copied()).collect());
    let braking = |i: usize| {
        let t = (i as f64 * dt).min(ego.speed / decel);
        along_path(ego, path.as_ref(), ego.speed * t - 0.5 * decel * t * t)
    };
    // Braking avoids the contact when the footprints themselves (without the margins) would not
    // touch, or touch only later.
    let avoided = first_contact(ego, &near, 0.0, dt, steps, braking).is_none_or(|t| t.ttc > threat.ttc + 1e-9);
    (avoided || ego.speed > MITIGATION_SPEED).then_some(threat)
}

/// The first predicted contact of the ego, posed at half-step `i` by `pose`, with an object
/// moving at constant velocity (each footprint grown by `margin`), skipping objects that would
/// strike it from behind.
fn first_contact(
    ego: &EgoPose,
    near: &[&ObservedObject],
    margin: f64,
    dt: f64,
    steps: usize,
    pose: impl Fn(usize) -> (Vec2, f64),
) -> Option<Trigger> {
    let m2 = 2.0 * margin;
    // Objects whose first contact comes from behind (they would pass through the ego's place
    // afterwards, at constant velocity: those later overlaps are not threats either).
    let mut from_behind = vec![false; near.len()];
    for i in 0..=steps {
        let t = i as f64 * dt;
        let (pos, heading) = pose(i);
        let mine = Obb::new(pos, heading, ego.length + m2, ego.width + m2);
        for (n, o) in near.iter().enumerate() {
            if from_behind[n] {
                continue;
            }
            let q = o.pos + Vec2::from_angle(o.heading) * (o.speed * t);
            let theirs = Obb::new(q, o.heading, o.length + m2, o.width + m2);
            if !mine.intersects(&theirs) {
                continue;
            }
            // From behind: the other's centre is behind the ego's and it is the one closing in.
            if (q - pos).dot(mine.axis) < -0.25 * ego.length {
                from_behind[n] = true;
            } else {
                return Some(Trigger { id: o.id, ttc: t });
            }
        }
    }
    None
}

/// The ego's pose after `i` half-steps of its plan (interpolated between waypoints).
fn ego_pose_at(ego: &EgoPose, plan: &Plan, i: usize) -> (Vec2, f64) {
    let point = |k: usize| if k == 0 { ego.pos } else { plan.points[(k - 1).min(plan.points.len() - 1)] };
    let (k, half) = (i / SUBSTEPS, i % SUBSTEPS);
    let a = point(k);
    let b = point(k + 1);
    let pos = if half == 0 { a } else { a.lerp(b, half as f64 / SUBSTEPS as f64) };
    let d = b - a;
    let heading = if d.norm_sq() > 1e-6 { d.angle() } else { ego.heading };
    (pos, heading)
}

/// The pose `d` metres along the plan's path from the ego (straight on past its last waypoint,
/// or along the ego's heading when the plan does not move).
fn along_path(ego: &EgoPose, path: Option<&Polyline>, d: f64) -> (Vec2, f64) {
    let Some(path) = path else { return (ego.pos + Vec2::from_angle(ego.heading) * d.max(0.0), ego.heading) };
    let len = path.length();
    if d <= len {
        return path.pose_at(d, 0.0);
    }
    let heading = path.heading_at(len);
    (path.end() + Vec2::from_angle(heading) * (d - len), heading)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planner::{plan, PlannerInput, PlannerParams};
    use crate::SpeedIntent;
    use colmin_sim::builders::{highway, HighwayParams};
    use colmin_sim::{ActorKind, Route};

    fn car(id: u32, x: f64, y: f64, heading: f64, speed: f64) -> ObservedObject {
        ObservedObject {
            id: ActorId(id),
            kind: ActorKind::Cav,
            pos: Vec2::new(x, y),
            heading,
            speed,
            length: 4.9,
            width: 2.1,
            range: 10.0,
        }
    }

    fn on() -> AebParams {
        AebParams { enabled: true, ..AebParams::default() }
    }

    fn setup(speed: f64) -> (EgoPose, Plan) {
        let m = highway(&HighwayParams::default()).unwrap();
        let r = Route::build(&m, "h_0", 0.0, &[], None).unwrap();
        let start = r.path.point_at(10.0);
        let input = PlannerInput { s: 10.0, speed, d_min: 50.0, n_objects: 1, leader: None };
        let p = plan(&r, &input, SpeedIntent::Keep, &PlannerParams::default());
        let ego = EgoPose { pos: start, heading: r.path.heading_at(10.0), speed, length: 4.9, width: 2.1 };
        (ego, p)
    }

    #[test]
    fn brakes_for_a_car_crossing_into_the_path_within_the_stopping_time_and_not_before() {
        let (ego, plan) = setup(8.0);
        let ahead = ego.pos + Vec2::from_angle(ego.heading) * 9.0;
        let side = Vec2::from_angle(ego.heading).perp();
        // A car 6 m to the side of a point 9 m ahead, crossing at 6 m/s: there in about 1 s,
        // while stopping from 8 m/s takes 1.3 s.
        let from = ahead + side * 6.0;
        let crossing = car(7, from.x, from.y, ego.heading - std::f64::consts::FRAC_PI_2, 6.0);
        let t = emergency_brake(&ego, &plan, 0.2, &[crossing], &on()).expect("brakes");
        assert_eq!(t.id, ActorId(7));
        assert!(t.ttc > 0.5 && t.ttc <= 1.3, "{t:?}");
        // The same car 30 m to the side is not a threat yet.
        let far = ahead + side * 30.0;
        let far = car(7, far.x, far.y, ego.heading - std::f64::consts::FRAC_PI_2, 6.0);
        assert_eq!(emergency_brake(&ego, &plan, 0.2, &[far], &on()), None);
        // Off, it never brakes.
        let off = AebParams::default();
        assert_eq!(emergency_brake(&ego, &plan, 0.2, &[crossing], &off), None);
    }

    #[test]
    fn ignores_neighbouring_lanes_cars_behind_and_a_standing_ego() {
        let (ego, plan) = setup(8.0);
        let f = Vec2::from_angle(ego.heading);
        let side = f.perp();
        // Alongside in the next lane at the same speed.
        let beside = ego.pos + side * 3.8;
        let beside = car(1, beside.x, beside.y, ego.heading, 8.0);
        // Closing from behind, fast.
        let back = ego.pos - f * 7.0;
        let back = car(2, back.x, back.y, ego.heading, 14.0);
        assert_eq!(emergency_brake(&ego, &plan, 0.2, &[beside, back], &on()), None);
        // A stopped car right ahead: brake.
        let front = ego.pos + f * 9.0;
        let front = car(3, front.x, front.y, ego.heading, 0.0);
        assert!(emergency_brake(&ego, &plan, 0.2, &[front], &on()).is_some());
        // A car already touching the ego's margin from the side: braking cannot avoid it. At
        // 1 m/s the layer lets the plan go on (holding would only keep the ego in the way); at
        // 8 m/s it brakes to lessen the impact.
        let (slow, plan1) = setup(1.0);
        let touching = slow.pos + side * 2.3;
        let touching = car(4, touching.x, touching.y, ego.heading - std::f64::consts::FRAC_PI_2, 1.0);
        assert_eq!(emergency_brake(&slow, &plan1, 0.2, &[touching], &on()), None);
        let touching_fast = ego.pos + side * 2.3;
        let touching_fast = car(4, touching_fast.x, touching_fast.y, ego.heading - std::f64::consts::FRAC_PI_2, 1.0);
        assert!(emergency_brake(&ego, &plan, 0.2, &[touching_fast], &on()).is_some());
    }
}
