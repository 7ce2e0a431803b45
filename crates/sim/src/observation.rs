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

impl SensorParams {
    /// Checks the ranges, naming the field: a range in metres, noise standard deviations, a
    /// dropout probability.
    pub fn validate(&self) -> Result<(), String> {
        crate::check_range("sensor.range", self.range, 0.0, 1000.0, true)?;
        crate::check_range("sensor.pos_noise", self.pos_noise, 0.0, 10.0, false)?;
        crate::check_range("sensor.heading_noise", self.heading_noise, 0.0, 10.0, false)?;
        crate::check_range("sensor.speed_noise", self.speed_noise, 0.0, 10.0, false)?;
        crate::check_range("sensor.dropout", self.dropout, 0.0, 1.0, false)
    }
}

/// V2X link imperfections. The defaults are a perfect link (nothing lost, no delay), under
/// which the shared observations are exactly those of [`Perception::update`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct V2xParams {
    /// Probability that one shared-observation message (one CAV's state and sensor objects, to
    /// one receiver, at one control step) is lost.
    pub observation_loss: f64,
    /// One-way delay of shared observations, seconds (rounded to whole control steps).
    pub observation_delay_s: f64,
    /// A shared observation older than this is no longer used, seconds.
    pub max_age_s: f64,
    /// Probability that a CAV's messages do not reach a negotiation in time (the CAV drops out
    /// of it; see the episode's rule for a partner that does not answer).
    pub negotiation_loss: f64,
    /// One-way delay of a negotiation message, seconds: each round costs one there and back.
    pub negotiation_delay_s: f64,
}

impl Default for V2xParams {
    fn default() -> Self {
        Self {
            observation_loss: 0.0,
            observation_delay_s: 0.0,
            max_age_s: 1.0,
            negotiation_loss: 0.0,
            negotiation_delay_s: 0.0,
        }
    }
}

impl V2xParams {
    /// Whether shared observations arrive exactly as sent, at once.
    pub fn observations_perfect(&self) -> bool {
        self.observation_loss <= 0.0 && self.observation_delay_s <= 0.0
    }
    /// Checks the ranges, naming the field.
    pub fn validate(&self) -> Result<(), String> {
        crate::check_range("v2x.observation_loss", self.observation_loss, 0.0, 1.0, false)?;
        crate::check_range("v2x.negotiation_loss", self.negotiation_loss, 0.0, 1.0, false)?;
        crate::check_range("v2x.observation_delay_s", self.observation_delay_s, 0.0, 60.0, false)?;
        crate::check_range("v2x.negotiation_delay_s", self.negotiation_delay_s, 0.0, 60.0, false)?;
        crate::check_range("v2x.max_age_s", self.max_age_s, 0.0, 60.0, false)
    }
}

/// A shared observation as sent: the sender's own state and its sensor's objects.
#[derive(Debug, Clone)]
struct Sent {
    time: f64,
    state: ObservedObject,
    objects: Vec<ObservedObject>,
}

/// The V2X channel of an episode with loss and delay: what each CAV has sent recently, and the
/// latest message each receiver got from each sender. Its draws come from its own generator, so
/// the world's draws (traffic, sensor noise) are the same with or without it.
#[derive(Debug, Clone)]
pub struct V2xLink {
    params: V2xParams,
    rng: crate::rng::Rng,
    delay_steps: usize,
    /// Shared, not copied, by every receiver that got it.
    sent: std::collections::BTreeMap<ActorId, std::collections::VecDeque<std::sync::Arc<Sent>>>,
    received: std::collections::BTreeMap<(ActorId, ActorId), std::sync::Arc<Sent>>,
}

impl V2xLink {
    /// A link for an episode with `seed`, whose control step is `control_dt` seconds.
    pub fn new(params: V2xParams, seed: u64, control_dt: f64) -> V2xLink {
        let delay_steps = if control_dt > 0.0 { (params.observation_delay_s / control_dt).round() as usize } else { 0 };
        V2xLink {
            params,
            rng: crate::rng::Rng::derived(seed, "v2x"),
            delay_steps,
            sent: Default::default(),
            received: Default::default(),
        }
    }
    pub fn params(&self) -> &V2xParams {
        &self.params
    }
    /// Draws whether one negotiation message of a CAV is lost.
    pub fn negotiation_lost(&mut self) -> bool {
        self.params.negotiation_loss > 0.0 && self.rng.chance(self.params.negotiation_loss)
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

impl ObservedObject {
    /// Moved on at its reported velocity for `age` seconds (a static object stays).
    pub fn extrapolated(mut self, age: f64) -> ObservedObject {
        if age > 0.0 && self.kind != ActorKind::Static {
            self.pos = self.pos + Vec2::from_angle(self.heading) * (self.speed * age);
        }
        self
    }
}

/// Per-CAV observations of one control step, kept in reusable buffers.
#[derive(Debug, Clone, Default)]
pub struct Perception {
    own: Vec<Vec<ObservedObject>>,
    merged: Vec<Vec<ObservedObject>>,
}

/// What a CAV broadcasts about itself: its own state, exactly.
fn broadcast_state(world: &World, id: ActorId) -> ObservedObject {
    let a = world.actor(id);
    ObservedObject {
        id: a.id,
        kind: a.kind,
        pos: a.pos,
        heading: a.heading,
        speed: a.speed,
        length: a.length,
        width: a.width,
        range: 0.0,
    }
}

impl Perception {
    /// Each CAV's own sensor, into `own` (buffers reused).
    fn observe_own(&mut self, world: &mut World, cavs: &[ActorId], params: &SensorParams) {
        self.own.resize_with(cavs.len(), Vec::new);
        self.merged.resize_with(cavs.len(), Vec::new);
        for (k, &cav) in cavs.iter().enumerate() {
            let mut buf = std::mem::take(&mut self.own[k]);
            observe(world, cav, params, &mut buf);
            self.own[k] = buf;
        }
    }

    /// Observes the world for each CAV in `cavs` (in that order) and merges over V2X.
    pub fn update(&mut self, world: &mut World, cavs: &[ActorId], params: &SensorParams) {
        self.observe_own(world, cavs, params);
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
                upsert(out, broadcast_state(world, other));
                for o in &self.own[m] {
                    if o.id != cavs[k] && o.pos.dist(me) < 2.0 * params.range {
                        upsert(out, *o);
                    }
                }
            }
            out.sort_unstable_by_key(|o| o.id);
        }
    }
    /// [`update`](Self::update) over an imperfect V2X `link` at time `now`: each receiver gets
    /// each sender's message of `delay` ago unless it is lost, and otherwise uses the last one it
    /// got while that is younger than `max_age_s`, moved on at its reported velocities. A fresh
    /// message (no delay) merges as on a perfect link; a stale one only fills in objects the
    /// receiver's own sensor does not see, never replacing them. A perfect link gives exactly
    /// `update`.
    pub fn update_over(
        &mut self,
        world: &mut World,
        cavs: &[ActorId],
        params: &SensorParams,
        link: &mut V2xLink,
        now: f64,
    ) {
        if !params.v2x || link.params.observations_perfect() {
            self.update(world, cavs, params);
            return;
        }
        self.observe_own(world, cavs, params);
        // What each CAV sends now; what arrives now is what was sent `delay_steps` ago.
        for (m, &sender) in cavs.iter().enumerate() {
            let state = broadcast_state(world, sender);
            let q = link.sent.entry(sender).or_default();
            q.push_back(std::sync::Arc::new(Sent { time: now, state, objects: self.own[m].clone() }));
            while q.len() > link.delay_steps + 1 {
                q.pop_front();
            }
        }
        let loss = link.params.observation_loss;
        for (k, &receiver) in cavs.iter().enumerate() {
            for &sender in cavs {
                if sender == receiver {
                    continue;
                }
                let arriving = link.sent.get(&sender).filter(|q| q.len() > link.delay_steps).and_then(|q| q.front());
                if let Some(msg) = arriving {
                    if !(loss > 0.0 && link.rng.chance(loss)) {
                        link.received.insert((receiver, sender), std::sync::Arc::clone(msg));
                    }
                }
            }
            let out = &mut self.merged[k];
            out.clear();
            out.extend_from_slice(&self.own[k]);
            let me = world.actor(receiver).pos;
            for &sender in cavs {
                if sender == receiver || !world.actor(sender).active {
                    continue;
                }
                let Some(msg) = link.received.get(&(receiver, sender)) else { continue };
                let age = now - msg.time;
                if age > link.params.max_age_s + 1e-9 {
                    continue;
                }
                let fresh = age <= 1e-9;
                let mut merge = |o: ObservedObject| {
                    if fresh {
                        upsert(out, o);
                    } else if !out.iter().any(|x| x.id == o.id) {
                        out.push(o.extrapolated(age));
                    }
                };
                merge(msg.state);
                for o in &msg.objects {
                    if o.id != receiver && o.pos.dist(me) < 2.0 * params.range {
                        merge(*o);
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
