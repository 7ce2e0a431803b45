//! The configuration of a run: every tunable of the world, the sensors, the driving stack and
//! the leaderboard, with the defaults of REFERENCE.md, loadable from a TOML file in which any
//! subset of fields may be given.
//!
//! ```toml
//! [sim]
//! dt = 0.05
//! [sensor]
//! dropout = 0.05
//! [drive.planner]
//! speed_cap = 8.0
//! [leaderboard]
//! penalty_vehicle = 0.6
//! [negotiation]
//! tau = 0.85
//! candidates = 4
//! [embedded]
//! self_priority_bias = 0.3
//! [models]
//! deep_reflection = "embedded"
//! ```

use colmin_drive::DriveParams;
use colmin_sim::metrics::LeaderboardParams;
use colmin_sim::observation::SensorParams;
use colmin_sim::SimParams;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Everything a run is configured by (apart from scenario, traffic, method and seed).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    pub sim: SimParams,
    pub sensor: SensorParams,
    pub drive: DriveParams,
    pub leaderboard: LeaderboardParams,
    /// Negotiation parameters (tau, R_max, k, K, weights, ESRM thresholds).
    pub negotiation: colmin_negotiate::NegotiationParams,
    /// The embedded rule-based model's behaviour.
    pub embedded: colmin_negotiate::EmbeddedParams,
    /// The model of each negotiation role (built by `colmin_models::ModelsConfig::build`).
    pub models: colmin_models::ModelsConfig,
    /// How long negotiations take in simulated time.
    pub latency: LatencyParams,
    /// V2X message loss and delay (a perfect link by default).
    pub v2x: colmin_sim::observation::V2xParams,
    /// A CAV that does not play by the rules (none by default).
    pub adversary: AdversaryParams,
}

/// How the adversarial CAV misbehaves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AdversaryMode {
    /// Every CAV cooperates.
    #[default]
    None,
    /// Takes part truthfully, then drives its own intent whatever the negotiated plan says.
    IgnorePlan,
    /// Claims FASTER (right of way) in every conflict check and negotiation, and drives its own
    /// intent whatever the plan says.
    ClaimPriority,
    /// Reports STOP (pretends to give way) in every conflict check and negotiation, and drives
    /// its own intent whatever the plan says.
    FalseIntent,
}

impl AdversaryMode {
    pub const ALL: [AdversaryMode; 4] =
        [AdversaryMode::None, AdversaryMode::IgnorePlan, AdversaryMode::ClaimPriority, AdversaryMode::FalseIntent];
    /// From its name (`none`, `ignore_plan`, `claim_priority`, `false_intent`).
    pub fn parse(s: &str) -> Option<AdversaryMode> {
        AdversaryMode::ALL.into_iter().find(|m| m.as_str() == s.trim())
    }
    pub fn as_str(self) -> &'static str {
        match self {
            AdversaryMode::None => "none",
            AdversaryMode::IgnorePlan => "ignore_plan",
            AdversaryMode::ClaimPriority => "claim_priority",
            AdversaryMode::FalseIntent => "false_intent",
        }
    }
    /// The speed intent it claims instead of its own, if it lies about it.
    pub fn claimed(self) -> Option<colmin_drive::SpeedIntent> {
        match self {
            AdversaryMode::ClaimPriority => Some(colmin_drive::SpeedIntent::Faster),
            AdversaryMode::FalseIntent => Some(colmin_drive::SpeedIntent::Stop),
            AdversaryMode::None | AdversaryMode::IgnorePlan => None,
        }
    }
}

/// The adversarial CAV of every episode.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdversaryParams {
    pub mode: AdversaryMode,
    /// Which CAV misbehaves: its index in the scenario's list of CAVs (0 = the first). A
    /// scenario with fewer CAVs has no adversary.
    pub cav: usize,
}

/// Negotiation latency in simulated time. The throughput profile is an assumption, not a
/// measurement: a 3B model served by vLLM on one A100, chosen so that the paper's ~5,000 tokens
/// per negotiation (about 4,000 prompt and 1,000 completion) take about its measured 9.5 s:
/// 4,000 / 20,000 + 1,000 / 120 + 15 calls x 0.05 s = 9.3 s.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LatencyParams {
    /// `modelled` (from tokens and this profile; the default), `ideal` (no time passes: the
    /// paper's setting, `configs/paper.toml`) or `realtime` (measured wall time).
    pub mode: colmin_negotiate::LatencyMode,
    /// Prompt tokens processed per second (prefill).
    pub prefill_tokens_per_s: f64,
    /// Prompt tokens per second of a prefix the server's cache already holds (a role's system
    /// message after its first call: `NegotiationStats::critical_cached_prompt_tokens`). Default
    /// 100,000, five times `prefill_tokens_per_s`: Anthropic's published prompt-caching
    /// figures (the announcement of 14 August 2024, "Prompt caching with Claude") give a
    /// 100,000-token cached prompt 2.4 s to the first token against 11.5 s uncached, 4.8 times
    /// faster, and those 2.4 s include the rest of the call, so the ratio bounds a cached
    /// token's cost from above; vLLM's and SGLang's prefix caches skip the cached tokens'
    /// prefill in the same way.
    pub cached_prefill_tokens_per_s: f64,
    /// Completion tokens generated per second (decode, one sequence).
    pub decode_tokens_per_s: f64,
    /// Fixed cost of one model call (scheduling, network), seconds.
    pub per_call_s: f64,
}

impl Default for LatencyParams {
    fn default() -> Self {
        Self {
            mode: colmin_negotiate::LatencyMode::Modelled,
            prefill_tokens_per_s: 20_000.0,
            cached_prefill_tokens_per_s: default_cached_prefill(),
            decode_tokens_per_s: 120.0,
            per_call_s: 0.05,
        }
    }
}

fn default_cached_prefill() -> f64 {
    100_000.0
}

impl LatencyParams {
    /// The profile as the rates a negotiation's model calls are timed by (modelled latency).
    pub fn model(&self) -> colmin_negotiate::LatencyModel {
        colmin_negotiate::LatencyModel {
            prefill_tokens_per_s: self.prefill_tokens_per_s,
            cached_prefill_tokens_per_s: self.cached_prefill_tokens_per_s,
            decode_tokens_per_s: self.decode_tokens_per_s,
            per_call_s: self.per_call_s,
        }
    }
}

impl Config {
    /// The paper's setting: a negotiation takes no simulated time (`ideal`) and follows the
    /// paper's protocol ([`NegotiationParams::paper`](colmin_negotiate::NegotiationParams::paper):
    /// in turn, candidates by the model); everything else the defaults. What
    /// `configs/paper.toml` sets.
    pub fn paper() -> Self {
        let mut c = Config::default();
        c.latency.mode = colmin_negotiate::LatencyMode::Ideal;
        c.negotiation = colmin_negotiate::NegotiationParams::paper();
        c
    }

    /// Which named setting this configuration is in, by the three settings that tell them
    /// apart (latency mode, speaking, candidate step): `the realistic setting` (the defaults'),
    /// `the paper's setting` ([`Config::paper`]'s), or none.
    pub fn named_setting(&self) -> Option<&'static str> {
        let key = |c: &Config| (c.latency.mode, c.negotiation.speaking, c.negotiation.candidate_plans);
        if key(self) == key(&Config::default()) {
            Some("the realistic setting")
        } else if key(self) == key(&Config::paper()) {
            Some("the paper's setting")
        } else {
            None
        }
    }

    /// The setting as a summary's header names it: its latency modes (`modes`, the run's
    /// `--latency` list; the configuration's own mode when empty) and its protocol, with its
    /// [name](Self::named_setting) for a run in one mode.
    pub fn setting(&self, modes: &[colmin_negotiate::LatencyMode]) -> String {
        use colmin_negotiate::{CandidatePlans, Speaking};
        let one = modes.is_empty() || modes == [self.latency.mode];
        let latency = if modes.is_empty() {
            self.latency.mode.as_str().to_string()
        } else {
            modes.iter().map(|m| m.as_str()).collect::<Vec<_>>().join(", ")
        };
        let n = &self.negotiation;
        let protocol = match (n.speaking, n.candidate_plans) {
            (Speaking::AtOnce, CandidatePlans::Rules) => "the shorter protocol (at once, candidates by rules)",
            (Speaking::InTurn, CandidatePlans::Model) => "the paper's protocol (in turn, candidates by the model)",
            (Speaking::AtOnce, CandidatePlans::Model) => "at once, candidates by the model",
            (Speaking::InTurn, CandidatePlans::Rules) => "in turn, candidates by rules",
        };
        match self.named_setting().filter(|_| one) {
            Some(name) => format!("latency {latency}, {protocol}: {name}"),
            None => format!("latency {latency}, {protocol}"),
        }
    }

    /// The coordinator of `method` with this configuration's negotiation parameters and its
    /// embedded model (`colmin_negotiate::coordinator` takes the default ones), for `seed`.
    pub fn coordinator(
        &self,
        method: &str,
        seed: u64,
    ) -> Result<Box<dyn colmin_negotiate::Coordinator>, colmin_negotiate::UnknownMethod> {
        let backends = colmin_negotiate::Backends::embedded(&self.embedded);
        colmin_negotiate::coordinator_with(method, &self.methods(), seed, &backends)
    }

    /// What the coordination methods are configured with (their models are the run's
    /// `Backends`, built from [`models`](Self::models)).
    pub fn methods(&self) -> colmin_negotiate::MethodConfig {
        colmin_negotiate::MethodConfig { negotiation: self.negotiation.clone(), embedded: self.embedded.clone() }
    }
}

/// A configuration file that could not be used.
#[derive(Debug, thiserror::Error)]
#[error("config {path}: {message}")]
pub struct ConfigError {
    pub path: String,
    pub message: String,
}

/// Largest configuration file read, bytes: anything bigger is not a hand-written configuration.
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// The longest conflict lookahead (`drive.conflict.lookahead_s`), seconds (150 waypoints at the
/// planner's 0.2 s per continued plan).
pub const MAX_LOOKAHEAD_S: f64 = 30.0;

impl Config {
    /// Reads a TOML configuration file; missing fields keep their defaults, unknown ones are errors.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let err = |message: String| ConfigError { path: path.display().to_string(), message };
        let meta = std::fs::metadata(path).map_err(|e| err(format!("cannot read: {e}")))?;
        if meta.len() > MAX_CONFIG_BYTES {
            return Err(err(format!("{} bytes is larger than the {MAX_CONFIG_BYTES} byte limit", meta.len())));
        }
        let text = std::fs::read_to_string(path).map_err(|e| err(format!("cannot read: {e}")))?;
        Config::from_toml_str(&text).map_err(err)
    }

    /// Parses and validates configuration text ([`load`](Self::load) without the file): missing
    /// fields keep their defaults, unknown ones are errors.
    pub fn from_toml_str(text: &str) -> Result<Config, String> {
        let c: Config = toml::from_str(text).map_err(|e| e.to_string())?;
        c.validate()?;
        Ok(c)
    }

    /// Checks the values that would make the loop meaningless.
    pub fn validate(&self) -> Result<(), String> {
        let s = &self.sim;
        if !(s.dt.is_finite() && s.dt > 0.0 && s.dt <= 0.5) {
            return Err(format!("sim.dt = {}: must be in (0, 0.5] seconds", s.dt));
        }
        if s.control_period == 0 {
            return Err("sim.control_period must be at least 1".into());
        }
        s.validate()?;
        if self.drive.planner.waypoints == 0
            || !(self.drive.planner.step_s.is_finite() && self.drive.planner.step_s >= 1e-3)
        {
            return Err("drive.planner: waypoints must be >= 1 and step_s > 0".into());
        }
        // The planner clips speeds to [0, speed_cap]: NaN or a negative cap would panic there.
        let cap = self.drive.planner.speed_cap;
        if !(cap.is_finite() && cap > 0.0) {
            return Err(format!("drive.planner.speed_cap = {cap}: must be a positive number of m/s"));
        }
        let la = self.drive.conflict.lookahead_s;
        if !(la.is_finite() && (0.0..=MAX_LOOKAHEAD_S).contains(&la)) {
            return Err(format!("drive.conflict.lookahead_s = {la}: must be in [0, {MAX_LOOKAHEAD_S}] seconds"));
        }
        self.sensor.validate()?;
        self.negotiation.validate()?;
        self.models.validate()?;
        let l = &self.latency;
        if !(l.prefill_tokens_per_s > 0.0
            && l.cached_prefill_tokens_per_s > 0.0
            && l.decode_tokens_per_s > 0.0
            && l.per_call_s >= 0.0
            && l.per_call_s.is_finite())
        {
            return Err("latency: token rates must be positive and per_call_s non-negative".into());
        }
        self.v2x.validate()?;
        self.drive.aeb.validate()?;
        let e = &self.embedded;
        for (name, p) in [
            ("self_priority_bias", e.self_priority_bias),
            ("feedback_compliance", e.feedback_compliance),
            ("rule_compliance", e.rule_compliance),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return Err(format!("embedded.{name} = {p}: must be in [0, 1]"));
            }
        }
        self.check_finite()
    }

    /// Every number is finite: `run.json` and every results line store the configuration as
    /// JSON, which has no NaN or infinity (serde_json writes them as `null`, which does not read
    /// back: the run could not be resumed, merged, reported or rendered).
    fn check_finite(&self) -> Result<(), String> {
        fn walk(path: &mut Vec<String>, v: &toml::Value) -> Result<(), String> {
            match v {
                toml::Value::Float(f) if !f.is_finite() => {
                    Err(format!("{} = {f}: must be a finite number", path.join(".")))
                }
                toml::Value::Table(t) => t.iter().try_for_each(|(k, v)| {
                    path.push(k.clone());
                    let r = walk(path, v);
                    path.pop();
                    r
                }),
                toml::Value::Array(a) => a.iter().try_for_each(|v| walk(path, v)),
                _ => Ok(()),
            }
        }
        let value = toml::Value::try_from(self).map_err(|e| format!("configuration: {e}"))?;
        walk(&mut Vec::new(), &value)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_partial_file_keeps_defaults_and_bad_values_name_their_field() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.toml");
        std::fs::write(&p, "[negotiation]\ntau = 0.9\n[models]\nnegotiator = \"embedded\"\n").unwrap();
        let c = Config::load(&p).unwrap();
        assert_eq!(c.negotiation.tau, 0.9);
        assert_eq!(c.negotiation.max_rounds, 3);
        std::fs::write(&p, "[models]\ndeep_reflection = \"gpt-9\"\n").unwrap();
        let e = Config::load(&p).unwrap_err().to_string();
        assert!(
            e.contains("models.deep_reflection = `gpt-9`: unknown model (use \"embedded\", \"builtin:random\""),
            "{e}"
        );
        std::fs::write(&p, "[negotiation]\ncandidates = 0\n").unwrap();
        assert!(Config::load(&p).unwrap_err().to_string().contains("negotiation.candidates"));
        for cap in ["-1.0", "0.0", "nan", "inf"] {
            std::fs::write(&p, format!("[drive.planner]\nspeed_cap = {cap}\n")).unwrap();
            let e = Config::load(&p).unwrap_err().to_string();
            assert!(e.contains("drive.planner.speed_cap"), "{cap}: {e}");
        }
        std::fs::write(&p, "[negotiation]\ntua = 0.9\n").unwrap();
        assert!(Config::load(&p).unwrap_err().to_string().contains("unknown field `tua`"));
    }

    #[test]
    fn plans_apply_each_round_and_the_conflict_lookahead_is_off_by_default_and_bounded() {
        let c = Config::default();
        assert_eq!(c.negotiation.apply, colmin_negotiate::ApplyMode::EachRound);
        assert_eq!(c.drive.conflict.lookahead_s, 0.0);
        let on = Config::from_toml_str("[drive.conflict]\nlookahead_s = 8\n").unwrap();
        assert_eq!(on.drive.conflict.lookahead_s, 8.0);
        for bad in ["-1", "31"] {
            let e = Config::from_toml_str(&format!("[drive.conflict]\nlookahead_s = {bad}\n")).unwrap_err();
            assert!(e.contains("drive.conflict.lookahead_s"), "{e}");
        }
    }

    #[test]
    fn a_cached_prefix_costs_its_tokens_at_the_cached_rate() {
        let l = LatencyParams::default();
        let st = |cached| colmin_negotiate::NegotiationStats {
            critical_prompt_tokens: 3_000,
            critical_cached_prompt_tokens: cached,
            critical_completion_tokens: 240,
            critical_calls: 4,
            ..Default::default()
        };
        let full = 3_000.0 / 20_000.0 + 240.0 / 120.0 + 4.0 * 0.05;
        assert!((l.model().calls_s(&st(0)) - full).abs() < 1e-12);
        // 2,000 of the 3,000 prompt tokens cached: they cost 2,000 / 100,000 s, not 2,000 / 20,000.
        let cached = 1_000.0 / 20_000.0 + 2_000.0 / 100_000.0 + 240.0 / 120.0 + 4.0 * 0.05;
        assert!((l.model().calls_s(&st(2_000)) - cached).abs() < 1e-12);
        assert!((full - l.model().calls_s(&st(2_000)) - 0.08).abs() < 1e-12, "0.1 s of prefill becomes 0.02 s");
        // More cached tokens than prompt tokens (a bad count) cost no more than the prompt.
        assert!(l.model().calls_s(&st(9_000)) <= full);
        let e = Config::from_toml_str("[latency]\ncached_prefill_tokens_per_s = 0\n").unwrap_err();
        assert!(e.contains("latency"), "{e}");
    }

    /// Found by the `config` fuzz target (fuzz/regressions/config/): `nan` or `inf` in a field
    /// that `validate` did not look at loaded, was written to run.json and every results line as
    /// `null`, and the run then failed reading its own results ("line 1 is not a result").
    #[test]
    fn non_finite_numbers_are_refused_with_their_field() {
        let e = Config::from_toml_str("[leaderboard]\ncollision_dedup_radius_m = nan\n").unwrap_err();
        assert_eq!(e, "leaderboard.collision_dedup_radius_m = NaN: must be a finite number");
        let e = Config::from_toml_str("[latency]\nprefill_tokens_per_s = inf\n").unwrap_err();
        assert_eq!(e, "latency.prefill_tokens_per_s = inf: must be a finite number");
        // The checks that name a range keep their own message.
        let e = Config::from_toml_str("[sim.idm]\ntime_gap = -inf\n").unwrap_err();
        assert_eq!(e, "sim.idm.time_gap = -inf: must be in [0, 10]");
        assert!(Config::from_toml_str("[sim]\ndt = nan\n").unwrap_err().starts_with("sim.dt = NaN: must be in"));
        // What is accepted comes back from JSON as it was.
        let c = Config::from_toml_str("[leaderboard]\ncollision_dedup_radius_m = 2.5\n").unwrap();
        let back: Config = serde_json::from_slice(&serde_json::to_vec(&c).unwrap()).unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn vehicle_traffic_and_sensor_parameters_out_of_range_are_refused_with_their_field() {
        for (toml, msg) in [
            ("[sim]\nmax_throttle_accel = 0.0\n", "sim.max_throttle_accel = 0: must be in (0, 50]"),
            ("[sim]\nmax_brake_decel = -8.0\n", "sim.max_brake_decel = -8: must be in (0, 50]"),
            ("[sim]\nmax_steer_angle = 3.0\n", "sim.max_steer_angle = 3: must be in (0, 1.5]"),
            ("[sim]\ndrag = -0.1\n", "sim.drag = -0.1: must be in [0, 1]"),
            ("[sim]\nyield_margin_s = nan\n", "sim.yield_margin_s = NaN: must be in [0, 60]"),
            (
                "[sim.idm]\ncomfort_decel = 5.0\n",
                "sim.idm.comfort_decel = 5: must be in [-50, 0) (a deceleration is negative)",
            ),
            ("[sim.idm]\ndelta = 0.0\n", "sim.idm.delta = 0: must be in (0, 16]"),
            ("[sim.idm]\ntime_gap = 1e6\n", "sim.idm.time_gap = 1000000: must be in [0, 10]"),
            ("[sensor]\nrange = 0.0\n", "sensor.range = 0: must be in (0, 1000]"),
            ("[sensor]\npos_noise = -0.5\n", "sensor.pos_noise = -0.5: must be in [0, 10]"),
            ("[sensor]\ndropout = 2.0\n", "sensor.dropout = 2: must be in [0, 1]"),
            ("[embedded]\nrule_compliance = 1.5\n", "embedded.rule_compliance = 1.5: must be in [0, 1]"),
            ("[embedded]\nfeedback_compliance = -0.1\n", "embedded.feedback_compliance = -0.1: must be in [0, 1]"),
            ("[drive.aeb]\nbrake_decel = 0.0\n", "drive.aeb.brake_decel = 0: must be in (0, 50]"),
            ("[drive.aeb]\nhorizon_s = -1.0\n", "drive.aeb.horizon_s = -1: must be in [0, 60]"),
            ("[v2x]\nmax_age_s = nan\n", "v2x.max_age_s = NaN: must be in [0, 60]"),
        ] {
            assert_eq!(Config::from_toml_str(toml).unwrap_err(), msg, "{toml}");
        }
        // The defaults, and the edges of the ranges, load.
        assert!(Config::from_toml_str("[sim]\ndrag = 0.0\nmax_steer_angle = 1.5\n").is_ok());
        assert!(Config::default().validate().is_ok());
    }

    #[test]
    fn an_oversized_file_is_refused_before_it_is_read() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("big.toml");
        // A valid file, padded with a comment past the limit.
        let mut text = String::from("[negotiation]\ntau = 0.9\n# ");
        text.push_str(&"x".repeat(MAX_CONFIG_BYTES as usize));
        std::fs::write(&p, text).unwrap();
        let e = Config::load(&p).unwrap_err().to_string();
        assert!(e.contains("big.toml") && e.contains("larger than the 1048576 byte limit"), "{e}");
        let e = Config::load(&dir.path().join("missing.toml")).unwrap_err().to_string();
        assert!(e.contains("missing.toml: cannot read"), "{e}");
    }
}
