//! The initial intent of a CAV, from its observation alone: follow the vehicle ahead in its own
//! lane and stop for obstacles in its path. Crossing and merging conflicts with other CAVs are
//! not resolved here: a CAV crossing its path at speed is not an obstacle to this rule (that is
//! the negotiation's job); a slow or stopped one is, and so is a traffic participant (background
//! vehicle, cyclist, pedestrian) that is in the path or, at constant velocity, will be in it
//! within 2 s when the ego gets there: those have no one to negotiate with.

use crate::intent::{Direction, Intent, SpeedIntent};
use crate::planner::{Leader, PlannerInput};
use colmin_sim::observation::ObservedObject;
use colmin_sim::route::ManeuverKind;
use colmin_sim::{ActorKind, Route, Vec2};
use serde::{Deserialize, Serialize};

/// Predictor thresholds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PredictorParams {
    /// Cruise speed on a free road, m/s (the planner's cap).
    pub cruise_speed: f64,
    /// Speed through junction turns, m/s.
    pub turn_speed: f64,
    /// Deceleration planned for slowing down to the turn speed, m/s^2.
    pub turn_brake: f64,
    /// Time gap kept to a leader, seconds.
    pub time_gap: f64,
    /// Standstill distance kept to a leader or obstacle (bumper to bumper), metres.
    pub standstill_gap: f64,
    /// Braking assumed when deciding to STOP, m/s^2.
    pub comfort_brake: f64,
    /// Radius within which objects count as "nearby" for the planner's density term, metres.
    pub nearby_radius: f64,
    /// A traffic participant predicted to cross the path counts if the ego would reach that
    /// point less than this many seconds after it.
    pub crossing_window_s: f64,
}

impl Default for PredictorParams {
    fn default() -> Self {
        Self {
            cruise_speed: 8.0,
            turn_speed: 5.0,
            turn_brake: 0.9,
            time_gap: 1.0,
            standstill_gap: 2.5,
            comfort_brake: 5.0,
            nearby_radius: 30.0,
            crossing_window_s: 1.5,
        }
    }
}

/// Times (s) at which traffic participants' constant-velocity positions are checked against the path.
const PROBE_TIMES: [f64; 5] = [0.0, 0.5, 1.0, 1.5, 2.0];

/// The nearest relevant object in the path: bumper-to-bumper gap and its speed along the path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathObstacle {
    pub id: colmin_sim::ActorId,
    pub kind: ActorKind,
    pub gap: f64,
    pub speed: f64,
    /// Found where it is now (not at a predicted position of a traffic participant crossing
    /// the path): the vehicle or obstacle ahead that the plan stays behind.
    pub now: bool,
}

/// What the predictor found, with the planner's inputs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    pub intent: Intent,
    pub obstacle: Option<PathObstacle>,
    pub planner: PlannerInput,
}

/// The ego vehicle as it knows itself.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ego {
    pub pos: Vec2,
    pub heading: f64,
    pub speed: f64,
    pub length: f64,
    pub width: f64,
    /// Route arc length.
    pub s: f64,
}

/// The nearest object ahead in the path that this vehicle must follow or stop for.
pub fn path_obstacle(
    route: &Route,
    ego: &Ego,
    objects: &[ObservedObject],
    p: &PredictorParams,
) -> Option<PathObstacle> {
    let lookahead = 12.0 + ego.speed * 3.0;
    let mut best: Option<PathObstacle> = None;
    let path = &route.path;
    // Only the stretch from just behind the ego to past the look-ahead matters: project there.
    // A point beyond it projects onto the window's ends, behind the ego or past the look-ahead,
    // and is passed over like any other point out of range.
    let (from, to) = path.segments_between(ego.s - 5.0, ego.s + lookahead + 10.0);
    for o in objects {
        if o.pos.dist_sq(ego.pos) > (lookahead + 10.0) * (lookahead + 10.0) {
            continue;
        }
        // Where the object is now, and, for anything that is not a CAV (CAV conflicts are the
        // negotiation's), where it will be over the next seconds at constant velocity.
        let predicts = o.kind != ActorKind::Cav && o.kind != ActorKind::Static && o.speed > 0.3;
        let n_probes = if predicts { PROBE_TIMES.len() } else { 1 };
        let vel = Vec2::from_angle(o.heading) * o.speed;
        for &tp in &PROBE_TIMES[..n_probes] {
            let q = o.pos + vel * tp;
            let pr = path.project_window(q, from, to);
            let ahead = pr.s - ego.s;
            if ahead <= 0.0 || ahead > lookahead || pr.s >= path.length() + 2.0 {
                continue;
            }
            if pr.lateral.abs() > (ego.width + o.width) / 2.0 + 0.4 {
                continue;
            }
            let path_heading = path.heading_at(pr.s);
            let dh = colmin_sim::geometry::wrap_angle(o.heading - path_heading).abs();
            let follow = dh < std::f64::consts::FRAC_PI_4;
            if tp > 0.0 {
                // A predicted position matters if the ego gets there at about that time.
                let ego_eta = ahead / ego.speed.max(1.0);
                if follow || ego_eta > tp + p.crossing_window_s {
                    continue;
                }
            } else {
                let vru = matches!(o.kind, ActorKind::Pedestrian | ActorKind::Cyclist);
                let obstacle = vru || o.kind == ActorKind::Static || o.speed < 1.0;
                if !(follow || obstacle) {
                    continue;
                }
            }
            let along = if follow && tp == 0.0 { o.speed * dh.cos() } else { 0.0 };
            let gap = ahead - (ego.length + o.length) / 2.0;
            if best.is_none_or(|b| gap < b.gap) {
                best = Some(PathObstacle { id: o.id, kind: o.kind, gap, speed: along, now: tp == 0.0 });
            }
        }
    }
    best
}

/// Distance along the route to the next left or right junction turn (negative while in it).
fn next_turn(route: &Route, s: f64) -> Option<f64> {
    route
        .maneuvers
        .iter()
        .find(|m| m.s1 > s && matches!(m.kind, ManeuverKind::TurnLeft | ManeuverKind::TurnRight))
        .map(|m| m.s0 - s)
}

/// The initial intent of a CAV from its observation.
pub fn predict(route: &Route, ego: &Ego, objects: &[ObservedObject], p: &PredictorParams) -> Prediction {
    let obstacle = path_obstacle(route, ego, objects, p);
    let maneuver = route.maneuver_near(ego.s, 15.0);
    let direction = Direction::from_maneuver(maneuver);
    // Slow down ahead of a junction turn so as to enter it at the turn speed, braking at
    // `turn_brake` (SLOWER's gentlest deceleration on an empty road is 1 m/s^2).
    let target = match next_turn(route, ego.s) {
        Some(d) if d <= 0.0 => p.turn_speed,
        Some(d) => p.cruise_speed.min((p.turn_speed * p.turn_speed + 2.0 * p.turn_brake * d).sqrt()),
        None => p.cruise_speed,
    };
    let v = ego.speed;
    let speed = match obstacle {
        Some(o) => {
            let stop_dist = v * v / (2.0 * p.comfort_brake) + p.standstill_gap;
            let follow_dist = p.standstill_gap + p.time_gap * v + (v - o.speed).max(0.0) * 1.5;
            if o.gap < stop_dist.max(p.standstill_gap + 0.5) && o.speed < v + 0.5 {
                SpeedIntent::Stop
            } else if o.gap < follow_dist && v > o.speed - 0.3 {
                SpeedIntent::Slower
            } else if o.gap < follow_dist * 1.5 || v > target + 0.3 {
                if v > target + 0.3 {
                    SpeedIntent::Slower
                } else {
                    SpeedIntent::Keep
                }
            } else if v < target - 0.3 {
                SpeedIntent::Faster
            } else {
                SpeedIntent::Keep
            }
        }
        None if v > target + 0.3 => SpeedIntent::Slower,
        None if v < target - 0.3 => SpeedIntent::Faster,
        None => SpeedIntent::Keep,
    };
    let mut d_min = f64::INFINITY;
    let mut n = 0;
    for o in objects {
        let d = o.pos.dist(ego.pos);
        d_min = d_min.min(d);
        if d < p.nearby_radius {
            n += 1;
        }
    }
    let leader = obstacle.filter(|o| o.now).map(|o| Leader { gap: o.gap, speed: o.speed });
    let planner =
        PlannerInput { s: ego.s, speed: v, d_min: if d_min.is_finite() { d_min } else { 50.0 }, n_objects: n, leader };
    Prediction { intent: Intent { speed, direction }, obstacle, planner }
}

#[cfg(test)]
mod tests {
    use super::*;
    use colmin_sim::builders::{highway, HighwayParams};
    use colmin_sim::ActorId;

    fn obj(id: u32, kind: ActorKind, x: f64, y: f64, heading: f64, speed: f64) -> ObservedObject {
        ObservedObject {
            id: ActorId(id),
            kind,
            pos: Vec2::new(x, y),
            heading,
            speed,
            length: 4.9,
            width: 2.1,
            range: 0.0,
        }
    }

    fn setup() -> (Route, Ego) {
        let m = highway(&HighwayParams::default()).unwrap();
        let r = Route::build(&m, "h_0", 0.0, &[], None).unwrap();
        (r, Ego { pos: Vec2::new(0.0, 0.0), heading: 0.0, speed: 6.0, length: 4.9, width: 2.1, s: 0.0 })
    }

    #[test]
    fn free_road_accelerates_and_a_close_stopped_car_means_stop() {
        let (r, ego) = setup();
        let p = PredictorParams::default();
        assert_eq!(predict(&r, &ego, &[], &p).intent.speed, SpeedIntent::Faster);
        let stopped = [obj(1, ActorKind::Vehicle, 9.0, 0.0, 0.0, 0.0)];
        assert_eq!(predict(&r, &ego, &stopped, &p).intent.speed, SpeedIntent::Stop);
        // A slower leader 12 m ahead: slow down.
        let slow = [obj(1, ActorKind::Vehicle, 14.0, 0.0, 0.0, 3.0)];
        let pred = predict(&r, &ego, &slow, &p);
        assert_eq!(pred.intent.speed, SpeedIntent::Slower);
        // The plan stays behind it: 14 m centre to centre is 9.1 m bumper to bumper.
        let leader = pred.planner.leader.expect("a leader");
        assert!((leader.gap - 9.1).abs() < 1e-9 && (leader.speed - 3.0).abs() < 1e-9);
        // The same car in the next lane does not matter.
        let beside = [obj(1, ActorKind::Vehicle, 9.0, 3.8, 0.0, 0.0)];
        let pred = predict(&r, &ego, &beside, &p);
        assert_eq!(pred.intent.speed, SpeedIntent::Faster);
        assert_eq!(pred.planner.leader, None);
    }

    #[test]
    fn a_vehicle_crossing_at_speed_is_left_to_the_negotiation_but_a_pedestrian_is_not() {
        let (r, ego) = setup();
        let p = PredictorParams::default();
        let crossing = [obj(1, ActorKind::Vehicle, 10.0, 0.5, std::f64::consts::FRAC_PI_2, 7.0)];
        assert_eq!(predict(&r, &ego, &crossing, &p).intent.speed, SpeedIntent::Faster);
        let ped = [obj(1, ActorKind::Pedestrian, 9.0, -2.5, std::f64::consts::FRAC_PI_2, 1.5)];
        assert_eq!(predict(&r, &ego, &ped, &p).intent.speed, SpeedIntent::Stop);
    }
}
