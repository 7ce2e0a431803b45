//! The intent-conditioned waypoint planner (REFERENCE section 2): 20 waypoints at 0.2 s along
//! the route, with the acceleration a = 0.5 a_dis + 0.5 a_den given by the intent's bounds, the
//! distance to the nearest obstacle and the number of objects nearby; speed capped at 8 m/s.
//! A plan respects the vehicle ahead in the path: it never goes past where that vehicle will be
//! at the speed the CAV perceives (braking at [`PlannerParams::leader_brake`], 0 by default:
//! constant velocity), less [`PlannerParams::leader_margin`]: a follower does not plan to drive
//! into the car ahead, and its plan still shows where it will go behind it.

use crate::intent::SpeedIntent;
use colmin_sim::{Route, Vec2};
use serde::{Deserialize, Serialize};

/// Planner constants (REFERENCE section 2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlannerParams {
    /// Number of waypoints: 20.
    pub waypoints: usize,
    /// Time between waypoints: 0.2 s.
    pub step_s: f64,
    /// Speed cap: 8 m/s.
    pub speed_cap: f64,
    /// Deceleration the vehicle ahead is assumed to brake at, m/s^2 (0: it keeps the speed the
    /// CAV perceives; a larger value shortens followers' plans and hides their conflicts with
    /// crossing traffic).
    pub leader_brake: f64,
    /// Bumper-to-bumper distance a plan keeps behind where the vehicle ahead could be, metres.
    pub leader_margin: f64,
}

impl Default for PlannerParams {
    fn default() -> Self {
        Self { waypoints: 20, step_s: 0.2, speed_cap: 8.0, leader_brake: 0.0, leader_margin: 1.0 }
    }
}

/// The vehicle ahead in the path, as the CAV perceives it (own sensor and V2X).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Leader {
    /// Bumper-to-bumper gap along the path, metres.
    pub gap: f64,
    /// Its speed along the path, m/s.
    pub speed: f64,
}

impl Leader {
    /// How far ahead of the CAV's position now its rear bumper can be at time `t` at the
    /// earliest, braking at `brake` until it stands: gap + v t - brake t^2 / 2.
    pub fn reach(&self, t: f64, brake: f64) -> f64 {
        let v = self.speed.max(0.0);
        let t = if brake > 0.0 { t.min(v / brake) } else { t };
        self.gap + v * t - 0.5 * brake.max(0.0) * t * t
    }
}

/// What the planner needs to know of a vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlannerInput {
    /// Arc length of the vehicle on its route.
    pub s: f64,
    pub speed: f64,
    /// Distance to the nearest perceived obstacle, metres.
    pub d_min: f64,
    /// Number of perceived objects nearby.
    pub n_objects: usize,
    /// The vehicle ahead in the path that the plan stays behind, if any.
    #[serde(default)]
    pub leader: Option<Leader>,
}

/// A plan: waypoints at `step_s`, with the speed reached at each.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Plan {
    pub points: Vec<Vec2>,
    pub speeds: Vec<f64>,
    /// Route arc length of each waypoint.
    pub s: Vec<f64>,
    /// Heading of the route at each waypoint (empty for a plan not made by the planner:
    /// conflict detection then takes headings from successive waypoints).
    #[serde(default)]
    pub headings: Vec<f64>,
}

impl Plan {
    /// Path length covered by the plan from `s0`.
    pub fn length_from(&self, s0: f64) -> f64 {
        self.s.last().map_or(0.0, |&s| s - s0)
    }
}

/// The planner's acceleration for an intent (REFERENCE section 2):
/// a_dis = a_l + (a_h - a_l)(clip(d_min, 5, 50) - 5)/45,
/// a_den = 1 / (1/a_h + (1/a_l - 1/a_h)(clip(n, 1, 20) - 1)/19), a = (a_dis + a_den)/2.
pub fn intent_accel(intent: SpeedIntent, d_min: f64, n_objects: usize) -> f64 {
    let (al, ah) = intent.accel_bounds();
    if al == 0.0 || ah == 0.0 {
        return 0.0; // KEEP
    }
    let d = if d_min.is_nan() { 50.0 } else { d_min.clamp(5.0, 50.0) };
    let a_dis = al + (ah - al) * (d - 5.0) / 45.0;
    let n = (n_objects as f64).clamp(1.0, 20.0);
    let a_den = 1.0 / (1.0 / ah + (1.0 / al - 1.0 / ah) * (n - 1.0) / 19.0);
    0.5 * a_dis + 0.5 * a_den
}

/// Plans `params.waypoints` waypoints along `route` for `intent`, into `out` (reused).
pub fn plan_into(route: &Route, input: &PlannerInput, intent: SpeedIntent, params: &PlannerParams, out: &mut Plan) {
    out.points.clear();
    out.speeds.clear();
    out.s.clear();
    out.headings.clear();
    let a = intent_accel(intent, input.d_min, input.n_objects);
    let mut v = input.speed.clamp(0.0, params.speed_cap.max(input.speed));
    let mut s = input.s;
    let len = route.length();
    for k in 0..params.waypoints {
        let v_next = (v + a * params.step_s).clamp(0.0, params.speed_cap);
        s += 0.5 * (v + v_next) * params.step_s;
        v = v_next;
        let (s_k, v_k) = behind_leader(input, params, k, s, v, out.s.last().copied());
        // Past the route's end the vehicle keeps going straight on.
        let (p, h) = if s_k <= len {
            (route.path.point_at(s_k), route.path.heading_at(s_k))
        } else {
            let h = route.path.heading_at(len);
            (route.path.end() + Vec2::from_angle(h) * (s_k - len), h)
        };
        out.points.push(p);
        out.speeds.push(v_k);
        out.s.push(s_k);
        out.headings.push(h);
    }
}

/// The `k`-th waypoint's arc length and speed, `s` and `v` on a free road, kept behind where
/// the leader could be (never going backwards from the previous waypoint's `prev`).
fn behind_leader(
    input: &PlannerInput,
    params: &PlannerParams,
    k: usize,
    s: f64,
    v: f64,
    prev: Option<f64>,
) -> (f64, f64) {
    let Some(leader) = input.leader else { return (s, v) };
    let t = (k + 1) as f64 * params.step_s;
    let cap = input.s + leader.reach(t, params.leader_brake) - params.leader_margin;
    if s <= cap {
        return (s, v);
    }
    let floor = prev.unwrap_or(input.s);
    let leader_v = (leader.speed - params.leader_brake * t).max(0.0);
    (cap.max(floor), v.min(leader_v))
}

/// `plan` continued along `route` at its last waypoint's speed to `waypoints` waypoints at
/// `step_s` (unchanged where it has as many already; past the route's end straight on): where a
/// vehicle will be beyond its planner's horizon if it keeps the speed it plans to reach, from
/// what it broadcasts (its route and its plan).
pub fn continued(route: &Route, plan: &Plan, waypoints: usize, step_s: f64) -> Plan {
    let mut out = plan.clone();
    let (Some(&s0), Some(&v)) = (plan.s.last(), plan.speeds.last()) else { return out };
    let len = route.length();
    let mut s = s0;
    while out.points.len() < waypoints {
        s += v * step_s;
        let (p, h) = if s <= len {
            (route.path.point_at(s), route.path.heading_at(s))
        } else {
            let h = route.path.heading_at(len);
            (route.path.end() + Vec2::from_angle(h) * (s - len), h)
        };
        out.points.push(p);
        out.speeds.push(v);
        out.s.push(s);
        if out.headings.len() + 1 == out.points.len() {
            out.headings.push(h);
        }
    }
    out
}

/// [`plan_into`] into a new plan.
pub fn plan(route: &Route, input: &PlannerInput, intent: SpeedIntent, params: &PlannerParams) -> Plan {
    let mut p = Plan::default();
    plan_into(route, input, intent, params, &mut p);
    p
}

#[cfg(test)]
mod tests {
    use super::*;
    use colmin_sim::builders::{highway, HighwayParams};

    #[test]
    fn acceleration_formula_matches_hand_computed_values() {
        // STOP is -10 whatever the surroundings.
        assert_eq!(intent_accel(SpeedIntent::Stop, 20.0, 7), -10.0);
        // FASTER, free road (d 50, n 1): a_dis = 5, a_den = 5 -> 5.
        assert!((intent_accel(SpeedIntent::Faster, 80.0, 0) - 5.0).abs() < 1e-12);
        // FASTER, crowded (d 5, n 20): a_dis = 1, a_den = 1 -> 1.
        assert!((intent_accel(SpeedIntent::Faster, 2.0, 30) - 1.0).abs() < 1e-12);
        // SLOWER, d 27.5 (halfway), n 1: a_dis = -4.5, a_den = -1 -> -2.75.
        assert!((intent_accel(SpeedIntent::Slower, 27.5, 1) + 2.75).abs() < 1e-12);
        assert_eq!(intent_accel(SpeedIntent::Keep, 10.0, 3), 0.0);
    }

    #[test]
    fn waypoints_follow_the_route_with_the_intents_speed_profile() {
        let m = highway(&HighwayParams::default()).unwrap();
        let r = Route::build(&m, "h_1", 10.0, &[], None).unwrap();
        let input = PlannerInput { s: 0.0, speed: 6.0, d_min: 50.0, n_objects: 1, leader: None };
        let p = plan(&r, &input, SpeedIntent::Faster, &PlannerParams::default());
        assert_eq!(p.points.len(), 20);
        // +5 m/s^2 from 6 m/s reaches the 8 m/s cap at the 2nd waypoint.
        assert!((p.speeds[0] - 7.0).abs() < 1e-9 && p.speeds[1] == 8.0 && p.speeds[19] == 8.0);
        assert!(p.points.iter().all(|q| (q.y - 3.8).abs() < 1e-9));
        let k = plan(&r, &input, SpeedIntent::Keep, &PlannerParams::default());
        assert!((k.s[19] - 6.0 * 4.0).abs() < 1e-9, "KEEP covers 4 s at 6 m/s");
        let st = plan(&r, &input, SpeedIntent::Stop, &PlannerParams::default());
        // From 6 m/s at -10 m/s^2: 4, 2, 0 -> 0.2*(5 + 3 + 1) = 1.8 m, then stands.
        assert!((st.s[19] - 1.8).abs() < 1e-9 && st.speeds[2] == 0.0);
        assert!(p.headings.iter().all(|h| h.abs() < 1e-9), "east along the highway");
    }

    #[test]
    fn a_plan_stays_behind_where_the_vehicle_ahead_could_be_if_it_braked() {
        let m = highway(&HighwayParams::default()).unwrap();
        let r = Route::build(&m, "h_1", 10.0, &[], None).unwrap();
        let params = PlannerParams { leader_brake: 5.0, ..PlannerParams::default() };
        // 8 m/s behind a leader 10 m ahead at 8 m/s: braking at 5 m/s^2 it stands after 6.4 m.
        let leader = Leader { gap: 10.0, speed: 8.0 };
        let input = PlannerInput { s: 0.0, speed: 8.0, d_min: 15.0, n_objects: 1, leader: Some(leader) };
        let p = plan(&r, &input, SpeedIntent::Keep, &params);
        let free = plan(&r, &PlannerInput { leader: None, ..input }, SpeedIntent::Keep, &params);
        for k in 0..20 {
            let t = (k + 1) as f64 * params.step_s;
            assert!(p.s[k] <= leader.reach(t, params.leader_brake) - params.leader_margin + 1e-9, "{k}");
            assert!(p.s[k] <= free.s[k] && (k == 0 || p.s[k] >= p.s[k - 1]));
        }
        assert!((p.s[19] - (10.0 + 6.4 - 1.0)).abs() < 1e-9 && p.speeds[19] == 0.0);
        // Far enough ahead, nothing changes.
        let far = PlannerInput { leader: Some(Leader { gap: 60.0, speed: 8.0 }), ..input };
        assert_eq!(plan(&r, &far, SpeedIntent::Keep, &params), free);
        // By default the leader keeps its speed: a KEEP plan behind a slower one closes up to
        // the margin and then follows it.
        let slow = PlannerInput { leader: Some(Leader { gap: 4.0, speed: 4.0 }), ..input };
        let p = plan(&r, &slow, SpeedIntent::Keep, &PlannerParams::default());
        assert!((p.s[19] - (4.0 + 16.0 - 1.0)).abs() < 1e-9 && p.speeds[19] == 4.0);
    }
}
