//! The candidate step by rules (`negotiation.candidate_plans = "rules"`): the embedded
//! candidates model's plans without its call.

use colmin_llm::{ChatError, ChatModel, ChatRequest, ChatResponse, Role};
use colmin_negotiate::testing::crossing_group;
use colmin_negotiate::{
    CandidatePlans, EmbeddedModel, EmbeddedParams, ModelNegotiation, NegotiationParams, RoleModels, StopRule, Variant,
};
use std::sync::Arc;

/// The paper's protocol (candidates by the model, in turn).
fn by_model() -> NegotiationParams {
    NegotiationParams::paper()
}

fn rules() -> NegotiationParams {
    NegotiationParams { candidate_plans: CandidatePlans::Rules, ..by_model() }
}

/// The paper's protocol, and a tau out of reach under the paper's stopping rule (R_max rounds,
/// deep reflection included).
fn settings() -> [NegotiationParams; 2] {
    [by_model(), NegotiationParams { tau: 0.99, stop: StopRule::Tau, ..by_model() }]
}

#[test]
fn by_rules_the_embedded_models_plans_are_chosen_without_its_call() {
    let req = crossing_group();
    let mut rounds_seen = std::collections::BTreeSet::new();
    for (seed, params) in (0..12).flat_map(|seed| settings().map(|p| (seed, p))) {
        // Stubborn vehicles half the time.
        let embedded = EmbeddedParams { self_priority_bias: 0.5, ..Default::default() };
        let model: Arc<dyn ChatModel> = Arc::new(EmbeddedModel::new(embedded));
        let by_model = ModelNegotiation::new(Variant::Colmin, RoleModels::all(model.clone()), params.clone(), seed)
            .negotiate(&req);
        let by_rules = ModelNegotiation::new(
            Variant::Colmin,
            RoleModels::all(model),
            NegotiationParams { candidate_plans: CandidatePlans::Rules, ..params },
            seed,
        )
        .negotiate(&req);
        rounds_seen.insert(by_model.rounds.len());
        // The same rounds, plans, scores and outcome...
        assert_eq!(by_model.rounds, by_rules.rounds, "seed {seed}");
        assert_eq!((&by_model.chosen, by_model.converged), (&by_rules.chosen, by_rules.converged));
        // ... without a candidates call: one call and its tokens fewer per round.
        let (a, b) = (&by_model.accounting, &by_rules.accounting);
        assert_eq!(a.calls.get("candidates"), Some(&(by_model.rounds.len() as u64)));
        assert_eq!(b.calls.get("candidates"), None);
        assert!(!b.role_tokens.contains_key("candidates"));
        assert_eq!(a.critical_calls - b.critical_calls, by_model.rounds.len() as u64);
        assert!(b.prompt_tokens + b.completion_tokens < a.prompt_tokens + a.completion_tokens);
        assert!(b.fallbacks.is_empty(), "{:?}", b.fallbacks);
    }
    // Negotiations of one round and of several were compared.
    assert!(rounds_seen.len() > 1, "rounds: {rounds_seen:?}");
}

/// The embedded model, but a candidates call is an error the negotiation would record.
struct NoCandidates(EmbeddedModel);

impl ChatModel for NoCandidates {
    fn name(&self) -> &str {
        "no-candidates"
    }
    fn chat(&self, request: &ChatRequest) -> Result<ChatResponse, ChatError> {
        if request.role == Role::Candidates {
            return Err(ChatError::Refused("no candidates model here".into()));
        }
        self.0.chat(request)
    }
}

#[test]
fn by_rules_the_candidates_model_is_never_asked() {
    let req = crossing_group();
    let model: Arc<dyn ChatModel> = Arc::new(NoCandidates(EmbeddedModel::default()));
    let t = ModelNegotiation::new(Variant::Colmin, RoleModels::all(model.clone()), rules(), 3).negotiate(&req);
    assert!(t.accounting.fallbacks.is_empty(), "{:?}", t.accounting.fallbacks);
    assert!(t.rounds.iter().all(|r| r.candidates.len() == 4), "K plans a round");
    // Asked by the model, the same refusal is a recorded fallback to all KEEP.
    let t = ModelNegotiation::new(Variant::Colmin, RoleModels::all(model), by_model(), 3).negotiate(&req);
    assert!(t.accounting.fallbacks.get("candidates").copied().unwrap_or(0) > 0, "{:?}", t.accounting.fallbacks);
}

#[test]
fn the_setting_is_read_by_name_and_defaults_to_rules() {
    // Rules by default (one sequential call fewer a round); the paper's protocol asks the model.
    assert_eq!(NegotiationParams::default().candidate_plans, CandidatePlans::Rules);
    assert_eq!(NegotiationParams::paper().candidate_plans, CandidatePlans::Model);
    for (name, value) in [("model", CandidatePlans::Model), ("rules", CandidatePlans::Rules)] {
        let p: NegotiationParams = serde_json::from_str(&format!(r#"{{"candidate_plans": "{name}"}}"#)).unwrap();
        let written = serde_json::to_value(&p).unwrap();
        assert_eq!((p.candidate_plans, written["candidate_plans"].as_str()), (value, Some(name)));
    }
    assert!(serde_json::from_str::<NegotiationParams>(r#"{"candidate_plans": "oracle"}"#).is_err());
}
