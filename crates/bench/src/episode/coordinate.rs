//! Stages "coordinate" and "apply": conflict groups on the planning bank, and for each group
//! that was not negotiated moments ago, a negotiation among the members whose messages get
//! through. From the moment a group is detected its members drive an interim plan
//! (`negotiation.interim`; by default the rule-priority order that each member computes alone
//! from what it knows), which no message can make unsafe. A negotiated plan (the final one, or
//! also each round's best so far with `negotiation.apply = "each_round"`) takes effect when it
//! arrives in simulated time, in the first control step before whose next world frame it
//! arrives (at once in the ideal mode), and only if it passes the arrival check
//! ([`Negotiations::apply_arrived`]); otherwise the members keep the interim plan and the record
//! says why.

use super::agent::{Agent, Hold};
use super::realised::{PlanScores, Realised};
use super::{round3, ArrivalRecord, NegotiationRecord};
use crate::config::Config;
use colmin_drive::conflict::{
    closest_approach, closest_approach_with, detect_groups, in_conflict, pairwise_safety, Bodies, ConflictEdge,
    ConflictGroup, ConflictParams,
};
use colmin_drive::planner::{continued, plan_into, PlannerParams};
use colmin_drive::predictor::Prediction;
use colmin_drive::DriveParams;
use colmin_drive::{JointPlan, SpeedIntent};
use colmin_negotiate::distance_to_point;
use colmin_negotiate::esrm::members_safety;
use colmin_negotiate::evaluator::Evaluator;
use colmin_negotiate::protocol::NamedPlan;
use colmin_negotiate::{
    ApplyMode, CallTime, Coordination, Coordinator, Interim, LateHold, LateReversal, LatencyMode, Member, NegotiateOn,
    NegotiationRequest, NegotiationStats, RoundClock, TimeLimit,
};
use colmin_sim::observation::{Perception, V2xLink};
use colmin_sim::scenario::CavSlot;
use colmin_sim::{ActorId, World};
use std::collections::BTreeMap;

/// Conflict groups among the `active` CAVs, on the plans they show (an adversary's claim, not
/// what it does); a CAV driven from outside is in none. Members and edges index `active`. With `lookahead_s` beyond the planner's
/// horizon the shown plans are first continued along each CAV's route at its last planned speed
/// ([`lookahead_waypoints`]); an edge that the shown plans themselves also have keeps their
/// approach, so a conflict within the planner's horizon is what it is without the lookahead,
/// and an edge found only beyond it (a far group, [`is_far`]) has its approach there.
pub(super) fn detect(agents: &[Agent], active: &[usize], cavs: &[CavSlot], dp: &DriveParams) -> Vec<ConflictGroup> {
    let params = &dp.conflict;
    let driven = |k: usize| agents[k].external.is_none();
    let shown: Vec<Option<&colmin_drive::planner::Plan>> =
        active.iter().map(|&k| driven(k).then(|| agents[k].shown_plan())).collect();
    let n = lookahead_waypoints(dp);
    if n <= dp.planner.waypoints {
        return detect_groups(&shown, params);
    }
    let ahead: Vec<Option<colmin_drive::planner::Plan>> = active
        .iter()
        .map(|&k| driven(k).then(|| continued(&cavs[k].route, agents[k].shown_plan(), n, dp.planner.step_s)))
        .collect();
    let bank: Vec<Option<&colmin_drive::planner::Plan>> = ahead.iter().map(Option::as_ref).collect();
    let mut groups = detect_groups(&bank, params);
    let bodies = Bodies::of(params);
    for g in &mut groups {
        for e in &mut g.edges {
            let (Some(a), Some(b)) = (shown[e.i], shown[e.j]) else { continue };
            if let Some(ap) = closest_approach_with(a, b, &bodies).filter(|_| in_conflict(a, b, params)) {
                e.approach = ap;
                e.safety = pairwise_safety(ap.d_min);
            }
        }
    }
    groups
}

/// The waypoints conflicts are looked for over: the planner's, or as many as `lookahead_s`
/// takes at the planner's step where that is more.
pub(super) fn lookahead_waypoints(dp: &DriveParams) -> usize {
    let n = (dp.conflict.lookahead_s / dp.planner.step_s - 1e-9).ceil();
    dp.planner.waypoints.max(if n.is_finite() && n > 0.0 { n as usize } else { 0 })
}

/// Whether every conflict of the group lies beyond the planner's horizon (found only by the
/// lookahead): its members' own plans do not conflict yet, and they keep driving them while its
/// negotiation runs.
fn is_far(g: &ConflictGroup, planner: &PlannerParams) -> bool {
    !g.edges.is_empty() && g.edges.iter().all(|e| e.approach.index >= planner.waypoints)
}

/// One plan of a negotiation on its way to the members: the final plan, or a round's best so
/// far (anytime negotiation).
#[derive(Debug, Clone)]
struct Arrival {
    /// Simulated time it arrives.
    at: f64,
    /// The round whose best plan it is; `None` for the negotiation's final plan.
    round: Option<usize>,
    plan: JointPlan,
    /// Every model call up to it fell back: its plan is not a negotiated one.
    all_failed: bool,
    /// Some model call up to it fell back: its plan was negotiated on partial answers.
    fell_back: bool,
}

impl Arrival {
    /// A plan arriving at `at`, its fallback flags from the figures of the negotiation up to it.
    fn new(at: f64, round: Option<usize>, plan: JointPlan, stats: Option<&NegotiationStats>) -> Arrival {
        let all_failed = stats.is_some_and(|s| s.all_failed > 0);
        let fell_back = stats.is_some_and(|s| s.fallbacks.values().any(|&n| n > 0));
        Arrival { at, round, plan, all_failed, fell_back }
    }
}

/// A negotiation whose plans are still on their way.
struct Pending {
    /// Its record in `Negotiations::records`.
    record: usize,
    members: Vec<usize>,
    /// In ascending time; the last is the final plan.
    arrivals: Vec<Arrival>,
    /// The worst conflict's closest approach as the negotiation started: a plan arriving later
    /// comes too late (the conflict has been decided under the interim plan).
    deadline: f64,
    /// The hold time the group was detected with (for a plan applied in the control step the
    /// negotiation started in, whose state it was detected on).
    hold_for: f64,
    /// When the negotiation started.
    started: f64,
}

/// Why an arriving plan was not executed.
#[derive(Debug, Clone, PartialEq)]
enum Refusal {
    /// After its conflict's closest approach, or after the episode ended.
    Late(String),
    /// Unsafe on the states at arrival, or no usable model answer behind it.
    Unsafe(String),
    /// Its group has broken up.
    Gone(String),
}

impl Refusal {
    fn text(&self) -> &str {
        match self {
            Refusal::Late(w) | Refusal::Unsafe(w) | Refusal::Gone(w) => w,
        }
    }
}

/// What the episode's negotiations have done and what is still under way.
pub(super) struct Negotiations {
    latency_mode: LatencyMode,
    interim: Interim,
    apply: ApplyMode,
    /// When each group (by member indices) was last negotiated, or when its plan applies.
    cooldown: BTreeMap<Vec<usize>, f64>,
    pending: Vec<Pending>,
    pub records: Vec<NegotiationRecord>,
    pub process: Option<NegotiationStats>,
    pub wall_s: f64,
    pub v2x_dropouts: usize,
    /// Negotiations whose final plan arrived too late to apply (after its conflict's closest
    /// approach, or after the episode ended).
    pub late_plans: usize,
    /// Negotiations whose final plan the arrival check refused (unsafe at arrival, or every
    /// model call fell back).
    pub refused_plans: usize,
    /// When each member's interim plan was last computed, and the group (member indices) it
    /// was computed with.
    interim_at: BTreeMap<usize, (f64, Vec<usize>)>,
    /// The judge's watch on what each negotiated plan led to.
    pub realised: Realised,
    /// The states negotiations are held on (`negotiation.states`).
    states: NegotiateOn,
    /// The first round's time of the last negotiation of this episode, by its number of
    /// members: the expected time of the next one's first round.
    first_round_s: BTreeMap<usize, f64>,
}

/// What a group's negotiation is run with, apart from the negotiations' own state.
pub(super) struct Scene<'a> {
    pub world: &'a World,
    pub cavs: &'a [CavSlot],
    pub active: &'a [usize],
    pub perception: &'a Perception,
    pub config: &'a Config,
    /// The planner negotiations plan and score with: the driving stack's, over the lookahead
    /// where `drive.conflict.lookahead_s` is longer than its horizon ([`negotiation_planner`]).
    pub planner: &'a PlannerParams,
    pub t: f64,
}

/// The planner negotiations plan and score with under `dp`: the driving stack's, with as many
/// waypoints as the conflict lookahead takes where that is more.
pub(super) fn negotiation_planner(dp: &DriveParams) -> PlannerParams {
    PlannerParams { waypoints: lookahead_waypoints(dp), ..dp.planner.clone() }
}

impl Negotiations {
    pub fn new(latency_mode: LatencyMode, config: &Config) -> Self {
        let planner = &config.drive.planner;
        Negotiations {
            realised: Realised::new(planner.waypoints, planner.step_s, config.negotiation.efficiency_speed),
            latency_mode,
            interim: config.negotiation.interim,
            apply: config.negotiation.apply,
            cooldown: BTreeMap::new(),
            pending: Vec::new(),
            records: Vec::new(),
            process: None,
            wall_s: 0.0,
            v2x_dropouts: 0,
            late_plans: 0,
            refused_plans: 0,
            interim_at: BTreeMap::new(),
            states: config.negotiation.states,
            first_round_s: BTreeMap::new(),
        }
    }

    /// Whether agent `k` is a member of a negotiation whose final plan is still on its way.
    pub fn is_pending(&self, k: usize) -> bool {
        self.pending.iter().any(|p| p.members.contains(&k))
    }

    /// Stage "apply": the plans that arrive before the next world frame go through the arrival
    /// check and, if they pass it, take effect (held and re-planned). Run after the stage
    /// "intent, plan", so that the check sees this control step's states.
    pub fn apply_arrived(&mut self, scene: &Scene, agents: &mut [Agent]) {
        let due = scene.t + scene.config.sim.dt - 1e-9;
        let mut kept = Vec::with_capacity(self.pending.len());
        for mut p in std::mem::take(&mut self.pending) {
            let n_due = p.arrivals.iter().take_while(|a| a.at < due).count();
            // Of the plans that arrive within one control step, the latest is the one to use.
            let latest = p.arrivals.drain(..n_due).next_back();
            if let Some(a) = latest {
                let outcome = arrive(scene, agents, &p, &a);
                self.note(&p, &a, outcome.err());
            }
            if !p.arrivals.is_empty() {
                kept.push(p);
            }
        }
        self.pending = kept;
    }

    /// The episode has ended at `t_end`: the plans still on their way never arrived.
    pub fn finish(&mut self, t_end: f64) {
        for mut p in std::mem::take(&mut self.pending) {
            for a in std::mem::take(&mut p.arrivals) {
                let why = format!("the episode ended at {t_end:.1} s, before it arrived at {:.1} s", a.at);
                self.note(&p, &a, Some(Refusal::Late(why)));
            }
        }
    }

    /// Writes an arrival's outcome into its negotiation's record, and counts a final plan that
    /// was refused or came too late.
    fn note(&mut self, p: &Pending, a: &Arrival, refusal: Option<Refusal>) {
        let Some(rec) = self.records.get_mut(p.record) else { return };
        let why = refusal.as_ref().map(|r| r.text().to_string());
        rec.arrivals.push(ArrivalRecord { time_s: round3(a.at), round: a.round.map(|r| r + 1), refused: why.clone() });
        if a.round.is_none() {
            rec.not_executed = why;
            match refusal {
                Some(Refusal::Late(_)) => self.late_plans += 1,
                Some(Refusal::Unsafe(_)) => self.refused_plans += 1,
                _ => {}
            }
        }
    }

    /// Stage "coordinate" for one conflict group (members index `scene.active`): the interim
    /// plan, the negotiation, its record, and its plans on their way (applied at once when
    /// they arrive within this world frame).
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
        let (far, hold_for) = far_and_hold_for(g, dp);
        if self.recently_negotiated(&members, t, &dp.conflict) {
            if !far {
                keep_holding(agents, &members, t + hold_for);
                if coordinator.negotiates() {
                    self.refresh_interim(g, scene, agents, &members, hold_for);
                }
            }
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
        let mut interim = match coordinator.negotiates() && !far {
            true => interim_plan(self.interim, scene, agents, &members, &edges),
            false => JointPlan::default(),
        };
        let mut request = request(scene, agents, &members, 0, edges);
        // Its plan is of use until its conflict's closest approach, on the clock its arrivals
        // are timed by.
        let useful_s = closest_approach_s(&request.edges, request.planner);
        request.time_limit = Some(TimeLimit { useful_s, clock: self.clock(scene.config, link) });
        let ahead = self.ahead_of(&request, useful_s, &*coordinator, (scene, link), far);
        let request = match &ahead {
            Some(a) => a.request(&request),
            None => request,
        };
        let t0 = std::time::Instant::now();
        let c = coordinator.coordinate(&request);
        let wall = t0.elapsed().as_secs_f64();
        self.wall_s += wall;
        let Some(c) = c else { return };
        if let Some(st) = &c.stats {
            self.process.get_or_insert_with(Default::default).add(st);
        }
        let arrivals = self.arrivals(&c, wall, scene.config, link, t);
        let latency = arrivals.last().map_or(0.0, |a| a.at - t);
        if self.states == NegotiateOn::Arrival {
            let first_s =
                c.rounds.first().map_or(latency, |r| self.latency_of(Some(&r.stats), r.wall_s, scene.config, link));
            self.first_round_s.insert(members.len(), first_s);
        }
        // The plan is of use until the closest approach of the conflict as detected.
        let deadline = t + useful_s;
        // Not renegotiated before its plan has applied (or can no longer apply: its conflict's
        // closest approach has passed) and the cool-down has passed.
        self.cooldown.insert(all_members, (t + latency).min(deadline));
        let predicted = PlanScores::predicted(
            &request,
            &executed_names(agents, scene, &members, &c.plan),
            &scene.config.negotiation,
        );
        drop(request);
        if !interim.0.is_empty() {
            interim = hold_interim(agents, scene, &members, &interim, hold_for);
            for &k in &members {
                self.interim_at.insert(k, (t, members.clone()));
            }
        }
        let ids: Vec<ActorId> = members.iter().map(|&k| agents[k].actor).collect();
        let ahead_s = ahead.as_ref().map_or(0.0, |a| a.ahead_s);
        self.realised.watch(scene.world, self.records.len(), &ids, t + ahead_s);
        let (initial, negotiated) = told_and_negotiated(agents, scene, &members, &c.plan);
        self.records.push(NegotiationRecord {
            time_s: round3(t),
            members: members.iter().map(|&k| scene.cavs[k].name.clone()).collect(),
            initial,
            plan: negotiated,
            min_safety,
            latency_s: round3(latency),
            ahead_s: round3(ahead_s),
            silent: silent.iter().map(|&k| scene.cavs[k].name.clone()).collect(),
            interim: named(agents, scene, &members, &interim),
            arrivals: Vec::new(),
            not_executed: None,
            predicted: Some(predicted),
            realised: None,
            transcript: c.transcript,
        });
        let record = self.records.len() - 1;
        self.pending.push(Pending { record, members, arrivals, deadline, hold_for, started: t });
        // A plan that arrives within this world frame takes effect in this control step.
        self.apply_arrived(scene, agents);
    }

    /// While a member's negotiation is on its way, the group's interim plan is computed afresh
    /// from the state as it is, for the members still waiting and for newcomers that hold
    /// nothing: once per cool-down (as the `rule` method would renegotiate it), and at once for
    /// a member whose group has gained a partner its interim plan was not computed with (a
    /// newcomer the old order does not know could be released into it). A member holding a
    /// plan that has arrived keeps it.
    fn refresh_interim(
        &mut self,
        g: &ConflictGroup,
        scene: &Scene,
        agents: &mut [Agent],
        members: &[usize],
        hold_for: f64,
    ) {
        if self.interim == Interim::Own || !members.iter().any(|&k| self.is_pending(k)) {
            return;
        }
        let cooldown = scene.config.drive.conflict.cooldown_s;
        let waiting: Vec<usize> = members
            .iter()
            .copied()
            .filter(|&k| self.is_pending(k) || agents[k].hold.is_none())
            .filter(|&k| {
                self.interim_at.get(&k).is_none_or(|(t0, with)| {
                    scene.t - t0 >= cooldown - 1e-9 || members.iter().any(|m| !with.contains(m))
                })
            })
            .collect();
        if waiting.is_empty() || members.len() < 2 {
            return;
        }
        let edges = edges_among(g, scene.active, members);
        let plan = interim_plan(self.interim, scene, agents, members, &edges);
        hold_interim(agents, scene, &waiting, &plan, hold_for);
        for &k in &waiting {
            self.interim_at.insert(k, (scene.t, members.to_vec()));
        }
    }

    /// Whether the group was negotiated moments ago, or has a negotiation under way whose plan
    /// can still apply (one past its conflict's closest approach no longer blocks a new one: the
    /// group then gets a fresh interim plan from the state as it is).
    fn recently_negotiated(&self, members: &[usize], t: f64, params: &ConflictParams) -> bool {
        self.cooldown.get(members).is_some_and(|&t0| t - t0 < params.cooldown_s - 1e-9)
            || self.pending.iter().any(|p| p.deadline > t - 1e-9 && p.members.iter().any(|m| members.contains(m)))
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

    /// The negotiation's plans on their way, in ascending time: with `apply = "each_round"`
    /// each round's best plan so far (but the last round's, which is the final plan), then the
    /// final plan; each arrives after its latency from `t`.
    fn arrivals(&self, c: &Coordination, wall: f64, config: &Config, link: &V2xLink, t: f64) -> Vec<Arrival> {
        let mut out = Vec::new();
        if self.apply == ApplyMode::EachRound {
            for r in c.rounds.iter().take(c.rounds.len().saturating_sub(1)) {
                let at = t + self.latency_of(Some(&r.stats), r.wall_s, config, link);
                out.push(Arrival::new(at, Some(r.round), r.plan.clone(), Some(&r.stats)));
            }
        }
        let at = t + self.latency_s(c, wall, config, link);
        out.push(Arrival::new(at, None, c.plan.clone(), c.stats.as_ref()));
        out
    }

    /// Simulated seconds the negotiation takes, by the latency mode, plus the V2X delay of each
    /// round's messages there and back.
    fn latency_s(&self, c: &Coordination, wall: f64, config: &Config, link: &V2xLink) -> f64 {
        self.latency_of(c.stats.as_ref(), wall, config, link)
    }

    /// [`latency_s`](Self::latency_s) of a negotiation up to the point `stats` and `wall`
    /// (wall seconds) describe, on the negotiation's [clock](Self::clock).
    fn latency_of(&self, stats: Option<&NegotiationStats>, wall: f64, config: &Config, link: &V2xLink) -> f64 {
        self.clock(config, link).seconds(stats, wall)
    }

    /// With `negotiation.states = "arrival"`, for a method whose plans come from model calls:
    /// `request`'s members driven ahead (under the interim plan as the host computes it, for a
    /// far group their own intents) to when its first round's plan is expected to arrive, to
    /// the planner's step, at most to its conflict's closest approach (a whole number of steps,
    /// which the rounding never passes: `useful_s`); `None` otherwise, or under half a step.
    fn ahead_of(
        &self,
        request: &NegotiationRequest,
        useful_s: f64,
        coordinator: &dyn Coordinator,
        (scene, link): (&Scene, &V2xLink),
        far: bool,
    ) -> Option<Ahead> {
        if self.states != NegotiateOn::Arrival || !coordinator.negotiates() || !coordinator.calls_models() {
            return None;
        }
        let dp = &scene.config.drive;
        let expected_s = self.expected_round_s(request.members.len(), scene.config, link).min(useful_s);
        let steps = (expected_s / dp.planner.step_s).round() as usize;
        (steps > 0).then(|| Ahead::new(request, &self.host_interim(request, far), steps, &Bodies::of(&dp.conflict)))
    }

    /// The expected time of the first round of a negotiation among `n` members: that of the
    /// last negotiation of this episode as large, before any the clock's time for a nominal
    /// round ([`nominal_round`]; under `realtime` on the `[latency]` profile, wall time being
    /// unknown before a call).
    fn expected_round_s(&self, n: usize, config: &Config, link: &V2xLink) -> f64 {
        if let Some(&s) = self.first_round_s.get(&n) {
            return s;
        }
        let clock = self.clock(config, link);
        let calls = match clock.calls {
            CallTime::None => CallTime::None,
            CallTime::Wall | CallTime::Modelled(_) => CallTime::Modelled(config.latency.model()),
        };
        RoundClock { calls, ..clock }.seconds(Some(&nominal_round()), 0.0)
    }

    /// The interim plan as the host (the request's first member) computes it from its own
    /// view, which it drives the members ahead under: the rule-priority order, or everyone
    /// stopping; none (their own intents) for `own` and for a far group.
    fn host_interim(&self, request: &NegotiationRequest, far: bool) -> JointPlan {
        if far {
            JointPlan::default()
        } else {
            interim_on(self.interim, request)
        }
    }

    /// The clock a negotiation's time passes on, by the latency mode: its calls take no time
    /// (`ideal`), their wall time (`realtime`) or the `[latency]` profile's (`modelled`), and
    /// each round the V2X link's delay there and back. Its plans' arrivals are timed by it,
    /// and its time limit is counted on it.
    fn clock(&self, config: &Config, link: &V2xLink) -> RoundClock {
        let calls = match self.latency_mode {
            LatencyMode::Ideal => CallTime::None,
            LatencyMode::Realtime => CallTime::Wall,
            LatencyMode::Modelled => CallTime::Modelled(config.latency.model()),
        };
        RoundClock { calls, per_round_s: 2.0 * link.params().negotiation_delay_s }
    }
}

/// Whether group `g` is far (its conflicts found only by the lookahead: negotiated early, its
/// members keeping their own plans, which do not conflict yet, until its conflict comes within
/// the planner's horizon; then it is near, and holds as any other), and how long its members
/// hold a plan: its worst near conflict's closest approach plus `hold_extra_s`.
fn far_and_hold_for(g: &ConflictGroup, dp: &DriveParams) -> (bool, f64) {
    let far = is_far(g, &dp.planner);
    let near = g.edges.iter().filter(|e| far || e.approach.index < dp.planner.waypoints);
    let worst = near.min_by(|a, b| a.safety.total_cmp(&b.safety)).map_or(0, |e| e.approach.index);
    (far, hold_until_approach(worst, dp))
}

/// How long a plan holds whose conflict's closest approach is at waypoint `index`: until that
/// waypoint's time plus `hold_extra_s`.
fn hold_until_approach(index: usize, dp: &DriveParams) -> f64 {
    (index + 1) as f64 * dp.planner.step_s + dp.conflict.hold_extra_s
}

/// The figures of a nominal first round, for the time a negotiation's first round is expected
/// to take before one of its size has been measured: two sequential calls with 800 prompt and
/// 230 completion tokens on the critical path (the embedded model's round among two members,
/// the default protocol: 818 and 224 on average over seeds 0-4; 2.0 s under the default
/// profile).
fn nominal_round() -> NegotiationStats {
    NegotiationStats {
        negotiations: 1,
        rounds: 1,
        critical_calls: 2,
        critical_prompt_tokens: 800,
        critical_completion_tokens: 230,
        ..Default::default()
    }
}

/// A request's members as the host predicts them `ahead_s` seconds on (`negotiation.states =
/// "arrival"`): each driven along its route by the planner under the more careful of its
/// interim and its own intent, from its state in the request (what the host sensed or
/// received); the objects they perceive moved on at constant velocity (static ones stay);
/// each member's shown plan and the conflict edges re-planned from there under the members'
/// own intents. Owns what the predicted request borrows.
struct Ahead {
    ahead_s: f64,
    /// Each member's planner input there (its speed is the member's speed there).
    planners: Vec<colmin_drive::planner::PlannerInput>,
    /// Each member's position and heading there.
    poses: Vec<(colmin_sim::Vec2, f64)>,
    plans: Vec<colmin_drive::planner::Plan>,
    observations: Vec<Vec<colmin_sim::observation::ObservedObject>>,
    edges: Vec<ConflictEdge>,
}

impl Ahead {
    /// `r` driven `n` (at least 1) planner steps ahead.
    fn new(r: &NegotiationRequest, interim: &JointPlan, n: usize, bodies: &Bodies) -> Ahead {
        let n = n.max(1);
        let ahead_s = n as f64 * r.planner.step_s;
        let long = PlannerParams { waypoints: n.max(r.planner.waypoints), ..r.planner.clone() };
        let mut out = Ahead {
            ahead_s,
            planners: Vec::new(),
            poses: Vec::new(),
            plans: Vec::new(),
            observations: Vec::new(),
            edges: Vec::new(),
        };
        for m in &r.members {
            let own = m.intent.speed;
            let intent = interim.get(m.vehicle).map_or(own, |i| i.min(own));
            // The planner lays out `long.waypoints` (at least n) waypoints, past the route's end
            // too: the n-th is where the member is `ahead_s` on.
            let driven = colmin_drive::planner::plan(m.route, &m.planner, intent, &long);
            let (s, v) = (driven.s[n - 1], driven.speeds[n - 1]);
            let mut input = m.planner;
            if let Some(l) = input.leader.as_mut() {
                // Where the vehicle ahead can be by then, at the speed it then has.
                let brake = r.planner.leader_brake.max(0.0);
                l.gap = (l.reach(ahead_s, brake) - (s - m.planner.s)).max(0.0);
                l.speed = (l.speed - brake * ahead_s).max(0.0);
            }
            (input.s, input.speed) = (s, v);
            out.poses.push((driven.points[n - 1], driven.headings[n - 1]));
            out.plans.push(colmin_drive::planner::plan(m.route, &input, own, r.planner));
            out.planners.push(input);
            out.observations.push(m.observation.iter().map(|o| o.extrapolated(ahead_s)).collect());
        }
        out.edges = r
            .edges
            .iter()
            .map(|e| match closest_approach_with(&out.plans[e.i], &out.plans[e.j], bodies) {
                Some(a) => ConflictEdge { safety: pairwise_safety(a.d_min), approach: a, ..*e },
                None => *e,
            })
            .collect();
        out
    }

    /// `r` with its members' states, shown plans, observations and edges as predicted.
    fn request<'s>(&'s self, r: &NegotiationRequest<'s>) -> NegotiationRequest<'s> {
        let members = r
            .members
            .iter()
            .enumerate()
            .map(|(k, m)| Member {
                pos: self.poses[k].0,
                heading: self.poses[k].1,
                speed: self.planners[k].speed,
                planner: self.planners[k],
                plan: &self.plans[k],
                observation: &self.observations[k],
                ..*m
            })
            .collect();
        NegotiationRequest { time: r.time + self.ahead_s, members, edges: self.edges.clone(), ..*r }
    }
}

/// The arrival check of plan `a` of negotiation `p`, and the plan's application when it passes.
/// The plan must come from a negotiation with at least one usable model answer (checked first,
/// so that such a plan is recorded as that, not as late) and arrive before its conflict's
/// closest approach; the members still driving, re-planned under it from the
/// host's view now (a fresh request, the negotiate crate's evaluator), must be safe (lowest
/// safety among members and the objects they perceive at least the conflict threshold) or
/// safer than under the plan they hold now (the interim plan, or an earlier round's), and
/// safe outright when any model call behind it fell back. A plan that arrives after its
/// negotiation started must not reverse who goes first in a pair of members while the held
/// plan is safe (`negotiation.late_reversal`). It then holds until the closest approach of the
/// members' plans as they stand now, plus `hold_extra_s`: their own plans, or under `late_hold
/// = "plan"` their plans under it (in the control step the negotiation started in: the hold it
/// was detected with).
fn arrive(scene: &Scene, agents: &mut [Agent], p: &Pending, a: &Arrival) -> Result<(), Refusal> {
    // A plan that no model answer is behind is refused as that, whenever it comes: the record
    // says why the model did not help, not only that its non-plan came late.
    if a.all_failed {
        return Err(Refusal::Unsafe("every model call fell back: no negotiated plan".into()));
    }
    let members: Vec<usize> =
        p.members.iter().copied().filter(|k| scene.active.contains(k) && agents[*k].running()).collect();
    if members.len() < 2 {
        return Err(Refusal::Gone("fewer than two of its members are still driving".into()));
    }
    if a.at > p.deadline + 1e-9 {
        let late = a.at - p.deadline;
        return Err(Refusal::Late(format!("arrived {late:.2} s after its conflict's closest approach: too late")));
    }
    // Seconds since the negotiation started: states have moved on since it chose the plan.
    let waited = scene.t - p.started;
    let hold_for = {
        let request = request(scene, agents, &members, 0, Vec::new());
        let mut ev = Evaluator::new(&request);
        let params = &scene.config.negotiation;
        let (arriving, holding) =
            (executed_names(agents, scene, &members, &a.plan), held_names(agents, scene, &members));
        let plan = ev.evaluate(&arriving, params);
        let held = ev.evaluate(&holding, params);
        let threshold = scene.config.drive.conflict.safety_threshold;
        if plan.safety < threshold && plan.safety <= held.safety {
            return Err(Refusal::Unsafe(format!(
                "unsafe at arrival: safety {:.2} is below {threshold:.2} and no better than the held plan's {:.2}",
                plan.safety, held.safety
            )));
        }
        // Negotiated on partial answers (some calls fell back): an unsafe plan is not trusted
        // over the plan held, safer or not by the evaluator's 4 s (the interim order is the
        // `rule` baseline's, which a negotiation that lost answers should not do worse than).
        if plan.safety < threshold && a.fell_back {
            return Err(Refusal::Unsafe(format!(
                "unsafe at arrival: safety {:.2} is below {threshold:.2}, and calls of its negotiation fell back",
                plan.safety
            )));
        }
        // Late: a plan that swaps who goes first in a pair, while what the members drive is
        // safe, stops the one that has been going and starts the one that has been yielding,
        // both mid-approach. Safe among the members is enough when the arriving plan is not
        // safe either (both unsafe only towards others: reversing the members' order mid-way
        // answers neither's hazard).
        let held_safe =
            held.safety >= threshold || (members_safety(&held.pairwise) >= threshold && plan.safety < threshold);
        if waited >= 1e-9 && held_safe && params.late_reversal == LateReversal::Refuse {
            if let Some((x, y)) = reversed_pair(&holding, &arriving) {
                let safe = if held.safety >= threshold {
                    format!("safe, {:.2}", held.safety)
                } else {
                    format!(
                        "safe among the members; {:.2} towards others, the arriving plan {:.2}",
                        held.safety, plan.safety
                    )
                };
                return Err(Refusal::Unsafe(format!(
                    "reverses the order {x} and {y} drive under the held plan ({safe}) {waited:.2} s after its negotiation started"
                )));
            }
        }
        if waited < 1e-9 {
            p.hold_for
        } else {
            // The plans the hold is timed by: the members' own (the empty plan) or the arriving
            // plan's, evaluated last so that `hold_time` reads them.
            let own = NamedPlan::new();
            let timed_by = match params.late_hold {
                LateHold::Own => &own,
                LateHold::Plan => &arriving,
            };
            ev.evaluate(timed_by, params);
            hold_time(&ev, members.len(), scene.config)
        }
    };
    hold(agents, scene, &members, &a.plan, hold_for);
    Ok(())
}

/// The first pair of members (by name) of which one goes (KEEP, FASTER) and the other yields
/// (SLOWER, STOP) under `held`, and the other way round under `arriving`.
fn reversed_pair(held: &NamedPlan, arriving: &NamedPlan) -> Option<(String, String)> {
    let goes = |plan: &NamedPlan, id: &str| matches!(plan[id], SpeedIntent::Keep | SpeedIntent::Faster);
    let ids: Vec<&String> = held.keys().filter(|id| arriving.contains_key(*id)).collect();
    for (n, x) in ids.iter().enumerate() {
        for y in &ids[n + 1..] {
            // One goes and the other yields under each plan, and x changed sides.
            let ordered = |plan: &NamedPlan| goes(plan, x) != goes(plan, y);
            if ordered(held) && ordered(arriving) && goes(held, x) != goes(arriving, x) {
                return Some(((*x).clone(), (*y).clone()));
            }
        }
    }
    None
}

/// The hold time from the members' plans of the evaluator's last evaluation: the time of the
/// closest approach among them (by distance) plus `hold_extra_s`.
fn hold_time(ev: &Evaluator, n: usize, config: &Config) -> f64 {
    let mut worst: Option<colmin_drive::conflict::Approach> = None;
    for i in 0..n {
        for j in i + 1..n {
            if let Some(a) = closest_approach(ev.member_plan(i), ev.member_plan(j)) {
                if worst.is_none_or(|w| a.d_min < w.d_min) {
                    worst = Some(a);
                }
            }
        }
    }
    hold_until_approach(worst.map_or(0, |a| a.index), &config.drive)
}

/// The interim plan of a group: what its members drive until a negotiated plan takes effect,
/// and keep when none does. `rule`: each member, alone, takes the rule-priority order on a
/// request it hosts itself (its own state, the others' as it received them; [`interim_order`])
/// and drives its own place in it; `yield`: everyone stops; `own`: no plan (every member keeps
/// its own intent).
fn interim_plan(
    mode: Interim,
    scene: &Scene,
    agents: &[Agent],
    members: &[usize],
    edges: &[ConflictEdge],
) -> JointPlan {
    match mode {
        Interim::Own => return JointPlan::default(),
        Interim::Yield => return everyone_stops(members.iter().map(|&k| agents[k].actor)),
        Interim::Rule => {}
    }
    let mut plan = JointPlan::default();
    for (host, &k) in members.iter().enumerate() {
        let id = agents[k].actor;
        let own_view = request(scene, agents, members, host, edges.to_vec());
        if let Some(i) = interim_order(&own_view).and_then(|p| p.get(id)) {
            plan.0.insert(id, i);
        }
    }
    plan
}

/// The interim plan a host computes on `request`, its own view of the group: the rule-priority
/// order ([`interim_order`]; none where the request has no conflict), everyone stopping, or
/// nothing (every member keeps its own intent).
fn interim_on(mode: Interim, request: &NegotiationRequest) -> JointPlan {
    match mode {
        Interim::Rule => interim_order(request).unwrap_or_default(),
        Interim::Yield => everyone_stops(request.members.iter().map(|m| m.vehicle)),
        Interim::Own => JointPlan::default(),
    }
}

/// The `yield` interim plan of the vehicles `ids`: each stops.
fn everyone_stops(ids: impl Iterator<Item = ActorId>) -> JointPlan {
    JointPlan(ids.map(|id| (id, SpeedIntent::Stop)).collect())
}

/// The deceleration at which a CAV that can no longer stop before the conflict point is
/// committed to it, m/s^2 (a firm brake, under the 8 m/s^2 the actuators allow).
pub(super) const COMMITTED_DECEL: f64 = 5.0;

/// Whether a member, as `request`'s host sees it, can no longer stop before `point` braking at
/// [`COMMITTED_DECEL`]: its stopping distance at its speed exceeds its distance along its route
/// to the point (a member past the point and still moving is committed too).
fn committed(m: &Member, point: colmin_sim::Vec2) -> bool {
    m.speed * m.speed / (2.0 * COMMITTED_DECEL) > distance_to_point(m, point)
}

/// The interim order of a request: the rule-priority order (the `rule` baseline's: the member
/// nearest the worst conflict's point gets FASTER, the others STOP), except that a member
/// committed to the point ([`committed`]) goes before any that is not; among the committed, and
/// among the others, the nearest goes first. The `rule` baseline itself orders by distance
/// alone: its plan applies at once, where an interim order is recomputed while a negotiation is
/// on its way, and a late recomputation by distance can stop a committed CAV inside the
/// junction and release another into it.
fn interim_order(request: &NegotiationRequest) -> Option<JointPlan> {
    let point = request.worst_edge()?.approach.point;
    let key: Vec<(bool, f64)> =
        request.members.iter().map(|m| (!committed(m, point), distance_to_point(m, point))).collect();
    let first =
        (0..key.len()).min_by(|&a, &b| key[a].0.cmp(&key[b].0).then(key[a].1.total_cmp(&key[b].1)).then(a.cmp(&b)))?;
    let plan = request
        .members
        .iter()
        .enumerate()
        .map(|(k, m)| (m.vehicle, if k == first { SpeedIntent::Faster } else { SpeedIntent::Stop }))
        .collect();
    Some(JointPlan(plan))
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
/// lies) with what it perceives. The member at `host` (a position in `members`; the group's
/// first member for the negotiation itself) hosts it: its own state is its own localisation; every other member's state is that member's broadcast as the host
/// received it over V2X (with the link's delay and loss; a broadcast that did not arrive is
/// replaced by the state the member sends with its negotiation message). The planner inputs
/// the evaluator re-plans from follow that state: its arc length on the member's (shared) route
/// and its speed, with the distance to its nearest obstacle and the objects it counts as the
/// member reported them.
fn request<'s>(
    scene: &'s Scene<'_>,
    agents: &'s [Agent],
    members: &[usize],
    host: usize,
    edges: Vec<ConflictEdge>,
) -> NegotiationRequest<'s> {
    let slot_of = |k: usize| scene.active.iter().position(|&x| x == k).unwrap_or(0);
    let host = members.get(host).map(|&k| slot_of(k));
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
    let planner = scene.planner;
    // The plan is of use until the earliest closest approach among the conflicts. A model
    // call's wall-clock deadline follows it only where wall time is the negotiation's time
    // (`realtime`): `ideal` and `modelled` runs stay reproducible against any server.
    let realtime = scene.config.latency.mode == LatencyMode::Realtime;
    let budget_s = Some(closest_approach_s(&edges, planner)).filter(|b| realtime && b.is_finite());
    NegotiationRequest {
        time: scene.t,
        members: members.iter().map(|&k| member(k)).collect(),
        edges,
        planner,
        budget_s,
        time_limit: None,
    }
}

/// Seconds from now to the earliest closest approach among `edges` (infinite with none): how
/// long a negotiated plan stays of use.
fn closest_approach_s(edges: &[ConflictEdge], planner: &colmin_drive::planner::PlannerParams) -> f64 {
    edges.iter().map(|e| e.approach.index as f64 * planner.step_s).fold(f64::INFINITY, f64::min)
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

/// Each member's intent in the plan it holds now (capped by its own; its own where it holds
/// none), by name: what it drives if an arriving plan is refused.
fn held_names(agents: &[Agent], scene: &Scene, members: &[usize]) -> NamedPlan {
    members
        .iter()
        .filter_map(|&k| {
            let own = agents[k].prediction?.intent.speed;
            let held = agents[k].hold.map_or(own, |h| h.intent.min(own));
            Some((scene.cavs[k].name.clone(), held))
        })
        .collect()
}

/// The intents `plan` gives the members, by name.
fn named(agents: &[Agent], scene: &Scene, members: &[usize], plan: &JointPlan) -> BTreeMap<String, SpeedIntent> {
    members.iter().filter_map(|&k| Some((scene.cavs[k].name.clone(), plan.get(agents[k].actor)?))).collect()
}

/// Each member's told and negotiated speed intents (by name): what the negotiation was told (an
/// adversary's claim, not its own intent) and what the plan gives it (its own where the plan
/// leaves it out).
fn told_and_negotiated(
    agents: &[Agent],
    scene: &Scene,
    members: &[usize],
    plan: &JointPlan,
) -> (BTreeMap<String, SpeedIntent>, BTreeMap<String, SpeedIntent>) {
    let mut initial = BTreeMap::new();
    let mut negotiated = BTreeMap::new();
    for &k in members {
        let Some(pred) = agents[k].prediction else { continue };
        let own = pred.intent.speed;
        let name = &scene.cavs[k].name;
        initial.insert(name.clone(), agents[k].claim.unwrap_or(own));
        negotiated.insert(name.clone(), plan.get(agents[k].actor).unwrap_or(own));
    }
    (initial, negotiated)
}

/// Each member (but the adversary, which ignores plans) holds its intent in `plan` (its own
/// where the plan leaves it out) for `hold_for` from now, capped by its own, and is re-planned.
fn hold(agents: &mut [Agent], scene: &Scene, members: &[usize], plan: &JointPlan, hold_for: f64) {
    hold_as(agents, scene, members, plan, hold_for, false);
}

fn hold_as(agents: &mut [Agent], scene: &Scene, members: &[usize], plan: &JointPlan, hold_for: f64, interim: bool) {
    let (t, dp) = (scene.t, &scene.config.drive);
    for &k in members {
        let Some(pred) = agents[k].prediction else { continue };
        if agents[k].adversary {
            continue;
        }
        let own = pred.intent.speed;
        let intent = plan.get(agents[k].actor).unwrap_or(own);
        let ag = &mut agents[k];
        ag.hold = Some(Hold { interim, ..Hold::new(intent, t + hold_for, dp.conflict.hold_max_extension_s) });
        ag.intent = intent.min(own);
        plan_into(&scene.cavs[k].route, &pred.planner, ag.intent, &dp.planner, &mut ag.plan);
    }
}

/// [`hold`] for an interim plan, which never loosens a plan that arrived for another conflict:
/// a member still holding an arrived plan's intent keeps it where the interim plan would let it
/// go faster (the group was formed on the plans the members drive; releasing a member held for
/// a vehicle outside the group could send it into that vehicle). Returns the plan as held.
fn hold_interim(agents: &mut [Agent], scene: &Scene, members: &[usize], plan: &JointPlan, hold_for: f64) -> JointPlan {
    let t = scene.t;
    let mut held = plan.clone();
    let mut free = Vec::with_capacity(members.len());
    for &k in members {
        let ag = &agents[k];
        match ag.hold.filter(|h| !h.interim && h.until > t) {
            Some(h) if plan.get(ag.actor).is_none_or(|i| i > h.intent) => {
                held.0.insert(ag.actor, h.intent);
            }
            _ => free.push(k),
        }
    }
    hold_as(agents, scene, &free, plan, hold_for, true);
    held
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
            lateral: 0.0,
            adversary: false,
            claim: None,
            claimed: None,
            untrusted: Vec::new(),
            external: None,
        }
    }

    fn edge(i: usize, j: usize, safety: f64) -> ConflictEdge {
        ConflictEdge { i, j, safety, approach: Approach { d_min: 1.0, index: 5, point: Vec2::new(0.0, 0.0) } }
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
        let never = Arrival::new(9.0, None, JointPlan::default(), None);
        n.pending.push(Pending {
            record: 0,
            members: vec![1],
            arrivals: vec![never],
            deadline: 9.0,
            hold_for: 1.0,
            started: 0.0,
        });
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
        let planner = negotiation_planner(&config.drive);
        let scene = Scene {
            world: &world,
            cavs: &cavs,
            active: &active,
            perception: &perception,
            config: &config,
            planner: &planner,
            t,
        };
        let r = request(&scene, &agents, &[0, 1], 0, Vec::new());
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
        // The time budget every model call's deadline follows (lmin's `deadline`) is set only
        // where wall time is the negotiation's time: the time to the closest approach.
        assert_eq!(config.latency.mode, LatencyMode::Modelled, "the default");
        assert_eq!(request(&scene, &agents, &[0, 1], 0, vec![edge(0, 1, 0.2)]).budget_s, None);
        for (mode, budget) in [(LatencyMode::Ideal, None), (LatencyMode::Realtime, Some(5.0 * planner.step_s))] {
            let mut config = config.clone();
            config.latency.mode = mode;
            let scene = Scene { config: &config, ..scene };
            let r = request(&scene, &agents, &[0, 1], 0, vec![edge(0, 1, 0.2)]);
            assert_eq!(r.budget_s, budget, "{mode:?}");
        }
        // No conflict left: no closest approach, no budget.
        let mut realtime = config.clone();
        realtime.latency.mode = LatencyMode::Realtime;
        let scene = Scene { config: &realtime, ..scene };
        assert_eq!(request(&scene, &agents, &[0, 1], 0, Vec::new()).budget_s, None);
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
        let c = Coordination {
            plan: JointPlan::default(),
            transcript: serde_json::Value::Null,
            stats: Some(stats),
            rounds: Vec::new(),
        };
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

    /// A coordinator that answers every group with fixed intents (by member order) and figures,
    /// and with the given earlier rounds' plans (intents, figures).
    struct Stub {
        intents: Vec<SpeedIntent>,
        stats: NegotiationStats,
        rounds: Vec<(Vec<SpeedIntent>, NegotiationStats)>,
    }

    fn joint(request: &NegotiationRequest, intents: &[SpeedIntent]) -> JointPlan {
        JointPlan(request.members.iter().zip(intents).map(|(m, &i)| (m.vehicle, i)).collect())
    }

    impl Coordinator for Stub {
        fn name(&self) -> &str {
            "stub"
        }
        fn coordinate(&mut self, request: &NegotiationRequest) -> Option<Coordination> {
            let mut rounds: Vec<colmin_negotiate::RoundPlan> = self
                .rounds
                .iter()
                .enumerate()
                .map(|(r, (i, st))| colmin_negotiate::RoundPlan {
                    round: r,
                    plan: joint(request, i),
                    stats: st.clone(),
                    wall_s: 0.0,
                })
                .collect();
            let last = rounds.len();
            rounds.push(colmin_negotiate::RoundPlan {
                round: last,
                plan: joint(request, &self.intents),
                stats: self.stats.clone(),
                wall_s: 0.0,
            });
            let plan = joint(request, &self.intents);
            Some(Coordination { plan, transcript: serde_json::Value::Null, stats: Some(self.stats.clone()), rounds })
        }
    }

    /// Figures whose modelled latency (120 completion tokens/s by default) is `s` seconds.
    fn taking(s: f64) -> NegotiationStats {
        NegotiationStats {
            negotiations: 1,
            rounds: 1,
            critical_completion_tokens: (s * 120.0) as u64,
            ..Default::default()
        }
    }

    /// The CAVs of a suite route (`ic_straight_straight_01`'s two by default) driven to their
    /// first conflict.
    struct Crossing {
        world: World,
        cavs: Vec<CavSlot>,
        agents: Vec<Agent>,
        perception: Perception,
        link: V2xLink,
        active: Vec<usize>,
        config: Config,
        planner: colmin_drive::planner::PlannerParams,
    }

    impl Crossing {
        fn new(config: Config) -> (Crossing, ConflictGroup) {
            Crossing::on("ic_straight_straight_01", config)
        }

        fn on(route: &str, config: Config) -> (Crossing, ConflictGroup) {
            let sc = colmin_sim::suite::Source::Builtin.find(route).unwrap();
            let colmin_sim::scenario::Episode { world, cavs, .. } =
                sc.instantiate_with(colmin_sim::Traffic::None, 0, config.sim.clone()).unwrap();
            let agents = super::super::agent::spawn(&world, &cavs, &config);
            let active = (0..cavs.len()).collect();
            let link = V2xLink::new(V2xParams::default(), 0, 0.2);
            let planner = negotiation_planner(&config.drive);
            let mut c =
                Crossing { world, cavs, agents, perception: Perception::default(), link, active, config, planner };
            for _ in 0..40 {
                c.perceive_and_plan();
                if let Some(g) = detect(&c.agents, &c.active, &c.cavs, &c.config.drive).into_iter().next() {
                    return (c, g);
                }
                c.step();
            }
            panic!("no conflict detected");
        }

        fn perceive_and_plan(&mut self) {
            let t = self.world.time();
            let ids: Vec<ActorId> = self.cavs.iter().map(|c| c.actor).collect();
            self.perception.update_over(&mut self.world, &ids, &self.config.sensor, &mut self.link, t);
            super::super::intents::own_intents_and_plans(
                &self.world,
                &self.cavs,
                &mut self.agents,
                &self.active,
                &self.perception,
                &mut Vec::new(),
                &self.config.drive,
                t,
            );
        }

        /// One control period of the world (the CAVs' controls as they were), then this control
        /// step's perception, intents and plans.
        fn step(&mut self) {
            let control_dt = self.config.sim.dt * self.config.sim.control_period as f64;
            super::super::control::control_all(
                &mut self.world,
                &self.cavs,
                &mut self.agents,
                &self.active,
                &self.perception,
                &self.config.drive,
                control_dt,
                None,
            );
            for _ in 0..self.config.sim.control_period {
                self.world.step();
                for (k, ag) in self.agents.iter_mut().enumerate() {
                    let pos = self.world.actor(ag.actor).pos;
                    let pr = ag.tracker.project(&self.cavs[k].route, pos);
                    (ag.s, ag.lateral) = (pr.s, pr.lateral);
                }
            }
        }

        /// This control step's scene, beside the agents and the link it does not hold.
        fn parts(&mut self) -> (Scene<'_>, &mut [Agent], &mut V2xLink) {
            let t = self.world.time();
            let scene = Scene {
                world: &self.world,
                cavs: &self.cavs,
                active: &self.active,
                perception: &self.perception,
                config: &self.config,
                planner: &self.planner,
                t,
            };
            (scene, &mut self.agents, &mut self.link)
        }

        fn coordinate(&mut self, n: &mut Negotiations, g: &ConflictGroup, c: &mut dyn Coordinator) {
            let (scene, agents, link) = self.parts();
            n.coordinate_group(g, &scene, agents, c, link);
        }

        /// The next control step's stages up to "apply".
        fn next_step(&mut self, n: &mut Negotiations) {
            self.step();
            self.perceive_and_plan();
            let (scene, agents, _) = self.parts();
            n.apply_arrived(&scene, agents);
        }

        fn held(&self) -> Vec<Option<SpeedIntent>> {
            self.agents.iter().map(|a| a.hold.map(|h| h.intent)).collect()
        }
    }

    fn modelled(interim: Interim, apply: ApplyMode) -> Config {
        let mut config = Config::default();
        config.latency.mode = LatencyMode::Modelled;
        config.negotiation.interim = interim;
        config.negotiation.apply = apply;
        config
    }

    /// A member's position, speed and arc length in a request.
    type MemberState = (colmin_sim::Vec2, f64, f64);

    /// A [`Stub`] that also records what each request it was given says of its members: its
    /// time, and each member's state.
    struct Seeing {
        stub: Stub,
        seen: Vec<(f64, Vec<MemberState>)>,
        /// What its `calls_models` says.
        models: bool,
    }

    impl Coordinator for Seeing {
        fn name(&self) -> &str {
            "seeing"
        }
        fn coordinate(&mut self, request: &NegotiationRequest) -> Option<Coordination> {
            self.seen.push((request.time, request.members.iter().map(|m| (m.pos, m.speed, m.planner.s)).collect()));
            self.stub.coordinate(request)
        }
        fn calls_models(&self) -> bool {
            self.models
        }
    }

    fn on_states(states: NegotiateOn, mode: LatencyMode) -> Config {
        let mut config = modelled(Interim::Rule, ApplyMode::Final);
        config.latency.mode = mode;
        config.negotiation.states = states;
        config
    }

    #[test]
    fn on_arrival_states_a_negotiation_is_held_on_the_members_driven_ahead_under_the_interim_order() {
        use SpeedIntent::{Faster, Stop};
        let seeing = || Seeing {
            stub: Stub { intents: vec![Faster, Faster], stats: taking(10.0), rounds: Vec::new() },
            seen: Vec::new(),
            models: true,
        };
        // On the states at detection: the request is the group as detected.
        let (mut x, g) = Crossing::new(on_states(NegotiateOn::Detection, LatencyMode::Modelled));
        let t = x.world.time();
        let now: Vec<(f64, f64)> = x.agents.iter().map(|a| (x.world.actor(a.actor).speed, a.s)).collect();
        let mut n = Negotiations::new(LatencyMode::Modelled, &x.config);
        let mut c = seeing();
        x.coordinate(&mut n, &g, &mut c);
        assert_eq!(c.seen[0].0, t);
        for (k, &(_, v, s)) in c.seen[0].1.iter().enumerate() {
            assert!((v - now[k].0).abs() < 1e-9 && (s - x.agents[k].prediction.unwrap().planner.s).abs() < 1e-9);
        }
        assert_eq!(n.records[0].ahead_s, 0.0);

        // On the states at arrival: the nominal first round (2 calls, 800 + 230 tokens: 2.06 s
        // under the default profile) ahead, to the planner's step: 2.0 s.
        let (mut x, g) = Crossing::new(on_states(NegotiateOn::Arrival, LatencyMode::Modelled));
        let mut n = Negotiations::new(LatencyMode::Modelled, &x.config);
        let mut c = seeing();
        x.coordinate(&mut n, &g, &mut c);
        let (time, members) = &c.seen[0];
        assert!((time - t - 2.0).abs() < 1e-9, "{time}");
        assert_eq!(n.records[0].ahead_s, 2.0);
        // The interim order (what the members hold now) is what they were driven ahead under:
        // the one that stops has stopped, short of where the one that goes has got to.
        let held: Vec<SpeedIntent> = x.held().iter().map(|h| h.expect("held")).collect();
        let (stopper, goer) = if held[0] == Stop { (0, 1) } else { (1, 0) };
        assert_eq!(held[goer], Faster);
        assert!(members[stopper].1 < 0.1, "stopped: {:?}", members[stopper]);
        let advanced = |k: usize| members[k].2 - x.agents[k].prediction.unwrap().planner.s;
        assert!(advanced(goer) > 0.95 * 2.0 * now[goer].0, "{} at {} m/s", advanced(goer), now[goer].0);
        assert!(advanced(stopper) > 0.0 && advanced(stopper) < now[stopper].0 * 2.0, "{}", advanced(stopper));
        let pos = x.world.actor(x.agents[goer].actor).pos;
        assert!(members[goer].0.dist(pos) > 10.0, "the position moved with the arc length");
        // The plan is still of use until the closest approach of the conflict as detected.
        let useful = closest_approach_s(&edges_among(&g, &x.active, &[0, 1]), &x.planner);
        assert!((n.pending[0].deadline - (t + useful)).abs() < 1e-9);
        // The judge watches what happened from the time the states were predicted for.
        assert_eq!(n.realised.samples_of(0), Some(vec![0, 0]));
        loop {
            x.step();
            x.perceive_and_plan();
            n.realised.sample(&x.world);
            let taken = n.realised.samples_of(0).unwrap_or_default();
            if x.world.time() < t + 2.0 - 1e-9 {
                assert_eq!(taken, vec![0, 0], "at {}", x.world.time());
            } else {
                assert_eq!(taken, vec![1, 1], "at {}", x.world.time());
                break;
            }
        }

        // No time passes (ideal latency, no V2X delay): nothing to predict.
        let (mut x, g) = Crossing::new(on_states(NegotiateOn::Arrival, LatencyMode::Ideal));
        let mut n = Negotiations::new(LatencyMode::Ideal, &x.config);
        let mut c = seeing();
        x.coordinate(&mut n, &g, &mut c);
        assert_eq!((c.seen[0].0, n.records[0].ahead_s), (t, 0.0));
    }

    #[test]
    fn on_arrival_states_the_prediction_is_capped_rounded_and_left_out_for_methods_without_model_calls() {
        use SpeedIntent::Faster;
        let seeing = |models| Seeing {
            stub: Stub { intents: vec![Faster, Faster], stats: taking(10.0), rounds: Vec::new() },
            seen: Vec::new(),
            models,
        };
        let ahead = |config: Config, models: bool, delay_s: f64| {
            let (mut x, g) = Crossing::new(config);
            x.link = V2xLink::new(V2xParams { negotiation_delay_s: delay_s, ..V2xParams::default() }, 0, 0.2);
            let t = x.world.time();
            let mut n = Negotiations::new(x.config.latency.mode, &x.config);
            let mut c = seeing(models);
            x.coordinate(&mut n, &g, &mut c);
            let useful = closest_approach_s(&edges_among(&g, &x.active, &[0, 1]), &x.planner);
            assert!((c.seen[0].0 - t - n.records[0].ahead_s).abs() < 1e-9, "the request's time says how far ahead");
            (n.records[0].ahead_s, useful)
        };
        let arrival = on_states(NegotiateOn::Arrival, LatencyMode::Modelled);
        assert_eq!(ahead(arrival.clone(), true, 0.0).0, 2.0);
        // A method whose plans come from no model call (`rule`, `search`): nothing predicted.
        assert_eq!(ahead(arrival.clone(), false, 0.0).0, 0.0);
        // A first round longer than the plan is of use: no further than the closest approach.
        let mut slow = arrival.clone();
        slow.latency.decode_tokens_per_s = 10.0;
        let (a, useful) = ahead(slow, true, 0.0);
        assert!(useful < 23.0 && (a - useful).abs() < 1e-9, "{a} against {useful}");
        // Under ideal latency only the V2X round trip passes: 0.2 s to the planner's step; a
        // 0.04 s one is under half a step, and nothing is predicted.
        let ideal = on_states(NegotiateOn::Arrival, LatencyMode::Ideal);
        assert!((ahead(ideal.clone(), true, 0.1).0 - 0.2).abs() < 1e-9);
        assert_eq!(ahead(ideal, true, 0.02).0, 0.0);
    }

    #[test]
    fn driven_ahead_objects_move_at_constant_velocity_and_the_gap_to_the_vehicle_ahead_follows() {
        use colmin_sim::observation::ObservedObject;
        let (mut x, g) = Crossing::new(on_states(NegotiateOn::Arrival, LatencyMode::Modelled));
        let edges = edges_among(&g, &x.active, &[0, 1]);
        let (scene, agents, _) = x.parts();
        let mut r = request(&scene, agents, &[0, 1], 0, edges);
        let object = |id, kind, speed| ObservedObject {
            id: ActorId(id),
            kind,
            pos: colmin_sim::Vec2::new(100.0, 50.0),
            heading: std::f64::consts::FRAC_PI_2,
            speed,
            length: 4.5,
            width: 1.8,
            range: 20.0,
        };
        let seen = [object(90, colmin_sim::ActorKind::Vehicle, 3.0), object(91, colmin_sim::ActorKind::Static, 0.0)];
        r.members[0].observation = &seen;
        r.members[0].planner.leader = Some(colmin_drive::planner::Leader { gap: 30.0, speed: 3.0 });
        let before = r.members[0].planner.s;
        let a = Ahead::new(&r, &JointPlan::default(), 10, &Bodies::default());
        let moved = &a.observations[0];
        assert!((moved[0].pos.x - 100.0).abs() < 1e-9 && (moved[0].pos.y - 56.0).abs() < 1e-9, "{:?}", moved[0].pos);
        assert_eq!(moved[1].pos, colmin_sim::Vec2::new(100.0, 50.0), "a static object stays");
        let driven = a.planners[0].s - before;
        assert!(driven > 1.0);
        let leader = a.planners[0].leader.expect("still ahead");
        assert!((leader.gap - (30.0 + 3.0 * 2.0 - driven)).abs() < 1e-9 && leader.speed == 3.0, "{leader:?}");
        // The other member saw no such object, and has no vehicle ahead.
        assert!(a.planners[1].leader.is_none() && a.observations[1].iter().all(|o| o.id.0 < 90));
    }

    #[test]
    fn the_expected_first_round_is_the_last_measured_one_of_a_group_as_large() {
        use SpeedIntent::Faster;
        let config = on_states(NegotiateOn::Arrival, LatencyMode::Modelled);
        let link = V2xLink::new(V2xParams::default(), 0, 0.2);
        let mut n = Negotiations::new(LatencyMode::Modelled, &config);
        // Before any: the nominal round on the profile, 2 x 0.05 + 800 / 20,000 + 230 / 120.
        let nominal = 0.1 + 800.0 / 20_000.0 + 230.0 / 120.0;
        assert!((n.expected_round_s(2, &config, &link) - nominal).abs() < 1e-9);
        // Under realtime too: wall time is unknown before a call, the profile's is taken.
        let realtime = Negotiations::new(LatencyMode::Realtime, &config);
        assert!((realtime.expected_round_s(2, &config, &link) - nominal).abs() < 1e-9);
        // After a negotiation of two whose first round took 1.5 s (and the whole 4 s).
        let (mut x, g) = Crossing::new(config.clone());
        let mut stub = Stub {
            intents: vec![Faster, Faster],
            stats: taking(4.0),
            rounds: vec![(vec![Faster, Faster], taking(1.5))],
        };
        x.coordinate(&mut n, &g, &mut stub);
        assert!((n.expected_round_s(2, &config, &link) - 1.5).abs() < 1e-9);
        assert!((n.expected_round_s(3, &config, &link) - nominal).abs() < 1e-9, "another size: nominal");
        // Under ideal latency only the V2X delay passes, there and back.
        let slow = V2xLink::new(V2xParams { negotiation_delay_s: 0.1, ..V2xParams::default() }, 0, 0.2);
        let ideal = Negotiations::new(LatencyMode::Ideal, &config);
        assert!((ideal.expected_round_s(2, &config, &slow) - 0.2).abs() < 1e-9);
        assert_eq!(ideal.expected_round_s(2, &config, &link), 0.0);
    }

    #[test]
    fn while_a_negotiation_is_pending_its_members_hold_the_interim_plan() {
        use SpeedIntent::{Faster, Stop};
        for (interim, want) in [
            (Interim::Rule, None),
            (Interim::Yield, Some(vec![Some(Stop), Some(Stop)])),
            (Interim::Own, Some(vec![None, None])),
        ] {
            let (mut x, g) = Crossing::new(modelled(interim, ApplyMode::Final));
            let mut n = Negotiations::new(LatencyMode::Modelled, &x.config);
            let mut stub = Stub { intents: vec![Faster, Faster], stats: taking(10.0), rounds: Vec::new() };
            x.coordinate(&mut n, &g, &mut stub);
            assert!(n.is_pending(0) && n.is_pending(1), "{interim:?}: the plan is 10 s away");
            let held = x.held();
            match want {
                Some(w) => assert_eq!(held, w, "{interim:?}"),
                None => {
                    // The rule order: one goes, the other stops, each computed by the member alone.
                    let mut h: Vec<SpeedIntent> = held.iter().map(|h| h.expect("held")).collect();
                    h.sort();
                    assert_eq!(h, vec![Stop, Faster]);
                    assert_eq!(n.records[0].interim.len(), 2);
                    let stopper = held.iter().position(|h| *h == Some(Stop)).unwrap();
                    assert_eq!(x.agents[stopper].intent, Stop, "re-planned at once");
                }
            }
            // Still pending a control step later, the holds are kept.
            x.next_step(&mut n);
            assert_eq!(x.held(), held, "{interim:?}");
            assert!(n.records[0].arrivals.is_empty());
        }
    }

    #[test]
    fn the_interim_plan_is_recomputed_once_per_cool_down_while_the_negotiation_is_pending() {
        use SpeedIntent::Faster;
        let (mut x, g) = Crossing::new(modelled(Interim::Rule, ApplyMode::Final));
        let mut n = Negotiations::new(LatencyMode::Modelled, &x.config);
        let mut stub = Stub { intents: vec![Faster, Faster], stats: taking(10.0), rounds: Vec::new() };
        x.coordinate(&mut n, &g, &mut stub);
        let t0 = x.world.time();
        let until0 = x.agents[0].hold.map(|h| h.until).expect("held");
        assert_eq!(n.interim_at.get(&0).map(|e| e.0), Some(t0));
        // Within the cool-down the group's interim plan stands as it was computed.
        x.next_step(&mut n);
        x.coordinate(&mut n, &g, &mut stub);
        assert_eq!(n.interim_at.get(&0).map(|e| e.0), Some(t0), "not recomputed within the cool-down");
        assert_eq!(n.records.len(), 1, "no second negotiation while the first is pending");
        // Once the cool-down has passed it is computed afresh from the state as it is, and held
        // from then on.
        while x.world.time() - t0 < x.config.drive.conflict.cooldown_s - 1e-9 {
            x.next_step(&mut n);
        }
        x.coordinate(&mut n, &g, &mut stub);
        let t1 = x.world.time();
        assert!(n.is_pending(0) && n.records.len() == 1);
        assert_eq!((n.interim_at.get(&0).map(|e| e.0), n.interim_at.get(&1).map(|e| e.0)), (Some(t1), Some(t1)));
        assert!(x.agents[0].hold.map(|h| h.until).expect("held") > until0 + 0.5);
    }

    #[test]
    fn a_pending_group_that_gains_a_partner_gets_its_interim_plan_recomputed_at_once() {
        use SpeedIntent::Faster;
        // The three CAVs of `ic_opposite_lane_01`, in one group: its negotiation starts with
        // the group of its first edge's two (as detection finds it when the third is further).
        let (mut x, all) = Crossing::on("ic_opposite_lane_01", modelled(Interim::Rule, ApplyMode::Final));
        assert_eq!((x.active.len(), all.members.len()), (3, 3), "{all:?}");
        let first = all.edges[0];
        let (a, b) = (first.i, first.j);
        let c = (0..3).find(|&k| k != a && k != b).unwrap();
        let g = ConflictGroup { members: vec![a, b], edges: vec![first] };
        let mut n = Negotiations::new(LatencyMode::Modelled, &x.config);
        let mut stub = Stub { intents: vec![Faster, Faster, Faster], stats: taking(10.0), rounds: Vec::new() };
        x.coordinate(&mut n, &g, &mut stub);
        let t0 = x.world.time();
        assert_eq!(n.interim_at.get(&a), Some(&(t0, vec![a, b])));
        // A control step later, within the cool-down: the same group keeps its interim plan.
        x.next_step(&mut n);
        x.coordinate(&mut n, &g, &mut stub);
        assert_eq!(n.interim_at.get(&a).map(|e| e.0), Some(t0));
        // The group gains the third CAV (an edge to it, as detection would find it): the interim
        // plan is computed afresh at once, with it, for the waiting members and the newcomer.
        x.coordinate(&mut n, &all, &mut stub);
        let t1 = x.world.time();
        assert!(t1 - t0 < x.config.drive.conflict.cooldown_s - 1e-9);
        for k in [a, b, c] {
            assert_eq!(n.interim_at.get(&k), Some(&(t1, vec![0, 1, 2])), "member {k}");
        }
        assert!(x.agents[c].hold.is_some(), "the newcomer drives the group's interim plan");
        assert_eq!(n.records.len(), 1, "no second negotiation while the first is pending");
    }

    #[test]
    fn an_interim_plan_never_releases_a_member_held_by_a_plan_that_arrived_for_another_conflict() {
        use SpeedIntent::{Faster, Stop};
        // `lm_left_right_01` (seed 1, at 240 completion tokens/s): cav1, held STOP by the plan
        // of its conflict with cav2, was sent FASTER by the interim order of its next group
        // (with cav3, cav2 outside it) and drove into cav2 while that negotiation was pending.
        let mut released = 0;
        for k in 0..2 {
            let (mut x, g) = Crossing::new(modelled(Interim::Rule, ApplyMode::Final));
            let t = x.world.time();
            x.agents[k].hold = Some(Hold::new(Stop, t + 5.0, 0.0));
            let order = {
                let (scene, agents, _) = x.parts();
                let members: Vec<usize> = g.members.iter().map(|&slot| scene.active[slot]).collect();
                interim_plan(Interim::Rule, &scene, agents, &members, &edges_among(&g, scene.active, &members))
            };
            let mut n = Negotiations::new(LatencyMode::Modelled, &x.config);
            let mut stub = Stub { intents: vec![Faster, Faster], stats: taking(10.0), rounds: Vec::new() };
            x.coordinate(&mut n, &g, &mut stub);
            let (held, other) = (x.agents[k].hold.expect("held"), x.agents[1 - k].hold.expect("held"));
            assert!(other.interim, "the other member drives the interim plan");
            assert_eq!(held.intent, Stop, "{k}");
            if order.get(x.agents[k].actor) == Some(Faster) {
                // Kept: the arrived plan's hold as it was, not the interim plan's FASTER.
                released += 1;
                assert!(!held.interim && (held.until - (t + 5.0)).abs() < 1e-9, "{k}: {held:?}");
            } else {
                assert!(held.interim, "{k}: an interim STOP is no loosening: it replaces the hold");
            }
            // The record says what the members hold.
            assert_eq!(n.records[0].interim.get(&x.cavs[k].name), Some(&Stop));
        }
        assert_eq!(released, 1, "in one of the two the interim order would have sent the held member first");
        // A hold that has run out, and an interim plan's own, are replaced as before.
        let (mut x, g) = Crossing::new(modelled(Interim::Rule, ApplyMode::Final));
        let t = x.world.time();
        x.agents[0].hold = Some(Hold::new(Stop, t, 0.0));
        x.agents[1].hold = Some(Hold { interim: true, ..Hold::new(Stop, t + 5.0, 0.0) });
        let mut n = Negotiations::new(LatencyMode::Modelled, &x.config);
        let mut stub = Stub { intents: vec![Faster, Faster], stats: taking(10.0), rounds: Vec::new() };
        x.coordinate(&mut n, &g, &mut stub);
        assert!(x.agents.iter().all(|a| a.hold.is_some_and(|h| h.interim)), "both drive the interim plan");
        let mut h: Vec<SpeedIntent> = x.held().into_iter().map(|h| h.expect("held")).collect();
        h.sort();
        assert_eq!(h, vec![Stop, Faster]);
    }

    #[test]
    fn the_interim_order_sends_a_cav_that_can_no_longer_stop_first() {
        use SpeedIntent::{Faster, Stop};
        let (mut x, g) = Crossing::new(modelled(Interim::Rule, ApplyMode::Final));
        let (scene, agents, _) = x.parts();
        let members: Vec<usize> = g.members.iter().map(|&slot| scene.active[slot]).collect();
        let mut r = request(&scene, agents, &members, 0, g.edges.clone());
        let point = r.worst_edge().unwrap().approach.point;
        let d: Vec<f64> = r.members.iter().map(|m| distance_to_point(m, point)).collect();
        let (near, far) = if d[0] <= d[1] { (0, 1) } else { (1, 0) };
        let ids: Vec<ActorId> = r.members.iter().map(|m| m.vehicle).collect();
        let order = |r: &NegotiationRequest| {
            let p = interim_order(r).unwrap();
            (p.get(ids[near]), p.get(ids[far]))
        };
        // Neither committed: the nearest goes first, as in the `rule` baseline.
        r.members[near].speed = 0.0;
        r.members[far].speed = 0.0;
        assert_eq!(order(&r), (Some(Faster), Some(Stop)));
        // The farther one too fast to stop before the point at 5 m/s^2: it goes first; the
        // `rule` baseline still sends the nearest.
        r.members[far].speed = (2.0 * COMMITTED_DECEL * d[far]).sqrt() + 0.1;
        assert!(!committed(&r.members[near], point) && committed(&r.members[far], point));
        assert_eq!(order(&r), (Some(Stop), Some(Faster)));
        let rule = colmin_negotiate::NearestGoesFirst::default().coordinate(&r).unwrap().plan;
        assert_eq!((rule.get(ids[near]), rule.get(ids[far])), (Some(Faster), Some(Stop)));
        // Both committed: the nearer of them.
        r.members[near].speed = (2.0 * COMMITTED_DECEL * d[near]).sqrt() + 0.1;
        assert_eq!(order(&r), (Some(Faster), Some(Stop)));
        // Just able to stop: not committed.
        r.members[near].speed = 0.0;
        r.members[far].speed = (2.0 * COMMITTED_DECEL * d[far]).sqrt() - 0.1;
        assert_eq!(order(&r), (Some(Faster), Some(Stop)));
    }

    #[test]
    fn a_conflict_beyond_the_planners_horizon_is_found_by_the_lookahead_and_negotiated_without_an_interim_plan() {
        use SpeedIntent::Faster;
        let mut config = modelled(Interim::Rule, ApplyMode::Final);
        let (plain, g_plain) = Crossing::new(config.clone());
        config.drive.conflict.lookahead_s = 8.0;
        let (mut x, g) = Crossing::new(config);
        let horizon = x.config.drive.planner.waypoints;
        assert_eq!(x.planner.waypoints, 40);
        // Found earlier, and only beyond the planner's horizon.
        assert!(x.world.time() < plain.world.time() - 1.0, "{} vs {}", x.world.time(), plain.world.time());
        assert!(is_far(&g, &x.config.drive.planner) && !is_far(&g_plain, &plain.config.drive.planner));
        assert!(g.edges.iter().all(|e| e.approach.index >= horizon));
        let mut n = Negotiations::new(LatencyMode::Modelled, &x.config);
        let mut stub = Stub { intents: vec![Faster, Faster], stats: taking(10.0), rounds: Vec::new() };
        x.coordinate(&mut n, &g, &mut stub);
        assert!(n.is_pending(0) && n.is_pending(1));
        assert_eq!(x.held(), vec![None, None], "its members keep their own plans");
        assert!(n.records[0].interim.is_empty());
        // Once the conflict is within the planner's horizon, the group is near: the waiting
        // members drive the interim plan.
        let mut g = g;
        for _ in 0..60 {
            x.next_step(&mut n);
            if let Some(found) = detect(&x.agents, &x.active, &x.cavs, &x.config.drive)
                .into_iter()
                .next()
                .filter(|g| !is_far(g, &x.config.drive.planner))
            {
                g = found;
                break;
            }
        }
        assert!(!is_far(&g, &x.config.drive.planner), "the conflict came within the horizon");
        x.coordinate(&mut n, &g, &mut stub);
        assert!(x.held().iter().all(|h| h.is_some()), "{:?}", x.held());
        assert_eq!(n.records.len(), 1);
    }

    #[test]
    fn a_late_plan_that_reverses_the_order_the_members_drive_is_refused_unless_told_to_apply_it() {
        use SpeedIntent::{Faster, Slower, Stop};
        for reversal in [LateReversal::Refuse, LateReversal::Apply] {
            let mut config = modelled(Interim::Rule, ApplyMode::Final);
            config.negotiation.late_reversal = reversal;
            let (mut x, g) = Crossing::new(config);
            let mut n = Negotiations::new(LatencyMode::Modelled, &x.config);
            // The rule order first (one goes, one stops), then a plan that swaps it, arriving
            // after a quarter of a second.
            let mut probe = Stub { intents: vec![Faster, Faster], stats: taking(10.0), rounds: Vec::new() };
            let (mut y, gy) = Crossing::new(x.config.clone());
            let mut ny = Negotiations::new(LatencyMode::Modelled, &y.config);
            y.coordinate(&mut ny, &gy, &mut probe);
            let interim = y.held();
            let reversed: Vec<SpeedIntent> =
                interim.iter().map(|h| if *h == Some(Stop) { Faster } else { Slower }).collect();
            let mut stub = Stub { intents: reversed.clone(), stats: taking(0.25), rounds: Vec::new() };
            x.coordinate(&mut n, &g, &mut stub);
            assert_eq!(x.held(), interim, "{reversal:?}: the interim rule order first");
            for _ in 0..3 {
                x.next_step(&mut n);
            }
            let r = &n.records[0];
            assert_eq!(r.arrivals.len(), 1, "{reversal:?}");
            let why = r.not_executed.as_deref().unwrap_or("");
            match reversal {
                LateReversal::Refuse => {
                    assert!(why.starts_with("reverses the order cav1 and cav2 drive"), "{why}");
                    assert_eq!(x.held(), interim, "the members keep the order they drive");
                    assert_eq!(n.refused_plans, 1);
                }
                LateReversal::Apply => {
                    assert_eq!(why, "", "applied");
                    assert_eq!(x.held(), reversed.iter().map(|&i| Some(i)).collect::<Vec<_>>());
                }
            }
        }
        // The pairs the check reads: one goes and the other yields, then the other way round.
        let (held, arriving) = (
            NamedPlan::from([("cav1".to_string(), Faster), ("cav2".to_string(), Stop)]),
            NamedPlan::from([("cav1".to_string(), Stop), ("cav2".to_string(), Faster)]),
        );
        assert_eq!(reversed_pair(&held, &arriving), Some(("cav1".into(), "cav2".into())));
        assert_eq!(reversed_pair(&arriving, &held), Some(("cav1".into(), "cav2".into())));
        // Both going, or only speeds changing on the same side, is no reversal.
        let keep_order = NamedPlan::from([("cav1".to_string(), SpeedIntent::Keep), ("cav2".to_string(), Slower)]);
        assert_eq!(reversed_pair(&held, &keep_order), None);
        let both_go = NamedPlan::from([("cav1".to_string(), Faster), ("cav2".to_string(), Faster)]);
        assert_eq!(reversed_pair(&held, &both_go), None);
    }

    /// When a hold that starts now ends if it is timed by the members' plans under `intents`
    /// (by member order; each capped by the member's own), as they stand now: their closest
    /// approach plus `hold_extra_s`.
    fn hold_end_under(x: &Crossing, intents: &[SpeedIntent]) -> f64 {
        let (dp, mut plans) = (&x.config.drive, Vec::new());
        for (k, ag) in x.agents.iter().enumerate() {
            let pred = ag.prediction.expect("predicted");
            let mut p = colmin_drive::planner::Plan::default();
            plan_into(&x.cavs[k].route, &pred.planner, intents[k].min(pred.intent.speed), &dp.planner, &mut p);
            plans.push(p);
        }
        let index = closest_approach(&plans[0], &plans[1]).map_or(0, |a| a.index);
        x.world.time() + (index + 1) as f64 * dp.planner.step_s + dp.conflict.hold_extra_s
    }

    #[test]
    fn a_late_plan_holds_until_the_closest_approach_of_the_members_own_plans_or_of_its_own() {
        use SpeedIntent::{Faster, Slower, Stop};
        // The interim rule order (one goes, one stops).
        let (mut y, gy) = Crossing::new(modelled(Interim::Rule, ApplyMode::Final));
        let mut ny = Negotiations::new(LatencyMode::Modelled, &y.config);
        y.coordinate(
            &mut ny,
            &gy,
            &mut Stub { intents: vec![Faster, Faster], stats: taking(10.0), rounds: Vec::new() },
        );
        let order: Vec<SpeedIntent> = y.held().iter().map(|h| h.expect("held")).collect();
        assert!(order.contains(&Stop) && order.contains(&Faster), "{order:?}");
        let reversed: Vec<SpeedIntent> = order.iter().map(|&i| if i == Stop { Faster } else { Slower }).collect();
        // Arriving 1 s later: the order the members already drive. Arriving 0.25 s later (and
        // applied, `late_reversal = "apply"`): the order reversed, which times a hold otherwise
        // than the plan the members hold does.
        let mut until = Vec::new();
        for (arriving, after_s) in [(&order, 1.0), (&reversed, 0.25)] {
            for late_hold in [LateHold::Own, LateHold::Plan] {
                let mut config = modelled(Interim::Rule, ApplyMode::Final);
                config.negotiation.late_hold = late_hold;
                config.negotiation.late_reversal = LateReversal::Apply;
                let (mut x, g) = Crossing::new(config);
                let mut n = Negotiations::new(LatencyMode::Modelled, &x.config);
                x.coordinate(
                    &mut n,
                    &g,
                    &mut Stub { intents: arriving.clone(), stats: taking(after_s), rounds: Vec::new() },
                );
                let mut held_before = x.held();
                while n.is_pending(0) {
                    held_before = x.held();
                    x.next_step(&mut n);
                }
                let case = format!("{late_hold:?}, arriving {arriving:?}");
                assert_eq!(n.records[0].not_executed, None, "{case}: applied");
                let hold = x.agents[0].hold.expect("held");
                assert!(!hold.interim, "{case}: {hold:?}");
                assert_eq!(x.held(), arriving.iter().map(|&i| Some(i)).collect::<Vec<_>>(), "{case}");
                let own: Vec<SpeedIntent> =
                    x.agents.iter().map(|a| a.prediction.expect("predicted").intent.speed).collect();
                let want = match late_hold {
                    LateHold::Own => hold_end_under(&x, &own),
                    LateHold::Plan => hold_end_under(&x, arriving),
                };
                assert!((hold.until - want).abs() < 1e-6, "{case}: held until {} for {want}", hold.until);
                if late_hold == LateHold::Plan && arriving == &reversed {
                    // Timed by the plan the members held before it arrived, the hold would end
                    // elsewhere.
                    let held: Vec<SpeedIntent> = held_before.iter().map(|h| h.expect("held")).collect();
                    assert_eq!(held, order, "the interim order was held");
                    assert!((hold_end_under(&x, &held) - want).abs() > 0.1, "{case}: {want}");
                }
                until.push(hold.until);
            }
        }
        // The member that has stood under the interim order is held no longer than its plan's
        // own closest approach says, where its own plan, from a standstill, meets the conflict
        // later.
        assert!(until[1] < until[0] - 0.2, "{until:?}");
    }

    #[test]
    fn an_arriving_plan_that_is_no_longer_safe_is_refused_with_its_reason() {
        use SpeedIntent::Faster;
        let (mut x, g) = Crossing::new(modelled(Interim::Rule, ApplyMode::Final));
        let mut n = Negotiations::new(LatencyMode::Modelled, &x.config);
        let mut stub = Stub { intents: vec![Faster, Faster], stats: taking(0.25), rounds: Vec::new() };
        x.coordinate(&mut n, &g, &mut stub);
        let interim = x.held();
        x.next_step(&mut n);
        x.next_step(&mut n);
        let r = &n.records[0];
        let why = r.not_executed.as_deref().unwrap_or("");
        assert!(why.starts_with("unsafe at arrival"), "{why}");
        assert_eq!((r.arrivals.len(), n.refused_plans, n.late_plans), (1, 1, 0));
        assert_eq!(x.held(), interim, "the interim plan is kept");
        assert!(!n.is_pending(0));
    }

    #[test]
    fn each_round_applies_round_1s_plan_before_the_final_one() {
        use SpeedIntent::{Faster, Stop};
        let (mut x, g) = Crossing::new(modelled(Interim::Rule, ApplyMode::EachRound));
        let mut n = Negotiations::new(LatencyMode::Modelled, &x.config);
        let mut stub =
            Stub { intents: vec![Faster, Stop], stats: taking(10.0), rounds: vec![(vec![Stop, Stop], taking(0.25))] };
        x.coordinate(&mut n, &g, &mut stub);
        x.next_step(&mut n);
        x.next_step(&mut n);
        assert_eq!(x.held(), vec![Some(Stop), Some(Stop)], "round 1's plan took effect");
        let r = &n.records[0];
        assert_eq!(r.arrivals, vec![ArrivalRecord { time_s: r.arrivals[0].time_s, round: Some(1), refused: None }]);
        assert!(n.is_pending(0), "the final plan is still on its way");
        // With `final`, nothing takes effect before the final plan.
        let (mut x, g) = Crossing::new(modelled(Interim::Rule, ApplyMode::Final));
        let mut n = Negotiations::new(LatencyMode::Modelled, &x.config);
        x.coordinate(&mut n, &g, &mut stub);
        let interim = x.held();
        x.next_step(&mut n);
        x.next_step(&mut n);
        assert_eq!(x.held(), interim);
    }

    #[test]
    fn a_negotiation_whose_every_call_fell_back_keeps_the_interim_plan_even_in_ideal_mode() {
        use SpeedIntent::Keep;
        let (mut x, g) = Crossing::new(modelled(Interim::Rule, ApplyMode::Final));
        x.config.latency.mode = LatencyMode::Ideal;
        let mut n = Negotiations::new(LatencyMode::Ideal, &x.config);
        let stats = NegotiationStats { all_failed: 1, ..taking(0.0) };
        let mut stub = Stub { intents: vec![Keep, Keep], stats, rounds: Vec::new() };
        x.coordinate(&mut n, &g, &mut stub);
        let r = &n.records[0];
        assert!(r.not_executed.as_deref().unwrap_or("").contains("every model call fell back"), "{r:?}");
        let interim: Vec<Option<SpeedIntent>> = x.cavs.iter().map(|c| r.interim.get(&c.name).copied()).collect();
        assert_eq!(x.held(), interim);
        assert!(x.held().iter().all(|h| *h != Some(Keep)), "{:?}", x.held());
        assert_eq!(n.refused_plans, 1);
    }

    #[test]
    fn a_plan_no_model_answer_is_behind_is_recorded_as_that_even_when_it_comes_too_late() {
        use SpeedIntent::Keep;
        // Every call fell back, and the negotiation took 5 s: past its conflict's closest
        // approach. The record says that the model did not help, and counts it as refused.
        let (mut x, g) = Crossing::new(modelled(Interim::Rule, ApplyMode::Final));
        let mut n = Negotiations::new(LatencyMode::Modelled, &x.config);
        let stats = NegotiationStats { all_failed: 1, ..taking(5.0) };
        let mut stub = Stub { intents: vec![Keep, Keep], stats, rounds: Vec::new() };
        x.coordinate(&mut n, &g, &mut stub);
        let interim = x.held();
        let mut steps = 0;
        while n.records[0].arrivals.is_empty() && steps < 40 {
            x.next_step(&mut n);
            steps += 1;
        }
        let r = &n.records[0];
        assert_eq!(r.arrivals.len(), 1, "{r:?}");
        assert_eq!(r.not_executed.as_deref(), Some("every model call fell back: no negotiated plan"), "{r:?}");
        assert_eq!((n.refused_plans, n.late_plans), (1, 0));
        // Nothing of the non-plan (KEEP, KEEP) is applied: by then the interim plan has run out.
        assert!(x.held().iter().all(|h| *h != Some(Keep)), "{:?} after {interim:?}", x.held());
    }

    #[test]
    fn an_unsafe_plan_negotiated_on_partial_answers_is_refused_even_when_safer_than_the_held_one() {
        use SpeedIntent::{Faster, Keep, Slower, Stop};
        // Members that hold nothing (`own`), in ideal mode: the plan arrives at once, and is
        // compared with their own intents.
        let mut config = modelled(Interim::Own, ApplyMode::Final);
        config.latency.mode = LatencyMode::Ideal;
        // A joint plan safer than their own intents but below the threshold, a few control
        // steps after detection (at detection the plans' safeties are all near 0 or 1).
        let intermediate = |x: &mut Crossing, g: &ConflictGroup| {
            let (scene, agents, _) = x.parts();
            let members: Vec<usize> = g.members.iter().map(|&slot| scene.active[slot]).collect();
            let req = request(&scene, agents, &members, 0, Vec::new());
            let mut ev = Evaluator::new(&req);
            let params = &scene.config.negotiation;
            let held = ev.evaluate(&held_names(agents, &scene, &members), params).safety;
            let names: Vec<String> = members.iter().map(|&k| scene.cavs[k].name.clone()).collect();
            let all = [Stop, Slower, Keep, Faster];
            let found = all.iter().flat_map(|&a| all.iter().map(move |&b| (a, b))).find_map(|(a, b)| {
                let named: NamedPlan = [(names[0].clone(), a), (names[1].clone(), b)].into_iter().collect();
                let s = ev.evaluate(&named, params).safety;
                (s > held + 0.01 && s < 0.74).then_some((a, b, s))
            });
            found.map(|(a, b, s)| ((a, b), held, s))
        };
        let (mut x, g) = Crossing::new(config.clone());
        let mut steps = 0;
        let (plan, held, safety) = loop {
            if let Some(found) = intermediate(&mut x, &g) {
                break found;
            }
            assert!(steps < 20, "no joint plan between the held plan's safety and the threshold");
            x.step();
            x.perceive_and_plan();
            steps += 1;
        };
        for fell_back in [false, true] {
            let (mut x, g) = Crossing::new(config.clone());
            for _ in 0..steps {
                x.step();
                x.perceive_and_plan();
            }
            let mut n = Negotiations::new(LatencyMode::Ideal, &x.config);
            let mut stats = taking(0.0);
            if fell_back {
                stats.fallbacks.insert("negotiator".into(), 1);
            }
            let mut stub = Stub { intents: vec![plan.0, plan.1], stats, rounds: Vec::new() };
            x.coordinate(&mut n, &g, &mut stub);
            let r = &n.records[0];
            let why = r.not_executed.as_deref().unwrap_or("");
            if fell_back {
                assert!(why.contains("calls of its negotiation fell back"), "{why} ({safety:.2} over {held:.2})");
                assert_eq!(x.held(), vec![None, None], "nothing applied: the members keep what they had");
            } else {
                assert_eq!(why, "", "safer than what they hold ({safety:.2} over {held:.2}): applied");
                assert_eq!(x.held(), vec![Some(plan.0), Some(plan.1)]);
            }
        }
    }

    #[test]
    fn the_counters_count_collisions_while_pending_and_plans_that_never_arrived_in_time() {
        use SpeedIntent::Keep;
        let sc = colmin_sim::suite::Source::Builtin.find("ic_straight_straight_01").unwrap();
        let run = |interim| {
            let config = modelled(interim, ApplyMode::Final);
            let mut stub = Stub { intents: vec![Keep, Keep], stats: taking(1000.0), rounds: Vec::new() };
            super::super::run_episode(&sc, colmin_sim::Traffic::None, &mut stub, 0, &config).unwrap()
        };
        let own = run(Interim::Own);
        assert!(own.collisions > 0 && own.pending_collisions == own.collisions, "{own:?}");
        assert_eq!(own.late_plans, own.negotiations);
        let rule = run(Interim::Rule);
        assert_eq!((rule.collisions, rule.pending_collisions), (0, 0));
        assert!(rule.late_plans >= 1);
        assert!(rule.records[0].not_executed.as_deref().unwrap_or("").contains("episode ended"));
    }

    #[test]
    fn a_model_whose_every_answer_is_garbage_gets_rule_level_safety() {
        let sc = colmin_sim::suite::Source::Builtin.find("ic_straight_straight_01").unwrap();
        let garbage: std::sync::Arc<dyn colmin_llm::ChatModel> =
            std::sync::Arc::new(colmin_llm::ScriptedModel::from_fn("garbage", |_| Ok("}{ not an answer".into())));
        let config = Config::default();
        let models = colmin_negotiate::RoleModels::all(garbage);
        let mut colmin = colmin_negotiate::ModelNegotiation::new(
            colmin_negotiate::Variant::Colmin,
            models,
            config.negotiation.clone(),
            0,
        );
        let r = super::super::run_episode(&sc, colmin_sim::Traffic::None, &mut colmin, 0, &config).unwrap();
        let st = r.process.clone().unwrap();
        assert!(st.all_failed > 0 && st.all_failed == st.negotiations, "{st:?}");
        assert!(st.fallback_reasons.keys().any(|k| k.starts_with("negotiator: unusable answer")), "{st:?}");
        assert_eq!(r.collisions, 0, "the interim (rule) plan, not all KEEP");
        let mut none = colmin_negotiate::NoCoordination::default();
        let n = super::super::run_episode(&sc, colmin_sim::Traffic::None, &mut none, 0, &config).unwrap();
        assert!(n.collisions > 0, "the route collides without coordination");
    }
}
