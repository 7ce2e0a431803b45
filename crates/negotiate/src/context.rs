//! The typed context of a model request, by role: what [`crate::prompts::build`] writes into
//! the prompt, and what [`crate::prompts::decode`] reads back from it. Every model, the embedded
//! rule-based one included, answers from the prompt's text; the typed value stays attached to
//! the request only for test instruments that label what they record.

use crate::protocol::{Candidate, JudgedPlan, NamedPlan, PairSafety, Proposal, SelfView, VehicleView};
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// A round as deep reflection remembers it: its messages, its best plan (the one candidate
/// kept, `best` 0) with its scores, its feedback.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RoundSummary {
    pub index: usize,
    pub proposals: Vec<Proposal>,
    pub candidates: Vec<Candidate>,
    pub best: usize,
    pub feedback: Vec<String>,
}

/// The context of a request, by role.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "role", rename_all = "snake_case")]
pub enum RoleContext {
    Negotiator {
        me: SelfView,
        others: Vec<VehicleView>,
        /// Pairs of members whose plans conflict.
        conflicts: Vec<(String, String)>,
        /// The round, from 0 (the prompt writes it from 1).
        round: usize,
        /// The messages of the round's earlier speakers.
        round_messages: Vec<Proposal>,
        /// The history as the negotiators get it: the best plan of the rounds so far, with its
        /// scores and its pairwise safety (`None` in the first round).
        best_so_far: Option<Candidate>,
        /// ESRM's feedback on the last round.
        feedback: Vec<String>,
        rule: Option<String>,
        k: usize,
    },
    Candidates {
        members: Vec<SelfView>,
        conflicts: Vec<(String, String)>,
        round_messages: Vec<Proposal>,
        feedback: Vec<String>,
        rule: Option<String>,
        k: usize,
    },
    /// One call scores every candidate of the round.
    Consensus {
        /// The round's candidates in order, with their planned safety and efficiency.
        plans: Vec<JudgedPlan>,
        /// The round's messages as the judge reads them: the intents, without the free text.
        round_messages: Vec<Proposal>,
    },
    ShallowReflection {
        plan: NamedPlan,
        safety: f64,
        efficiency: f64,
        consensus: f64,
        total: f64,
        /// The score that ends the negotiation.
        #[serde(default = "default_tau")]
        tau: f64,
        pairwise: Vec<PairSafety>,
        pair_threshold: f64,
        efficiency_threshold: f64,
    },
    DeepReflection {
        members: Vec<SelfView>,
        conflicts: Vec<(String, String)>,
        history: Arc<Vec<RoundSummary>>,
        max_chars: usize,
        /// ESRM's pair threshold: a pair below it may conflict.
        #[serde(default = "default_pair_threshold")]
        pair_threshold: f64,
    },
}

fn default_tau() -> f64 {
    crate::NegotiationParams::default().tau
}

fn default_pair_threshold() -> f64 {
    crate::NegotiationParams::default().esrm_pair_threshold
}
