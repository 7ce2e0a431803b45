//! Stages "detect" and "coordinate": conflict groups on the planning bank, and for each group
//! that was not negotiated moments ago, a negotiation among the members whose messages get
//! through. Its plan applies at once (ideal latency) or when the negotiation has run its time in
//! simulated time (`Negotiations::apply_arrived`); until then the vehicles keep their own
//! plans.

use super::agent::{Agent, Hold};
use super::realised::{PlanScores, Realised};
use super::{round3, NegotiationRecord};
use crate::config::Config;
use colmin_drive::conflict::{detect_groups, ConflictEdge, ConflictGroup, ConflictParams};
use colmin_drive::planner::plan_into;
use colmin_drive::predictor::Prediction;
use colmin_drive::{JointPlan, SpeedIntent};
use colmin_negotiate::{Coordination, Coordinator, LatencyMode, Member, NegotiationRequest, NegotiationStats};
use colmin_sim::observation::{Perception, V2xLink};
use colmin_sim::scenario::CavSlot;
use colmin_sim::{ActorId, World};
use std::collections::BTreeMap;

/// Conflict groups among the `active` CAVs, on the plans they show (an adversary's claim, not
/// what it does). Members and edges index `active`.
pub(super) fn detect(agents: &[Agent], active: &[usize], params: &ConflictParams) -> Vec<ConflictGroup> {
    let bank: Vec<Option<&colmin_drive::planner::Plan>> =
        active.iter().map(|&k| Some(agents[k].shown_plan())).collect();
    detect_groups(&bank, params)
}

/// A negotiated plan waiting for its negotiation to finish in simulated time.
struct Pending {
    apply_at: f64,
    members: Vec<usize>,
    plan: JointPlan,
    hold_for: f64,
}

/// What the episode's negotiations have done and what is still under way.
pub(super) struct Negotiations {
    latency_mode: LatencyMode,
    /// When each group (by member indices) was last negotiated, or when its plan applies.
    cooldown: BTreeMap<Vec<usize>, f64>,
    pending: Vec<Pending>,
    pub records: Vec<NegotiationRecord>,
    pub process: Option<NegotiationStats>,
    pub wall_s: f64,
    pub v2x_dropouts: usize,
    /// The judge's watch on what each negotiated plan led to.
    pub realised: Realised,
}

/// What a group's negotiation is run with, apart from the negotiations' own state.
pub(super) struct Scene<'a> {
    pub world: &'a World,
    pub cavs: &'a [CavSlot],
    pub active: &'a [usize],
    pub perception: &'a Perception,
    pub config: &'a Config,
    pub t: f64,
}

impl Negotiations {
    pub fn new(latency_mode: LatencyMode, config: &Config) -> Self {
        let planner = &config.drive.planner;
        Negotiations {
            realised: Realised::new(planner.waypoints, planner.step_s, config.negotiation.efficiency_speed),
            latency_mode,
            cooldown: BTreeMap::new(),
            pending: Vec::new(),
            records: Vec::new(),
            process: None,
            wall_s: 0.0,
            v2x_dropouts: 0,
        }
    }

    /// Stage "apply": negotiations that have finished in simulated time by `t` take effect.
    pub fn apply_arrived(&mut self, agents: &mut [Agent], t: f64, params: &ConflictParams) {
        self.pending.retain(|p| {
            if p.apply_at > t + 1e-9 {
                return true;
            }
            for &k in &p.members {
                if let Some(i) = p.plan.get(agents[k].actor).filter(|_| !agents[k].adversary) {
                    agents[k].hold = Some(Hold::new(i, t + p.hold_for, params.hold_max_extension_s));
                }
            }
            false
        });
    }

    /// Stage "coordinate" for one conflict group (members index `scene.active`).
    pub fn coordinate_group(
        &mut self,
        g: &ConflictGroup,
        scene: &Scene,
        agents: &mut [Agent],
        coordinator: &mut dyn Coordinator,
        link: &mut V2xLink,
    ) {
        let (t, dp) = (scene.t, &scene.config.drive);
        let members: Vec<usize> = g.members.iter().map(|&slot| scene.active[slot]).collect();
        let worst = g.worst_edge().map_or(0, |e| e.approach.index);
        let hold_for = (worst + 1) as f64 * dp.planner.step_s + dp.conflict.hold_extra_s;
        if self.recently_negotiated(&members, t, &dp.conflict) {
            keep_holding(agents, &members, t + hold_for);
            return;
        }
        let all_members = members;
        let (members, silent) = self.drop_silent(&all_members, coordinator.negotiates(), link, agents, t, hold_for);
        let edges = edges_among(g, scene.active, &members);
        if edges.is_empty() {
            // Nobody left to negotiate with: the silent-partner rule alone applies.
            return;
        }
        let min_safety = edges.iter().map(|e| e.safety).fold(1.0, f64::min);
        let request = request(scene, agents, &members, edges);
        let t0 = std::time::Instant::now();
        let c = coordinator.coordinate(&request);
        let wall = t0.elapsed().as_secs_f64();
        self.wall_s += wall;
        let Some(c) = c else { return };
        if let Some(st) = &c.stats {
            self.process.get_or_insert_with(Default::default).add(st);
        }
        let latency = self.latency_s(&c, wall, scene.config, link);
        // Not renegotiated before its plan has applied and the cool-down has passed.
        self.cooldown.insert(all_members, t + latency);
        let predicted = predicted_scores(&request, &executed_names(agents, scene, &members, &c.plan), scene.config);
        let (initial, executed) = apply_or_wait(agents, scene, &members, &c.plan, latency, hold_for);
        let ids: Vec<ActorId> = members.iter().map(|&k| agents[k].actor).collect();
        self.realised.watch(scene.world, self.records.len(), &ids);
        self.records.push(NegotiationRecord {
            time_s: round3(t),
            members: members.iter().map(|&k| scene.cavs[k].name.clone()).collect(),
            initial,
            plan: executed,
            min_safety,
            latency_s: round3(latency),
            silent: silent.iter().map(|&k| scene.cavs[k].name.clone()).collect(),
            predicted: Some(predicted),
            realised: None,
            transcript: c.transcript,
        });
        if latency > 0.0 {
            // Until it has run its time, the vehicles keep their previous plans.
            self.pending.push(Pending { apply_at: t + latency, members, plan: c.plan, hold_for });
        }
    }

    /// Whether the group was negotiated moments ago, or has a negotiation under way.
    fn recently_negotiated(&self, members: &[usize], t: f64, params: &ConflictParams) -> bool {
        self.cooldown.get(members).is_some_and(|&t0| t - t0 < params.cooldown_s - 1e-9)
            || self.pending.iter().any(|p| p.members.iter().any(|m| members.contains(m)))
    }

    /// V2X loss: members whose messages do not get through drop out of the negotiation. Each
    /// side then treats the other as a traffic participant for the plan's hold time; those that
    /// did answer negotiate among themselves. Returns (who negotiates, who is silent).
    fn drop_silent(
        &mut self,
        all_members: &[usize],
        negotiates: bool,
        link: &mut V2xLink,
        agents: &mut [Agent],
        t: f64,
        hold_for: f64,
    ) -> (Vec<usize>, Vec<usize>) {
        let mut members = all_members.to_vec();
        if negotiates {
            members.retain(|_| !link.negotiation_lost());
        }
        let silent: Vec<usize> = all_members.iter().copied().filter(|k| !members.contains(k)).collect();
        if !silent.is_empty() {
            self.v2x_dropouts += silent.len();
            self.cooldown.insert(all_members.to_vec(), t);
            for &a in all_members {
                for &b in all_members {
                    if a != b && (silent.contains(&a) || silent.contains(&b)) {
                        let id = agents[b].actor;
                        agents[a].untrusted.retain(|&(x, _)| x != id);
                        agents[a].untrusted.push((id, t + hold_for));
                    }
                }
            }
        }
        (members, silent)
    }

    /// Simulated seconds the negotiation takes, by the latency mode, plus the V2X delay of each
    /// round's messages there and back.
    fn latency_s(&self, c: &Coordination, wall: f64, config: &Config, link: &V2xLink) -> f64 {
        let mut latency = match self.latency_mode {
            LatencyMode::Ideal => 0.0,
            LatencyMode::Realtime => wall,
            LatencyMode::Modelled => c.stats.as_ref().map_or(0.0, |st| config.latency.modelled_s(st)),
        };
        let delay = link.params().negotiation_delay_s;
        if delay > 0.0 {
            let rounds = c.stats.as_ref().map_or(1, |st| st.rounds.max(1));
            latency += 2.0 * delay * rounds as f64;
        }
        latency
    }
}

/// Negotiated moments ago: keep the plan while the conflict persists, and keep clear of
/// partners that could not be reached, until `until`.
fn keep_holding(agents: &mut [Agent], members: &[usize], until: f64) {
    let ids: Vec<ActorId> = members.iter().map(|&k| agents[k].actor).collect();
    for &k in members {
        if let Some(h) = agents[k].hold.as_mut() {
            h.until = h.until.max(until);
            h.limit = h.limit.max(h.until);
        }
        for (id, u) in agents[k].untrusted.iter_mut() {
            if ids.contains(id) {
                *u = u.max(until);
            }
        }
    }
}

/// The group's edges between negotiating members, re-indexed to positions in `members`.
fn edges_among(g: &ConflictGroup, active: &[usize], members: &[usize]) -> Vec<ConflictEdge> {
    let slot_of = |k: usize| members.iter().position(|&m| m == k).unwrap_or(0);
    g.edges
        .iter()
        .filter(|e| members.contains(&active[e.i]) && members.contains(&active[e.j]))
        .map(|e| ConflictEdge { i: slot_of(active[e.i]), j: slot_of(active[e.j]), ..*e })
        .collect()
}

/// The negotiation request: each member as it shows itself (an adversary's claim where it
/// lies) with what it perceives. The group's first member hosts the negotiation: its own state
/// is its own localisation; every other member's state is that member's broadcast as the host
/// received it over V2X (with the link's delay and loss; a broadcast that did not arrive is
/// replaced by the state the member sends with its negotiation message). The planner inputs
/// the evaluator re-plans from follow that state: its arc length on the member's (shared) route
/// and its speed, with the distance to its nearest obstacle and the objects it counts as the
/// member reported them.
fn request<'s>(
    scene: &'s Scene<'_>,
    agents: &'s [Agent],
    members: &[usize],
    edges: Vec<ConflictEdge>,
) -> NegotiationRequest<'s> {
    let slot_of = |k: usize| scene.active.iter().position(|&x| x == k).unwrap_or(0);
    let host = members.first().map(|&k| slot_of(k));
    let member = |k: usize| {
        let id = agents[k].actor;
        let mut pred = agents[k].prediction.unwrap_or_else(|| unreachable_prediction(0.0));
        if let Some(claim) = agents[k].claim {
            pred.intent.speed = claim;
        }
        let slot = slot_of(k);
        let received = host.filter(|&h| h != slot).and_then(|h| scene.perception.merged(h).iter().find(|o| o.id == id));
        let (pos, heading, speed) = match received {
            Some(o) => {
                let route = &scene.cavs[k].route.path;
                let (from, to) = route.segments_between(pred.planner.s - RESYNC_M, pred.planner.s + RESYNC_M);
                pred.planner.s = route.project_window(o.pos, from, to).s;
                pred.planner.speed = o.speed;
                (o.pos, o.heading, o.speed)
            }
            None => own_state(scene.world, id),
        };
        Member {
            vehicle: id,
            name: &scene.cavs[k].name,
            pos,
            heading,
            speed,
            intent: pred.intent,
            route: &scene.cavs[k].route,
            planner: pred.planner,
            plan: agents[k].shown_plan(),
            observation: scene.perception.merged(slot),
        }
    };
    let planner = &scene.config.drive.planner;
    // The plan is of use until the earliest closest approach among the conflicts. A model
    // call's wall-clock deadline follows it only where wall time is the negotiation's time
    // (`realtime`): `ideal` and `modelled` runs stay reproducible against any server.
    let realtime = scene.config.latency.mode == LatencyMode::Realtime;
    let budget_s = edges.iter().map(|e| e.approach.index as f64 * planner.step_s).reduce(f64::min).filter(|_| realtime);
    NegotiationRequest {
        time: scene.t,
        members: members.iter().map(|&k| member(k)).collect(),
        edges,
        planner,
        budget_s,
    }
}

/// How far from its own last arc length a member's received position is looked for on its
/// route, metres (a broadcast is at most a few control steps old).
const RESYNC_M: f64 = 20.0;

/// A CAV's state as its own localisation gives it (the simulator's exact pose: colmin models no
/// localisation error), which it broadcasts and sends with its negotiation messages.
fn own_state(world: &World, id: ActorId) -> (colmin_sim::Vec2, f64, f64) {
    let a = world.actor(id);
    (a.pos, a.heading, a.speed)
}

/// The joint plan by member name (what the evaluator scores): each member's negotiated intent, or
/// its own where the plan leaves it out.
fn executed_names(
    agents: &[Agent],
    scene: &Scene,
    members: &[usize],
    plan: &JointPlan,
) -> colmin_negotiate::protocol::NamedPlan {
    members
        .iter()
        .filter_map(|&k| {
            let own = agents[k].prediction?.intent.speed;
            Some((scene.cavs[k].name.clone(), plan.get(agents[k].actor).unwrap_or(own)))
        })
        .collect()
}

/// The evaluator's prediction of the executed plan, from what the negotiation received: the
/// lowest pairwise safety among the members (near misses with other objects left out, as the
/// realised check sees members only) and the efficiency.
fn predicted_scores(
    request: &NegotiationRequest,
    plan: &colmin_negotiate::protocol::NamedPlan,
    config: &Config,
) -> PlanScores {
    let e = colmin_negotiate::evaluator::Evaluator::new(request).evaluate(plan, &config.negotiation);
    let safety =
        e.pairwise.iter().filter(|p| !colmin_negotiate::esrm::is_obstacle(&p.b)).map(|p| p.safety).fold(1.0, f64::min);
    PlanScores { safety, efficiency: (e.efficiency * 1e4).round() / 1e4 }
}

/// Each member's told and negotiated speed intents (by name); with no latency the plan applies
/// at once: its intent held for `hold_for`, capped by its own, and re-planned.
fn apply_or_wait(
    agents: &mut [Agent],
    scene: &Scene,
    members: &[usize],
    plan: &JointPlan,
    latency: f64,
    hold_for: f64,
) -> (BTreeMap<String, SpeedIntent>, BTreeMap<String, SpeedIntent>) {
    let (t, dp) = (scene.t, &scene.config.drive);
    let mut initial = BTreeMap::new();
    let mut executed = BTreeMap::new();
    for &k in members {
        let Some(pred) = agents[k].prediction else { continue };
        let own = pred.intent.speed;
        let negotiated = plan.get(agents[k].actor).unwrap_or(own);
        // What the negotiation was told: an adversary's claim, not its own intent.
        let name = &scene.cavs[k].name;
        initial.insert(name.clone(), agents[k].claim.unwrap_or(own));
        executed.insert(name.clone(), negotiated);
        if latency <= 0.0 && !agents[k].adversary {
            let ag = &mut agents[k];
            ag.hold = Some(Hold::new(negotiated, t + hold_for, dp.conflict.hold_max_extension_s));
            ag.intent = negotiated.min(own);
            plan_into(&scene.cavs[k].route, &pred.planner, ag.intent, &dp.planner, &mut ag.plan);
        }
    }
    (initial, executed)
}

/// A prediction for a vehicle that somehow has none yet (cannot happen after the first control
/// step; kept so a logic slip degrades to a careful answer rather than a panic).
fn unreachable_prediction(speed: f64) -> Prediction {
    Prediction {
        intent: colmin_drive::Intent { speed: SpeedIntent::Stop, direction: colmin_drive::Direction::FollowLane },
        obstacle: None,
        planner: colmin_drive::planner::PlannerInput { s: 0.0, speed, d_min: 50.0, n_objects: 0, leader: None },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use colmin_drive::conflict::Approach;
    use colmin_drive::controller::Controller;
    use colmin_sim::metrics::RouteMonitor;
    use colmin_sim::observation::V2xParams;
    use colmin_sim::route::RouteTracker;
    use colmin_sim::Vec2;

    fn agent(id: u32) -> Agent {
        Agent {
            actor: ActorId(id),
            tracker: RouteTracker::new(),
            monitor: RouteMonitor::new(100.0),
            controller: Controller::new(Default::default()),
            plan: Default::default(),
            intent: SpeedIntent::Keep,
            prediction: None,
            hold: None,
            last_pos: Vec2::new(0.0, 0.0),
            s: 0.0,
            adversary: false,
            claim: None,
            claimed: None,
            untrusted: Vec::new(),
        }
    }

    fn edge(i: usize, j: usize, safety: f64) -> ConflictEdge {
        ConflictEdge { i, j, safety, approach: Approach { d_min: 1.0, index: 5, point: Vec2::new(0.0, 0.0) } }
    }

    #[test]
    fn a_pending_plan_applies_when_its_time_has_come_and_never_to_the_adversary() {
        let mut agents = vec![agent(0), agent(1), agent(2)];
        agents[2].adversary = true;
        let mut n = Negotiations::new(LatencyMode::Modelled, &Config::default());
        let mut plan = JointPlan::default();
        for (id, i) in [(0, SpeedIntent::Faster), (1, SpeedIntent::Stop), (2, SpeedIntent::Stop)] {
            plan.0.insert(ActorId(id), i);
        }
        n.pending.push(Pending { apply_at: 1.0, members: vec![0, 1, 2], plan, hold_for: 2.0 });
        n.apply_arrived(&mut agents, 0.8, &ConflictParams::default());
        assert!(agents.iter().all(|a| a.hold.is_none()) && n.pending.len() == 1, "not yet");
        n.apply_arrived(&mut agents, 1.0, &ConflictParams::default());
        assert!(n.pending.is_empty());
        let held: Vec<Option<(SpeedIntent, f64)>> =
            agents.iter().map(|a| a.hold.map(|h| (h.intent, h.until))).collect();
        assert_eq!(held, vec![Some((SpeedIntent::Faster, 3.0)), Some((SpeedIntent::Stop, 3.0)), None]);
    }

    #[test]
    fn a_group_is_not_renegotiated_within_its_cool_down_or_while_pending_and_keeps_its_holds() {
        let mut agents = vec![agent(0), agent(1)];
        agents[0].hold = Some(Hold::new(SpeedIntent::Stop, 1.5, 0.0));
        agents[1].untrusted.push((ActorId(0), 1.2));
        let mut n = Negotiations::new(LatencyMode::Ideal, &Config::default());
        let params = ConflictParams::default();
        assert!(!n.recently_negotiated(&[0, 1], 0.0, &params));
        n.cooldown.insert(vec![0, 1], 0.0);
        assert!(n.recently_negotiated(&[0, 1], params.cooldown_s - 0.01, &params));
        assert!(!n.recently_negotiated(&[0, 1], params.cooldown_s, &params));
        n.pending.push(Pending { apply_at: 9.0, members: vec![1], plan: JointPlan::default(), hold_for: 1.0 });
        assert!(n.recently_negotiated(&[1, 2], 5.0, &params), "a member's negotiation is under way");
        keep_holding(&mut agents, &[0, 1], 4.0);
        assert_eq!(agents[0].hold.map(|h| h.until), Some(4.0));
        assert_eq!(agents[1].untrusted, vec![(ActorId(0), 4.0)]);
    }

    #[test]
    fn members_whose_messages_are_lost_drop_out_and_each_side_distrusts_the_other() {
        let mut agents = vec![agent(0), agent(1), agent(2)];
        let mut n = Negotiations::new(LatencyMode::Ideal, &Config::default());
        let all_lost = V2xParams { negotiation_loss: 1.0, ..V2xParams::default() };
        let mut link = V2xLink::new(all_lost, 0, 0.2);
        let (members, silent) = n.drop_silent(&[0, 1, 2], true, &mut link, &mut agents, 3.0, 2.0);
        assert!(members.is_empty());
        assert_eq!((silent, n.v2x_dropouts), (vec![0, 1, 2], 3));
        assert_eq!(agents[0].untrusted, vec![(ActorId(1), 5.0), (ActorId(2), 5.0)]);
        assert_eq!(n.cooldown.get(&vec![0, 1, 2]), Some(&3.0));
        // A method that exchanges no messages loses none.
        let mut link = V2xLink::new(V2xParams { negotiation_loss: 1.0, ..V2xParams::default() }, 0, 0.2);
        let (members, silent) = n.drop_silent(&[0, 1], false, &mut link, &mut agents, 3.0, 2.0);
        assert_eq!((members, silent), (vec![0, 1], vec![]));
    }

    #[test]
    fn the_request_takes_the_other_members_states_from_their_broadcasts_as_the_host_received_them() {
        // Two CAVs of a suite route, driven for a second over a link that delays every message
        // by 0.4 s: the host (the first member) knows itself exactly, the other only as it
        // perceives it.
        let config = Config::default();
        let sc = colmin_sim::suite::Source::Builtin.find("ic_straight_straight_01").unwrap();
        let colmin_sim::scenario::Episode { mut world, cavs, .. } =
            sc.instantiate_with(colmin_sim::Traffic::None, 0, config.sim.clone()).unwrap();
        let mut agents = super::super::agent::spawn(&world, &cavs, &config);
        let ids: Vec<ActorId> = cavs.iter().map(|c| c.actor).collect();
        let active: Vec<usize> = (0..cavs.len()).collect();
        let delayed = V2xParams { observation_delay_s: 0.4, ..V2xParams::default() };
        let mut link = V2xLink::new(delayed, 0, 0.2);
        let mut perception = Perception::default();
        let mut scratch = Vec::new();
        for _ in 0..5 {
            let t = world.time();
            perception.update_over(&mut world, &ids, &config.sensor, &mut link, t);
            super::super::intents::own_intents_and_plans(
                &world,
                &cavs,
                &mut agents,
                &active,
                &perception,
                &mut scratch,
                &config.drive,
                t,
            );
            for _ in 0..config.sim.control_period {
                world.step();
            }
        }
        let t = world.time();
        perception.update_over(&mut world, &ids, &config.sensor, &mut link, t);
        let scene = Scene { world: &world, cavs: &cavs, active: &active, perception: &perception, config: &config, t };
        let r = request(&scene, &agents, &[0, 1], Vec::new());
        let truth = |k: usize| world.actor(ids[k]).pos;
        assert_eq!(r.members[0].pos, truth(0), "the host's own state is its own");
        let received = perception.merged(0).iter().find(|o| o.id == ids[1]).unwrap();
        assert_eq!(r.members[1].pos, received.pos);
        assert_eq!(r.members[1].speed, received.speed);
        // Its broadcast is 0.4 s old (moved on at its reported velocity), so the host's own noisy
        // sensor view of it is what it has: not the truth.
        assert_ne!(received.pos, truth(1));
        // The evaluator re-plans from the received state: its arc length on the route.
        let s_received = cavs[1].route.path.project(received.pos).s;
        assert!((r.members[1].planner.s - s_received).abs() < 1e-6);
    }

    #[test]
    fn edges_among_the_members_left_are_reindexed_to_their_places() {
        // Active CAVs 4, 5, 7 (agent indices); 5 dropped out.
        let g =
            ConflictGroup { members: vec![0, 1, 2], edges: vec![edge(0, 1, 0.2), edge(0, 2, 0.4), edge(1, 2, 0.1)] };
        let e = edges_among(&g, &[4, 5, 7], &[4, 7]);
        assert_eq!(e.len(), 1);
        assert_eq!((e[0].i, e[0].j, e[0].safety), (0, 1, 0.4));
    }

    #[test]
    fn latency_follows_the_configured_mode_plus_the_v2x_round_trips() {
        let config = Config::default();
        let stats = NegotiationStats {
            rounds: 2,
            critical_prompt_tokens: 20_000,
            critical_completion_tokens: 120,
            critical_calls: 2,
            ..Default::default()
        };
        let c = Coordination { plan: JointPlan::default(), transcript: serde_json::Value::Null, stats: Some(stats) };
        let perfect = V2xLink::new(V2xParams::default(), 0, 0.2);
        assert_eq!(
            Negotiations::new(LatencyMode::Ideal, &Config::default()).latency_s(&c, 0.3, &config, &perfect),
            0.0
        );
        assert_eq!(
            Negotiations::new(LatencyMode::Realtime, &Config::default()).latency_s(&c, 0.3, &config, &perfect),
            0.3
        );
        // 20,000 prompt tokens at 20,000/s, 120 answer tokens at 120/s, 2 calls at 0.05 s.
        let modelled =
            Negotiations::new(LatencyMode::Modelled, &Config::default()).latency_s(&c, 0.3, &config, &perfect);
        assert!((modelled - 2.1).abs() < 1e-9, "{modelled}");
        let slow = V2xLink::new(V2xParams { negotiation_delay_s: 0.1, ..V2xParams::default() }, 0, 0.2);
        let ideal_delayed =
            Negotiations::new(LatencyMode::Ideal, &Config::default()).latency_s(&c, 0.3, &config, &slow);
        assert!((ideal_delayed - 0.4).abs() < 1e-9, "two rounds there and back: {ideal_delayed}");
    }
}
