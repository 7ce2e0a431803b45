//! One closed-loop episode: the world at 20 Hz, the driving stack at 5 Hz for every CAV, and
//! the leaderboard monitors fed every step. [`run_episode_traced`] runs the loop, [`EpisodeRun`]
//! is the loop steppable from outside (frame by frame, or decision point by decision point,
//! with CAVs driven by an [`ExternalAction`]); each stage is a function of its own, with what it
//! reads and writes in its signature:
//!
//! | stage | where | reads | writes |
//! |---|---|---|---|
//! | observe | `Perception::update_over` (colmin-sim) | the world, through each CAV's sensor and the V2X link | each CAV's own and merged observation |
//! | intent, plan | `intents::own_intents_and_plans` | each CAV's observation, its held intent | its own intent, prediction and plan |
//! | apply | `coordinate::Negotiations::apply_arrived` | plans arriving in simulated time; the host's view now (the arrival check) | the members' held intents and plans; the record |
//! | detect | `coordinate::detect` | the plans the CAVs show (continued along their routes with a lookahead; none of a CAV driven from outside) | conflict groups |
//! | coordinate | `coordinate::Negotiations::coordinate_group` | a group: members' states, intents, plans, observations | the interim plan, held at once (recomputed while pending, at once when the group gains a partner); a joint plan (and with `each_round`, the default, each round's), applied now if it arrives within the world frame, else pending; a record |
//! | external | `external::override_intents` | each CAV driven from outside: its action | its intent and plan (no hold) |
//! | control, safety layer | `control::control_all` | each CAV's plan, its own sensor | the controls |
//! | step | `World::step` (colmin-sim) | the controls | the world |
//! | score | `score::monitor_step` | the world's truth (the judge only) | the leaderboard monitors; collisions while a negotiation was pending |
//! | trace | `record_links`, `record_cavs`, `control::mark_aeb` | the stages' outputs | the optional [`Trace`] |
//!
//! A negotiated speed intent caps the CAV's own intent for its hold time: it can make a CAV
//! more careful than its own rule, never bolder than what its own observation allows.

mod agent;
mod control;
mod coordinate;
mod external;
mod intents;
mod realised;
mod run;
mod score;

use crate::config::Config;
use crate::trace::{CavState, ConflictLink, Trace};
use agent::Agent;
use colmin_drive::conflict::ConflictGroup;
use colmin_drive::SpeedIntent;
use colmin_negotiate::{Coordinator, LatencyMode};
use colmin_sim::metrics::{CavOutcome, RouteScore};
use colmin_sim::observation::{ObservedObject, Perception, V2xLink};
use colmin_sim::scenario::{Category, CavSlot, ScenarioKind};
use colmin_sim::{ActorId, Scenario, Traffic, World};
use coordinate::{Negotiations, Scene};
pub use realised::{EvaluatorCheck, PlanScores};
pub use run::{CavProgress, EpisodeRun, ExternalAction};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The outcome of one CAV.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CavResult {
    pub name: String,
    #[serde(flatten)]
    pub outcome: CavOutcome,
    pub penalty: f64,
    /// Seconds lost against its free-flow drive (SUMO's `timeLoss`; see
    /// [`crate::free_flow::FreeFlow::time_loss`]); absent where no free-flow drive was run
    /// (an episode run outside the benchmark runner).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time_loss_s: Option<f64>,
    /// Its route progress over time, `(s, m)` ([`colmin_sim::metrics::RouteMonitor::profile`]):
    /// what a free-flow drive is read from. Not serialised.
    #[serde(skip)]
    pub profile: Vec<(f64, f64)>,
}

/// One negotiation of an episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NegotiationRecord {
    pub time_s: f64,
    pub members: Vec<String>,
    /// Initial speed intent of each member, as the negotiation was told it (an adversary's
    /// claim where it lies).
    pub initial: BTreeMap<String, SpeedIntent>,
    /// The negotiated joint plan: executed unless `not_executed` says why not.
    pub plan: BTreeMap<String, SpeedIntent>,
    pub min_safety: f64,
    /// Simulated seconds the negotiation took (0 in the ideal mode); its plan applied then.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub latency_s: f64,
    /// With `negotiation.states = "arrival"`: how many seconds ahead of its start the states it
    /// was held on were predicted (its first round's expected time, at most the time to its
    /// conflict's closest approach, to the planner's step; 0, not written, otherwise).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub ahead_s: f64,
    /// Members of the conflict group whose messages did not reach the negotiation (V2X loss):
    /// the others negotiated without them.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub silent: Vec<String>,
    /// The interim plan the members drove from the negotiation's start until a plan took
    /// effect, and kept where none did (empty with `negotiation.interim = "own"`).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub interim: BTreeMap<String, SpeedIntent>,
    /// Each plan's arrival (each round's with `negotiation.apply = "each_round"`, then the
    /// final one) and why it was refused, if it was.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub arrivals: Vec<ArrivalRecord>,
    /// Why the final plan was not executed (too late, unsafe at arrival, every call fell back,
    /// the episode ended first); `None` when it was, or has not arrived yet.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub not_executed: Option<String>,
    /// The evaluator's scores of the executed plan, from what the negotiation received.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub predicted: Option<PlanScores>,
    /// The same scores on what then happened: the members' true tracks over the planner's
    /// horizon from the negotiation on (the judge's measurement).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub realised: Option<PlanScores>,
    pub transcript: serde_json::Value,
}

/// One arrival of a negotiated plan at its members.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArrivalRecord {
    /// Simulated time of arrival.
    pub time_s: f64,
    /// The round (from 1) whose best plan so far it is; `None` for the final plan.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub round: Option<usize>,
    /// Why it was not applied; `None` when it took effect.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refused: Option<String>,
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

fn is_zero_count(x: &usize) -> bool {
    *x == 0
}

/// Everything an episode produced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    pub scenario: String,
    pub kind: ScenarioKind,
    pub category: Category,
    pub traffic: Traffic,
    pub method: String,
    /// The model of the benchmark's model axis it ran under (`builtin:random`; set by the
    /// runner, left out for the configuration's models).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
    /// The latency mode its negotiations ran under (`[latency] mode`; left out when ideal).
    #[serde(default, skip_serializing_if = "LatencyMode::is_ideal")]
    pub latency: LatencyMode,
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
    /// Counted collisions of a CAV while a negotiation it was a member of was pending (its
    /// final plan still on its way).
    #[serde(default, skip_serializing_if = "is_zero_count")]
    pub pending_collisions: usize,
    /// Negotiations whose final plan arrived too late to apply (after its conflict's closest
    /// approach, or after the episode ended): not executed.
    #[serde(default, skip_serializing_if = "is_zero_count")]
    pub late_plans: usize,
    /// Negotiations whose final plan the arrival check refused (unsafe on the states at
    /// arrival, or every model call fell back): not executed, the interim plan kept.
    #[serde(default, skip_serializing_if = "is_zero_count")]
    pub refused_plans: usize,
    /// Process figures of the model-driven negotiations (absent for the other methods).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub process: Option<colmin_negotiate::NegotiationStats>,
    /// The evaluator's predictions of the executed plans beside what then happened (absent
    /// without negotiations).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub evaluator: Option<EvaluatorCheck>,
    pub sim_time_s: f64,
    pub timeout_s: f64,
    #[serde(skip)]
    pub records: Vec<NegotiationRecord>,
    /// Wall time spent coordinating (not serialised with the results, which stay
    /// byte-identical across runs; the runner writes it to `timings.jsonl`).
    #[serde(skip)]
    pub negotiation_wall_s: f64,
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
/// the same either way). The loop, as in `docs/architecture.md`: every world step the monitors
/// score; every control step (5 Hz) before it, each running CAV perceives, forms its own intent
/// and plan, conflicts are detected on the plans, groups are coordinated, plans that arrived
/// apply, and the controllers and the emergency-braking layer set the controls.
pub fn run_episode_traced(
    scenario: &Scenario,
    traffic: Traffic,
    coordinator: &mut dyn Coordinator,
    seed: u64,
    config: &Config,
    mut trace: Option<&mut Trace>,
) -> Result<EpisodeResult, colmin_sim::scenario::ScenarioError> {
    let mut run = EpisodeRun::new(scenario, traffic, seed, config)?;
    if let Some(tr) = trace.as_deref_mut() {
        *tr = run.new_trace();
    }
    while run.frame(coordinator, trace.as_deref_mut()) {}
    Ok(run.finish(coordinator.name(), trace))
}

/// What the loop keeps from one control step to the next, besides the world and the agents.
struct LoopState {
    /// World steps per control step, and the control step's length in seconds.
    period: u64,
    control_dt: f64,
    link: V2xLink,
    perception: Perception,
    negotiations: Negotiations,
    /// The planner negotiations plan and score with ([`coordinate::negotiation_planner`]).
    negotiation_planner: colmin_drive::planner::PlannerParams,
    /// Scratch for observations with untrusted partners relabelled.
    relabelled: Vec<ObservedObject>,
    active_ids: Vec<ActorId>,
    conflict_steps: usize,
    emergency_brakes: usize,
    /// Counted collisions of CAVs with a negotiation pending.
    pending_collisions: usize,
}

impl LoopState {
    fn new(config: &Config, seed: u64, n_cavs: usize) -> Self {
        let period = config.sim.control_period.max(1) as u64;
        let control_dt = config.sim.dt * period as f64;
        LoopState {
            period,
            control_dt,
            link: V2xLink::new(config.v2x.clone(), seed, control_dt),
            perception: Perception::default(),
            negotiations: Negotiations::new(config.latency.mode, config),
            negotiation_planner: coordinate::negotiation_planner(&config.drive),
            relabelled: Vec::new(),
            active_ids: Vec::with_capacity(n_cavs),
            conflict_steps: 0,
            emergency_brakes: 0,
            pending_collisions: 0,
        }
    }
}

/// One control step's fixed inputs: the CAVs, those still driving, the configuration, the time.
struct ControlStep<'a> {
    cavs: &'a [CavSlot],
    cav_names: &'a [(ActorId, &'a str)],
    active: &'a [usize],
    config: &'a Config,
    t: f64,
}

impl ControlStep<'_> {
    /// The driving stack's first stage: the judge's sample, then each CAV observes.
    fn perceive(&self, world: &mut World, agents: &[Agent], state: &mut LoopState, trace: Option<&mut Trace>) {
        let (active, t) = (self.active, self.t);
        // The judge samples the members of the negotiations it is watching (truth, not seen by CAVs).
        state.negotiations.realised.sample(world);
        // Observe: own sensor, and V2X messages from the other CAVs.
        state.active_ids.clear();
        state.active_ids.extend(active.iter().map(|&k| agents[k].actor));
        state.perception.update_over(world, &state.active_ids, &self.config.sensor, &mut state.link, t);
        if let Some(tr) = trace {
            tr.begin_frame(world, self.cav_names);
        }
    }

    /// The driving stack's stages after [`perceive`](Self::perceive), in order.
    fn decide(
        &self,
        world: &mut World,
        agents: &mut [Agent],
        state: &mut LoopState,
        coordinator: &mut dyn Coordinator,
        mut trace: Option<&mut Trace>,
    ) {
        let (active, dp, t) = (self.active, &self.config.drive, self.t);
        // Intent and plan.
        intents::own_intents_and_plans(
            world,
            self.cavs,
            agents,
            active,
            &state.perception,
            &mut state.relabelled,
            dp,
            t,
        );
        // Apply: plans that arrive now in simulated time take effect if still safe.
        let scene = Scene {
            world,
            cavs: self.cavs,
            active,
            perception: &state.perception,
            config: self.config,
            planner: &state.negotiation_planner,
            t,
        };
        state.negotiations.apply_arrived(&scene, agents);
        // Detect, and coordinate each conflict group.
        let groups = coordinate::detect(agents, active, self.cavs, dp);
        record_links(trace.as_deref_mut(), &groups, active);
        if !groups.is_empty() {
            state.conflict_steps += 1;
        }
        for g in &groups {
            state.negotiations.coordinate_group(g, &scene, agents, coordinator, &mut state.link);
        }
        // The CAVs driven from outside drive what they were told.
        external::override_intents(self.cavs, agents, active, dp);
        record_cavs(trace.as_deref_mut(), agents, active);
        // Control, under the emergency-braking layer (own sensor only).
        let control_dt = state.control_dt;
        state.emergency_brakes +=
            control::control_all(world, self.cavs, agents, active, &state.perception, dp, control_dt, trace);
    }
}

/// Stage "trace": the conflict links of the current frame (CAV indices, lower first).
fn record_links(trace: Option<&mut Trace>, groups: &[ConflictGroup], active: &[usize]) {
    let Some(f) = trace.and_then(Trace::current) else { return };
    for g in groups {
        for e in &g.edges {
            let (a, b) = (active[e.i].min(active[e.j]), active[e.i].max(active[e.j]));
            f.links.push(ConflictLink { a, b, safety: e.safety });
        }
    }
}

/// Stage "trace": each driving CAV's executed and own intents and plan in the current frame.
fn record_cavs(trace: Option<&mut Trace>, agents: &[Agent], active: &[usize]) {
    let Some(f) = trace.and_then(Trace::current) else { return };
    for &k in active {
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

/// Whether `COLMIN_DEBUG` is set: every CAV's intents and path obstacle at each control step,
/// and each emergency brake, are then traced on stderr.
fn debug() -> bool {
    static DEBUG: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *DEBUG.get_or_init(|| std::env::var_os("COLMIN_DEBUG").is_some())
}

fn round3(x: f64) -> f64 {
    (x * 1000.0).round() / 1000.0
}
