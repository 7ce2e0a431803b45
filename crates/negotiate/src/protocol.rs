//! The negotiation's protocol as plain data: what a vehicle knows of the others, the messages
//! it sends, joint plans with their scores, feedback, deep-reflection guidance, repairs, and the
//! transcript of a whole negotiation. Vehicles are named by their ids as the models see them
//! (`cav1`, `cav2`, ...).

use colmin_drive::{Direction, SpeedIntent};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// A joint plan by vehicle name.
pub type NamedPlan = BTreeMap<String, SpeedIntent>;

/// The four strategies each vehicle proposes (REFERENCE section 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Strategy {
    /// Go first.
    Aggressive,
    /// Yield.
    Safe,
    Compromise,
    /// Alternative, cooperative.
    Alternative,
}

impl Strategy {
    pub const ALL: [Strategy; 4] = [Strategy::Aggressive, Strategy::Safe, Strategy::Compromise, Strategy::Alternative];
    pub fn as_str(self) -> &'static str {
        match self {
            Strategy::Aggressive => "aggressive",
            Strategy::Safe => "safe",
            Strategy::Compromise => "compromise",
            Strategy::Alternative => "alternative",
        }
    }
    pub fn parse(s: &str) -> Option<Strategy> {
        let s = s.trim().to_ascii_lowercase();
        Strategy::ALL
            .into_iter()
            .find(|x| s.starts_with(x.as_str()) || (s == "cooperative" && *x == Strategy::Alternative))
    }
}

/// What a vehicle knows of itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SelfView {
    pub id: String,
    pub speed: f64,
    pub intent: SpeedIntent,
    pub direction: Direction,
    /// Distance along its route to the group's conflict point, metres.
    pub distance_to_conflict: f64,
    /// Estimated time to reach it at the current speed (1 m/s at least), seconds.
    pub eta_s: f64,
}

/// Relative heading of another vehicle, in four bins.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RelHeading {
    Same,
    Opposite,
    CrossingFromLeft,
    CrossingFromRight,
}

impl RelHeading {
    /// Every bin.
    pub const ALL: [RelHeading; 4] =
        [RelHeading::Same, RelHeading::Opposite, RelHeading::CrossingFromLeft, RelHeading::CrossingFromRight];

    /// The bin in the protocol's words, as the prompts write it (`crossing from the left`).
    pub fn as_str(self) -> &'static str {
        match self {
            RelHeading::Same => "same direction",
            RelHeading::Opposite => "opposite direction",
            RelHeading::CrossingFromLeft => "crossing from the left",
            RelHeading::CrossingFromRight => "crossing from the right",
        }
    }
}

/// What a vehicle knows of another member of the group.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VehicleView {
    pub id: String,
    /// Distance between the two, metres.
    pub distance: f64,
    /// Where it is, in one of 8 sectors of 45 degrees: `front`, `front-left`, `left`, ...
    pub sector: String,
    pub heading: RelHeading,
    pub speed: f64,
    pub intent: SpeedIntent,
    pub direction: Direction,
    pub distance_to_conflict: f64,
    pub eta_s: f64,
}

/// One message of a vehicle: a strategy with its own intent and what it asks of the others.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Proposal {
    pub vehicle: String,
    pub strategy: Strategy,
    pub my_intent: SpeedIntent,
    #[serde(default)]
    pub others: NamedPlan,
    #[serde(default)]
    pub text: String,
}

/// Scores of a candidate joint plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scores {
    pub safety: f64,
    pub efficiency: f64,
    pub consensus: f64,
    pub total: f64,
    /// Pairwise safety of every pair of members (and of members with perceived obstacles).
    pub pairwise: Vec<PairSafety>,
}

/// Safety between two members, or a member and a perceived obstacle (`b` = `obstacle#N`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PairSafety {
    pub a: String,
    pub b: String,
    pub safety: f64,
}

/// A candidate joint plan of a round.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    pub plan: NamedPlan,
    pub scores: Scores,
    /// The consensus model's analysis.
    #[serde(default)]
    pub analysis: String,
}

/// A candidate joint plan as the consensus call judges it: the plan and the evaluator's
/// planned safety and efficiency.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JudgedPlan {
    pub plan: NamedPlan,
    pub safety: f64,
    pub efficiency: f64,
}

/// Deep reflection's answer (LDRM).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Guidance {
    pub mistake: String,
    pub new_rule: String,
    pub trend_analysis: String,
}

/// A repair of a model answer, or a fallback that replaced it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Repair {
    pub role: String,
    pub round: usize,
    pub vehicle: Option<String>,
    pub reason: String,
    /// True when the answer was unusable and a safe fallback was used instead.
    pub fallback: bool,
}

/// One round of a negotiation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Round {
    pub index: usize,
    /// Speaking order (with `at_once`, the order of the calls sent together).
    pub order: Vec<String>,
    /// Whether the members spoke at once (`negotiation.speaking = "at_once"`): none heard this
    /// round's messages. Left out when false.
    #[serde(default, skip_serializing_if = "is_false")]
    pub at_once: bool,
    pub proposals: Vec<Proposal>,
    pub candidates: Vec<Candidate>,
    /// Index of the best candidate of this round.
    pub best: usize,
    /// Feedback for the next round (ESRM), empty when none.
    pub feedback: Vec<String>,
    /// Deep reflection made before this round, if any.
    pub guidance: Option<Guidance>,
}

fn is_false(b: &bool) -> bool {
    !*b
}

/// Token and call accounting of one negotiation.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Accounting {
    pub calls: BTreeMap<String, u64>,
    pub prompt_tokens: u64,
    pub completion_tokens: u64,
    pub fallbacks: BTreeMap<String, u64>,
    /// How token counts were obtained (`server`, `counted` or `estimated`).
    pub usage_source: String,
    /// Tokens and calls on the critical path: what a sequential client waits for, with a batch
    /// of concurrent calls counted as one call of its longest prompt and its longest answer
    /// (for modelled latency).
    #[serde(default)]
    pub critical_prompt_tokens: u64,
    #[serde(default)]
    pub critical_completion_tokens: u64,
    #[serde(default)]
    pub critical_calls: u64,
    /// Prompt tokens a prefix cache holds (a role's system message on every call of that role
    /// after its first on the coordinator's models, see [`crate::lmin`]), of all calls and of
    /// the critical path's; they are part of the prompt tokens above.
    #[serde(default)]
    pub cached_prompt_tokens: u64,
    #[serde(default)]
    pub critical_cached_prompt_tokens: u64,
    /// Prompt and completion tokens by role, of all calls (where the tokens go).
    #[serde(default)]
    pub role_tokens: BTreeMap<String, [u64; 2]>,
}

/// The transcript of a whole negotiation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Transcript {
    pub method: String,
    pub members: Vec<String>,
    pub rounds: Vec<Round>,
    /// The executed plan.
    pub chosen: NamedPlan,
    pub chosen_scores: Scores,
    /// Best-so-far reached tau.
    pub converged: bool,
    /// Vehicles that kept their decision although the previous round's feedback said to change it.
    pub overconfident: Vec<String>,
    pub repairs: Vec<Repair>,
    pub accounting: Accounting,
    /// Why it ended before R_max rounds and short of tau: its next round's plan could not have
    /// arrived while still of use (`negotiation.late_rounds`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub out_of_time: Option<String>,
}
