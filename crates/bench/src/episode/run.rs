//! [`EpisodeRun`]: the episode loop of [`super::run_episode_traced`], steppable from outside
//! (the Python environments drive it). [`EpisodeRun::frame`] advances one world frame, as one
//! turn of that loop; [`EpisodeRun::control_period`] advances to the next decision point, where
//! every driving CAV has just perceived and nothing has decided yet; [`EpisodeRun::finish`]
//! scores the episode. Run frame by frame to its end, it is the same episode as
//! [`super::run_episode`], draw for draw.
//!
//! At a decision point a CAV can be driven from outside ([`ExternalAction`]): such a CAV is in
//! no conflict group, and every other CAV counts it as untrusted (a traffic participant it
//! predicts and keeps clear of, never a negotiation partner) until it is given back.

use super::agent::{self, Agent};
use super::{round3, score, ControlStep, EpisodeResult, EvaluatorCheck, LoopState};
use crate::config::Config;
use crate::trace::Trace;
use colmin_drive::SpeedIntent;
use colmin_negotiate::Coordinator;
use colmin_sim::metrics::{Infraction, RouteStatus};
use colmin_sim::observation::ObservedObject;
use colmin_sim::scenario::{CavSlot, Episode, ScenarioError, ScenarioKind};
use colmin_sim::{ActorId, Scenario, Traffic, World};

/// What drives a CAV from outside at a decision point, in place of its own decision.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ExternalAction {
    /// Drive this speed intent: the CAV plans its waypoints for it, its controller tracks them,
    /// and the emergency-braking layer (own sensor) stays on. No negotiated plan caps it.
    Intent(SpeedIntent),
    /// Apply this control as it is, with no controller and no emergency braking: `accel` in
    /// -1..=1 is the throttle fraction where positive and the brake fraction where negative,
    /// `steer` in -1..=1 the steering fraction, positive to the left (values outside are
    /// clamped, NaN is 0).
    Control { accel: f64, steer: f64 },
}

impl ExternalAction {
    /// The world's control for a `Control` action (clamped).
    pub(super) fn control(accel: f64, steer: f64) -> colmin_sim::Control {
        let a = if accel.is_nan() { 0.0 } else { accel.clamp(-1.0, 1.0) };
        colmin_sim::Control { throttle: a.max(0.0), brake: (-a).max(0.0), steer }.sanitized()
    }
}

/// Where one CAV stands, as the leaderboard counts it so far (the judge's figures: for rewards
/// and ends, never for a CAV's decisions).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CavProgress {
    pub status: RouteStatus,
    /// Route completion so far, percent 0..=100.
    pub route_completion: f64,
    /// Counted collisions so far.
    pub collisions: usize,
}

/// One episode in progress. See the module's documentation.
pub struct EpisodeRun {
    scenario: String,
    kind: ScenarioKind,
    traffic: Traffic,
    seed: u64,
    config: Config,
    world: World,
    cavs: Vec<CavSlot>,
    timeout_s: f64,
    agents: Vec<Agent>,
    state: LoopState,
    /// The CAVs (agent indices) still driving at the current frame.
    active: Vec<usize>,
    /// The current frame's control step has perceived and not yet decided.
    at_decision: bool,
    done: bool,
}

impl EpisodeRun {
    /// The episode of `scenario` with `traffic` and `seed` under `config`, before its first frame.
    pub fn new(scenario: &Scenario, traffic: Traffic, seed: u64, config: &Config) -> Result<EpisodeRun, ScenarioError> {
        let Episode { world, cavs, timeout_s } = scenario.instantiate_with(traffic, seed, config.sim.clone())?;
        let agents = agent::spawn(&world, &cavs, config);
        let state = LoopState::new(config, seed, agents.len());
        Ok(EpisodeRun {
            scenario: scenario.name().to_string(),
            kind: scenario.kind(),
            traffic,
            seed,
            config: config.clone(),
            world,
            cavs,
            timeout_s,
            active: Vec::with_capacity(agents.len()),
            agents,
            state,
            at_decision: false,
            done: false,
        })
    }

    /// An empty trace with this episode's frame interval, to record it into.
    pub fn new_trace(&self) -> Trace {
        Trace { dt: self.state.control_dt, ..Trace::default() }
    }

    /// Advances one world frame (one turn of the episode loop): at a control frame the whole
    /// control step runs first (or its decision only, where [`control_period`](Self::control_period)
    /// stopped after its perception). Returns false once the episode has ended (every route
    /// ended, or the timeout), without stepping.
    pub fn frame(&mut self, coordinator: &mut dyn Coordinator, mut trace: Option<&mut Trace>) -> bool {
        if self.done {
            return false;
        }
        if !self.at_decision && !self.begin_frame(trace.as_deref_mut()) {
            return false;
        }
        if self.at_decision {
            self.decide(coordinator, trace);
        }
        self.step_world();
        true
    }

    /// Advances to the next decision point: finishes the pending decision (if stopped at one)
    /// and steps world frames until the next control step has perceived. Returns false when the
    /// episode ended first.
    pub fn control_period(&mut self, coordinator: &mut dyn Coordinator, mut trace: Option<&mut Trace>) -> bool {
        loop {
            if self.done {
                return false;
            }
            if self.at_decision {
                self.decide(coordinator, trace.as_deref_mut());
                self.step_world();
            }
            if !self.begin_frame(trace.as_deref_mut()) {
                return false;
            }
            if self.at_decision {
                return true;
            }
            self.step_world();
        }
    }

    /// The top of a loop turn: which CAVs still drive, the end checks, and at a control frame
    /// the control step's perception. False when the episode ends here.
    fn begin_frame(&mut self, trace: Option<&mut Trace>) -> bool {
        let t = self.world.time();
        let agents = &self.agents;
        self.active.clear();
        self.active.extend((0..agents.len()).filter(|&k| agents[k].running()));
        if self.active.is_empty() {
            self.done = true;
            return false;
        }
        if t >= self.timeout_s - 1e-9 {
            score::time_out(&mut self.agents, &self.active, t);
            self.done = true;
            return false;
        }
        if self.world.frame().is_multiple_of(self.state.period) {
            let names = trace_names(&self.cavs, trace.is_some());
            let step =
                ControlStep { cavs: &self.cavs, cav_names: &names, active: &self.active, config: &self.config, t };
            step.perceive(&mut self.world, &self.agents, &mut self.state, trace);
            self.at_decision = true;
        }
        true
    }

    /// The control step's stages after perception.
    fn decide(&mut self, coordinator: &mut dyn Coordinator, trace: Option<&mut Trace>) {
        let names = trace_names(&self.cavs, trace.is_some());
        let step = ControlStep {
            cavs: &self.cavs,
            cav_names: &names,
            active: &self.active,
            config: &self.config,
            t: self.world.time(),
        };
        step.decide(&mut self.world, &mut self.agents, &mut self.state, coordinator, trace);
        self.at_decision = false;
    }

    /// The world's step and the judge's scoring of it.
    fn step_world(&mut self) {
        let (world, agents, active, config) = (&mut self.world, &mut self.agents, &self.active, &self.config);
        world.step();
        let collided = score::monitor_step(world, &self.cavs, agents, active, &config.leaderboard, config.sim.dt);
        self.state.pending_collisions += collided.iter().filter(|&&k| self.state.negotiations.is_pending(k)).count();
        score::remove_finished(world, agents, active);
    }

    /// Drives CAV `cav` (its index, 0 = `cav1`) by `action` from the next decision on, or
    /// gives it back to its own driving stack (`None`). While driven from outside, it is in no
    /// conflict group and every other CAV counts it as untrusted. Out of range: nothing.
    pub fn set_external(&mut self, cav: usize, action: Option<ExternalAction>) {
        let Some(actor) = self.agents.get(cav).map(|a| a.actor) else { return };
        let was = self.agents[cav].external.is_some();
        self.agents[cav].external = action;
        match (was, action.is_some()) {
            (false, true) => {
                self.agents[cav].hold = None;
                for (j, ag) in self.agents.iter_mut().enumerate() {
                    if j != cav {
                        ag.untrusted.push((actor, f64::INFINITY));
                    }
                }
            }
            (true, false) => {
                for ag in &mut self.agents {
                    ag.untrusted.retain(|&(id, until)| !(id == actor && until.is_infinite()));
                }
            }
            _ => {}
        }
    }

    /// Whether the episode has ended.
    pub fn done(&self) -> bool {
        self.done
    }

    /// Whether it stands at a decision point ([`control_period`](Self::control_period) returned true).
    pub fn at_decision(&self) -> bool {
        self.at_decision
    }

    /// Simulated time, seconds.
    pub fn time(&self) -> f64 {
        self.world.time()
    }

    /// The route timeout, seconds.
    pub fn timeout_s(&self) -> f64 {
        self.timeout_s
    }

    /// The CAVs, in scenario order.
    pub fn cavs(&self) -> &[CavSlot] {
        &self.cavs
    }

    /// The configuration it runs under.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// The world (the judge's truth: for pictures and tests, never for a CAV's decision).
    pub fn world(&self) -> &World {
        &self.world
    }

    /// CAV `cav`'s standing on the leaderboard so far.
    pub fn progress(&self, cav: usize) -> Option<CavProgress> {
        let m = &self.agents.get(cav)?.monitor;
        let collisions = m.infractions().iter().filter(|i| matches!(i, Infraction::Collision { .. })).count();
        Some(CavProgress { status: m.status(), route_completion: m.route_completion(), collisions })
    }

    /// What CAV `cav` perceived at the current decision point (own sensor and V2X, the CAVs
    /// driven from outside relabelled as traffic participants), or `None` when it is not at
    /// one or the CAV no longer drives. `scratch` holds the relabelled copy when needed.
    pub fn perceived<'a>(&'a self, cav: usize, scratch: &'a mut Vec<ObservedObject>) -> Option<&'a [ObservedObject]> {
        if !self.at_decision {
            return None;
        }
        let slot = self.active.iter().position(|&k| k == cav)?;
        Some(self.agents[cav].seen(self.state.perception.merged(slot), scratch))
    }

    /// CAV `cav`'s distance along its route, metres, as its own route tracker has it.
    pub fn route_s(&self, cav: usize) -> Option<f64> {
        Some(self.agents.get(cav)?.s)
    }

    /// The speed intent CAV `cav` drove at its last control step.
    pub fn intent(&self, cav: usize) -> Option<SpeedIntent> {
        Some(self.agents.get(cav)?.intent)
    }

    /// Ends the episode where it stands (the CAVs still driving keep the status Running unless
    /// the loop already ended them) and scores it; `method` names the coordinator in the result.
    /// With a trace, its last frame is recorded.
    pub fn finish(mut self, method: &str, trace: Option<&mut Trace>) -> EpisodeResult {
        if let Some(tr) = trace {
            let names = trace_names(&self.cavs, true);
            tr.begin_frame(&self.world, &names);
        }
        let n = &mut self.state.negotiations;
        n.finish(self.world.time());
        n.realised.finish();
        for (r, scores) in std::mem::take(&mut n.realised.done) {
            if let Some(rec) = n.records.get_mut(r) {
                rec.realised = Some(scores);
            }
        }
        let mut result = self.preview(method);
        let n = self.state.negotiations;
        result.evaluator = EvaluatorCheck::over(n.records.iter().filter_map(|r| Some((r.predicted?, r.realised?))));
        result.process = n.process;
        result.records = n.records;
        result
    }

    /// The result as it stands now, without the negotiations' records, process figures and
    /// evaluator check (which [`finish`](Self::finish) completes): for pictures of an episode in
    /// progress.
    pub fn preview(&self, method: &str) -> EpisodeResult {
        let (score, cav_results, collisions) = score::outcomes(&self.agents, &self.cavs, &self.config.leaderboard);
        let (n, state) = (&self.state.negotiations, &self.state);
        EpisodeResult {
            scenario: self.scenario.clone(),
            kind: self.kind,
            category: self.kind.category(),
            traffic: self.traffic,
            method: method.to_string(),
            model: None,
            latency: self.config.latency.mode,
            seed: self.seed,
            score,
            cavs: cav_results,
            collisions,
            conflict_steps: state.conflict_steps,
            negotiations: n.records.len(),
            emergency_brakes: state.emergency_brakes,
            v2x_dropouts: n.v2x_dropouts,
            pending_collisions: state.pending_collisions,
            late_plans: n.late_plans,
            refused_plans: n.refused_plans,
            process: None,
            evaluator: None,
            sim_time_s: round3(self.world.time()),
            timeout_s: round3(self.timeout_s),
            records: Vec::new(),
            negotiation_wall_s: n.wall_s,
        }
    }
}

/// The CAVs' ids and names, for a trace (empty when nothing is traced).
fn trace_names(cavs: &[CavSlot], tracing: bool) -> Vec<(ActorId, &str)> {
    if !tracing {
        return Vec::new();
    }
    cavs.iter().map(|c| (c.actor, c.name.as_str())).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn is_send<T: Send>() {}

    #[test]
    fn an_episode_in_progress_can_move_to_another_thread() {
        is_send::<EpisodeRun>();
    }
}
