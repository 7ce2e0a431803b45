//! One environment world, without Python: an [`EpisodeRun`] stepped decision point by decision
//! point, the CAVs the policy controls driven by [`ExternalAction`]s, the others by the
//! coordinator; observations written into fixed-size `f32` rows, rewards and ends from the
//! leaderboard's figures. The Python classes ([`crate::episode`], [`crate::vector`]) wrap it.

use colmin_bench::config::Config;
use colmin_bench::episode::{CavProgress, EpisodeResult, EpisodeRun, ExternalAction};
use colmin_bench::trace::Trace;
use colmin_drive::SpeedIntent;
use colmin_negotiate::{Backends, Coordinator};
use colmin_sim::metrics::RouteStatus;
use colmin_sim::observation::ObservedObject;
use colmin_sim::{ActorKind, Scenario, Traffic};
use std::sync::Arc;

/// Floats of the ego row: x, y (m), cos and sin of the heading, speed (m/s), length, width (m),
/// route progress (0..1), route left (m), time left before the route timeout (s).
pub const EGO: usize = 10;
/// Floats of one object row: present (1/0), forward and leftward offset in the ego's frame (m),
/// cos and sin of its heading relative to the ego's, speed (m/s), length, width (m), and a
/// one-hot kind: CAV, vehicle, pedestrian, cyclist, static.
pub const OBJ: usize = 13;

/// How the policy acts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActionKind {
    /// A speed intent, 0 STOP, 1 SLOWER, 2 KEEP, 3 FASTER.
    Intent,
    /// Acceleration and steering, each -1..=1.
    Control,
}

impl ActionKind {
    pub fn parse(s: &str) -> Result<ActionKind, String> {
        match s {
            "intent" => Ok(ActionKind::Intent),
            "control" => Ok(ActionKind::Control),
            other => Err(format!("action_type `{other}`: expected \"intent\" or \"control\"")),
        }
    }

    /// The name [`parse`](Self::parse) takes.
    pub fn name(self) -> &'static str {
        match self {
            ActionKind::Intent => "intent",
            ActionKind::Control => "control",
        }
    }
}

/// The intent of an action code, or why not.
pub fn intent_of(code: i64) -> Result<SpeedIntent, String> {
    usize::try_from(code)
        .ok()
        .and_then(|c| SpeedIntent::ALL.get(c).copied())
        .ok_or_else(|| format!("action {code} is not an intent (0 STOP, 1 SLOWER, 2 KEEP, 3 FASTER)"))
}

/// A control action from its two numbers, or why not (non-finite).
pub fn control_of(accel: f64, steer: f64) -> Result<ExternalAction, String> {
    if !(accel.is_finite() && steer.is_finite()) {
        return Err(format!("control action [{accel}, {steer}] is not finite"));
    }
    Ok(ExternalAction::Control { accel, steer })
}

/// What every world of one environment shares: the scenario, the configuration, the models
/// (built once), the coordinator's name, which CAVs the policy drives and how.
pub struct Settings {
    pub scenario: Arc<Scenario>,
    pub traffic: Traffic,
    pub config: Arc<Config>,
    pub backends: Backends,
    pub method: String,
    /// CAV indices the policy drives (the environment's agents, in this order).
    pub controlled: Vec<usize>,
    pub action: ActionKind,
    /// Object rows per observation.
    pub max_objects: usize,
    /// Record a trace (for pictures).
    pub record: bool,
}

impl Settings {
    /// The coordinator of an episode with `seed`, or why not.
    pub fn coordinator(&self, seed: u64) -> Result<Box<dyn Coordinator>, String> {
        colmin_negotiate::coordinator_with(&self.method, &self.config.methods(), seed, &self.backends)
            .map_err(|e| e.to_string())
    }
}

/// What one step gave each agent (in the order of [`Settings::controlled`]).
#[derive(Debug, Clone, Default)]
pub struct StepOut {
    pub rewards: Vec<f64>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
}

/// One world.
pub struct EnvCore {
    pub settings: Arc<Settings>,
    pub seed: u64,
    run: Option<EpisodeRun>,
    coordinator: Box<dyn Coordinator>,
    pub trace: Option<Trace>,
    /// The finished episode's result.
    pub result: Option<EpisodeResult>,
    /// Per agent: whether it still drives, and its figures at the last decision point.
    live: Vec<bool>,
    last: Vec<CavProgress>,
    scratch: Vec<ObservedObject>,
}

impl EnvCore {
    /// A world at its first decision point.
    pub fn new(settings: Arc<Settings>, seed: u64) -> Result<EnvCore, String> {
        let coordinator = settings.coordinator(seed)?;
        let mut core = EnvCore {
            settings,
            seed,
            run: None,
            coordinator,
            trace: None,
            result: None,
            live: Vec::new(),
            last: Vec::new(),
            scratch: Vec::new(),
        };
        core.reset(seed)?;
        Ok(core)
    }

    /// Starts a new episode with `seed`, up to its first decision point.
    pub fn reset(&mut self, seed: u64) -> Result<(), String> {
        let s = Arc::clone(&self.settings);
        let mut run = EpisodeRun::new(&s.scenario, s.traffic, seed, &s.config).map_err(|e| e.to_string())?;
        self.coordinator = s.coordinator(seed)?;
        self.seed = seed;
        self.result = None;
        for &k in &s.controlled {
            run.set_external(k, Some(ExternalAction::Intent(SpeedIntent::Keep)));
        }
        self.trace = s.record.then(|| run.new_trace());
        self.live = vec![true; s.controlled.len()];
        self.last = s.controlled.iter().map(|&k| run.progress(k).unwrap_or(START)).collect();
        self.run = Some(run);
        if !self.advance() {
            self.end();
        }
        for (i, &k) in s.controlled.iter().enumerate() {
            self.live[i] = !self.ended() && self.progress(k).status == RouteStatus::Running;
        }
        Ok(())
    }

    fn progress(&self, cav: usize) -> CavProgress {
        self.run.as_ref().and_then(|r| r.progress(cav)).unwrap_or(START)
    }

    /// To the next decision point; false when the episode ended first.
    fn advance(&mut self) -> bool {
        let Some(run) = self.run.as_mut() else { return false };
        run.control_period(self.coordinator.as_mut(), self.trace.as_mut())
    }

    /// Runs what is left of the episode (the CAVs the policy no longer drives are done) and
    /// scores it.
    fn end(&mut self) {
        let Some(mut run) = self.run.take() else { return };
        while run.frame(self.coordinator.as_mut(), self.trace.as_mut()) {}
        self.result = Some(run.finish(self.coordinator.name(), self.trace.as_mut()));
    }

    /// Whether the episode has ended (and [`EnvCore::result`] holds its figures).
    pub fn ended(&self) -> bool {
        self.run.is_none()
    }

    /// Whether agent `i` still drives.
    pub fn live(&self, i: usize) -> bool {
        self.live.get(i).copied().unwrap_or(false)
    }

    /// One step: the live agents' `actions` (one per agent, `None` for those that ended) apply
    /// at this decision point, the world runs to the next one (or to the episode's end once no
    /// agent drives any more), and each agent that was live is rewarded.
    pub fn step(&mut self, actions: &[Option<ExternalAction>]) -> StepOut {
        let s = Arc::clone(&self.settings);
        let n = s.controlled.len();
        let mut out = StepOut { rewards: vec![0.0; n], terminated: vec![false; n], truncated: vec![false; n] };
        let Some(run) = self.run.as_mut() else { return out };
        for (i, &k) in s.controlled.iter().enumerate() {
            if let (true, Some(a)) = (self.live[i], actions.get(i).copied().flatten()) {
                run.set_external(k, Some(a));
            }
        }
        let mut going = self.advance();
        if going && !self.live.is_empty() {
            let any_live = s.controlled.iter().any(|&k| self.progress(k).status == RouteStatus::Running);
            going = any_live;
        }
        // Routes end only in the loop's frames, so the figures read here are final for every
        // agent whose route ended in this step (the rest of the episode, run below once no agent
        // drives, changes none of them).
        let after: Vec<CavProgress> = s.controlled.iter().map(|&k| self.progress(k)).collect();
        if !going {
            self.end();
        }
        for (i, &now) in after.iter().enumerate().take(n) {
            if !self.live[i] {
                continue;
            }
            let before = self.last[i];
            out.rewards[i] = reward(&before, &now);
            match now.status {
                RouteStatus::Running => {}
                RouteStatus::Timeout => out.truncated[i] = true,
                RouteStatus::Completed | RouteStatus::Blocked | RouteStatus::OffRoute => out.terminated[i] = true,
            }
            // An episode that ended leaves no agent driving.
            if self.result.is_some() && now.status == RouteStatus::Running {
                out.truncated[i] = true;
            }
            self.live[i] = !(out.terminated[i] || out.truncated[i]);
            self.last[i] = now;
        }
        out
    }

    /// Writes agent `i`'s observation: its ego row and `max_objects` object rows (zeros where
    /// nothing is perceived, or where the agent no longer drives).
    pub fn observe(&mut self, i: usize, ego: &mut [f32], objects: &mut [f32]) {
        ego.fill(0.0);
        objects.fill(0.0);
        let (Some(run), Some(&k)) = (self.run.as_ref(), self.settings.controlled.get(i)) else { return };
        if !self.live[i] {
            return;
        }
        let Some(cav) = run.cavs().get(k) else { return };
        let a = run.world().actor(cav.actor);
        let length = cav.route.length().max(1e-9);
        let s = run.route_s(k).unwrap_or(0.0);
        let (c, sn) = (a.heading.cos(), a.heading.sin());
        let row = [
            a.pos.x,
            a.pos.y,
            c,
            sn,
            a.speed,
            a.length,
            a.width,
            (s / length).clamp(0.0, 1.0),
            (length - s).max(0.0),
            (run.timeout_s() - run.time()).max(0.0),
        ];
        for (o, v) in ego.iter_mut().zip(row) {
            *o = v as f32;
        }
        let Some(seen) = run.perceived(k, &mut self.scratch) else { return };
        let mut near: Vec<(f64, &ObservedObject)> = seen.iter().map(|o| (o.pos.dist(a.pos), o)).collect();
        near.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.id.cmp(&y.1.id)));
        for ((_, o), out) in near.iter().zip(objects.chunks_exact_mut(OBJ)) {
            let d = o.pos - a.pos;
            let rel = o.heading - a.heading;
            let kind = match o.kind {
                ActorKind::Cav => 0,
                ActorKind::Vehicle => 1,
                ActorKind::Pedestrian => 2,
                ActorKind::Cyclist => 3,
                ActorKind::Static => 4,
            };
            let row = [1.0, d.x * c + d.y * sn, -d.x * sn + d.y * c, rel.cos(), rel.sin(), o.speed, o.length, o.width];
            for (slot, v) in out.iter_mut().zip(row) {
                *slot = v as f32;
            }
            out[8 + kind] = 1.0;
        }
    }

    /// The result so far (for pictures): the finished one, or a preview.
    pub fn preview(&self) -> Option<EpisodeResult> {
        match (&self.run, &self.result) {
            (Some(run), _) => Some(run.preview(self.coordinator.name())),
            (None, r) => r.clone(),
        }
    }

    /// Simulated time, seconds.
    pub fn time(&self) -> f64 {
        match (&self.run, &self.result) {
            (Some(run), _) => run.time(),
            (None, Some(r)) => r.sim_time_s,
            _ => 0.0,
        }
    }
}

const START: CavProgress = CavProgress { status: RouteStatus::Running, route_completion: 0.0, collisions: 0 };

/// The reward between two standings of a CAV: its route progress since (fraction of the route),
/// -1 per collision counted since, +1 when its route has just been completed.
pub fn reward(before: &CavProgress, now: &CavProgress) -> f64 {
    let progress = (now.route_completion - before.route_completion) / 100.0;
    let collisions = now.collisions.saturating_sub(before.collisions) as f64;
    let completed = now.status == RouteStatus::Completed && before.status != RouteStatus::Completed;
    progress - collisions + if completed { 1.0 } else { 0.0 }
}
