//! What a CAV perceives: the objects within its sensor range, with position, heading and speed
//! noise and a dropout rate, merged over V2X with the other CAVs' observations and their own
//! broadcast states. The driving stack sees only this, never the world's truth. All draws come
//! from the episode's generator, in actor order, so observations are reproducible.

use crate::actor::{ActorId, ActorKind};
use crate::geometry::{wrap_angle, Vec2};
use crate::world::World;
use serde::{Deserialize, Serialize};

/// Sensor and V2X settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorParams {
    /// Sensor range, metres.
    pub range: f64,
    /// Standard deviation of position noise, metres.
    pub pos_noise: f64,
    /// Standard deviation of heading noise, radians.
    pub heading_noise: f64,
    /// Standard deviation of speed noise, m/s.
    pub speed_noise: f64,
    /// Probability that an object in range is missed in one observation.
    pub dropout: f64,
    /// Whether CAVs share observations and their own states over V2X.
    pub v2x: bool,
}

impl Default for SensorParams {
    fn default() -> Self {
        Self { range: 50.0, pos_noise: 0.1, heading_noise: 0.02, speed_noise: 0.1, dropout: 0.02, v2x: true }
    }
}

/// One perceived object.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ObservedObject {
    pub id: ActorId,
    pub kind: ActorKind,
    pub pos: Vec2,
    pub heading: f64,
    pub speed: f64,
    pub length: f64,
    pub width: f64,
    /// Distance from the observer that reported it (the nearest one, after the V2X merge).
    pub range: f64,
}

/// Per-CAV observations of one control step, kept in reusable buffers.
#[derive(Debug, Clone, Default)]
pub struct Perception {
    own: Vec<Vec<ObservedObject>>,
    merged: Vec<Vec<ObservedObject>>,
}

impl Perception {
    /// Observes the world for each CAV in `cavs` (in that order) and merges over V2X.
    pub fn update(&mut self, world: &mut World, cavs: &[ActorId], params: &SensorParams) {
        self.own.resize_with(cavs.len(), Vec::new);
        self.merged.resize_with(cavs.len(), Vec::new);
        for (k, &cav) in cavs.iter().enumerate() {
            let mut buf = std::mem::take(&mut self.own[k]);
            observe(world, cav, params, &mut buf);
            self.own[k] = buf;
        }
        for k in 0..cavs.len() {
            let out = &mut self.merged[k];
            out.clear();
            out.extend_from_slice(&self.own[k]);
            if !params.v2x {
                continue;
            }
            let me = world.actor(cavs[k]).pos;
            for (m, &other) in cavs.iter().enumerate() {
                if m == k || !world.actor(other).active {
                    continue;
                }
                // The other CAV's own state, broadcast exactly.
                let a = world.actor(other);
                let own_state = ObservedObject {
                    id: a.id,
                    kind: a.kind,
                    pos: a.pos,
                    heading: a.heading,
                    speed: a.speed,
                    length: a.length,
                    width: a.width,
                    range: 0.0,
                };
                upsert(out, own_state);
                for o in &self.own[m] {
                    if o.id != cavs[k] && o.pos.dist(me) < 2.0 * params.range {
                        upsert(out, *o);
                    }
                }
            }
            out.sort_unstable_by_key(|o| o.id);
        }
    }
    /// The merged observation of the `k`-th CAV of the last update.
    pub fn merged(&self, k: usize) -> &[ObservedObject] {
        &self.merged[k]
    }
    /// The CAV's own sensor observation of the last update.
    pub fn own(&self, k: usize) -> &[ObservedObject] {
        &self.own[k]
    }
}

fn upsert(out: &mut Vec<ObservedObject>, o: ObservedObject) {
    match out.iter_mut().find(|x| x.id == o.id) {
        Some(x) if o.range < x.range => *x = o,
        Some(_) => {}
        None => out.push(o),
    }
}

/// One CAV's own sensor view: actors within range, noisy, some dropped.
pub fn observe(world: &mut World, cav: ActorId, p: &SensorParams, out: &mut Vec<ObservedObject>) {
    out.clear();
    let me = world.actor(cav).pos;
    for i in 0..world.actors().len() {
        let a = &world.actors()[i];
        if a.id == cav || !a.active {
            continue;
        }
        let d = a.pos.dist(me);
        if d > p.range {
            continue;
        }
        let (kind, pos, heading, speed, length, width, id) =
            (a.kind, a.pos, a.heading, a.speed, a.length, a.width, a.id);
        let rng = world.rng();
        if rng.chance(p.dropout) {
            continue;
        }
        let noisy_pos = pos + Vec2::new(rng.normal(), rng.normal()) * p.pos_noise;
        let noisy_heading = wrap_angle(heading + rng.normal() * p.heading_noise);
        let noisy_speed = (speed + rng.normal() * p.speed_noise).max(0.0);
        out.push(ObservedObject {
            id,
            kind,
            pos: noisy_pos,
            heading: noisy_heading,
            speed: noisy_speed,
            length,
            width,
            range: d,
        });
    }
}
