//! Leaderboard metrics: how one InterDrive episode is judged.
//!
//! This module holds the CARLA-leaderboard rules that the CoLMIN paper's InterDrive benchmark uses
//! (REFERENCE.md section 3) as small pure functions and small state machines: a [`RouteMonitor`]
//! per CAV, fed once per simulation step, that ends a route on completion, blocking, deviation or
//! timeout and records infractions with de-duplicated collisions; [`CavOutcome`] with its
//! multiplicative penalty; [`route_score`] for one route (RC = mean of the CAVs' route completion,
//! IS = product of all the CAVs' penalties, DS = RC × IS, success when DS > 99.95); and
//! [`category_figures`], the means over routes that the paper's tables report. Every number from
//! the rules lives once, documented, in [`LeaderboardParams`].
//!
//! ```
//! use colmin_sim::metrics::{route_score, CollisionTarget, LeaderboardParams, RouteMonitor, RouteStatus};
//!
//! let p = LeaderboardParams::default();
//! let mut cav = RouteMonitor::new(50.0);
//! assert!(cav.collision(&p, 3.0, 7, CollisionTarget::Vehicle, 10.0, 0.0));
//! // Near the end of the route, 0.5 m from the target: completed.
//! let status = cav.step(&p, 6.0, 0.1, 49.8, 0.2, 0.5, 4.0, 0.4, true);
//! assert_eq!(status, RouteStatus::Completed);
//! let score = route_score(&[cav.outcome()], &p);
//! assert!((score.rc - 100.0).abs() < 1e-9);
//! assert!((score.is - 0.6).abs() < 1e-9);
//! assert!((score.ds - 60.0).abs() < 1e-9);
//! assert!(!score.success);
//! ```

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// Smallest route length used as a divisor, in metres. A route of length 0 (or a non-finite or
/// negative one) is scored as if it were this long, so that every percentage stays finite; it is
/// not treated as completed until the CAV reports progress and is within the completion radius.
pub const MIN_ROUTE_LENGTH_M: f64 = 1e-6;

/// Slack, in seconds, when comparing the accumulated blocked time with
/// [`LeaderboardParams::blocked_time_s`], so that 300 steps of 0.1 s count as 30 s despite
/// floating-point rounding.
const BLOCKED_TIME_SLACK_S: f64 = 1e-6;

/// A CAV slower than this, in m/s, is halting, for the stop count of [`CavOutcome::stops`]:
/// 0.1, SUMO's halting threshold (the `waitingCount` of its tripinfo output).
pub const HALTING_SPEED_MPS: f64 = 0.1;

/// Spacing of the progress profile a [`RouteMonitor`] keeps ([`RouteMonitor::profile`]): a point
/// each time the route progress has grown this many metres, plus the route's last moment.
/// Linear interpolation between points 0.25 m apart errs by far less than a control step.
pub const PROFILE_STEP_M: f64 = 0.25;

/// A profile point is also kept at the first progress after this many seconds without one, so
/// that the end of a halt is dated to the step, not interpolated across it.
pub const PROFILE_GAP_S: f64 = 0.5;

/// All leaderboard constants. The defaults are the CARLA leaderboard / InterDrive values of
/// REFERENCE.md section 3.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LeaderboardParams {
    /// Route timeout, seconds per metre of the first CAV's route length: 0.8
    /// (CARLA leaderboard / InterDrive, REFERENCE.md section 3).
    pub timeout_s_per_m: f64,
    /// Route timeout, seconds added to the per-metre part: 8.0
    /// (CARLA leaderboard / InterDrive, REFERENCE.md section 3).
    pub timeout_extra_s: f64,
    /// A CAV slower than this, in m/s, is standing still for the blocked rule: 0.5
    /// (CARLA leaderboard / InterDrive, REFERENCE.md section 3).
    pub blocked_speed_mps: f64,
    /// A CAV standing still (below `blocked_speed_mps`) continuously for this many seconds is
    /// blocked and its route ends: 30.0 (CARLA leaderboard / InterDrive, REFERENCE.md section 3).
    pub blocked_time_s: f64,
    /// A CAV more than this many metres from its route has deviated and its route ends: 30.0
    /// (CARLA leaderboard / InterDrive, REFERENCE.md section 3).
    pub off_route_m: f64,
    /// A route is completed once more than this fraction of it is done (and the CAV is within
    /// `completion_radius_m` of the target): 0.99 (CARLA leaderboard / InterDrive, REFERENCE.md
    /// section 3).
    pub completion_fraction: f64,
    /// A route is completed once the CAV is within this many metres of the target (and more than
    /// `completion_fraction` of it is done): 10.0 (CARLA leaderboard / InterDrive, REFERENCE.md
    /// section 3).
    pub completion_radius_m: f64,
    /// A collision within this many metres of the CAV's last counted collision is not counted
    /// again: 3.0 (CARLA leaderboard / InterDrive, REFERENCE.md section 3).
    pub collision_dedup_radius_m: f64,
    /// A collision with the same other actor within this many seconds of the last counted
    /// collision with that actor is not counted again: 5.0 (CARLA leaderboard / InterDrive,
    /// REFERENCE.md section 3).
    pub collision_dedup_window_s: f64,
    /// A route succeeds when its driving score is strictly above this: 99.95
    /// (CARLA leaderboard / InterDrive, REFERENCE.md section 3).
    pub success_ds: f64,
    /// Penalty factor for a collision with a pedestrian: 0.50
    /// (CARLA leaderboard / InterDrive, REFERENCE.md section 3).
    pub penalty_pedestrian: f64,
    /// Penalty factor for a collision with a vehicle (cyclists included): 0.60
    /// (CARLA leaderboard / InterDrive, REFERENCE.md section 3).
    pub penalty_vehicle: f64,
    /// Penalty factor for a collision with a static object: 0.65
    /// (CARLA leaderboard / InterDrive, REFERENCE.md section 3).
    pub penalty_static: f64,
    /// Penalty factor for running a red light: 0.70
    /// (CARLA leaderboard / InterDrive, REFERENCE.md section 3).
    pub penalty_red_light: f64,
    /// Penalty factor for running a stop sign: 0.80
    /// (CARLA leaderboard / InterDrive, REFERENCE.md section 3).
    pub penalty_stop_sign: f64,
}

impl Default for LeaderboardParams {
    fn default() -> Self {
        Self {
            timeout_s_per_m: 0.8,
            timeout_extra_s: 8.0,
            blocked_speed_mps: 0.5,
            blocked_time_s: 30.0,
            off_route_m: 30.0,
            completion_fraction: 0.99,
            completion_radius_m: 10.0,
            collision_dedup_radius_m: 3.0,
            collision_dedup_window_s: 5.0,
            success_ds: 99.95,
            penalty_pedestrian: 0.50,
            penalty_vehicle: 0.60,
            penalty_static: 0.65,
            penalty_red_light: 0.70,
            penalty_stop_sign: 0.80,
        }
    }
}

impl LeaderboardParams {
    /// The episode's route timeout in seconds: `timeout_s_per_m` × the FIRST CAV's route length +
    /// `timeout_extra_s` (0.8 s/m × 50 m + 8 s = 48 s). A non-finite or negative length counts
    /// as 0 m.
    pub fn route_timeout_s(&self, first_route_length_m: f64) -> f64 {
        self.timeout_s_per_m * sanitize_length(first_route_length_m) + self.timeout_extra_s
    }
}

/// What a CAV collided with, for the penalty.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CollisionTarget {
    /// A pedestrian (penalty `penalty_pedestrian`).
    Pedestrian,
    /// Another vehicle: a CAV, a background vehicle or a cyclist, since bicycles are vehicles in
    /// CARLA (penalty `penalty_vehicle`).
    Vehicle,
    /// A static object: a pole, a wall, a parked prop (penalty `penalty_static`).
    Static,
}

/// One recorded infraction of a CAV.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Infraction {
    /// A counted (not de-duplicated) collision at `time_s` with actor `other_id`, at the CAV's
    /// position (`x`, `y`). Does not end the route.
    Collision {
        /// Simulation time of the collision, seconds.
        time_s: f64,
        /// Id of the other actor.
        other_id: u32,
        /// What the other actor is, for the penalty.
        target: CollisionTarget,
        /// Where the collision happened, x in metres.
        x: f64,
        /// Where the collision happened, y in metres.
        y: f64,
    },
    /// Ran a red light at `time_s`.
    RedLight {
        /// Simulation time, seconds.
        time_s: f64,
    },
    /// Ran a stop sign at `time_s`.
    StopSign {
        /// Simulation time, seconds.
        time_s: f64,
    },
    /// Drove `pct` percent of the route length outside the route's lanes; penalty
    /// `1 - pct/100` with `pct` clamped to 0..=100.
    OutsideRouteLanes {
        /// Percentage of the route length driven outside the route's lanes.
        pct: f64,
    },
    /// The episode's route timeout ended the route at `time_s` (penalty 1.0).
    RouteTimeout {
        /// Simulation time, seconds.
        time_s: f64,
    },
    /// The CAV was blocked (too slow for too long), which ended the route at `time_s`
    /// (penalty 1.0).
    AgentBlocked {
        /// Simulation time, seconds.
        time_s: f64,
    },
    /// The CAV went too far from its route, which ended the route at `time_s` (penalty 1.0).
    RouteDeviation {
        /// Simulation time, seconds.
        time_s: f64,
    },
}

impl Infraction {
    /// The multiplicative penalty factor of this infraction: the collision penalty by target, red
    /// light, stop sign, `1 - pct/100` for driving outside the route's lanes (`pct` clamped to
    /// 0..=100, a non-finite `pct` counts as 0), and 1.0 for the infractions that end a route
    /// (timeout, blocked, deviation: they cut route completion instead).
    pub fn penalty(&self, p: &LeaderboardParams) -> f64 {
        match self {
            Infraction::Collision { target, .. } => match target {
                CollisionTarget::Pedestrian => p.penalty_pedestrian,
                CollisionTarget::Vehicle => p.penalty_vehicle,
                CollisionTarget::Static => p.penalty_static,
            },
            Infraction::RedLight { .. } => p.penalty_red_light,
            Infraction::StopSign { .. } => p.penalty_stop_sign,
            Infraction::OutsideRouteLanes { pct } => 1.0 - clamp_pct(*pct) / 100.0,
            Infraction::RouteTimeout { .. } | Infraction::AgentBlocked { .. } | Infraction::RouteDeviation { .. } => {
                1.0
            }
        }
    }
}

/// Where a CAV's route stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RouteStatus {
    /// Still driving.
    Running,
    /// More than `completion_fraction` done and within `completion_radius_m` of the target.
    Completed,
    /// Ended by the episode's route timeout.
    Timeout,
    /// Ended because the CAV stood still too long.
    Blocked,
    /// Ended because the CAV went too far from its route.
    OffRoute,
}

/// What one simulation step reports about one CAV, the inputs of [`RouteMonitor::observe`]
/// (the same as the arguments of [`RouteMonitor::step`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RouteStep {
    /// Simulation time at the end of the step, seconds.
    pub time_s: f64,
    /// Length of the step, seconds.
    pub dt_s: f64,
    /// The CAV's distance along its route (projection onto the route), metres.
    pub progress_m: f64,
    /// Lateral distance from the CAV to its route, metres.
    pub distance_to_route_m: f64,
    /// Straight-line distance from the CAV to the route's end point, metres.
    pub distance_to_target_m: f64,
    /// The CAV's speed, m/s.
    pub speed_mps: f64,
    /// Distance the CAV drove during this step, metres.
    pub moved_m: f64,
    /// Whether the CAV is inside one of its route's lanes.
    pub in_route_lanes: bool,
}

/// Per-CAV state machine of the leaderboard rules, fed once per simulation step.
///
/// It tracks the monotone route progress, the blocked timer, the distance driven outside the
/// route's lanes, the collision de-duplication state and the infractions, and ends the route
/// (status other than [`RouteStatus::Running`]) on completion, blocking, deviation or timeout.
#[derive(Debug, Clone)]
pub struct RouteMonitor {
    /// Route length as given (non-finite or negative -> 0), metres.
    route_length_m: f64,
    /// Largest progress seen, clamped to 0..=effective length, metres.
    max_progress_m: f64,
    /// How long the CAV has continuously been below the blocked speed, seconds.
    below_speed_s: f64,
    /// Distance driven outside the route's lanes, metres.
    outside_lanes_m: f64,
    /// Recorded infractions, in order (OutsideRouteLanes is added by `outcome`).
    infractions: Vec<Infraction>,
    /// Location of the last counted collision.
    last_collision_xy: Option<(f64, f64)>,
    /// Time of the last counted collision with each other actor.
    last_collision_time_by_actor: BTreeMap<u32, f64>,
    /// Current status.
    status: RouteStatus,
    /// When the route ended, if it has.
    end_time_s: Option<f64>,
    /// Time of the last step seen, seconds.
    last_time_s: f64,
    /// Whether the CAV has been at or above [`HALTING_SPEED_MPS`] since its last halt began (or
    /// since the start): the next step below it begins a new halt.
    moving: bool,
    /// Halts counted so far.
    stops: usize,
    /// Time spent halting (below [`HALTING_SPEED_MPS`] after moving), seconds.
    halted_s: f64,
    /// `(time, largest progress)` each time the progress grew [`PROFILE_STEP_M`], and when the
    /// route ended.
    profile: Vec<(f64, f64)>,
}

impl RouteMonitor {
    /// A monitor for a CAV whose route is `route_length_m` long. A non-finite or negative length
    /// is taken as 0; percentages divide by `max(length, MIN_ROUTE_LENGTH_M)` so that they stay
    /// finite.
    pub fn new(route_length_m: f64) -> Self {
        Self {
            route_length_m: sanitize_length(route_length_m),
            max_progress_m: 0.0,
            below_speed_s: 0.0,
            outside_lanes_m: 0.0,
            infractions: Vec::new(),
            last_collision_xy: None,
            last_collision_time_by_actor: BTreeMap::new(),
            status: RouteStatus::Running,
            end_time_s: None,
            last_time_s: 0.0,
            moving: false,
            stops: 0,
            halted_s: 0.0,
            profile: Vec::new(),
        }
    }

    /// One simulation step of `dt_s`, ending at `time_s`. `progress_m`: the CAV's distance along
    /// its route (projection); `distance_to_route_m`: lateral distance to the route;
    /// `distance_to_target_m`: straight-line distance to the route's end; `speed_mps`;
    /// `moved_m`: distance driven this step; `in_route_lanes`: whether the vehicle is inside one
    /// of its route's lanes.
    ///
    /// Returns the status after the step. Does nothing once the status is not Running. Within a
    /// step, completion is checked first, then deviation (more than `off_route_m` from the
    /// route), then blocking (below `blocked_speed_mps` for `blocked_time_s`, counting this step).
    /// Non-finite or negative `dt_s` and `moved_m` count as 0; a non-finite `progress_m` is
    /// ignored.
    #[allow(clippy::too_many_arguments)]
    pub fn step(
        &mut self,
        p: &LeaderboardParams,
        time_s: f64,
        dt_s: f64,
        progress_m: f64,
        distance_to_route_m: f64,
        distance_to_target_m: f64,
        speed_mps: f64,
        moved_m: f64,
        in_route_lanes: bool,
    ) -> RouteStatus {
        self.observe(
            p,
            &RouteStep {
                time_s,
                dt_s,
                progress_m,
                distance_to_route_m,
                distance_to_target_m,
                speed_mps,
                moved_m,
                in_route_lanes,
            },
        )
    }

    /// [`RouteMonitor::step`] with its inputs gathered in a [`RouteStep`].
    pub fn observe(&mut self, p: &LeaderboardParams, s: &RouteStep) -> RouteStatus {
        if self.status != RouteStatus::Running {
            return self.status;
        }
        let len = self.effective_length_m();
        if s.progress_m.is_finite() {
            self.max_progress_m = self.max_progress_m.max(s.progress_m.clamp(0.0, len));
        }
        if s.time_s.is_finite() {
            self.last_time_s = s.time_s;
        }
        self.count_halt(s.speed_mps, s.dt_s);
        let (t, m) = (self.last_time_s, self.max_progress_m);
        let due = |&(tp, p): &(f64, f64)| m >= p + PROFILE_STEP_M || (m > p && t - tp >= PROFILE_GAP_S);
        if self.profile.last().is_none_or(due) {
            self.profile.push((t, m));
        }
        if !s.in_route_lanes {
            self.outside_lanes_m += non_negative(s.moved_m);
        }
        if s.speed_mps < p.blocked_speed_mps {
            self.below_speed_s += non_negative(s.dt_s);
        } else {
            self.below_speed_s = 0.0;
        }

        if self.max_progress_m > p.completion_fraction * len && s.distance_to_target_m <= p.completion_radius_m {
            self.end(RouteStatus::Completed, s.time_s, None);
        } else if s.distance_to_route_m > p.off_route_m {
            self.end(RouteStatus::OffRoute, s.time_s, Some(Infraction::RouteDeviation { time_s: s.time_s }));
        } else if self.below_speed_s + BLOCKED_TIME_SLACK_S >= p.blocked_time_s {
            self.end(RouteStatus::Blocked, s.time_s, Some(Infraction::AgentBlocked { time_s: s.time_s }));
        }
        self.status
    }

    /// Offer a collision at `time_s` with actor `other_id` at the CAV's position (`x`, `y`);
    /// returns true if it was counted (recorded as an infraction), false if it is a duplicate:
    /// within `collision_dedup_radius_m` of the last counted collision of this CAV, or with the
    /// same actor within `collision_dedup_window_s` of the last counted collision with that
    /// actor. Collisions do not end the route. Ignored (false) once not Running.
    pub fn collision(
        &mut self,
        p: &LeaderboardParams,
        time_s: f64,
        other_id: u32,
        target: CollisionTarget,
        x: f64,
        y: f64,
    ) -> bool {
        if self.status != RouteStatus::Running {
            return false;
        }
        if let Some((lx, ly)) = self.last_collision_xy {
            if (x - lx).hypot(y - ly) <= p.collision_dedup_radius_m {
                return false;
            }
        }
        if let Some(&last_t) = self.last_collision_time_by_actor.get(&other_id) {
            if time_s - last_t <= p.collision_dedup_window_s {
                return false;
            }
        }
        self.last_collision_xy = Some((x, y));
        self.last_collision_time_by_actor.insert(other_id, time_s);
        self.infractions.push(Infraction::Collision { time_s, other_id, target, x, y });
        true
    }

    /// Record a red-light infraction at `time_s`. Ignored once not Running.
    pub fn red_light(&mut self, time_s: f64) {
        if self.status == RouteStatus::Running {
            self.infractions.push(Infraction::RedLight { time_s });
        }
    }

    /// Record a stop-sign infraction at `time_s`. Ignored once not Running.
    pub fn stop_sign(&mut self, time_s: f64) {
        if self.status == RouteStatus::Running {
            self.infractions.push(Infraction::StopSign { time_s });
        }
    }

    /// End the route on the episode's timeout (records RouteTimeout if still Running; does
    /// nothing otherwise).
    pub fn timeout(&mut self, time_s: f64) {
        if self.status == RouteStatus::Running {
            self.end(RouteStatus::Timeout, time_s, Some(Infraction::RouteTimeout { time_s }));
        }
    }

    /// The current status.
    pub fn status(&self) -> RouteStatus {
        self.status
    }

    /// The route length as given to [`RouteMonitor::new`] (non-finite or negative -> 0), metres.
    pub fn route_length_m(&self) -> f64 {
        self.route_length_m
    }

    /// Route completion so far, percent 0..=100: the largest progress seen over the route
    /// length, or 100 once Completed.
    pub fn route_completion(&self) -> f64 {
        if self.status == RouteStatus::Completed {
            return 100.0;
        }
        (100.0 * self.max_progress_m / self.effective_length_m()).clamp(0.0, 100.0)
    }

    /// Percentage 0..=100 of the route length driven outside the route's lanes so far.
    pub fn outside_lanes_pct(&self) -> f64 {
        clamp_pct(100.0 * self.outside_lanes_m / self.effective_length_m())
    }

    /// The infractions recorded so far (without the outside-lanes one, which
    /// [`RouteMonitor::outcome`] adds).
    pub fn infractions(&self) -> &[Infraction] {
        &self.infractions
    }

    /// When the route ended, if it has.
    pub fn end_time_s(&self) -> Option<f64> {
        self.end_time_s
    }

    /// Final outcome: RC, status, end time, and all infractions including
    /// `OutsideRouteLanes { pct }` (last) if pct > 0.
    pub fn outcome(&self) -> CavOutcome {
        let mut infractions = self.infractions.clone();
        let pct = self.outside_lanes_pct();
        if pct > 0.0 {
            infractions.push(Infraction::OutsideRouteLanes { pct });
        }
        let on_route_s = self.end_time_s.unwrap_or(self.last_time_s);
        let mean_speed_mps = if on_route_s > 0.0 { self.max_progress_m / on_route_s } else { 0.0 };
        CavOutcome {
            route_length_m: self.route_length_m,
            route_completion: self.route_completion(),
            status: self.status,
            end_time_s: self.end_time_s,
            infractions,
            progress_m: self.max_progress_m,
            mean_speed_mps,
            stops: self.stops,
            halted_s: (self.halted_s * 1000.0).round() / 1000.0,
        }
    }

    fn effective_length_m(&self) -> f64 {
        self.route_length_m.max(MIN_ROUTE_LENGTH_M)
    }

    fn end(&mut self, status: RouteStatus, time_s: f64, infraction: Option<Infraction>) {
        self.status = status;
        self.end_time_s = Some(time_s);
        self.infractions.extend(infraction);
        if self.profile.last().is_none_or(|&(t, p)| t != time_s || p != self.max_progress_m) {
            self.profile.push((time_s, self.max_progress_m));
        }
    }

    /// SUMO's halt count: a step below [`HALTING_SPEED_MPS`] after the CAV was at or above it
    /// begins one halt; standing at the start is not one. Every step of a halt (`dt_s` long)
    /// adds to the halted time. A non-finite speed changes nothing.
    fn count_halt(&mut self, speed_mps: f64, dt_s: f64) {
        if !speed_mps.is_finite() {
            return;
        }
        if speed_mps >= HALTING_SPEED_MPS {
            self.moving = true;
            return;
        }
        if self.moving {
            self.moving = false;
            self.stops += 1;
        }
        if self.stops > 0 {
            self.halted_s += non_negative(dt_s);
        }
    }

    /// The route progress over time: `(time s, largest progress m)`, a point each time the
    /// progress grew [`PROFILE_STEP_M`] (or grew at all [`PROFILE_GAP_S`] after the last point)
    /// and one when the route ended; non-decreasing in both. The
    /// time at which a free-flow drive first reached an arc length is read from it.
    pub fn profile(&self) -> &[(f64, f64)] {
        &self.profile
    }

    /// Halts so far (see [`CavOutcome::stops`]).
    pub fn stops(&self) -> usize {
        self.stops
    }
}

/// The final outcome of one CAV's route.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CavOutcome {
    /// Route length, metres.
    pub route_length_m: f64,
    /// Route completion, percent 0..=100.
    pub route_completion: f64,
    /// How the route ended (Running if the episode stopped without ending it).
    pub status: RouteStatus,
    /// When the route ended, if it did.
    pub end_time_s: Option<f64>,
    /// All counted infractions.
    pub infractions: Vec<Infraction>,
    /// The largest route progress reached, metres (at least `completion_fraction` of the route
    /// once completed: the completion rule ends a route short of its end).
    #[serde(default)]
    pub progress_m: f64,
    /// Mean speed on the route, m/s: `progress_m` over the time on the route (its end time, or
    /// the last step's), as SUMO's tripinfo reports route length over duration.
    #[serde(default)]
    pub mean_speed_mps: f64,
    /// Halts: times its speed fell below [`HALTING_SPEED_MPS`] after moving, once per halt
    /// (SUMO's `waitingCount`); standing still at the spawn is not one.
    #[serde(default)]
    pub stops: usize,
    /// Seconds spent in those halts (SUMO's `waitingTime`, without the wait at the spawn).
    #[serde(default)]
    pub halted_s: f64,
}

impl CavOutcome {
    /// The CAV's penalty: the product of its infractions' penalties (1.0 with none).
    pub fn penalty(&self, p: &LeaderboardParams) -> f64 {
        self.infractions.iter().map(|i| i.penalty(p)).product()
    }
}

/// The leaderboard score of one route (one episode with several CAVs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RouteScore {
    /// Route completion: mean of the CAVs' route completion, percent 0..=100.
    pub rc: f64,
    /// Infraction score: product of all the CAVs' penalties, 0..=1.
    pub is: f64,
    /// Driving score: `rc × is`, 0..=100.
    pub ds: f64,
    /// Whether `ds > success_ds`.
    pub success: bool,
}

/// Score one route from its CAVs' outcomes: RC = mean of the CAVs' route completion (each
/// clamped to 0..=100, non-finite -> 0), IS = product over CAVs of their penalties, DS = RC × IS,
/// success when DS > `success_ds`. No CAVs -> RC 0, IS 1, DS 0, not a success.
pub fn route_score(cavs: &[CavOutcome], p: &LeaderboardParams) -> RouteScore {
    if cavs.is_empty() {
        return RouteScore { rc: 0.0, is: 1.0, ds: 0.0, success: false };
    }
    let rc = cavs.iter().map(|c| clamp_pct(c.route_completion)).sum::<f64>() / cavs.len() as f64;
    let is: f64 = cavs.iter().map(|c| c.penalty(p)).product();
    let ds = rc * is;
    RouteScore { rc, is, ds, success: ds > p.success_ds }
}

/// The figures the paper reports for a category (or the total) of routes, each with its 95 %
/// interval over the routes ([`CategoryIntervals`]).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct CategoryFigures {
    /// Number of routes.
    pub n: usize,
    /// Mean driving score over routes, 0..=100.
    pub ds: f64,
    /// Mean route completion over routes, 0..=100.
    pub rc: f64,
    /// Mean infraction score over routes, 0..=1.
    pub is: f64,
    /// Success rate: share of successful routes, 0..=1 (the paper writes 0.80).
    pub sr: f64,
    /// The 95 % intervals of the four figures.
    #[serde(default)]
    pub ci: CategoryIntervals,
}

/// The 95 % intervals of a [`CategoryFigures`]: Student's t over the routes for DS, RC and IS,
/// Wilson's for SR (a proportion). With fewer than two routes each is the figure itself.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct CategoryIntervals {
    pub ds: Interval,
    pub rc: Interval,
    pub is: Interval,
    pub sr: Interval,
}

impl CategoryFigures {
    /// DS, RC, IS and SR as estimates with their intervals, in that order.
    pub fn estimates(&self) -> [Estimate; 4] {
        let e = |mean, ci| Estimate { n: self.n, mean, ci };
        [e(self.ds, self.ci.ds), e(self.rc, self.ci.rc), e(self.is, self.ci.is), e(self.sr, self.ci.sr)]
    }
}

/// Category figures: means over routes of DS, RC and IS, and SR = share of successful routes,
/// each with its 95 % interval ([`Estimate::mean_of`], [`Estimate::proportion`]). The mean DS is
/// not the mean RC × the mean IS. No routes -> all zeros with n = 0.
pub fn category_figures(routes: &[RouteScore]) -> CategoryFigures {
    let groups: Vec<Vec<RouteScore>> = routes.iter().map(|r| vec![*r]).collect();
    category_figures_by_route(&groups)
}

/// [`category_figures`] of episodes grouped by route (`groups[g]`: the episodes of one route,
/// one per seed): the figures are means over all episodes, their intervals clustered by route
/// ([`Estimate::mean_clustered`], [`Estimate::proportion_clustered`]), so that seeds that
/// repeat a route's outcome do not narrow them.
pub fn category_figures_by_route(groups: &[Vec<RouteScore>]) -> CategoryFigures {
    let n: usize = groups.iter().map(Vec::len).sum();
    if n == 0 {
        return CategoryFigures::default();
    }
    let of = |f: fn(&RouteScore) -> f64| {
        Estimate::mean_clustered(&groups.iter().map(|g| g.iter().map(f).collect()).collect::<Vec<Vec<f64>>>())
    };
    let (ds, rc, is) = (of(|r| r.ds), of(|r| r.rc), of(|r| r.is));
    let sr = Estimate::proportion_clustered(
        &groups.iter().map(|g| g.iter().map(|r| r.success).collect()).collect::<Vec<Vec<bool>>>(),
    );
    CategoryFigures {
        n,
        ds: ds.mean,
        rc: rc.mean,
        is: is.mean,
        sr: sr.mean,
        ci: CategoryIntervals { ds: ds.ci, rc: rc.ci, is: is.ci, sr: sr.ci },
    }
}

/// A closed interval, `lo..=hi`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Interval {
    pub lo: f64,
    pub hi: f64,
}

/// A figure estimated from `n` samples, with its 95 % interval. With fewer than two samples the
/// interval is the figure itself: there is no spread to estimate (a table then says `n = 1`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Estimate {
    /// Number of samples (episodes: routes × seeds).
    pub n: usize,
    /// The figure: a mean, a proportion or a ratio.
    pub mean: f64,
    /// Its 95 % interval.
    pub ci: Interval,
}

/// Wilson's score interval (z = 1.96) of a share `p` over `n` samples (`n` > 0, not
/// necessarily whole: an effective sample size).
fn wilson(p: f64, n: f64) -> Interval {
    let z2 = Z_975 * Z_975;
    let denom = 1.0 + z2 / n;
    let centre = (p + z2 / (2.0 * n)) / denom;
    let half = Z_975 / denom * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt();
    Interval { lo: (centre - half).max(0.0), hi: (centre + half).min(1.0) }
}

/// Standard normal 0.975 quantile.
const Z_975: f64 = 1.959_963_984_540_054;

/// Student's t 0.975 quantiles for 1 to 30 degrees of freedom.
const T_975: [f64; 30] = [
    12.706_204_736,
    4.302_652_730,
    3.182_446_305,
    2.776_445_105,
    2.570_581_836,
    2.446_911_851,
    2.364_624_252,
    2.306_004_135,
    2.262_157_163,
    2.228_138_852,
    2.200_985_160,
    2.178_812_830,
    2.160_368_656,
    2.144_786_688,
    2.131_449_546,
    2.119_905_299,
    2.109_815_578,
    2.100_922_040,
    2.093_024_054,
    2.085_963_447,
    2.079_613_845,
    2.073_873_068,
    2.068_657_610,
    2.063_898_562,
    2.059_538_553,
    2.055_529_439,
    2.051_830_516,
    2.048_407_142,
    2.045_229_642,
    2.042_272_456,
];

/// Student's t 0.975 quantile with `df` degrees of freedom (`df` >= 1): the table up to 30, above
/// it the Cornish-Fisher expansion around the normal quantile (within 1e-6 from 30 on).
pub fn t_975(df: usize) -> f64 {
    if let Some(t) = df.checked_sub(1).and_then(|k| T_975.get(k)) {
        return *t;
    }
    let (z, v) = (Z_975, df.max(1) as f64);
    let (z3, z5, z7, z9) = (z.powi(3), z.powi(5), z.powi(7), z.powi(9));
    let g1 = (z3 + z) / 4.0;
    let g2 = (5.0 * z5 + 16.0 * z3 + 3.0 * z) / 96.0;
    let g3 = (3.0 * z7 + 19.0 * z5 + 17.0 * z3 - 15.0 * z) / 384.0;
    let g4 = (79.0 * z9 + 776.0 * z7 + 1482.0 * z5 - 1920.0 * z3 - 945.0 * z) / 92160.0;
    z + g1 / v + g2 / v.powi(2) + g3 / v.powi(3) + g4 / v.powi(4)
}

impl Estimate {
    /// A figure without an interval (fewer than two samples, or no spread to estimate).
    fn point(n: usize, mean: f64) -> Estimate {
        Estimate { n, mean, ci: Interval { lo: mean, hi: mean } }
    }

    /// The mean of `xs` and its t-interval: mean ± t(0.975, n − 1) · s / √n, `s` the sample
    /// standard deviation. Non-finite samples are left out; none -> 0 with n = 0.
    pub fn mean_of(xs: &[f64]) -> Estimate {
        let v: Vec<f64> = xs.iter().copied().filter(|x| x.is_finite()).collect();
        let n = v.len();
        if n == 0 {
            return Estimate::default();
        }
        let mean = v.iter().sum::<f64>() / n as f64;
        if n < 2 {
            return Estimate::point(n, mean);
        }
        let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        let half = t_975(n - 1) * (var / n as f64).sqrt();
        Estimate { n, mean, ci: Interval { lo: mean - half, hi: mean + half } }
    }

    /// The proportion `k / n` and its Wilson score interval (z = 1.96), which stays inside
    /// [0, 1] and is not degenerate at 0 or 1. `n` = 0 -> 0 with n = 0; `k` is capped at `n`.
    pub fn proportion(k: usize, n: usize) -> Estimate {
        if n == 0 {
            return Estimate::default();
        }
        let p = k.min(n) as f64 / n as f64;
        if n < 2 {
            return Estimate::point(n, p);
        }
        Estimate { n, mean: p, ci: wilson(p, n as f64) }
    }

    /// A proportion over samples grouped in clusters (`groups[g]`: one route's episodes): the
    /// share of all samples, with Wilson's interval at the effective sample size of the
    /// clustering (Kish: `p(1 − p)` over the cluster-robust variance of the share), between the
    /// number of clusters and of samples; the number of clusters where the share is 0 or 1.
    /// One sample per cluster: [`Estimate::proportion`].
    pub fn proportion_clustered(groups: &[Vec<bool>]) -> Estimate {
        let n: usize = groups.iter().map(Vec::len).sum();
        let k: usize = groups.iter().flatten().filter(|&&b| b).count();
        let g = groups.iter().filter(|v| !v.is_empty()).count();
        if n < 2 || g == n || g < 2 {
            return Estimate::proportion(k, n);
        }
        let p = k as f64 / n as f64;
        let pairs: Vec<(f64, f64)> =
            groups.iter().map(|v| (v.iter().filter(|&&b| b).count() as f64, v.len() as f64)).collect();
        let var = (Estimate::ratio(&pairs).half_width() / t_975(g - 1)).powi(2);
        let n_eff = if p <= 0.0 || p >= 1.0 {
            g as f64
        } else if var > 0.0 {
            (p * (1.0 - p) / var).clamp(g as f64, n as f64)
        } else {
            n as f64
        };
        Estimate { n, mean: p, ci: wilson(p, n_eff) }
    }

    /// The mean of samples grouped in clusters (`groups[g]`: one route's episodes, one per
    /// seed), with the cluster-robust t-interval: the ratio estimator of Σ samples / count over
    /// the clusters ([`Estimate::ratio`]), t with (clusters − 1) degrees of freedom. Seeds that
    /// repeat a route's outcome then add no confidence; one sample per cluster gives exactly
    /// [`Estimate::mean_of`], and so does a single cluster (its samples are then the only
    /// replication). Non-finite samples are left out.
    pub fn mean_clustered(groups: &[Vec<f64>]) -> Estimate {
        if groups.iter().filter(|v| v.iter().any(|x| x.is_finite())).count() < 2 {
            return Estimate::mean_of(&groups.iter().flatten().copied().collect::<Vec<_>>());
        }
        let pairs: Vec<(f64, f64)> = groups
            .iter()
            .map(|v| v.iter().filter(|x| x.is_finite()).fold((0.0, 0.0), |(s, c), x| (s + x, c + 1.0)))
            .collect();
        let n = pairs.iter().map(|p| p.1 as usize).sum();
        Estimate { n, ..Estimate::ratio(&pairs) }
    }

    /// A ratio of sums, `Σy / Σx` (a figure per negotiation, from episodes of several
    /// negotiations each), with the episodes as samples: the t-interval of the ratio
    /// estimator, half-width t(0.975, n − 1) · √(Σ(y − R·x)² / (n − 1) / n) / mean x. Only
    /// pairs with `x` > 0 are samples; none -> 0 with n = 0.
    pub fn ratio(pairs: &[(f64, f64)]) -> Estimate {
        let v: Vec<(f64, f64)> =
            pairs.iter().copied().filter(|&(y, x)| y.is_finite() && x.is_finite() && x > 0.0).collect();
        let n = v.len();
        if n == 0 {
            return Estimate::default();
        }
        let (sy, sx) = v.iter().fold((0.0, 0.0), |(a, b), &(y, x)| (a + y, b + x));
        let r = sy / sx;
        if n < 2 {
            return Estimate::point(n, r);
        }
        let nf = n as f64;
        let s2 = v.iter().map(|&(y, x)| (y - r * x).powi(2)).sum::<f64>() / (nf - 1.0);
        let half = t_975(n - 1) * (s2 / nf).sqrt() / (sx / nf);
        Estimate { n, mean: r, ci: Interval { lo: r - half, hi: r + half } }
    }

    /// Whether it has an interval: two samples or more.
    pub fn has_interval(&self) -> bool {
        self.n >= 2
    }

    /// The half-width of a symmetric interval (the larger side of an asymmetric one).
    pub fn half_width(&self) -> f64 {
        (self.ci.hi - self.mean).max(self.mean - self.ci.lo)
    }

    /// Whether the interval is symmetric about the figure (a t-interval; Wilson's is not).
    pub fn symmetric(&self) -> bool {
        ((self.ci.hi - self.mean) - (self.mean - self.ci.lo)).abs() <= 1e-9 * (1.0 + self.mean.abs())
    }
}

/// A length that is finite and non-negative (anything else -> 0).
fn sanitize_length(len: f64) -> f64 {
    if len.is_finite() && len > 0.0 {
        len
    } else {
        0.0
    }
}

/// A non-negative finite amount (anything else -> 0).
fn non_negative(v: f64) -> f64 {
    if v.is_finite() && v > 0.0 {
        v
    } else {
        0.0
    }
}

/// A percentage clamped to 0..=100 (non-finite -> 0).
fn clamp_pct(pct: f64) -> f64 {
    if pct.is_finite() {
        pct.clamp(0.0, 100.0)
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EPS: f64 = 1e-9;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < EPS
    }

    fn p() -> LeaderboardParams {
        LeaderboardParams::default()
    }

    /// A step well inside the route, far from its end, at a normal speed.
    fn cruise(m: &mut RouteMonitor, time_s: f64, progress_m: f64) -> RouteStatus {
        m.step(&p(), time_s, 0.1, progress_m, 0.5, 80.0, 8.0, 0.8, true)
    }

    /// A step standing nearly still (0.4 m/s, below 0.5 m/s) at 10 m along the route.
    fn crawl(m: &mut RouteMonitor, time_s: f64) -> RouteStatus {
        m.step(&p(), time_s, 0.1, 10.0, 0.5, 90.0, 0.4, 0.04, true)
    }

    fn outcome(rc: f64, infractions: Vec<Infraction>) -> CavOutcome {
        CavOutcome {
            route_length_m: 100.0,
            route_completion: rc,
            status: RouteStatus::Completed,
            end_time_s: None,
            infractions,
            progress_m: rc,
            mean_speed_mps: 0.0,
            stops: 0,
            halted_s: 0.0,
        }
    }

    fn vehicle_hit() -> Infraction {
        Infraction::Collision { time_s: 1.0, other_id: 1, target: CollisionTarget::Vehicle, x: 0.0, y: 0.0 }
    }

    fn score(rc: f64, is: f64, success: bool) -> RouteScore {
        RouteScore { rc, is, ds: rc * is, success }
    }

    #[test]
    fn defaults_are_the_leaderboard_values() {
        let p = p();
        assert_eq!(p.timeout_s_per_m, 0.8);
        assert_eq!(p.timeout_extra_s, 8.0);
        assert_eq!(p.blocked_speed_mps, 0.5);
        assert_eq!(p.blocked_time_s, 30.0);
        assert_eq!(p.off_route_m, 30.0);
        assert_eq!(p.completion_fraction, 0.99);
        assert_eq!(p.completion_radius_m, 10.0);
        assert_eq!(p.collision_dedup_radius_m, 3.0);
        assert_eq!(p.collision_dedup_window_s, 5.0);
        assert_eq!(p.success_ds, 99.95);
        assert_eq!(p.penalty_pedestrian, 0.50);
        assert_eq!(p.penalty_vehicle, 0.60);
        assert_eq!(p.penalty_static, 0.65);
        assert_eq!(p.penalty_red_light, 0.70);
        assert_eq!(p.penalty_stop_sign, 0.80);
    }

    #[test]
    fn route_timeout_is_0_8_s_per_metre_of_first_route_plus_8_s() {
        // 0.8 × 50 + 8 = 48; 0.8 × 100 + 8 = 88; 0.8 × 0 + 8 = 8.
        assert!(close(p().route_timeout_s(50.0), 48.0));
        assert!(close(p().route_timeout_s(100.0), 88.0));
        assert!(close(p().route_timeout_s(0.0), 8.0));
        // Non-finite or negative lengths count as 0 m.
        assert!(close(p().route_timeout_s(f64::NAN), 8.0));
        assert!(close(p().route_timeout_s(-5.0), 8.0));
    }

    #[test]
    fn timeout_ends_the_route_with_a_neutral_infraction() {
        let mut m = RouteMonitor::new(100.0);
        cruise(&mut m, 0.1, 40.0);
        m.timeout(88.0);
        assert_eq!(m.status(), RouteStatus::Timeout);
        assert_eq!(m.end_time_s(), Some(88.0));
        // A second timeout and later steps change nothing.
        m.timeout(90.0);
        assert_eq!(cruise(&mut m, 90.1, 80.0), RouteStatus::Timeout);
        let o = m.outcome();
        assert_eq!(o.infractions, vec![Infraction::RouteTimeout { time_s: 88.0 }]);
        assert!(close(o.route_completion, 40.0));
        assert!(close(o.penalty(&p()), 1.0));
    }

    #[test]
    fn blocked_after_exactly_30_s_below_0_5_mps() {
        let mut m = RouteMonitor::new(100.0);
        // 299 steps of 0.1 s at 0.4 m/s: 29.9 s below the threshold, still running.
        for k in 1..=299 {
            assert_eq!(crawl(&mut m, k as f64 * 0.1), RouteStatus::Running, "step {k}");
        }
        // The 300th step makes 30.0 s: blocked.
        assert_eq!(crawl(&mut m, 30.0), RouteStatus::Blocked);
        assert_eq!(m.end_time_s(), Some(30.0));
        let o = m.outcome();
        assert_eq!(o.status, RouteStatus::Blocked);
        assert_eq!(o.infractions, vec![Infraction::AgentBlocked { time_s: 30.0 }]);
        assert!(close(o.penalty(&p()), 1.0));
        // 10 m of 100 m.
        assert!(close(o.route_completion, 10.0));
    }

    #[test]
    fn blocked_timer_is_reset_by_a_moment_at_or_above_0_5_mps() {
        let mut m = RouteMonitor::new(100.0);
        let mut t = 0.0;
        // 20 s below the threshold.
        for _ in 0..200 {
            t += 0.1;
            crawl(&mut m, t);
        }
        // One step at exactly 0.5 m/s (not below) resets the timer.
        t += 0.1;
        m.step(&p(), t, 0.1, 10.0, 0.5, 90.0, 0.5, 0.05, true);
        // Another 29.9 s below: 49.9 s in all, but not continuously, so still running.
        for _ in 0..299 {
            t += 0.1;
            assert_eq!(crawl(&mut m, t), RouteStatus::Running);
        }
        // 30.0 s continuously: blocked.
        t += 0.1;
        assert_eq!(crawl(&mut m, t), RouteStatus::Blocked);
    }

    #[test]
    fn off_route_beyond_30_m() {
        let mut m = RouteMonitor::new(100.0);
        // 29.9 m and exactly 30 m from the route: not "more than 30 m".
        assert_eq!(m.step(&p(), 1.0, 0.1, 20.0, 29.9, 80.0, 5.0, 0.5, false), RouteStatus::Running);
        assert_eq!(m.step(&p(), 1.1, 0.1, 20.0, 30.0, 80.0, 5.0, 0.5, false), RouteStatus::Running);
        // 30.1 m: off route.
        assert_eq!(m.step(&p(), 1.2, 0.1, 20.0, 30.1, 80.0, 5.0, 0.5, false), RouteStatus::OffRoute);
        assert_eq!(m.end_time_s(), Some(1.2));
        assert_eq!(m.infractions(), &[Infraction::RouteDeviation { time_s: 1.2 }]);
        assert!(close(m.outcome().route_completion, 20.0));
    }

    #[test]
    fn completion_needs_more_than_99_pct_and_within_10_m() {
        // 99.5 % done but 12 m from the target: not completed.
        let mut m = RouteMonitor::new(100.0);
        assert_eq!(m.step(&p(), 1.0, 0.1, 99.5, 12.0, 12.0, 5.0, 0.5, true), RouteStatus::Running);
        assert!(close(m.route_completion(), 99.5));
        // Same progress, now 9 m from the target: completed, RC 100.
        assert_eq!(m.step(&p(), 1.1, 0.1, 99.5, 9.0, 9.0, 5.0, 0.5, true), RouteStatus::Completed);
        let o = m.outcome();
        assert!(close(o.route_completion, 100.0));
        assert_eq!(o.end_time_s, Some(1.1));
        assert!(o.infractions.is_empty());

        // 98 % done, 5 m from the target: not completed.
        let mut m = RouteMonitor::new(100.0);
        assert_eq!(m.step(&p(), 1.0, 0.1, 98.0, 0.5, 5.0, 5.0, 0.5, true), RouteStatus::Running);
        assert!(close(m.route_completion(), 98.0));

        // Exactly 99 % is not "more than 99 %".
        let mut m = RouteMonitor::new(100.0);
        assert_eq!(m.step(&p(), 1.0, 0.1, 99.0, 0.5, 1.0, 5.0, 0.5, true), RouteStatus::Running);
    }

    #[test]
    fn route_completion_is_monotone_when_progress_goes_back() {
        let mut m = RouteMonitor::new(100.0);
        cruise(&mut m, 0.1, 40.0);
        assert!(close(m.route_completion(), 40.0));
        // Reversing to 20 m keeps RC at 40 %.
        cruise(&mut m, 0.2, 20.0);
        assert!(close(m.route_completion(), 40.0));
        cruise(&mut m, 0.3, 60.0);
        assert!(close(m.route_completion(), 60.0));
        // Progress beyond the route length clamps to 100 % (still running: far from the target).
        cruise(&mut m, 0.4, 130.0);
        assert!(close(m.route_completion(), 100.0));
        assert_eq!(m.status(), RouteStatus::Running);
    }

    #[test]
    fn collisions_do_not_end_the_route() {
        let mut m = RouteMonitor::new(100.0);
        assert!(m.collision(&p(), 1.0, 3, CollisionTarget::Pedestrian, 5.0, 0.0));
        assert_eq!(m.status(), RouteStatus::Running);
        assert_eq!(cruise(&mut m, 1.1, 30.0), RouteStatus::Running);
        assert_eq!(m.end_time_s(), None);
    }

    #[test]
    fn collision_with_same_actor_within_5_s_is_not_counted_again() {
        let mut m = RouteMonitor::new(100.0);
        assert!(m.collision(&p(), 1.0, 7, CollisionTarget::Vehicle, 0.0, 0.0));
        // Same actor 4.9 s later, 50 m away: within 5 s of the last counted one, not counted.
        assert!(!m.collision(&p(), 5.9, 7, CollisionTarget::Vehicle, 50.0, 0.0));
        // Same actor 5.1 s after the last counted one (at 1.0 s), 100 m away: counted again.
        assert!(m.collision(&p(), 6.1, 7, CollisionTarget::Vehicle, 100.0, 0.0));
        let counted: Vec<f64> = m
            .infractions()
            .iter()
            .filter_map(|i| match i {
                Infraction::Collision { time_s, .. } => Some(*time_s),
                _ => None,
            })
            .collect();
        assert_eq!(counted, vec![1.0, 6.1]);
        // Two vehicle collisions: 0.6 × 0.6 = 0.36.
        assert!(close(m.outcome().penalty(&p()), 0.36));
    }

    #[test]
    fn collision_within_3_m_of_the_last_counted_one_is_not_counted() {
        let mut m = RouteMonitor::new(100.0);
        assert!(m.collision(&p(), 0.0, 1, CollisionTarget::Vehicle, 0.0, 0.0));
        // Another actor 10 s later, (2, 2) is 2.83 m from (0, 0): not counted.
        assert!(!m.collision(&p(), 10.0, 2, CollisionTarget::Static, 2.0, 2.0));
        // Another actor 4 m from (0, 0): counted.
        assert!(m.collision(&p(), 10.0, 3, CollisionTarget::Pedestrian, 4.0, 0.0));
        // Now (4, 0) is the last counted location: (6, 0) is 2 m from it, not counted.
        assert!(!m.collision(&p(), 20.0, 4, CollisionTarget::Vehicle, 6.0, 0.0));
        assert_eq!(m.infractions().len(), 2);
        // Vehicle 0.6 × pedestrian 0.5 = 0.3.
        assert!(close(m.outcome().penalty(&p()), 0.30));
    }

    #[test]
    fn nothing_is_recorded_once_the_route_has_ended() {
        let mut m = RouteMonitor::new(100.0);
        m.timeout(10.0);
        assert!(!m.collision(&p(), 11.0, 1, CollisionTarget::Vehicle, 0.0, 0.0));
        m.red_light(11.0);
        m.stop_sign(11.0);
        assert_eq!(m.infractions().len(), 1);
    }

    #[test]
    fn each_infraction_has_its_penalty() {
        let p = p();
        let hit = |target| Infraction::Collision { time_s: 0.0, other_id: 1, target, x: 0.0, y: 0.0 };
        assert!(close(hit(CollisionTarget::Pedestrian).penalty(&p), 0.50));
        assert!(close(hit(CollisionTarget::Vehicle).penalty(&p), 0.60));
        assert!(close(hit(CollisionTarget::Static).penalty(&p), 0.65));
        assert!(close(Infraction::RedLight { time_s: 0.0 }.penalty(&p), 0.70));
        assert!(close(Infraction::StopSign { time_s: 0.0 }.penalty(&p), 0.80));
        assert!(close(Infraction::RouteTimeout { time_s: 0.0 }.penalty(&p), 1.0));
        assert!(close(Infraction::AgentBlocked { time_s: 0.0 }.penalty(&p), 1.0));
        assert!(close(Infraction::RouteDeviation { time_s: 0.0 }.penalty(&p), 1.0));
        assert!(close(Infraction::OutsideRouteLanes { pct: 25.0 }.penalty(&p), 0.75));
    }

    #[test]
    fn penalties_multiply_per_cav() {
        let mut m = RouteMonitor::new(100.0);
        m.red_light(1.0);
        m.stop_sign(2.0);
        assert!(m.collision(&p(), 3.0, 9, CollisionTarget::Static, 0.0, 0.0));
        // 0.70 × 0.80 × 0.65 = 0.364.
        assert!(close(m.outcome().penalty(&p()), 0.364));
        // No infractions: 1.0.
        assert!(close(RouteMonitor::new(100.0).outcome().penalty(&p()), 1.0));
    }

    #[test]
    fn outside_route_lanes_multiplies_by_one_minus_pct() {
        // 10 m (10 steps of 1 m) outside the lanes on a 100 m route: 10 %, penalty 0.9.
        let mut m = RouteMonitor::new(100.0);
        for k in 1..=10 {
            m.step(&p(), k as f64 * 0.1, 0.1, k as f64, 2.0, 90.0, 10.0, 1.0, false);
        }
        // 5 m inside the lanes do not count.
        for k in 11..=15 {
            m.step(&p(), k as f64 * 0.1, 0.1, k as f64, 0.5, 85.0, 10.0, 1.0, true);
        }
        assert!(close(m.outside_lanes_pct(), 10.0));
        let o = m.outcome();
        assert_eq!(o.infractions.len(), 1);
        match o.infractions[0] {
            Infraction::OutsideRouteLanes { pct } => assert!(close(pct, 10.0)),
            ref other => panic!("expected OutsideRouteLanes, got {other:?}"),
        }
        assert!(close(o.penalty(&p()), 0.9));
        // Clamped to 0..=100: 150 % -> factor 0, -5 % -> factor 1, NaN -> factor 1.
        assert!(close(Infraction::OutsideRouteLanes { pct: 150.0 }.penalty(&p()), 0.0));
        assert!(close(Infraction::OutsideRouteLanes { pct: -5.0 }.penalty(&p()), 1.0));
        assert!(close(Infraction::OutsideRouteLanes { pct: f64::NAN }.penalty(&p()), 1.0));
        // Never outside: no OutsideRouteLanes infraction.
        let mut m = RouteMonitor::new(100.0);
        cruise(&mut m, 0.1, 1.0);
        assert!(m.outcome().infractions.is_empty());
    }

    #[test]
    fn route_score_of_two_cavs() {
        // RC 100 and 50, one vehicle collision each: RC 75, IS 0.6 × 0.6 = 0.36, DS 27.
        let s = route_score(&[outcome(100.0, vec![vehicle_hit()]), outcome(50.0, vec![vehicle_hit()])], &p());
        assert!(close(s.rc, 75.0));
        assert!(close(s.is, 0.36));
        assert!(close(s.ds, 27.0));
        assert!(!s.success);
    }

    #[test]
    fn route_success_needs_ds_above_99_95() {
        let s = route_score(&[outcome(99.96, vec![])], &p());
        assert!(close(s.ds, 99.96));
        assert!(s.success);
        let s = route_score(&[outcome(99.95, vec![])], &p());
        assert!(close(s.ds, 99.95));
        assert!(!s.success);
        // Two perfect CAVs: DS 100, success.
        let s = route_score(&[outcome(100.0, vec![]), outcome(100.0, vec![])], &p());
        assert!(close(s.ds, 100.0));
        assert!(s.success);
    }

    #[test]
    fn category_figures_are_means_over_routes() {
        // A: RC 100, IS 0.5, DS 50. B: RC 50, IS 1, DS 50. C: RC 100, IS 1, DS 100 (success).
        let f = category_figures(&[score(100.0, 0.5, false), score(50.0, 1.0, false), score(100.0, 1.0, true)]);
        assert_eq!(f.n, 3);
        assert!(close(f.ds, 200.0 / 3.0)); // 66.667
        assert!(close(f.rc, 250.0 / 3.0)); // 83.333
        assert!(close(f.is, 2.5 / 3.0)); // 0.8333
        assert!(close(f.sr, 1.0 / 3.0));
        // Mean RC × mean IS = 69.44, not the mean DS 66.67.
        assert!((f.rc * f.is - f.ds).abs() > 1.0);
    }

    #[test]
    fn empty_inputs_give_zeros_not_nan() {
        let s = route_score(&[], &p());
        assert_eq!(s, RouteScore { rc: 0.0, is: 1.0, ds: 0.0, success: false });
        let f = category_figures(&[]);
        assert_eq!(f, CategoryFigures::default());
        assert_eq!(f.n, 0);
    }

    #[test]
    fn zero_length_route_stays_finite() {
        let mut m = RouteMonitor::new(0.0);
        let o = m.outcome();
        assert!(close(o.route_completion, 0.0));
        assert_eq!(o.route_length_m, 0.0);
        // No progress yet: not completed even at the target.
        assert_eq!(m.step(&p(), 0.1, 0.1, 0.0, 0.0, 0.0, 5.0, 0.5, false), RouteStatus::Running);
        // Outside-lanes share clamps to 100 %, penalty 0, still finite.
        assert!(close(m.outside_lanes_pct(), 100.0));
        // Any progress completes it when within 10 m of the target.
        assert_eq!(m.step(&p(), 0.2, 0.1, 1.0, 0.0, 0.0, 5.0, 0.5, true), RouteStatus::Completed);
        let s = route_score(&[m.outcome()], &p());
        assert!(s.rc.is_finite() && s.is.is_finite() && s.ds.is_finite());
        assert!(close(s.rc, 100.0));
        assert!(close(s.is, 0.0));
    }

    #[test]
    fn non_finite_step_inputs_are_ignored() {
        let mut m = RouteMonitor::new(100.0);
        cruise(&mut m, 0.1, 30.0);
        let status = m.step(&p(), 0.2, f64::NAN, f64::NAN, f64::NAN, f64::NAN, f64::NAN, f64::INFINITY, false);
        assert_eq!(status, RouteStatus::Running);
        assert!(close(m.route_completion(), 30.0));
        assert!(close(m.outside_lanes_pct(), 0.0));
        assert!(m.outcome().penalty(&p()).is_finite());
    }

    #[test]
    fn observe_is_step_with_gathered_inputs() {
        let mut a = RouteMonitor::new(50.0);
        let mut b = RouteMonitor::new(50.0);
        let s = RouteStep {
            time_s: 4.0,
            dt_s: 0.1,
            progress_m: 49.9,
            distance_to_route_m: 0.1,
            distance_to_target_m: 0.2,
            speed_mps: 3.0,
            moved_m: 0.3,
            in_route_lanes: true,
        };
        assert_eq!(a.observe(&p(), &s), RouteStatus::Completed);
        assert_eq!(b.step(&p(), 4.0, 0.1, 49.9, 0.1, 0.2, 3.0, 0.3, true), RouteStatus::Completed);
        assert_eq!(a.outcome(), b.outcome());
    }

    /// One step at `speed` m/s, 0.05 s long, at `t` with `progress` m done of 100 m.
    fn at_speed(m: &mut RouteMonitor, t: f64, progress: f64, speed: f64) {
        m.step(&p(), t, 0.05, progress, 0.2, 100.0 - progress, speed, speed * 0.05, true);
    }

    #[test]
    fn a_halt_is_counted_once_however_long_and_the_wait_at_the_spawn_is_none() {
        let mut m = RouteMonitor::new(100.0);
        let mut t = 0.0;
        let mut s = 0.0;
        let mut drive = |m: &mut RouteMonitor, steps: usize, speed: f64| {
            for _ in 0..steps {
                t += 0.05;
                s += speed * 0.05;
                at_speed(m, t, s, speed);
            }
        };
        // Standing at the spawn for 1 s: no halt.
        drive(&mut m, 20, 0.0);
        assert_eq!(m.stops(), 0);
        // Moving, then 2 s below 0.1 m/s (0.05 and 0.0 m/s): one halt.
        drive(&mut m, 40, 5.0);
        drive(&mut m, 20, 0.05);
        drive(&mut m, 20, 0.0);
        assert_eq!(m.stops(), 1);
        // Moving again, then halting again: two.
        drive(&mut m, 10, 0.1);
        drive(&mut m, 10, 0.09);
        assert_eq!(m.stops(), 2);
        let o = m.outcome();
        assert_eq!(o.stops, 2);
        // 2 s + 0.5 s halted; the spawn's 1 s is not counted.
        assert!(close(o.halted_s, 2.5), "{}", o.halted_s);
        // 10 m + 0.05 m + 0.05 m + 0.045 m in 6 s.
        assert!((o.progress_m - 10.145).abs() < 1e-9, "{}", o.progress_m);
        assert!((o.mean_speed_mps - 10.145 / 6.0).abs() < 1e-9, "{}", o.mean_speed_mps);
    }

    #[test]
    fn the_profile_dates_progress_every_quarter_metre_and_the_end_of_a_halt() {
        let mut m = RouteMonitor::new(100.0);
        // 1 m/s for 2 s: a point at 0.05 m, then every 0.25 m.
        for k in 1..=40 {
            at_speed(&mut m, k as f64 * 0.05, k as f64 * 0.05, 1.0);
        }
        // Standing 3 s at 2 m, then 0.01 m more: dated at once (3 s without a point).
        for k in 41..=100 {
            at_speed(&mut m, k as f64 * 0.05, 2.0, 0.0);
        }
        at_speed(&mut m, 5.05, 2.01, 0.2);
        let p = m.profile().to_vec();
        assert_eq!(p.first().copied(), Some((0.05, 0.05)));
        assert!(p.windows(2).all(|w| w[1].0 >= w[0].0 && w[1].1 >= w[0].1), "{p:?}");
        assert!(p.windows(2).all(|w| w[1].1 - w[0].1 <= PROFILE_STEP_M + 0.05 + 1e-9), "{p:?}");
        assert!((p[p.len() - 1].0 - 5.05).abs() < 1e-9 && (p[p.len() - 1].1 - 2.01).abs() < 1e-9, "{p:?}");
        // The route's end is the last point.
        m.timeout(6.0);
        assert_eq!(m.profile().last().copied(), Some((6.0, 2.01)));
    }

    #[test]
    fn t_interval_matches_the_textbook() {
        // Mean 5, s = 2.1381, t(0.975, 7) = 2.3646: 5 ± 1.7875.
        let e = Estimate::mean_of(&[2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0]);
        assert_eq!(e.n, 8);
        assert!(close(e.mean, 5.0));
        assert!((e.half_width() - 1.787_488).abs() < 1e-5, "{e:?}");
        assert!(e.symmetric() && e.has_interval());
        // One sample: the figure itself, no interval; none: zero with n = 0.
        let one = Estimate::mean_of(&[3.0]);
        assert_eq!((one.n, one.mean, one.ci.lo, one.ci.hi), (1, 3.0, 3.0, 3.0));
        assert!(!one.has_interval());
        assert_eq!(Estimate::mean_of(&[]).n, 0);
        // Non-finite samples are left out.
        assert_eq!(Estimate::mean_of(&[1.0, f64::NAN, 3.0]).n, 2);
    }

    #[test]
    fn t_quantiles_match_the_tables() {
        for (df, t) in
            [(1, 12.7062), (2, 4.3027), (10, 2.2281), (30, 2.0423), (40, 2.0211), (60, 2.0003), (120, 1.9799)]
        {
            assert!((t_975(df) - t).abs() < 1e-4, "df {df}: {} vs {t}", t_975(df));
        }
        // Towards the normal quantile for many degrees of freedom.
        assert!((t_975(100_000) - 1.96).abs() < 1e-3);
    }

    #[test]
    fn wilson_interval_matches_the_textbook() {
        // 8 of 10: 0.80, Wilson (0.4902, 0.9433); 0 of 10: (0, 0.2775), not degenerate.
        let e = Estimate::proportion(8, 10);
        assert!(close(e.mean, 0.8));
        assert!((e.ci.lo - 0.4902).abs() < 1e-4 && (e.ci.hi - 0.9433).abs() < 1e-4, "{e:?}");
        assert!(!e.symmetric());
        let z = Estimate::proportion(0, 10);
        assert!(z.ci.lo.abs() < 1e-12 && (z.ci.hi - 0.2775).abs() < 1e-4, "{z:?}");
        let all = Estimate::proportion(10, 10);
        assert!((all.ci.hi - 1.0).abs() < 1e-12 && (all.ci.lo - 0.7225).abs() < 1e-4, "{all:?}");
        assert_eq!(Estimate::proportion(0, 0), Estimate::default());
    }

    #[test]
    fn ratio_interval_uses_the_episodes_as_samples() {
        // Σy / Σx = 16 / 6; residuals (0.33, -1.33, 1): half-width 4.3027 · 0.6245 / 2 = 1.4928.
        let e = Estimate::ratio(&[(3.0, 1.0), (4.0, 2.0), (9.0, 3.0), (5.0, 0.0)]);
        assert_eq!(e.n, 3);
        assert!((e.mean - 16.0 / 6.0).abs() < 1e-12);
        assert!((e.half_width() - 1.492_781).abs() < 1e-5, "{e:?}");
        // Proportional pairs: no spread.
        let p = Estimate::ratio(&[(2.0, 1.0), (4.0, 2.0)]);
        assert!(close(p.mean, 2.0) && close(p.half_width(), 0.0));
    }

    #[test]
    fn clustered_intervals_count_routes_not_repeated_seeds() {
        // Three routes, each seen twice with the same outcome: the interval is that of the three
        // route values, not of six samples.
        let once = Estimate::mean_of(&[10.0, 20.0, 60.0]);
        let twice = Estimate::mean_clustered(&[vec![10.0, 10.0], vec![20.0, 20.0], vec![60.0, 60.0]]);
        assert_eq!(twice.n, 6);
        assert!(close(twice.mean, once.mean) && (twice.half_width() - once.half_width()).abs() < 1e-9, "{twice:?}");
        assert!(Estimate::mean_of(&[10.0, 10.0, 20.0, 20.0, 60.0, 60.0]).half_width() < once.half_width());
        // One sample per cluster: the plain t-interval.
        let single = Estimate::mean_clustered(&[vec![2.0], vec![4.0], vec![9.0]]);
        let plain = Estimate::mean_of(&[2.0, 4.0, 9.0]);
        assert!(close(single.mean, plain.mean) && (single.half_width() - plain.half_width()).abs() < 1e-9);
        // A share repeated per route: Wilson's interval over the routes (8 of 10), not 16 of 20.
        let routes: Vec<Vec<bool>> = (0..10).map(|i| vec![i < 8, i < 8]).collect();
        let p = Estimate::proportion_clustered(&routes);
        let by_route = Estimate::proportion(8, 10);
        assert!(
            close(p.mean, 0.8) && (p.ci.lo - by_route.ci.lo).abs() < 1e-9 && (p.ci.hi - by_route.ci.hi).abs() < 1e-9
        );
        // Every route half successful: no spread between routes, as sure as 20 samples.
        let mixed: Vec<Vec<bool>> = (0..10).map(|_| vec![true, false]).collect();
        assert_eq!(Estimate::proportion_clustered(&mixed), Estimate::proportion(10, 20));
        // One route: its seeds are the samples.
        assert_eq!(Estimate::proportion_clustered(&[vec![true, false, true]]), Estimate::proportion(2, 3));
        let one = Estimate::mean_clustered(&[vec![1.0, 2.0, 6.0]]);
        assert_eq!(one, Estimate::mean_of(&[1.0, 2.0, 6.0]));
    }

    #[test]
    fn category_figures_carry_their_intervals() {
        let f = category_figures(&[score(100.0, 1.0, true), score(50.0, 1.0, false), score(90.0, 1.0, false)]);
        let [ds, _, is, sr] = f.estimates();
        assert!(close(ds.mean, 80.0) && ds.has_interval() && ds.ci.lo < 80.0 && ds.ci.hi > 80.0);
        // No spread in IS: a zero-width interval.
        assert!(close(is.ci.lo, 1.0) && close(is.ci.hi, 1.0));
        assert_eq!(sr, Estimate::proportion(1, 3));
    }
}
