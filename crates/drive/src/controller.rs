//! The PID controller that turns waypoints into throttle, brake and steer (REFERENCE section 2):
//! steering on the angle to a target point 10 m ahead on the route, speed towards the speed of
//! the first waypoints, and the anti-deadlock rule that pushes a vehicle stuck for 100 control
//! steps.

use crate::planner::Plan;
use colmin_sim::geometry::wrap_angle;
use colmin_sim::{Control, Route, Vec2};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Controller gains and rules (REFERENCE section 2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControllerParams {
    /// Steering PID: KP 1.0, KI 0.2, KD 0.1, window 5.
    pub steer_kp: f64,
    pub steer_ki: f64,
    pub steer_kd: f64,
    pub steer_window: usize,
    /// Speed PID: KP 5.0, KI 1.0, KD 0.1, window 20.
    pub speed_kp: f64,
    pub speed_ki: f64,
    pub speed_kd: f64,
    pub speed_window: usize,
    /// Target point distance ahead on the route, metres: 10.
    pub lookahead_m: f64,
    /// Cross-track correction, colmin's addition (0 is the reference's controller): the steering
    /// angle also turns towards the route by atan(gain x lateral offset / max(speed, 1 m/s)), as
    /// in Stanley's controller. 0.5: without it the angle to a point 10 m ahead cuts a left turn
    /// by about a metre towards the oncoming lane, off the centre line every plan assumes.
    pub cross_track_gain: f64,
    /// Throttle is clipped to [0, 0.75].
    pub max_throttle: f64,
    /// Brake when speed > 1.1 x desired.
    pub brake_ratio: f64,
    /// Anti-deadlock: after 100 control steps below 0.2 m/s, throttle 0.8 for 12 steps.
    pub deadlock_steps: u32,
    pub deadlock_speed: f64,
    pub deadlock_throttle: f64,
    pub deadlock_burst_steps: u32,
    /// Whether the anti-deadlock rule is on.
    pub anti_deadlock: bool,
}

/// Desired speed below which the controller brakes to a stop, m/s (the stop threshold of the
/// PID controllers CoLMDriver's comes from).
const STOP_SPEED: f64 = 0.4;

/// How much faster than now a plan's last waypoint must be for it to count as a start from
/// standstill rather than a stop, m/s.
const START_MARGIN: f64 = 0.1;

impl Default for ControllerParams {
    fn default() -> Self {
        Self {
            steer_kp: 1.0,
            steer_ki: 0.2,
            steer_kd: 0.1,
            steer_window: 5,
            speed_kp: 5.0,
            speed_ki: 1.0,
            speed_kd: 0.1,
            speed_window: 20,
            lookahead_m: 10.0,
            cross_track_gain: 0.5,
            max_throttle: 0.75,
            brake_ratio: 1.1,
            deadlock_steps: 100,
            deadlock_speed: 0.2,
            deadlock_throttle: 0.8,
            deadlock_burst_steps: 12,
            anti_deadlock: true,
        }
    }
}

/// A PID over a sliding window: output = KP e + KI mean(window) + KD (e - e_prev), as in
/// CoLMDriver's controller.
#[derive(Debug, Clone, PartialEq)]
pub struct Pid {
    kp: f64,
    ki: f64,
    kd: f64,
    window: VecDeque<f64>,
    cap: usize,
}

impl Pid {
    pub fn new(kp: f64, ki: f64, kd: f64, window: usize) -> Pid {
        let cap = window.max(1);
        Pid { kp, ki, kd, window: VecDeque::with_capacity(cap + 1), cap }
    }
    pub fn step(&mut self, e: f64) -> f64 {
        let e = if e.is_finite() { e } else { 0.0 };
        self.window.push_back(e);
        if self.window.len() > self.cap {
            self.window.pop_front();
        }
        let mean = self.window.iter().sum::<f64>() / self.window.len() as f64;
        let prev = if self.window.len() >= 2 { self.window[self.window.len() - 2] } else { e };
        self.kp * e + self.ki * mean + self.kd * (e - prev)
    }
}

/// One CAV's controller state.
#[derive(Debug, Clone, PartialEq)]
pub struct Controller {
    params: ControllerParams,
    steer: Pid,
    speed: Pid,
    stuck_steps: u32,
    burst_left: u32,
}

/// What the controller saw and did, for diagnostics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlOutput {
    pub control: Control,
    pub desired_speed: f64,
    /// The anti-deadlock push is active.
    pub pushing: bool,
}

impl Controller {
    pub fn new(params: ControllerParams) -> Controller {
        let steer = Pid::new(params.steer_kp, params.steer_ki, params.steer_kd, params.steer_window);
        let speed = Pid::new(params.speed_kp, params.speed_ki, params.speed_kd, params.speed_window);
        Controller { params, steer, speed, stuck_steps: 0, burst_left: 0 }
    }

    /// The control for the next control period, following `plan` along `route` from pose
    /// (`pos`, `heading`) at `speed`, at route arc length `s` and signed offset `lateral` from
    /// the route (positive left: the route tracker's projection, which gives both).
    /// `clear_ahead` is false while something stands right in front of the vehicle in its path:
    /// the anti-deadlock push is held back then (it breaks standoffs, it does not ram).
    #[allow(clippy::too_many_arguments)]
    pub fn control(
        &mut self,
        route: &Route,
        s: f64,
        lateral: f64,
        pos: Vec2,
        heading: f64,
        speed: f64,
        plan: &Plan,
        step_s: f64,
        clear_ahead: bool,
    ) -> ControlOutput {
        let p = &self.params;
        // Steering: angle to the route point `lookahead_m` ahead.
        let len = route.length();
        let ts = s + p.lookahead_m;
        let target = if ts <= len {
            route.path.point_at(ts)
        } else {
            route.path.end() + Vec2::from_angle(route.path.heading_at(len)) * (ts - len)
        };
        let mut angle = wrap_angle((target - pos).angle() - heading);
        if p.cross_track_gain > 0.0 {
            angle -= (p.cross_track_gain * lateral / speed.max(1.0)).atan();
        }
        let steer = self.steer.step(angle).clamp(-1.0, 1.0);
        // Speed: the speed of the first waypoints.
        let desired = match plan.s.len() {
            0 => 0.0,
            1 => (plan.s[0] - s) / step_s,
            _ => (plan.s[1] - plan.s[0]) / step_s,
        }
        .max(0.0);
        let delta = (desired - speed).clamp(0.0, 0.25);
        let mut throttle = self.speed.step(delta).clamp(0.0, p.max_throttle);
        // Below STOP_SPEED the first waypoints mean "stop", unless the plan speeds up from there:
        // a CAV that stands and plans a gentle start (FASTER among many objects close by,
        // about 1 m/s^2, is 0.3 m/s between its first waypoints) would otherwise be braked
        // until the anti-deadlock push, 20 s later.
        let starting = plan.speeds.last().is_some_and(|&v| v > desired.max(speed) + START_MARGIN);
        let stop = desired < STOP_SPEED && !starting;
        let braking = stop || speed > p.brake_ratio * desired;
        let mut brake = 0.0;
        if braking {
            throttle = 0.0;
            brake = if stop { 1.0 } else { ((speed - desired) / 2.0).clamp(0.1, 1.0) };
        }
        // Anti-deadlock.
        let mut pushing = false;
        if p.anti_deadlock {
            if self.burst_left > 0 {
                self.burst_left -= 1;
                throttle = p.deadlock_throttle;
                brake = 0.0;
                pushing = true;
            } else if speed < p.deadlock_speed && clear_ahead {
                self.stuck_steps += 1;
                if self.stuck_steps >= p.deadlock_steps {
                    self.stuck_steps = 0;
                    self.burst_left = p.deadlock_burst_steps.saturating_sub(1);
                    throttle = p.deadlock_throttle;
                    brake = 0.0;
                    pushing = true;
                }
            } else if speed >= p.deadlock_speed {
                self.stuck_steps = 0;
            }
        }
        ControlOutput { control: Control { throttle, brake, steer }, desired_speed: desired, pushing }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planner::{plan, PlannerInput, PlannerParams};
    use crate::SpeedIntent;
    use colmin_sim::builders::{highway, HighwayParams};

    #[test]
    fn the_cross_track_term_steers_back_towards_the_route_harder_the_further_off() {
        let m = highway(&HighwayParams::default()).unwrap();
        let r = Route::build(&m, "h_0", 0.0, &[], None).unwrap();
        let input = PlannerInput { s: 0.0, speed: 4.0, d_min: 50.0, n_objects: 1, leader: None };
        let keep = plan(&r, &input, SpeedIntent::Keep, &PlannerParams::default());
        // The first step of a fresh controller: its steering is the PID's answer to one angle.
        let steer = |gain: f64, lateral: f64| {
            let mut c = Controller::new(ControllerParams { cross_track_gain: gain, ..ControllerParams::default() });
            c.control(&r, 0.0, lateral, Vec2::new(0.0, lateral), 0.0, 4.0, &keep, 0.2, true).control.steer
        };
        assert_eq!(steer(0.5, 0.0), steer(0.0, 0.0), "on the route the term is zero");
        for lateral in [-1.0, 1.0] {
            // Off the route, the angle to the point 10 m ahead already turns back; the term adds
            // atan(0.5 x 1 m / 4 m/s) = 0.12 rad to it, times KP + KI on a first step (1.2).
            let (plain, with) = (steer(0.0, lateral), steer(0.5, lateral));
            assert_eq!(plain.signum(), -lateral, "towards the route");
            assert!(
                (with - plain + lateral * 1.2 * (0.5f64 / 4.0).atan()).abs() < 1e-9,
                "{lateral}: {plain} -> {with}"
            );
        }
    }

    #[test]
    fn a_gentle_start_from_standstill_is_throttle_not_a_stop() {
        let m = highway(&HighwayParams::default()).unwrap();
        let r = Route::build(&m, "h_0", 0.0, &[], None).unwrap();
        let pp = PlannerParams::default();
        // FASTER standing among 16 objects 4 m away: about 1.1 m/s^2, 0.33 m/s between the
        // first two waypoints, under the stop threshold.
        let crowded = PlannerInput { s: 0.0, speed: 0.0, d_min: 4.0, n_objects: 16, leader: None };
        let start = plan(&r, &crowded, SpeedIntent::Faster, &pp);
        let desired = (start.s[1] - start.s[0]) / pp.step_s;
        assert!(desired < STOP_SPEED, "{desired}");
        let mut c = Controller::new(ControllerParams::default());
        let out = c.control(&r, 0.0, 0.0, Vec2::new(0.0, 0.0), 0.0, 0.0, &start, pp.step_s, true);
        assert_eq!(out.control.brake, 0.0);
        assert!(out.control.throttle > 0.0, "{:?}", out.control);
        // STOP and KEEP from standstill in the same place still hold the brake.
        for intent in [SpeedIntent::Stop, SpeedIntent::Keep, SpeedIntent::Slower] {
            let held = plan(&r, &crowded, intent, &pp);
            let out = c.control(&r, 0.0, 0.0, Vec2::new(0.0, 0.0), 0.0, 0.0, &held, pp.step_s, true);
            assert_eq!((out.control.throttle, out.control.brake), (0.0, 1.0), "{intent:?}");
        }
    }

    #[test]
    fn pid_window_mean_and_derivative() {
        let mut pid = Pid::new(1.0, 0.2, 0.1, 2);
        assert!((pid.step(1.0) - 1.2).abs() < 1e-12);
        // e = 3: P 3, I mean(1, 3) * 0.2 = 0.4, D (3 - 1) * 0.1 = 0.2.
        assert!((pid.step(3.0) - 3.6).abs() < 1e-12);
        // Window 2 drops the 1: mean(3, 3) = 3.
        assert!((pid.step(3.0) - 3.6).abs() < 1e-12);
    }

    #[test]
    fn accelerates_for_faster_brakes_for_stop_and_pushes_after_a_deadlock() {
        let m = highway(&HighwayParams::default()).unwrap();
        let r = Route::build(&m, "h_0", 0.0, &[], None).unwrap();
        let pp = PlannerParams::default();
        let mut c = Controller::new(ControllerParams::default());
        let input = PlannerInput { s: 0.0, speed: 4.0, d_min: 50.0, n_objects: 1, leader: None };
        let fast = plan(&r, &input, SpeedIntent::Faster, &pp);
        let out = c.control(&r, 0.0, 0.0, Vec2::new(0.0, 0.0), 0.0, 4.0, &fast, 0.2, true);
        assert_eq!(out.control.throttle, 0.75);
        assert_eq!(out.control.brake, 0.0);
        let stop = plan(&r, &input, SpeedIntent::Stop, &pp);
        let out = c.control(&r, 0.0, 0.0, Vec2::new(0.0, 0.0), 0.0, 4.0, &stop, 0.2, true);
        assert_eq!(out.control.throttle, 0.0);
        assert!(out.control.brake > 0.5);
        // Offset to the right of the lane: steers left.
        let out = c.control(&r, 0.0, -1.0, Vec2::new(0.0, -1.0), 0.0, 4.0, &fast, 0.2, true);
        assert!(out.control.steer > 0.0);
        // Standing still with a STOP plan: the 100th step below 0.2 m/s starts a 12-step push.
        let mut c = Controller::new(ControllerParams::default());
        let standing = PlannerInput { s: 0.0, speed: 0.0, d_min: 50.0, n_objects: 1, leader: None };
        let stop = plan(&r, &standing, SpeedIntent::Stop, &pp);
        let pushes: Vec<bool> = (0..115)
            .map(|_| c.control(&r, 0.0, 0.0, Vec2::new(0.0, 0.0), 0.0, 0.0, &stop, 0.2, true).pushing)
            .collect();
        assert!(!pushes[..99].iter().any(|&p| p));
        assert!(pushes[99..111].iter().all(|&p| p));
        assert!(!pushes[111]);
        // Never into something standing right ahead: no push however long it waits.
        let mut c = Controller::new(ControllerParams::default());
        assert!((0..300).all(|_| !c.control(&r, 0.0, 0.0, Vec2::new(0.0, 0.0), 0.0, 0.0, &stop, 0.2, false).pushing));
    }
}
