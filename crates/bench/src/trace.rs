//! What an episode looked like, frame by frame: every actor's pose and speed, each CAV's
//! executed and own speed intents and its planned waypoints, and the conflict links between the
//! CAVs of a group, recorded at the control rate (5 Hz) while the episode runs. It is plain data
//! for the replays and pictures (`colmin-viz` reads only this, the scenario's map and the
//! episode's result); an episode run without a trace records nothing and pays nothing.

use colmin_drive::SpeedIntent;
use colmin_sim::{ActorKind, Vec2, World};
use serde::{Deserialize, Serialize};

/// One actor of the episode (index = its id in the world).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TraceActor {
    pub id: u32,
    pub kind: ActorKind,
    /// The CAV's name (`cav1`, ...); empty for other actors.
    #[serde(default)]
    pub name: String,
    pub length: f64,
    pub width: f64,
}

/// An actor's state in a frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ActorState {
    pub id: u32,
    pub x: f64,
    pub y: f64,
    pub heading: f64,
    pub speed: f64,
}

/// A CAV's decision in a frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CavState {
    /// Index of the CAV in the scenario (0 = `cav1`).
    pub cav: usize,
    /// The speed intent it drives (its own, capped by a negotiated plan it holds).
    pub intent: SpeedIntent,
    /// Its own intent, from its observation alone.
    pub own: SpeedIntent,
    /// Whether a negotiated plan holds it this frame.
    pub negotiated: bool,
    /// Whether the emergency-braking layer overrode its control this frame (full brake).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub aeb: bool,
    /// Planned waypoints, metres (the planner's 0.2 s steps).
    pub plan: Vec<Vec2>,
}

/// A conflict between two CAVs (scenario indices) detected in a frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ConflictLink {
    pub a: usize,
    pub b: usize,
    /// The pair's safety score under their current plans (REFERENCE section 1).
    pub safety: f64,
}

/// One recorded moment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Frame {
    pub t: f64,
    /// Every active actor.
    pub actors: Vec<ActorState>,
    /// Every CAV still driving.
    pub cavs: Vec<CavState>,
    pub links: Vec<ConflictLink>,
}

/// An episode's trace.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Trace {
    /// Seconds between frames (the control period).
    pub dt: f64,
    pub actors: Vec<TraceActor>,
    pub frames: Vec<Frame>,
}

impl Trace {
    /// Starts a frame at the world's time, recording every active actor (and learning actors
    /// spawned since the last frame). The CAVs' decisions and links are added after.
    pub(crate) fn begin_frame(&mut self, world: &World, cav_names: &[(colmin_sim::ActorId, &str)]) {
        for a in &world.actors()[self.actors.len().min(world.actors().len())..] {
            let name = cav_names.iter().find(|(id, _)| *id == a.id).map_or("", |(_, n)| n);
            self.actors.push(TraceActor {
                id: a.id.0,
                kind: a.kind,
                name: name.to_string(),
                length: a.length,
                width: a.width,
            });
        }
        let actors = world
            .actors()
            .iter()
            .filter(|a| a.active)
            .map(|a| ActorState { id: a.id.0, x: a.pos.x, y: a.pos.y, heading: a.heading, speed: a.speed })
            .collect();
        self.frames.push(Frame { t: world.time(), actors, cavs: Vec::new(), links: Vec::new() });
    }

    pub(crate) fn current(&mut self) -> Option<&mut Frame> {
        self.frames.last_mut()
    }

    /// Frames at or before `t` (the last one), for a picture at a moment.
    pub fn frame_at(&self, t: f64) -> Option<&Frame> {
        let k = self.frames.partition_point(|f| f.t <= t + 1e-9);
        self.frames.get(k.saturating_sub(1))
    }

    /// The episode's duration as recorded.
    pub fn duration(&self) -> f64 {
        self.frames.last().map_or(0.0, |f| f.t)
    }
}
