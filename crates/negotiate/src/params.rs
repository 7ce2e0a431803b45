//! Every number of the negotiation in one documented struct, with the paper's defaults
//! (REFERENCE section 1). Settable from the config file (`[negotiation]`) and the command line.

use serde::{Deserialize, Serialize};

/// How ESRM's feedback is written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FeedbackMode {
    /// From the scores by the rules of REFERENCE section 1 (the default).
    Rules,
    /// By the shallow-reflection model from the intents and scores, as the paper describes.
    Model,
}

/// How the evaluator's candidate step turns a round's messages into K joint plans.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CandidatePlans {
    /// By the candidates model, one call per round (REFERENCE: "from the round's messages,
    /// produce K distinct joint plans"; the paper's setting, `configs/paper.toml`).
    Model,
    /// By rules from the messages alone, no call: every vehicle's first choice, each message's
    /// joint plan by rank, each followed by its gentler form; up to K, nothing else
    /// (`aggregate::candidate_plans`, what the embedded candidates model answers). The
    /// default: one sequential call fewer a round, so that plans arrive in time.
    #[default]
    Rules,
}

/// What the arrival check does with a plan that arrives after its negotiation started (any
/// latency) and reverses who goes first in a pair of members, while the plan they hold is safe.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LateReversal {
    /// Refuse it: the members keep the order they are driving (the default). A pair's order
    /// is who goes (KEEP, FASTER) and who yields (SLOWER, STOP).
    #[default]
    Refuse,
    /// Apply it like any plan that passes the safety check.
    Apply,
}

/// What a conflict group's members drive from the moment the group is detected until its
/// negotiated plan takes effect, and what they keep when the plan is refused or never comes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Interim {
    /// The rule-priority order (the `rule` baseline: nearest the conflict point goes, the
    /// others stop), computed by each member alone from what it knows (the default).
    #[default]
    Rule,
    /// Every member stops (yields) until the plan arrives.
    Yield,
    /// Every member keeps its own intent (colmin before issue 16).
    Own,
}

impl Interim {
    /// Its name in configuration files and results.
    pub fn as_str(self) -> &'static str {
        match self {
            Interim::Rule => "rule",
            Interim::Yield => "yield",
            Interim::Own => "own",
        }
    }
}

/// Whether a negotiation whose time passes (modelled or realtime latency, a V2X delay) starts a
/// round whose plan could not arrive while it is still of use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LateRounds {
    /// Do not start it: after each round short of tau, a negotiation whose time so far plus
    /// that round's own time (the estimate of the next round's) passes the limit ends, with its
    /// best plan so far, and records why (the default).
    #[default]
    Skip,
    /// Run every round up to R_max; the arrival check refuses the plans that come too late.
    Run,
}

/// The members' states a negotiation is held on, where its time passes (modelled or realtime
/// latency, a V2X delay).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NegotiateOn {
    /// The states as the group was detected (the default): a plan that arrives after its first
    /// round's time applies to states the interim plan has moved since.
    #[default]
    Detection,
    /// The states the host predicts for when the first round's plan will arrive: each member
    /// driven ahead, from what the host knows of it, under the interim plan the host computes
    /// (as every member does) from its own view, for the expected time of one round (the last
    /// first round of a group as large in this episode, before any the clock's time for a
    /// nominal round); the objects it perceives at constant velocity.
    Arrival,
}

/// How long a plan that arrives after its negotiation started holds (where time passes:
/// modelled or realtime latency, a V2X delay). A plan that arrives in the control step its
/// negotiation started in holds for its conflict as detected, whichever this is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LateHold {
    /// Until the closest approach of the members' own plans (each under its own intent) as
    /// they stand when the plan arrives, plus `hold_extra_s` (the default): how soon the
    /// conflict would come if nobody yielded now.
    #[default]
    Own,
    /// Until the closest approach of the members' plans under the arriving plan, as they stand
    /// when it arrives, plus `hold_extra_s`: the conflict's moment as the plan will drive it.
    /// A member that has stood under the interim plan is not held by how long it would take
    /// it to reach the conflict from a standstill.
    Plan,
}

/// When a negotiation's plan takes effect.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ApplyMode {
    /// The final plan, when the whole negotiation has ended.
    Final,
    /// Each round's best plan so far, when that round ends (anytime negotiation); later rounds
    /// refine it (the default: without latency, ideal mode and no V2X delay, every round's plan
    /// arrives with the final one, and only the final one applies).
    #[default]
    EachRound,
}

impl ApplyMode {
    /// Its name in configuration files and results.
    pub fn as_str(self) -> &'static str {
        match self {
            ApplyMode::Final => "final",
            ApplyMode::EachRound => "each_round",
        }
    }
}

/// How the members of a group speak in a round.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Speaking {
    /// One after another in the speaking order, each hearing the round's earlier messages
    /// (the paper's: "participating vehicles speak in a predefined order"; `configs/paper.toml`).
    InTurn,
    /// All at once: the round's negotiator calls run together, none hearing this round's
    /// messages (only the best plan so far, the feedback and the rule of earlier rounds), and
    /// count once on the critical path (the default).
    #[default]
    AtOnce,
}

impl Speaking {
    /// Its name in configuration files and results.
    pub fn as_str(self) -> &'static str {
        match self {
            Speaking::InTurn => "in_turn",
            Speaking::AtOnce => "at_once",
        }
    }
}

/// When a negotiation ends before R_max rounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopRule {
    /// When the best plan so far reaches tau (the paper's), else after R_max rounds.
    Tau,
    /// When it reaches tau, or when a round's best plan does not score above the best plan of
    /// the rounds before it (a round that brought nothing new ends the negotiation; its best
    /// plan so far is executed as at R_max).
    NoGain,
    /// When it reaches tau, or once no joint plan of the group could score above the best
    /// plan so far, even with a perfect consensus (the evaluator's exact bound,
    /// `Evaluator::best_possible`): the later rounds could not change the plan executed, so
    /// they are not run. The plan executed, the convergence and every ideal-latency outcome
    /// are `tau`'s, whatever the model; only the rounds, calls and tokens spent after that
    /// point go. The default.
    #[default]
    Exhausted,
    /// When it reaches tau, or once no joint plan could reach tau whatever its consensus (the
    /// same bound) and the best plan so far is settled: its safety is at least
    /// `settled_safety` (no pair of it is a conflict any more). A negotiation that cannot
    /// converge ends with the first round that finds it a conflict-free plan, giving up what
    /// the later rounds could still gain in efficiency or consensus. The convergence is
    /// `tau`'s; with the embedded model every outcome of the benchmark is too, with another
    /// model not necessarily (docs/performance.md).
    Reachable,
}

impl StopRule {
    /// Its name in configuration files and results.
    pub fn as_str(self) -> &'static str {
        match self {
            StopRule::Tau => "tau",
            StopRule::NoGain => "no_gain",
            StopRule::Exhausted => "exhausted",
            StopRule::Reachable => "reachable",
        }
    }
}

/// Negotiation parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NegotiationParams {
    /// Stop when the best-so-far score reaches tau: 0.85 (paper; the code's 8.5 / 10).
    pub tau: f64,
    /// Maximum rounds R_max: 3 (paper; the public code uses 4).
    pub max_rounds: usize,
    /// Deep reflection (LDRM) once the negotiation goes beyond k rounds: k = 2.
    pub deep_after: usize,
    /// Candidate strategies per vehicle and joint plans per round, K: 4.
    pub candidates: usize,
    /// Weight of safety in the score: 0.5.
    pub w_safety: f64,
    /// Weight of efficiency: 0.2.
    pub w_efficiency: f64,
    /// Weight of consensus: 0.3.
    pub w_consensus: f64,
    /// ESRM: a pair with pairwise safety below this gets "one should yield" feedback: 0.7.
    pub esrm_pair_threshold: f64,
    /// ESRM: efficiency below this gets "some vehicles can go faster": 0.4.
    pub esrm_efficiency_threshold: f64,
    /// Longest deep-reflection rule kept, characters: 300.
    pub rule_max_chars: usize,
    /// Speed that makes efficiency 1 (path length / horizon / 8 m/s, capped at 1).
    pub efficiency_speed: f64,
    pub feedback: FeedbackMode,
    /// How the candidate step's K joint plans are made (`model`, `rules`).
    pub candidate_plans: CandidatePlans,
    /// What the members drive while the negotiation runs and when its plan is refused
    /// (`rule`, `yield`, `own`).
    pub interim: Interim,
    /// When the plan takes effect (`final`, `each_round`).
    pub apply: ApplyMode,
    /// A late plan that reverses the order the members drive (`refuse`, `apply`).
    pub late_reversal: LateReversal,
    /// How the members speak in a round (`in_turn`, `at_once`).
    pub speaking: Speaking,
    /// When the negotiation ends before R_max rounds (`exhausted`, `tau`, `reachable`,
    /// `no_gain`).
    pub stop: StopRule,
    /// When time passes (modelled or realtime latency, a V2X delay), whether a round whose plan
    /// could not arrive in time is started (`skip`, `run`).
    pub late_rounds: LateRounds,
    /// When time passes, the states the negotiation is held on (`detection`, `arrival`).
    pub states: NegotiateOn,
    /// When time passes, how long a plan that arrives after its negotiation started holds
    /// (`own`, `plan`).
    pub late_hold: LateHold,
    /// Under `stop = "reachable"`: the lowest safety of a plan that ends a negotiation that
    /// cannot converge: 0.75, conflict detection's threshold (a pair below it is a conflict).
    pub settled_safety: f64,
}

impl Default for NegotiationParams {
    fn default() -> Self {
        Self {
            tau: 0.85,
            max_rounds: 3,
            deep_after: 2,
            candidates: 4,
            w_safety: 0.5,
            w_efficiency: 0.2,
            w_consensus: 0.3,
            esrm_pair_threshold: 0.7,
            esrm_efficiency_threshold: 0.4,
            rule_max_chars: 300,
            efficiency_speed: 8.0,
            feedback: FeedbackMode::Rules,
            candidate_plans: CandidatePlans::default(),
            interim: Interim::default(),
            apply: ApplyMode::default(),
            late_reversal: LateReversal::default(),
            speaking: Speaking::default(),
            stop: StopRule::default(),
            late_rounds: LateRounds::default(),
            states: NegotiateOn::default(),
            late_hold: LateHold::default(),
            settled_safety: 0.75,
        }
    }
}

impl NegotiationParams {
    /// The paper's protocol: the defaults, but the vehicles of a round speak in turn, each
    /// hearing the earlier speakers, and the candidates model makes the round's K joint plans
    /// (one sequential call more a round each). What `configs/paper.toml` sets, with ideal
    /// latency.
    pub fn paper() -> Self {
        Self { speaking: Speaking::InTurn, candidate_plans: CandidatePlans::Model, ..Self::default() }
    }

    /// The total score S_score = wS S + wE E + wC C.
    pub fn total(&self, safety: f64, efficiency: f64, consensus: f64) -> f64 {
        self.w_safety * safety + self.w_efficiency * efficiency + self.w_consensus * consensus
    }

    /// Checks the values; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.tau.is_finite() && (0.0..=1.0).contains(&self.tau)) {
            return Err(format!("negotiation.tau = {}: must be in [0, 1]", self.tau));
        }
        if self.max_rounds == 0 || self.max_rounds > 20 {
            return Err(format!("negotiation.max_rounds = {}: must be 1 to 20", self.max_rounds));
        }
        if self.candidates == 0 || self.candidates > 8 {
            return Err(format!("negotiation.candidates = {}: must be 1 to 8", self.candidates));
        }
        for (n, w) in
            [("w_safety", self.w_safety), ("w_efficiency", self.w_efficiency), ("w_consensus", self.w_consensus)]
        {
            if !(w.is_finite() && w >= 0.0) {
                return Err(format!("negotiation.{n} = {w}: must be >= 0"));
            }
        }
        if !(self.settled_safety.is_finite() && (0.0..=1.0).contains(&self.settled_safety)) {
            return Err(format!("negotiation.settled_safety = {}: must be in [0, 1]", self.settled_safety));
        }
        if self.w_safety + self.w_efficiency + self.w_consensus <= 0.0 {
            return Err("negotiation: the weights must not all be zero".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_papers_and_the_total_weighs_them() {
        let p = NegotiationParams::default();
        assert_eq!((p.tau, p.max_rounds, p.deep_after, p.candidates), (0.85, 3, 2, 4));
        assert!((p.total(1.0, 0.5, 0.5) - (0.5 + 0.1 + 0.15)).abs() < 1e-12);
        assert!(NegotiationParams { tau: 1.5, ..p.clone() }.validate().unwrap_err().contains("tau"));
        assert!(NegotiationParams { candidates: 0, ..p }.validate().unwrap_err().contains("candidates"));
    }
}
