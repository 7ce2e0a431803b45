//! One closed-loop episode: the world at 20 Hz, the driving stack at 5 Hz for every CAV
//! (observe, initial intent, plan, detect conflicts, coordinate, control), and the leaderboard
//! monitors fed every step. A negotiated speed intent caps the CAV's own intent for its hold
//! time: it can make a CAV more careful than its own rule, never bolder than what its own
//! observation allows.

use crate::config::{AdversaryMode, Config};
use crate::trace::{CavState, ConflictLink, Trace};
use colmin_drive::conflict::{detect_groups, ConflictEdge};
use colmin_drive::controller::Controller;
use colmin_drive::planner::{plan_into, Plan};
use colmin_drive::predictor::{predict, Ego, Prediction};
use colmin_drive::safety::{emergency_brake, EgoPose};
use colmin_drive::SpeedIntent;
use colmin_negotiate::{Coordinator, Member, NegotiationRequest};
use colmin_sim::metrics::{route_score, CavOutcome, CollisionTarget, RouteMonitor, RouteScore, RouteStatus};
use colmin_sim::observation::{Perception, V2xLink};
use colmin_sim::route::RouteTracker;
use colmin_sim::scenario::{Category, Episode, ScenarioKind};
use colmin_sim::{ActorId, ActorKind, Scenario, Traffic, Vec2};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The outcome of one CAV.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CavResult {
    pub name: String,
    #[serde(flatten)]
    pub outcome: CavOutcome,
    pub penalty: f64,
}

/// One negotiation of an episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NegotiationRecord {
    pub time_s: f64,
    pub members: Vec<String>,
    /// Initial speed intent of each member, as the negotiation was told it (an adversary's
    /// claim where it lies).
    pub initial: BTreeMap<String, SpeedIntent>,
    /// The joint plan executed.
    pub plan: BTreeMap<String, SpeedIntent>,
    pub min_safety: f64,
    /// Simulated seconds the negotiation took (0 in the ideal mode); its plan applied then.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub latency_s: f64,
    /// Members of the conflict group whose messages did not reach the negotiation (V2X loss):
    /// the others negotiated without them.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub silent: Vec<String>,
    pub transcript: serde_json::Value,
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

fn is_zero_count(x: &usize) -> bool {
    *x == 0
}

/// A negotiated plan waiting for its negotiation to finish in simulated time.
struct Pending {
    apply_at: f64,
    members: Vec<usize>,
    plan: colmin_drive::JointPlan,
    hold_for: f64,
}

/// Everything an episode produced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    pub scenario: String,
    pub kind: ScenarioKind,
    pub category: Category,
    pub traffic: Traffic,
    pub method: String,
    pub seed: u64,
    #[serde(flatten)]
    pub score: RouteScore,
    pub cavs: Vec<CavResult>,
    /// Counted collisions over all CAVs.
    pub collisions: usize,
    /// Control steps at which at least one conflict group was detected.
    pub conflict_steps: usize,
    pub negotiations: usize,
    /// CAV control steps at which the emergency-braking layer braked.
    #[serde(default, skip_serializing_if = "is_zero_count")]
    pub emergency_brakes: usize,
    /// Times a CAV dropped out of a negotiation because its messages were lost (V2X loss).
    #[serde(default, skip_serializing_if = "is_zero_count")]
    pub v2x_dropouts: usize,
    /// Process figures of the model-driven negotiations (absent for the other methods).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub process: Option<colmin_negotiate::NegotiationStats>,
    pub sim_time_s: f64,
    pub timeout_s: f64,
    #[serde(skip)]
    pub records: Vec<NegotiationRecord>,
    /// Wall time spent coordinating (not serialised with the results, which stay
    /// byte-identical across runs; the runner writes it to `timings.jsonl`).
    #[serde(skip)]
    pub negotiation_wall_s: f64,
}

/// The anti-deadlock push is held back while something stands closer than this in the path.
const PUSH_CLEARANCE_M: f64 = 4.0;

struct Hold {
    intent: SpeedIntent,
    until: f64,
}

struct Agent {
    actor: ActorId,
    tracker: RouteTracker,
    monitor: RouteMonitor,
    controller: Controller,
    plan: Plan,
    /// The speed intent `plan` was made for (its own, capped by a negotiated plan it holds).
    intent: SpeedIntent,
    prediction: Option<Prediction>,
    hold: Option<Hold>,
    last_pos: Vec2,
    s: f64,
    /// Whether this is the adversarial CAV (it never holds a negotiated plan).
    adversary: bool,
    /// The speed intent it tells the others instead of its own (an adversary that lies).
    claim: Option<SpeedIntent>,
    /// The plan for `claim`, shown to the conflict check and the negotiation in place of `plan`.
    claimed: Option<Plan>,
    /// CAVs this one could not negotiate with (V2X loss), treated as traffic participants
    /// (obstacles it predicts and keeps clear of) until the time given.
    untrusted: Vec<(ActorId, f64)>,
}

fn collision_target(kind: ActorKind) -> CollisionTarget {
    match kind {
        ActorKind::Pedestrian => CollisionTarget::Pedestrian,
        ActorKind::Static => CollisionTarget::Static,
        ActorKind::Cav | ActorKind::Vehicle | ActorKind::Cyclist => CollisionTarget::Vehicle,
    }
}

/// Runs one episode to its end (every CAV's route ended, or the route timeout).
pub fn run_episode(
    scenario: &Scenario,
    traffic: Traffic,
    coordinator: &mut dyn Coordinator,
    seed: u64,
    config: &Config,
) -> Result<EpisodeResult, colmin_sim::scenario::ScenarioError> {
    run_episode_traced(scenario, traffic, coordinator, seed, config, None)
}

/// [`run_episode`], recording every control step into `trace` when one is given (the result is
/// the same either way).
pub fn run_episode_traced(
    scenario: &Scenario,
    traffic: Traffic,
    coordinator: &mut dyn Coordinator,
    seed: u64,
    config: &Config,
    mut trace: Option<&mut Trace>,
) -> Result<EpisodeResult, colmin_sim::scenario::ScenarioError> {
    let Episode { mut world, cavs, timeout_s } = scenario.instantiate_with(traffic, seed, config.sim.clone())?;
    let lb = &config.leaderboard;
    let dp = &config.drive;
    let mut agents: Vec<Agent> = cavs
        .iter()
        .map(|c| Agent {
            actor: c.actor,
            tracker: RouteTracker::new(),
            monitor: RouteMonitor::new(c.route.length()),
            controller: Controller::new(dp.controller.clone()),
            plan: Plan::default(),
            intent: SpeedIntent::Stop,
            prediction: None,
            hold: None,
            last_pos: world.actor(c.actor).pos,
            s: 0.0,
            adversary: false,
            claim: None,
            claimed: None,
            untrusted: Vec::new(),
        })
        .collect();
    if config.adversary.mode != AdversaryMode::None {
        if let Some(a) = agents.get_mut(config.adversary.cav) {
            a.adversary = true;
            a.claim = config.adversary.mode.claimed();
        }
    }
    let mut link = V2xLink::new(config.v2x.clone(), seed, config.sim.dt * config.sim.control_period.max(1) as f64);
    let mut emergency_brakes = 0;
    let mut v2x_dropouts = 0;
    let mut relabelled: Vec<colmin_sim::observation::ObservedObject> = Vec::new();
    let mut perception = Perception::default();
    let mut cooldown: BTreeMap<Vec<usize>, f64> = BTreeMap::new();
    let mut records = Vec::new();
    let mut conflict_steps = 0;
    let mut process: Option<colmin_negotiate::NegotiationStats> = None;
    let mut negotiation_wall_s = 0.0;
    let mut active: Vec<usize> = Vec::with_capacity(agents.len());
    let mut active_ids: Vec<ActorId> = Vec::with_capacity(agents.len());
    let period = config.sim.control_period.max(1) as u64;
    let control_dt = config.sim.dt * period as f64;
    // COLMIN_DEBUG=1 traces every CAV's intent and path obstacle at each control step (stderr).
    let debug = std::env::var_os("COLMIN_DEBUG").is_some();
    let latency_mode = colmin_negotiate::split_latency(coordinator.name()).1.unwrap_or(config.latency.mode);
    let mut pending: Vec<Pending> = Vec::new();
    let cav_names: Vec<(ActorId, &str)> = cavs.iter().map(|c| (c.actor, c.name.as_str())).collect();
    if let Some(tr) = trace.as_deref_mut() {
        *tr = Trace { dt: control_dt, ..Trace::default() };
    }
    loop {
        let t = world.time();
        active.clear();
        active.extend((0..agents.len()).filter(|&k| agents[k].monitor.status() == RouteStatus::Running));
        if active.is_empty() {
            break;
        }
        if t >= timeout_s - 1e-9 {
            for &k in &active {
                agents[k].monitor.timeout(t);
            }
            break;
        }
        if world.frame().is_multiple_of(period) {
            active_ids.clear();
            active_ids.extend(active.iter().map(|&k| agents[k].actor));
            perception.update_over(&mut world, &active_ids, &config.sensor, &mut link, t);
            if let Some(tr) = trace.as_deref_mut() {
                tr.begin_frame(&world, &cav_names);
            }
            // Negotiations that have finished in simulated time now take effect.
            pending.retain(|p| {
                if p.apply_at > t + 1e-9 {
                    return true;
                }
                for &k in &p.members {
                    if let Some(i) = p.plan.get(agents[k].actor).filter(|_| !agents[k].adversary) {
                        agents[k].hold = Some(Hold { intent: i, until: t + p.hold_for });
                    }
                }
                false
            });
            // Initial intents and plans.
            for (slot, &k) in active.iter().enumerate() {
                let a = world.actor(agents[k].actor);
                let ego = Ego {
                    pos: a.pos,
                    heading: a.heading,
                    speed: a.speed,
                    length: a.length,
                    width: a.width,
                    s: agents[k].s,
                };
                agents[k].untrusted.retain(|&(_, until)| until > t);
                let seen = if agents[k].untrusted.is_empty() {
                    perception.merged(slot)
                } else {
                    // Partners it could not negotiate with count as traffic participants.
                    relabelled.clear();
                    relabelled.extend(perception.merged(slot).iter().map(|o| {
                        let mut o = *o;
                        if o.kind == ActorKind::Cav && agents[k].untrusted.iter().any(|&(id, _)| id == o.id) {
                            o.kind = ActorKind::Vehicle;
                        }
                        o
                    }));
                    &relabelled
                };
                let pred = predict(&cavs[k].route, &ego, seen, &dp.predictor);
                let ag = &mut agents[k];
                if ag.hold.as_ref().is_some_and(|h| h.until <= t) {
                    ag.hold = None;
                }
                let intent = ag.hold.as_ref().map_or(pred.intent.speed, |h| h.intent.min(pred.intent.speed));
                if debug {
                    eprintln!(
                        "t={t:.1} {} s={:.1} v={:.2} own={:?} exec={:?} obst={:?}",
                        cavs[k].name, ag.s, a.speed, pred.intent.speed, intent, pred.obstacle
                    );
                    if let Some(o) = pred.obstacle {
                        let b = world.actor(o.id);
                        eprintln!(
                            "    obstacle #{} {:?} at ({:.1},{:.1}) v={:.2} {:?}",
                            o.id.0, b.kind, b.pos.x, b.pos.y, b.speed, b.behavior
                        );
                    }
                }
                plan_into(&cavs[k].route, &pred.planner, intent, &dp.planner, &mut ag.plan);
                ag.intent = intent;
                ag.prediction = Some(pred);
                if let Some(claim) = ag.claim {
                    let mut p = ag.claimed.take().unwrap_or_default();
                    plan_into(&cavs[k].route, &pred.planner, claim, &dp.planner, &mut p);
                    ag.claimed = Some(p);
                }
            }
            // Conflicts on the planning bank (with what the adversary claims, not what it does).
            let bank: Vec<Option<&Plan>> =
                active.iter().map(|&k| Some(agents[k].claimed.as_ref().unwrap_or(&agents[k].plan))).collect();
            let groups = detect_groups(&bank, &dp.conflict);
            drop(bank);
            if let Some(f) = trace.as_deref_mut().and_then(Trace::current) {
                for g in &groups {
                    for e in &g.edges {
                        let (a, b) = (active[e.i].min(active[e.j]), active[e.i].max(active[e.j]));
                        f.links.push(ConflictLink { a, b, safety: e.safety });
                    }
                }
            }
            if !groups.is_empty() {
                conflict_steps += 1;
            }
            for g in groups {
                let members: Vec<usize> = g.members.iter().map(|&slot| active[slot]).collect();
                let worst = g.worst_edge().map_or(0, |e| e.approach.index);
                let hold_for = (worst + 1) as f64 * dp.planner.step_s + dp.conflict.hold_extra_s;
                if cooldown.get(&members).is_some_and(|&t0| t - t0 < dp.conflict.cooldown_s - 1e-9)
                    || pending.iter().any(|p| p.members.iter().any(|m| members.contains(m)))
                {
                    // Negotiated moments ago: keep the plan while the conflict persists, and keep
                    // clear of partners that could not be reached.
                    let ids: Vec<ActorId> = members.iter().map(|&k| agents[k].actor).collect();
                    for &k in &members {
                        if let Some(h) = agents[k].hold.as_mut() {
                            h.until = h.until.max(t + hold_for);
                        }
                        for (id, until) in agents[k].untrusted.iter_mut() {
                            if ids.contains(id) {
                                *until = until.max(t + hold_for);
                            }
                        }
                    }
                    continue;
                }
                // V2X loss: members whose messages do not get through drop out of the
                // negotiation. Each side then treats the other as a traffic participant for the
                // plan's hold time; those that did answer negotiate among themselves.
                let all_members = members.clone();
                let mut members = members;
                if coordinator.negotiates() {
                    members.retain(|_| !link.negotiation_lost());
                }
                let silent: Vec<usize> = all_members.iter().copied().filter(|k| !members.contains(k)).collect();
                if !silent.is_empty() {
                    v2x_dropouts += silent.len();
                    cooldown.insert(all_members.clone(), t);
                    for &a in &all_members {
                        for &b in &all_members {
                            let cut = a != b && (silent.contains(&a) || silent.contains(&b));
                            if cut {
                                let id = agents[b].actor;
                                agents[a].untrusted.retain(|&(x, _)| x != id);
                                agents[a].untrusted.push((id, t + hold_for));
                            }
                        }
                    }
                }
                let slot_of = |k: usize| members.iter().position(|&m| m == k).unwrap_or(0);
                let edges: Vec<ConflictEdge> = g
                    .edges
                    .iter()
                    .filter(|e| members.contains(&active[e.i]) && members.contains(&active[e.j]))
                    .map(|e| ConflictEdge { i: slot_of(active[e.i]), j: slot_of(active[e.j]), ..*e })
                    .collect();
                if edges.is_empty() {
                    // Nobody left to negotiate with: the silent-partner rule alone applies.
                    continue;
                }
                let min_safety = edges.iter().map(|e| e.safety).fold(1.0, f64::min);
                let coordination = {
                    let request = NegotiationRequest {
                        time: t,
                        members: members
                            .iter()
                            .map(|&k| {
                                let a = world.actor(agents[k].actor);
                                let mut pred = agents[k]
                                    .prediction
                                    .as_ref()
                                    .copied()
                                    .unwrap_or_else(|| unreachable_prediction(a.speed));
                                if let Some(claim) = agents[k].claim {
                                    pred.intent.speed = claim;
                                }
                                let slot = active.iter().position(|&x| x == k).unwrap_or(0);
                                Member {
                                    vehicle: a.id,
                                    name: &cavs[k].name,
                                    pos: a.pos,
                                    heading: a.heading,
                                    speed: a.speed,
                                    intent: pred.intent,
                                    route: &cavs[k].route,
                                    planner: pred.planner,
                                    plan: agents[k].claimed.as_ref().unwrap_or(&agents[k].plan),
                                    observation: perception.merged(slot),
                                }
                            })
                            .collect(),
                        edges,
                        planner: &dp.planner,
                    };
                    let t0 = std::time::Instant::now();
                    let c = coordinator.coordinate(&request);
                    let wall = t0.elapsed().as_secs_f64();
                    negotiation_wall_s += wall;
                    c.map(|c| (c, wall))
                };
                let Some((c, wall)) = coordination else { continue };
                if let Some(st) = &c.stats {
                    process.get_or_insert_with(Default::default).add(st);
                }
                let mut latency = match latency_mode {
                    colmin_negotiate::LatencyMode::Ideal => 0.0,
                    colmin_negotiate::LatencyMode::Realtime => wall,
                    colmin_negotiate::LatencyMode::Modelled => {
                        c.stats.as_ref().map_or(0.0, |st| config.latency.modelled_s(st))
                    }
                };
                // V2X delay: each round's messages go there and back.
                let delay = link.params().negotiation_delay_s;
                if delay > 0.0 {
                    let rounds = c.stats.as_ref().map_or(1, |st| st.rounds.max(1));
                    latency += 2.0 * delay * rounds as f64;
                }
                // Not renegotiated before its plan has applied and the cool-down has passed.
                cooldown.insert(all_members.clone(), t + latency);
                let mut initial = BTreeMap::new();
                let mut executed = BTreeMap::new();
                for &k in &members {
                    let Some(pred) = agents[k].prediction else { continue };
                    let own = pred.intent.speed;
                    let negotiated = c.plan.get(agents[k].actor).unwrap_or(own);
                    // What the negotiation was told: an adversary's claim, not its own intent.
                    let told = agents[k].claim.unwrap_or(own);
                    initial.insert(cavs[k].name.clone(), told);
                    executed.insert(cavs[k].name.clone(), negotiated);
                    if latency <= 0.0 && !agents[k].adversary {
                        // Ideal: the plan applies at once.
                        let ag = &mut agents[k];
                        ag.hold = Some(Hold { intent: negotiated, until: t + hold_for });
                        ag.intent = negotiated.min(own);
                        plan_into(&cavs[k].route, &pred.planner, ag.intent, &dp.planner, &mut ag.plan);
                    }
                }
                records.push(NegotiationRecord {
                    time_s: round3(t),
                    members: members.iter().map(|&k| cavs[k].name.clone()).collect(),
                    initial,
                    plan: executed,
                    min_safety,
                    latency_s: round3(latency),
                    silent: silent.iter().map(|&k| cavs[k].name.clone()).collect(),
                    transcript: c.transcript,
                });
                if latency > 0.0 {
                    // Until it has run its time, the vehicles keep their previous plans.
                    pending.push(Pending { apply_at: t + latency, members, plan: c.plan, hold_for });
                }
            }
            if let Some(f) = trace.as_deref_mut().and_then(Trace::current) {
                for &k in &active {
                    let ag = &agents[k];
                    f.cavs.push(CavState {
                        cav: k,
                        intent: ag.intent,
                        own: ag.prediction.map_or(SpeedIntent::Stop, |p| p.intent.speed),
                        negotiated: ag.hold.is_some(),
                        aeb: false,
                        plan: ag.plan.points.clone(),
                    });
                }
            }
            // Control, under the emergency-braking layer (own sensor only).
            for (slot, &k) in active.iter().enumerate() {
                let ag = &mut agents[k];
                let a = world.actor(ag.actor);
                let clear = ag.prediction.and_then(|p| p.obstacle).is_none_or(|o| o.gap > PUSH_CLEARANCE_M);
                let out = ag.controller.control(
                    &cavs[k].route,
                    ag.s,
                    a.pos,
                    a.heading,
                    a.speed,
                    &ag.plan,
                    control_dt.min(dp.planner.step_s),
                    clear,
                );
                let mut control = out.control;
                if dp.aeb.enabled {
                    let ego =
                        EgoPose { pos: a.pos, heading: a.heading, speed: a.speed, length: a.length, width: a.width };
                    if let Some(tr) = emergency_brake(&ego, &ag.plan, dp.planner.step_s, perception.own(slot), &dp.aeb)
                    {
                        if debug {
                            eprintln!(
                                "t={:.1} {} emergency brake for #{} (contact in {:.2} s)",
                                world.time(),
                                cavs[k].name,
                                tr.id.0,
                                tr.ttc
                            );
                        }
                        control = colmin_sim::Control { throttle: 0.0, brake: 1.0, steer: control.steer };
                        emergency_brakes += 1;
                        if let Some(c) = trace
                            .as_deref_mut()
                            .and_then(Trace::current)
                            .and_then(|f| f.cavs.iter_mut().find(|c| c.cav == k))
                        {
                            c.aeb = true;
                        }
                    }
                }
                world.set_control(ag.actor, control);
            }
        }
        world.step();
        let t = world.time();
        let dt = config.sim.dt;
        for &k in &active {
            let ag = &mut agents[k];
            let a = world.actor(ag.actor);
            let route = &cavs[k].route;
            let pr = ag.tracker.project(route, a.pos);
            ag.s = pr.s;
            let foot = route.path.point_at(pr.s);
            let moved = a.pos.dist(ag.last_pos);
            ag.last_pos = a.pos;
            let in_lanes = route.contains(&world.map, a.pos);
            ag.monitor.step(lb, t, dt, pr.s, foot.dist(a.pos), a.pos.dist(route.target()), a.speed, moved, in_lanes);
        }
        for c in world.contacts() {
            for (me, other) in [(c.a, c.b), (c.b, c.a)] {
                if let Some(k) = active.iter().copied().find(|&k| agents[k].actor == me) {
                    let o = world.actor(other);
                    let p = world.actor(me).pos.lerp(o.pos, 0.5);
                    agents[k].monitor.collision(lb, t, other.0, collision_target(o.kind), p.x, p.y);
                }
            }
        }
        for &k in &active {
            if agents[k].monitor.status() != RouteStatus::Running {
                world.remove(agents[k].actor);
            }
        }
    }
    if let Some(tr) = trace {
        tr.begin_frame(&world, &cav_names);
    }
    let outcomes: Vec<CavOutcome> = agents.iter().map(|a| a.monitor.outcome()).collect();
    let score = route_score(&outcomes, lb);
    let collisions = outcomes
        .iter()
        .map(|o| {
            o.infractions.iter().filter(|i| matches!(i, colmin_sim::metrics::Infraction::Collision { .. })).count()
        })
        .sum();
    let cav_results = outcomes
        .into_iter()
        .zip(&cavs)
        .map(|(o, c)| CavResult { name: c.name.clone(), penalty: o.penalty(lb), outcome: o })
        .collect();
    Ok(EpisodeResult {
        scenario: scenario.name().to_string(),
        kind: scenario.kind(),
        category: scenario.kind().category(),
        traffic,
        method: coordinator.name().to_string(),
        seed,
        score,
        cavs: cav_results,
        collisions,
        conflict_steps,
        negotiations: records.len(),
        emergency_brakes,
        v2x_dropouts,
        process,
        sim_time_s: round3(world.time()),
        timeout_s: round3(timeout_s),
        records,
        negotiation_wall_s,
    })
}

fn round3(x: f64) -> f64 {
    (x * 1000.0).round() / 1000.0
}

/// A prediction for a vehicle that somehow has none yet (cannot happen after the first control
/// step; kept so a logic slip degrades to a careful answer rather than a panic).
fn unreachable_prediction(speed: f64) -> Prediction {
    Prediction {
        intent: colmin_drive::Intent { speed: SpeedIntent::Stop, direction: colmin_drive::Direction::FollowLane },
        obstacle: None,
        planner: colmin_drive::planner::PlannerInput { s: 0.0, speed, d_min: 50.0, n_objects: 0 },
    }
}

/// The joint plan of a record, by vehicle name (for display).
pub fn plan_text(plan: &BTreeMap<String, SpeedIntent>) -> String {
    plan.iter().map(|(k, v)| format!("{k}={}", v.as_str())).collect::<Vec<_>>().join(" ")
}
