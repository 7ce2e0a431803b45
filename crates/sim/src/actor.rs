//! Actors of the world: CAVs (driven through throttle, brake and steer by the driving stack),
//! background vehicles and cyclists that follow lanes with IDM, pedestrians that walk paths, and
//! static obstacles. Actors live in the [`World`](crate::World) in a set addressed by [`ActorId`].

use crate::geometry::{Obb, Vec2};
use crate::map::LaneId;
use serde::{Deserialize, Serialize};

/// Index of an actor in its world (stable for the whole episode; removed actors keep theirs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct ActorId(pub u32);

/// What an actor is, for collision penalties and for what others make of it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActorKind {
    /// A connected autonomous vehicle, driven by the driving stack.
    Cav,
    /// A background vehicle on autopilot.
    Vehicle,
    Pedestrian,
    Cyclist,
    /// A parked car or other obstacle.
    Static,
}

impl ActorKind {
    /// Whether the actor is a motor vehicle (CAV or background vehicle).
    pub fn is_vehicle(self) -> bool {
        matches!(self, ActorKind::Cav | ActorKind::Vehicle)
    }
}

/// Vehicle body size: 4.9 m x 2.1 m (REFERENCE: the benchmark's vehicles).
pub const VEHICLE_LENGTH: f64 = 4.9;
pub const VEHICLE_WIDTH: f64 = 2.1;
/// Wheelbase of the kinematic bicycle model, metres.
pub const VEHICLE_WHEELBASE: f64 = 2.9;
pub const PEDESTRIAN_SIZE: (f64, f64) = (0.5, 0.5);
pub const CYCLIST_SIZE: (f64, f64) = (1.8, 0.6);

/// A CAV's actuation, as the driving stack's controller emits it.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Control {
    /// 0..=1.
    pub throttle: f64,
    /// 0..=1.
    pub brake: f64,
    /// -1..=1, positive steers left.
    pub steer: f64,
}

impl Control {
    /// Clamped into the legal ranges; NaN becomes 0 (a controller bug must not poison the world).
    pub fn sanitized(self) -> Control {
        let c = |v: f64, lo: f64, hi: f64| if v.is_nan() { 0.0 } else { v.clamp(lo, hi) };
        Control {
            throttle: c(self.throttle, 0.0, 1.0),
            brake: c(self.brake, 0.0, 1.0),
            steer: c(self.steer, -1.0, 1.0),
        }
    }
}

/// A background vehicle's or cyclist's progress along its lane sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct LaneFollower {
    pub lanes: Vec<LaneId>,
    /// Index into `lanes` of the current lane.
    pub index: usize,
    /// Arc length on the current lane.
    pub s: f64,
    /// Arc length travelled along the whole lane sequence (from the start of `lanes[0]`).
    pub progress: f64,
    /// Lateral offset from the centre line (cyclists keep to the right).
    pub lateral: f64,
    /// Desired speed, m/s.
    pub desired_speed: f64,
    /// Ignores junction yielding (a reckless cyclist).
    pub reckless: bool,
}

/// A pedestrian's walk along a path, back and forth.
#[derive(Debug, Clone, PartialEq)]
pub struct Walker {
    /// Index into the world's walk paths.
    pub path: usize,
    pub s: f64,
    /// Walking towards the path's end (true) or its start.
    pub forward: bool,
    pub speed: f64,
    /// Seconds left to wait before stepping off (at a kerb).
    pub wait: f64,
    /// Crosses without looking at vehicles.
    pub reckless: bool,
}

/// How an actor moves.
#[derive(Debug, Clone, PartialEq)]
pub enum Behavior {
    /// Kinematic bicycle driven by a [`Control`] (CAVs).
    Controlled(Control),
    /// Lane following with IDM and junction yielding.
    Lane(LaneFollower),
    /// Path walking.
    Walk(Walker),
    /// Does not move.
    Parked,
}

/// One actor's state.
#[derive(Debug, Clone, PartialEq)]
pub struct Actor {
    pub id: ActorId,
    pub kind: ActorKind,
    pub pos: Vec2,
    /// Heading, radians; [`dir`](Self::dir) is its unit vector (set both, or use
    /// [`set_heading`](Self::set_heading)).
    pub heading: f64,
    pub dir: Vec2,
    pub speed: f64,
    /// Longitudinal acceleration of the last step, m/s^2.
    pub accel: f64,
    pub length: f64,
    pub width: f64,
    pub behavior: Behavior,
    /// False once removed from the world (a CAV whose route ended, a vehicle that left the map).
    pub active: bool,
}

impl Actor {
    /// The actor's footprint.
    pub fn obb(&self) -> Obb {
        Obb {
            center: self.pos,
            heading: self.heading,
            axis: self.dir,
            half_length: self.length / 2.0,
            half_width: self.width / 2.0,
        }
    }
    /// Velocity vector.
    pub fn velocity(&self) -> Vec2 {
        self.dir * self.speed
    }
    /// Sets the heading and its unit vector.
    pub fn set_heading(&mut self, heading: f64) {
        self.heading = heading;
        self.dir = Vec2::from_angle(heading);
    }
}
