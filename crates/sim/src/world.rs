//! The world: the map, the actors and 20 Hz physics. It owns the truth; the driving stack sees it
//! only through [`observe`](crate::observation). CAVs move by the kinematic bicycle model under
//! their last [`Control`]; background vehicles and cyclists follow lanes with [`Idm`] and yield at
//! junction conflict zones; pedestrians walk crosswalks (waiting for a gap, unless reckless).
//! After each step the overlapping pairs of actors are in [`World::contacts`] (broad phase by
//! bounding circles on x-sorted actors, then the separating-axis test).
//!
//! The step allocates nothing: scratch buffers live in the world and are reused.

use crate::actor::{Actor, ActorId, ActorKind, Behavior, Control, LaneFollower, Walker};
use crate::geometry::{wrap_angle, Vec2};
use crate::idm::Idm;
use crate::map::{Map, WalkPath};
use crate::rng::Rng;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// Simulation constants, with the defaults of the benchmark's set-up (REFERENCE section 2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimParams {
    /// Physics step, seconds: 20 Hz (REFERENCE section 2).
    pub dt: f64,
    /// Simulation frames per control and planning step: 4 (5 Hz, REFERENCE section 2).
    pub control_period: u32,
    /// Acceleration at full throttle, m/s^2.
    pub max_throttle_accel: f64,
    /// Deceleration at full brake, m/s^2.
    pub max_brake_decel: f64,
    /// Steering angle at steer = 1, radians.
    pub max_steer_angle: f64,
    /// Rolling and air resistance: deceleration k * v^2 (plus a constant 0.1 m/s^2 when moving).
    pub drag: f64,
    /// Background vehicles' and cyclists' car-following model.
    pub idm: Idm,
    /// Distance before a conflict zone within which a background vehicle checks whether to yield.
    pub yield_lookahead: f64,
    /// A background vehicle yields to another one expected in the zone less than this many seconds
    /// after its own arrival.
    pub yield_margin_s: f64,
}

impl SimParams {
    /// Checks the vehicle model and the background traffic's parameters (the step sizes are the
    /// runner's to check): each must be a finite number in a physical range, or the world would
    /// divide by zero, never move or go backwards. The error names the field.
    pub fn validate(&self) -> Result<(), String> {
        let within = |name: &str, v, lo, hi, lo_open| crate::check_range(&format!("sim.{name}"), v, lo, hi, lo_open);
        within("max_throttle_accel", self.max_throttle_accel, 0.0, 50.0, true)?;
        within("max_brake_decel", self.max_brake_decel, 0.0, 50.0, true)?;
        within("max_steer_angle", self.max_steer_angle, 0.0, 1.5, true)?;
        within("drag", self.drag, 0.0, 1.0, false)?;
        within("yield_lookahead", self.yield_lookahead, 0.0, 1000.0, false)?;
        within("yield_margin_s", self.yield_margin_s, 0.0, 60.0, false)?;
        let i = &self.idm;
        within("idm.a_max", i.a_max, 0.0, 50.0, true)?;
        within("idm.comfort_accel", i.comfort_accel, 0.0, 50.0, true)?;
        within("idm.comfort_decel", -i.comfort_decel, 0.0, 50.0, true).map_err(|_| {
            format!("sim.idm.comfort_decel = {}: must be in [-50, 0) (a deceleration is negative)", i.comfort_decel)
        })?;
        within("idm.jam_distance", i.jam_distance, 0.0, 100.0, false)?;
        within("idm.time_gap", i.time_gap, 0.0, 10.0, false)?;
        within("idm.delta", i.delta, 0.0, 16.0, true)?;
        within("idm.max_brake", i.max_brake, 0.0, 50.0, true)
    }
}

impl Default for SimParams {
    fn default() -> Self {
        Self {
            dt: 0.05,
            control_period: 4,
            max_throttle_accel: 4.0,
            max_brake_decel: 8.0,
            max_steer_angle: 0.6,
            drag: 0.0012,
            idm: Idm::default(),
            yield_lookahead: 25.0,
            yield_margin_s: 2.0,
        }
    }
}

/// Where the virtual car a yielding vehicle stops behind stands, past the zone entry: with the
/// 10 m centre jam distance and a 4.9 m car, the yielding car's bumper stops ~2.5 m short.
const YIELD_STOP_OFFSET: f64 = 5.0;

/// How far ahead a lane follower looks for a leader, metres.
const LEADER_RANGE: f64 = 50.0;

/// A pair of actors whose footprints overlap after a step (`a < b`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Contact {
    pub a: ActorId,
    pub b: ActorId,
}

/// The world's state.
#[derive(Debug, Clone)]
pub struct World {
    pub map: Arc<Map>,
    pub params: SimParams,
    actors: Vec<Actor>,
    time: f64,
    frame: u64,
    rng: Rng,
    /// Extra walk paths (crosswalks first, then reckless crossings), indexed by [`Walker::path`].
    walk_paths: Vec<WalkPath>,
    contacts: Vec<Contact>,
    // Scratch buffers of the step.
    accel_buf: Vec<f64>,
    order_buf: Vec<u32>,
    /// Velocity vectors at the start of the step.
    vel_buf: Vec<Vec2>,
    /// Per lane follower, where along its lane sequence (`progress`) it must stop to yield,
    /// decided at the control rate (5 Hz, a driver's reaction) and used every step.
    yield_buf: Vec<Option<f64>>,
    /// Walkers with a vehicle right in front of them this step (nobody walks into a car).
    blocked_walkers: Vec<u32>,
}

impl World {
    /// An empty world on `map`, with the episode's random generator.
    pub fn new(map: Arc<Map>, params: SimParams, rng: Rng) -> World {
        let mut walk_paths = map.crosswalks.clone();
        for &(a, b) in &map.reckless_crossings {
            if let Some(path) = crate::geometry::Polyline::new(vec![a, b]) {
                walk_paths.push(WalkPath { path, crossing: true });
            }
        }
        World {
            map,
            params,
            actors: Vec::new(),
            time: 0.0,
            frame: 0,
            rng,
            walk_paths,
            contacts: Vec::new(),
            accel_buf: Vec::new(),
            order_buf: Vec::new(),
            vel_buf: Vec::new(),
            yield_buf: Vec::new(),
            blocked_walkers: Vec::new(),
        }
    }

    /// Simulated time, seconds.
    pub fn time(&self) -> f64 {
        self.time
    }
    /// Frames simulated so far.
    pub fn frame(&self) -> u64 {
        self.frame
    }
    /// The episode's random generator (the only one: every draw of the episode comes from it).
    pub fn rng(&mut self) -> &mut Rng {
        &mut self.rng
    }
    pub fn actors(&self) -> &[Actor] {
        &self.actors
    }
    pub fn actor(&self, id: ActorId) -> &Actor {
        &self.actors[id.0 as usize]
    }
    pub fn actor_mut(&mut self, id: ActorId) -> &mut Actor {
        &mut self.actors[id.0 as usize]
    }
    /// Walk paths for pedestrians: the map's crosswalks, then its reckless crossings.
    pub fn walk_paths(&self) -> &[WalkPath] {
        &self.walk_paths
    }
    /// Overlapping pairs after the last step.
    pub fn contacts(&self) -> &[Contact] {
        &self.contacts
    }

    /// Adds an actor; its id is its index.
    pub fn spawn(
        &mut self,
        kind: ActorKind,
        pos: Vec2,
        heading: f64,
        speed: f64,
        size: (f64, f64),
        behavior: Behavior,
    ) -> ActorId {
        let id = ActorId(self.actors.len() as u32);
        self.actors.push(Actor {
            id,
            kind,
            pos,
            heading,
            dir: Vec2::from_angle(heading),
            speed,
            accel: 0.0,
            length: size.0,
            width: size.1,
            behavior,
            active: true,
        });
        self.accel_buf.push(0.0);
        self.order_buf.push(id.0);
        self.vel_buf.push(Vec2::default());
        self.yield_buf.push(None);
        id
    }

    /// Sets a CAV's control for the following steps.
    pub fn set_control(&mut self, id: ActorId, control: Control) {
        if let Behavior::Controlled(c) = &mut self.actors[id.0 as usize].behavior {
            *c = control.sanitized();
        }
    }

    /// Removes an actor from the world (it no longer moves, collides or is observed).
    pub fn remove(&mut self, id: ActorId) {
        self.actors[id.0 as usize].active = false;
    }

    /// Arc length from follower `f` ahead to follower `g`, when `g` is on one of `f`'s lanes
    /// (the current one or the next two); `None` otherwise.
    fn arc_ahead(map: &Map, f: &LaneFollower, g: &LaneFollower) -> Option<f64> {
        let g_lane = g.lanes[g.index];
        let mut offset = -f.s;
        for k in f.index..(f.index + 3).min(f.lanes.len()) {
            if f.lanes[k] == g_lane {
                return Some(offset + g.s);
            }
            offset += map.lane(f.lanes[k]).length();
        }
        None
    }

    /// Point and unit direction on a lane follower's path `ds` metres ahead of it, if its lanes
    /// reach that far.
    fn path_pose(map: &Map, f: &LaneFollower, ds: f64) -> Option<(Vec2, Vec2)> {
        let mut s = f.s + ds;
        for &lane in &f.lanes[f.index..] {
            let l = map.lane(lane);
            if s <= l.length() {
                let dir = l.center.direction_at(s);
                return Some((l.center.point_at(s) + dir.perp() * f.lateral, dir));
            }
            s -= l.length();
        }
        None
    }

    /// Advances the world by one step of `params.dt`: the lane followers' accelerations and the
    /// walkers' stops from the state before the step, then every actor moves, careful pedestrians
    /// at a kerb wait for a gap, the clock advances and the contacts are found.
    pub fn step(&mut self) {
        let dt = self.params.dt;
        // 1. Decisions, from the state before the step.
        self.plan_lane_followers();
        self.find_blocked_walkers();
        // 2. Integrate.
        self.integrate(dt);
        self.hold_careful_pedestrians();
        self.time += dt;
        self.frame += 1;
        self.detect_contacts();
    }

    /// The accelerations of the lane followers (`accel_buf`), with where each must stop to yield
    /// (`yield_buf`), decided again every control period.
    fn plan_lane_followers(&mut self) {
        for (v, a) in self.vel_buf.iter_mut().zip(&self.actors) {
            *v = a.velocity();
        }
        if self.frame.is_multiple_of(u64::from(self.params.control_period.max(1))) {
            for i in 0..self.actors.len() {
                let y = match &self.actors[i].behavior {
                    Behavior::Lane(f) if self.actors[i].active && !f.reckless => {
                        self.yield_gap(i, f).map(|g| f.progress + g)
                    }
                    _ => None,
                };
                self.yield_buf[i] = y;
            }
        }
        for i in 0..self.actors.len() {
            let acc = match &self.actors[i].behavior {
                Behavior::Lane(f) if self.actors[i].active => self.lane_accel(i, f),
                _ => 0.0,
            };
            self.accel_buf[i] = acc;
        }
    }

    /// Walkers stop rather than walk into a vehicle's side (`blocked_walkers`).
    fn find_blocked_walkers(&mut self) {
        self.blocked_walkers.clear();
        for i in 0..self.actors.len() {
            let a = &self.actors[i];
            if !(a.active && matches!(a.behavior, Behavior::Walk(_))) {
                continue;
            }
            let ahead = a.pos + a.dir;
            let blocked = self
                .actors
                .iter()
                .any(|o| o.active && o.kind.is_vehicle() && o.pos.dist_sq(a.pos) < 16.0 && o.obb().contains(ahead));
            if blocked {
                self.blocked_walkers.push(i as u32);
            }
        }
    }

    /// Moves every active actor by `dt`, each by its behaviour.
    fn integrate(&mut self, dt: f64) {
        for i in 0..self.actors.len() {
            let a = &mut self.actors[i];
            if !a.active {
                continue;
            }
            match a.behavior {
                Behavior::Controlled(_) => move_controlled(a, &self.params, dt),
                Behavior::Lane(_) => move_lane_follower(a, &self.map, self.accel_buf[i], dt),
                Behavior::Walk(_) => {
                    let blocked = self.blocked_walkers.contains(&(i as u32));
                    move_walker(a, &self.walk_paths, blocked, &mut self.rng, dt);
                }
                Behavior::Parked => {}
            }
        }
    }

    /// Careful pedestrians at a kerb wait while a vehicle is near.
    fn hold_careful_pedestrians(&mut self) {
        for i in 0..self.actors.len() {
            let gap_needed = matches!(&self.actors[i].behavior, Behavior::Walk(w) if !w.reckless && self.actors[i].active && self.at_kerb(w));
            if gap_needed && self.vehicle_near(self.actors[i].pos, 25.0) {
                if let Behavior::Walk(w) = &mut self.actors[i].behavior {
                    w.wait = w.wait.max(0.5);
                }
            }
        }
    }

    fn at_kerb(&self, w: &Walker) -> bool {
        let len = self.walk_paths[w.path].path.length();
        (w.forward && w.s < 0.3) || (!w.forward && w.s > len - 0.3)
    }

    fn vehicle_near(&self, p: Vec2, r: f64) -> bool {
        self.actors.iter().any(|o| {
            o.active
                && o.kind.is_vehicle()
                && o.speed > 0.5
                && o.pos.dist_sq(p) < r * r
                && o.velocity().dot(p - o.pos) > 0.0
        })
    }

    /// IDM acceleration of lane follower `i`: towards its desired speed, behind the nearest actor
    /// in its path, and stopping before a conflict zone where it has to yield.
    fn lane_accel(&self, i: usize, f: &LaneFollower) -> f64 {
        let me = &self.actors[i];
        let fwd = me.dir;
        let mut leader: Option<(f64, f64)> = None;
        let mut consider = |gap: f64, v: f64| {
            if leader.is_none_or(|(g, _)| gap < g) {
                leader = Some((gap, v));
            }
        };
        // How far ahead the path is the straight line through the follower along its heading.
        let lane = self.map.lane(f.lanes[f.index]);
        let straight_reach = if lane.straight { lane.length() - f.s } else { 0.0 };
        let half_widths = |o: &Actor| (me.width + o.width) / 2.0 + 0.3;
        for (j, o) in self.actors.iter().enumerate() {
            if j == i || !o.active {
                continue;
            }
            let d = o.pos - me.pos;
            let dsq = d.norm_sq();
            if dsq > LEADER_RANGE * LEADER_RANGE || d.dot(fwd) <= 0.0 {
                continue;
            }
            // Another lane follower on one of this one's lanes ahead: the gap is plain arc
            // length. One elsewhere is only checked by geometry when close (merging, crossing).
            if let Behavior::Lane(g) = &o.behavior {
                if let Some(ahead) = Self::arc_ahead(&self.map, f, g) {
                    if ahead > 0.0 && (g.lateral - f.lateral).abs() < half_widths(o) {
                        consider(ahead, o.speed);
                    }
                    continue;
                }
                if dsq > 10.0 * 10.0 {
                    continue;
                }
            }
            let long = d.dot(fwd);
            if long <= straight_reach {
                if d.cross(fwd).abs() <= half_widths(o) {
                    consider(long, self.vel_buf[j].dot(fwd).max(0.0));
                }
                continue;
            }
            // Where along its own path (lanes ahead, turns included) the other actor is: start
            // from the chord length, refine once along the path's tangent.
            let mut ds = dsq.sqrt();
            let Some((p, dir)) = Self::path_pose(&self.map, f, ds) else { continue };
            ds += (o.pos - p).dot(dir);
            if ds <= 0.0 {
                continue;
            }
            let Some((p, dir)) = Self::path_pose(&self.map, f, ds) else { continue };
            if o.pos.dist(p) > half_widths(o) {
                continue;
            }
            // IDM's gap is centre to centre here, as in highway-env, whose jam distance (10 m)
            // includes a car length.
            let v_along = self.vel_buf[j].dot(dir).max(0.0);
            consider(ds, v_along);
        }
        if let Some(stop) = self.yield_buf[i] {
            consider(stop - f.progress, 0.0);
        }
        self.params.idm.accel(me.speed, f.desired_speed, leader)
    }

    /// Centre distance to a virtual stopped car just inside the first conflict zone ahead where
    /// this follower must yield (so that, with IDM's jam distance, it stops short of the zone).
    fn yield_gap(&self, i: usize, f: &LaneFollower) -> Option<f64> {
        let me = &self.actors[i];
        let mut ahead = -f.s;
        for k in f.index..f.lanes.len() {
            let lane = f.lanes[k];
            let len = self.map.lane(lane).length();
            if ahead > self.params.yield_lookahead {
                break;
            }
            for z in self.map.zones_of(lane) {
                let entry = if z.a == lane { z.a_s.0 } else { z.b_s.0 };
                let dist = ahead + entry;
                // Already in (or at) the zone: go on through; too far: decide later.
                if dist < 0.5 || dist > self.params.yield_lookahead {
                    continue;
                }
                let (o_entry, o_exit) = if z.a == lane { z.b_s } else { z.a_s };
                let zone_center = if z.a == lane { z.b_center } else { z.a_center };
                // From standstill, the time to reach the zone accelerating comfortably.
                let my_eta =
                    if me.speed < 1.0 { (2.0 * dist / self.params.idm.comfort_accel).sqrt() } else { dist / me.speed };
                let zone_radius = 0.5 * (o_exit - o_entry) + 1.0;
                for (j, o) in self.actors.iter().enumerate() {
                    if j == i || !o.active || !(o.kind.is_vehicle() || o.kind == ActorKind::Cyclist) {
                        continue;
                    }
                    let to_zone = zone_center - o.pos;
                    let d = to_zone.norm();
                    if d < zone_radius && o.speed > 0.1 {
                        // Someone is crossing the zone now.
                        return Some(dist + YIELD_STOP_OFFSET);
                    }
                    if d > 60.0 || o.speed < 0.5 {
                        continue;
                    }
                    // Heading for the zone: its velocity points at it.
                    let cos = self.vel_buf[j].dot(to_zone) / (o.speed * d.max(1e-6));
                    if cos < 0.85 {
                        continue;
                    }
                    let eta = (d - zone_radius).max(0.0) / o.speed;
                    let first = eta < my_eta || ((eta - my_eta).abs() < 0.3 && j < i);
                    if first && eta < my_eta + self.params.yield_margin_s {
                        return Some(dist + YIELD_STOP_OFFSET);
                    }
                }
            }
            ahead += len;
        }
        None
    }

    fn detect_contacts(&mut self) {
        self.contacts.clear();
        // Sort active actors by x once (insertion sort: nearly sorted from the last step).
        let actors = &self.actors;
        let order = &mut self.order_buf;
        for k in 1..order.len() {
            let mut m = k;
            while m > 0 && actors[order[m - 1] as usize].pos.x > actors[order[m] as usize].pos.x {
                order.swap(m - 1, m);
                m -= 1;
            }
        }
        let half_diagonal = |a: &Actor| 0.5 * (a.length * a.length + a.width * a.width).sqrt();
        // The largest half-diagonal of an active actor: a vehicle's 2.69 m, or a scenario's
        // obstacle, which may be up to 50 m long.
        let r_max = actors.iter().filter(|a| a.active).map(half_diagonal).fold(0.0, f64::max);
        for k in 0..order.len() {
            let a = &actors[order[k] as usize];
            if !a.active {
                continue;
            }
            let ra = half_diagonal(a);
            let oa = a.obb();
            for &jb in &order[k + 1..] {
                let b = &actors[jb as usize];
                if b.pos.x - a.pos.x > ra + r_max {
                    break;
                }
                if !b.active || (a.kind == ActorKind::Static && b.kind == ActorKind::Static) {
                    continue;
                }
                if oa.intersects(&b.obb()) {
                    let (x, y) = if a.id < b.id { (a.id, b.id) } else { (b.id, a.id) };
                    self.contacts.push(Contact { a: x, b: y });
                }
            }
        }
        self.contacts.sort_unstable_by_key(|c| (c.a, c.b));
    }
}

/// A CAV under its control: the kinematic bicycle model (throttle, brake, rolling resistance and
/// drag; the steering angle at the rear axle's half wheelbase).
fn move_controlled(a: &mut Actor, p: &SimParams, dt: f64) {
    let Behavior::Controlled(c) = a.behavior else { return };
    let v = a.speed;
    let resist = if v > 0.0 { 0.1 + p.drag * v * v } else { 0.0 };
    let acc = c.throttle * p.max_throttle_accel - c.brake * p.max_brake_decel - resist;
    let v_new = (v + acc * dt).clamp(0.0, 30.0);
    a.accel = (v_new - v) / dt;
    let delta = c.steer * p.max_steer_angle;
    let beta = (0.5 * delta.tan()).atan();
    let vm = 0.5 * (v + v_new);
    a.pos = a.pos + Vec2::from_angle(a.heading + beta) * (vm * dt);
    a.set_heading(wrap_angle(a.heading + vm / (0.5 * crate::actor::VEHICLE_WHEELBASE) * beta.sin() * dt));
    a.speed = v_new;
}

/// A lane follower at acceleration `acc`: along its lanes, onto the next at a lane's end, off
/// the map (inactive) at the end of the last one.
fn move_lane_follower(a: &mut Actor, map: &Map, acc: f64, dt: f64) {
    let Behavior::Lane(f) = &mut a.behavior else { return };
    let v = a.speed;
    let v_new = (v + acc * dt).max(0.0);
    a.accel = (v_new - v) / dt;
    a.speed = v_new;
    f.s += 0.5 * (v + v_new) * dt;
    f.progress += 0.5 * (v + v_new) * dt;
    // Move on to the next lanes; leave the map at the end of the last one.
    loop {
        let len = map.lane(f.lanes[f.index]).length();
        if f.s <= len {
            break;
        }
        if f.index + 1 < f.lanes.len() {
            f.s -= len;
            f.index += 1;
        } else {
            a.active = false;
            break;
        }
    }
    if a.active {
        let c = &map.lane(f.lanes[f.index]).center;
        let (pos, h) = c.pose_at(f.s, f.lateral);
        a.pos = pos;
        a.heading = h;
        a.dir = c.direction_at(f.s);
    }
}

/// A walker on its path: waiting, stopped in front of a vehicle (`blocked`), or walking, turning
/// round at the far kerb after a random pause.
fn move_walker(a: &mut Actor, paths: &[WalkPath], blocked: bool, rng: &mut Rng, dt: f64) {
    let Behavior::Walk(w) = &mut a.behavior else { return };
    let path = &paths[w.path].path;
    if w.wait > 0.0 {
        w.wait -= dt;
        a.speed = 0.0;
        return;
    }
    a.speed = w.speed;
    let ds = w.speed * dt;
    if blocked {
        a.speed = 0.0;
        return;
    }
    w.s = if w.forward { w.s + ds } else { w.s - ds };
    if w.s >= path.length() || w.s <= 0.0 {
        // Turn round at the kerb and wait a moment before crossing back.
        w.s = w.s.clamp(0.0, path.length());
        w.forward = !w.forward;
        w.wait = 1.0 + 4.0 * rng.uniform();
    }
    let (h, d) = (path.heading_at(w.s), path.direction_at(w.s));
    a.pos = path.point_at(w.s);
    if w.forward {
        a.heading = h;
        a.dir = d;
    } else {
        a.heading = wrap_angle(h + std::f64::consts::PI);
        a.dir = -d;
    }
}
