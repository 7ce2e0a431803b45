//! The negotiation core on hand-built conflict groups: termination, speaking order, the
//! evaluator's formulas, ESRM, LDRM, candidates, repairs and fallbacks, what each prompt
//! carries, and determinism; under the paper's protocol (in turn, candidates by the model),
//! which asks every role.

use colmin_drive::SpeedIntent;
use colmin_llm::{ChatError, ChatModel, Role, ScriptedModel};
use colmin_negotiate::evaluator::Evaluator;
use colmin_negotiate::lmin::rule_feedback;
use colmin_negotiate::protocol::{PairSafety, Scores, Transcript};
use colmin_negotiate::testing::{conforms, crossing_group};
use colmin_negotiate::{EmbeddedModel, ModelNegotiation, NegotiationParams, RoleModels, Variant};
use std::sync::Arc;

fn scripted_negotiation(model: Arc<ScriptedModel>, variant: Variant) -> ModelNegotiation {
    let m: Arc<dyn ChatModel> = model;
    ModelNegotiation::new(variant, RoleModels::all(m), NegotiationParams::paper(), 1)
}

fn embedded(variant: Variant, bias: f64) -> ModelNegotiation {
    let params = colmin_negotiate::EmbeddedParams { self_priority_bias: bias, ..Default::default() };
    let m: Arc<dyn ChatModel> = Arc::new(EmbeddedModel::new(params));
    ModelNegotiation::new(variant, RoleModels::all(m), NegotiationParams::paper(), 1)
}

const PROPOSAL: &str = r#"{"messages": [{"strategy": "safe", "my_intent": "STOP", "text": "after you"}]}"#;
const CANDIDATES: &str = r#"{"candidates": [{"plan": {"cav1": "FASTER", "cav2": "STOP", "cav3": "KEEP"}}, {"plan": {"cav1": "STOP", "cav2": "FASTER", "cav3": "KEEP"}}]}"#;

/// A scripted model that answers every role with the same texts, consensus `score` for both
/// candidates.
fn fixed(score: u32) -> Arc<ScriptedModel> {
    let one = format!(r#"{{"analysis": "ok", "score": {score}}}"#);
    let consensus = format!(r#"{{"scores": [{one}, {one}]}}"#);
    Arc::new(ScriptedModel::from_fn("fixed", move |r| {
        Ok(match r.role {
            Role::Negotiator => PROPOSAL.to_string(),
            Role::Candidates => CANDIDATES.to_string(),
            Role::Consensus => consensus.clone(),
            Role::ShallowReflection => r#"{"feedback": ["cav1 and cav2 may conflict"]}"#.to_string(),
            Role::DeepReflection => {
                r#"{"mistake": "cav2 insisted", "new_rule": "cav2 must yield to cav1.", "trend_analysis": "flat"}"#
                    .to_string()
            }
        })
    }))
}

#[test]
fn stops_at_tau_in_the_first_round_and_runs_r_max_rounds_otherwise() {
    let req = crossing_group();
    let t = scripted_negotiation(fixed(100), Variant::Colmin).negotiate(&req);
    assert_eq!(t.rounds.len(), 1);
    assert!(t.converged);
    let t = scripted_negotiation(fixed(0), Variant::Colmin).negotiate(&req);
    assert_eq!(t.rounds.len(), 3, "R_max = 3");
    assert!(!t.converged);
    // Without consensus the best plan so far is executed: the highest total over all rounds.
    let best = t.rounds.iter().flat_map(|r| &r.candidates).map(|c| c.scores.total).fold(f64::MIN, f64::max);
    assert_eq!(t.chosen_scores.total, best);
    // Both are 30 m from the crossing: the safe plans are the ones where one of them stops.
    assert!(t.chosen_scores.safety > 0.9, "{:?}", t.chosen_scores);
}

#[test]
fn vehicles_speak_in_order_of_their_distance_sum_and_hear_the_earlier_speakers() {
    let req = crossing_group();
    let model = fixed(0);
    let t = scripted_negotiation(model.clone(), Variant::Lmin).negotiate(&req);
    // Distance sums: cav1 42.4 + 45.3 = 87.7, cav2 42.4 + 81.0 = 123.4, cav3 45.3 + 81.0 = 126.3.
    assert_eq!(t.rounds[0].order, vec!["cav1", "cav2", "cav3"]);
    let asked: Vec<String> = model
        .requests_for(Role::Negotiator)
        .iter()
        .take(3)
        .map(|r| r.last_user_text().unwrap_or("").to_string())
        .collect();
    assert!(asked[0].starts_with("You are cav1"));
    assert!(asked[0].contains("Messages this round:\n(none yet)"));
    assert!(asked[1].starts_with("You are cav2") && asked[1].contains("- cav1 [safe]: STOP: \"after you\""));
    assert!(asked[2].contains("- cav2 [safe]"));
}

#[test]
fn safety_and_efficiency_are_computed_from_the_planned_waypoints() {
    let req = crossing_group();
    let mut ev = Evaluator::new(&req);
    let p = NegotiationParams::paper();
    let stop_2: colmin_negotiate::protocol::NamedPlan =
        [("cav1", SpeedIntent::Keep), ("cav2", SpeedIntent::Stop), ("cav3", SpeedIntent::Keep)]
            .iter()
            .map(|(k, v)| (k.to_string(), *v))
            .collect();
    let e = ev.evaluate(&stop_2, &p);
    // By hand: cav1 and cav3 keep 8 m/s (32 m in 4 s, efficiency 1); cav2 stops from 8 m/s at
    // -10 m/s^2: 6, 4, 2, 0 -> 0.2 (7 + 5 + 3 + 1) = 3.2 m, efficiency 3.2 / 4 / 8 = 0.1.
    assert!((e.efficiency - (1.0 + 0.1 + 1.0) / 3.0).abs() < 1e-9, "{}", e.efficiency);
    // Pairwise safety from the minimum same-index distance, by the logistic formula.
    let d12 =
        (0..20).map(|k| ev.member_plan(0).points[k].dist(ev.member_plan(1).points[k])).fold(f64::INFINITY, f64::min);
    let s12 = e.pairwise.iter().find(|x| x.a == "cav1" && x.b == "cav2").unwrap().safety;
    assert!((s12 - 1.0 / (1.0 + (-2.0 * (d12 - 3.0)).exp())).abs() < 1e-4);
    assert!((e.safety - e.pairwise.iter().map(|x| x.safety).fold(1.0, f64::min)).abs() < 1e-4);
    // Both keeping their speed meet at the crossing: unsafe.
    let keep: colmin_negotiate::protocol::NamedPlan =
        ["cav1", "cav2", "cav3"].iter().map(|k| (k.to_string(), SpeedIntent::Keep)).collect();
    assert!(ev.evaluate(&keep, &p).safety < 0.1);
}

#[test]
fn esrm_names_conflicting_pairs_and_slow_plans() {
    let p = NegotiationParams::paper();
    let scores = Scores {
        safety: 0.4,
        efficiency: 0.3,
        consensus: 0.5,
        total: 0.0,
        pairwise: vec![
            PairSafety { a: "cav1".into(), b: "cav2".into(), safety: 0.4 },
            PairSafety { a: "cav1".into(), b: "cav3".into(), safety: 0.71 },
        ],
    };
    assert_eq!(
        rule_feedback(&scores, &p),
        vec![
            "vehicles cav1 and cav2 may conflict: one should yield, the other pass faster",
            "some vehicles can go faster"
        ]
    );
    let fine = Scores { safety: 0.9, efficiency: 0.5, pairwise: vec![], ..scores };
    assert!(rule_feedback(&fine, &p).is_empty());
}

#[test]
fn deep_reflection_runs_exactly_after_k_rounds_and_its_rule_reaches_the_next_prompts() {
    let req = crossing_group();
    let model = fixed(0);
    let mut n = scripted_negotiation(model.clone(), Variant::Colmin);
    n.params.feedback = colmin_negotiate::params::FeedbackMode::Model;
    let t = n.negotiate(&req);
    assert_eq!(model.requests_for(Role::DeepReflection).len(), 1, "R_max 3, k 2: once, before round 3");
    assert!(t.rounds[0].guidance.is_none() && t.rounds[1].guidance.is_none());
    assert_eq!(t.rounds[2].guidance.as_ref().unwrap().new_rule, "cav2 must yield to cav1.");
    let prompts = model.requests_for(Role::Negotiator);
    assert_eq!(prompts.len(), 9);
    for (n, r) in prompts.iter().enumerate() {
        let text = r.last_user_text().unwrap_or("");
        assert_eq!(text.contains("cav2 must yield to cav1."), n >= 6, "prompt {n}");
        // The feedback of the round before reaches rounds 2 and 3, and so does the best plan so
        // far with its scores (not the earlier rounds' messages).
        assert_eq!(text.contains("- cav1 and cav2 may conflict"), n >= 3, "prompt {n}");
        let best = t.rounds[0].candidates[t.rounds[0].best].plan.clone();
        let best = colmin_negotiate::prompts::plan_text(&best) + ": safety ";
        assert_eq!(text.contains(&best), n >= 3, "prompt {n}");
        assert!(!text.contains("Round 1:"), "prompt {n}");
    }
    // The deep reflection sees the whole history.
    let deep = &model.requests_for(Role::DeepReflection)[0];
    let text = deep.last_user_text().unwrap_or("");
    assert!(text.contains("Round 1:") && text.contains("Round 2:"));
    // lmin+esrm never reflects deeply; lmin gives no feedback at all.
    let model = fixed(0);
    let t = scripted_negotiation(model.clone(), Variant::LminEsrm).negotiate(&req);
    assert!(model.requests_for(Role::DeepReflection).is_empty() && t.rounds.iter().all(|r| r.guidance.is_none()));
    let t = scripted_negotiation(fixed(0), Variant::Lmin).negotiate(&req);
    assert!(t.rounds.iter().all(|r| r.feedback.is_empty()));
}

#[test]
fn the_embedded_model_gives_k_distinct_candidates_and_a_safe_converged_plan() {
    let req = crossing_group();
    let t = embedded(Variant::Colmin, 0.0).negotiate(&req);
    let c = &t.rounds[0].candidates;
    assert_eq!(c.len(), 4);
    for i in 0..c.len() {
        for j in i + 1..c.len() {
            assert_ne!(c[i].plan, c[j].plan);
        }
    }
    assert!(t.converged, "{:?}", t.chosen_scores);
    assert!(t.chosen_scores.safety > 0.9);
    // Both straight, same arrival: the tie goes to the lower id.
    assert_eq!(t.chosen.get("cav1"), Some(&SpeedIntent::Faster), "{:?}", t.chosen);
    assert_eq!(t.chosen.get("cav2").map(|i| *i <= SpeedIntent::Slower), Some(true), "{:?}", t.chosen);
    assert!(t.repairs.is_empty(), "{:?}", t.repairs);
    assert!(t.accounting.prompt_tokens > 0 && t.accounting.completion_tokens > 0);
    // Single: one message per vehicle, one candidate per round.
    let t = embedded(Variant::Single, 0.0).negotiate(&req);
    assert!(t.rounds.iter().all(|r| r.candidates.len() == 1 && r.proposals.len() == 3));
}

#[test]
fn garbage_answers_are_repaired_or_replaced_by_recorded_fallbacks() {
    let req = crossing_group();
    let model = Arc::new(ScriptedModel::from_fn("garbage", |r| match r.role {
        Role::Negotiator => Ok("I refuse to answer in JSON.".to_string()),
        Role::Candidates => {
            Ok("```json\n{\"candidates\": [{\"plan\": {\"cav1\": \"FASTER\", \"cav7\": \"STOP\",}}]}\n```".to_string())
        }
        Role::Consensus => Err(ChatError::Timeout("no answer in 30 s".into())),
        _ => Ok("{}".to_string()),
    }));
    let t = scripted_negotiation(model, Variant::LminEsrm).negotiate(&req);
    let fallbacks: Vec<&str> = t.repairs.iter().filter(|r| r.fallback).map(|r| r.role.as_str()).collect();
    assert!(fallbacks.contains(&"negotiator") && fallbacks.contains(&"consensus"), "{fallbacks:?}");
    let repairs: Vec<&str> = t.repairs.iter().filter(|r| !r.fallback).map(|r| r.reason.as_str()).collect();
    assert!(repairs.iter().any(|r| r.contains("unknown vehicle `cav7`")), "{repairs:?}");
    assert!(repairs.iter().any(|r| r.contains("cav2 missing, given KEEP")), "{repairs:?}");
    assert!(repairs.iter().any(|r| r.contains("only 1 distinct candidates of the 4")), "{repairs:?}");
    assert!(t.rounds[0].proposals.iter().all(|p| p.text.contains("fallback")));
    assert_eq!(t.accounting.fallbacks.get("negotiator"), Some(&9));
    // Still a plan for everyone.
    assert_eq!(t.chosen.len(), 3);
}

#[test]
fn the_same_request_gives_the_same_transcript() {
    let req = crossing_group();
    let a: Transcript = embedded(Variant::Colmin, 0.5).negotiate(&req);
    let b: Transcript = embedded(Variant::Colmin, 0.5).negotiate(&req);
    assert_eq!(serde_json::to_string(&a).unwrap(), serde_json::to_string(&b).unwrap());
}

#[test]
fn one_consensus_call_scores_a_round_and_each_roles_prefix_is_cached_after_its_first_call() {
    let req = crossing_group();
    let model = fixed(0);
    let n = scripted_negotiation(model.clone(), Variant::Colmin);
    let t = n.negotiate(&req);
    let a = &t.accounting;
    let rounds = t.rounds.len() as u64;
    assert_eq!(rounds, 3);
    assert_eq!(a.calls.get("consensus"), Some(&rounds), "one consensus call per round");
    assert!(t.rounds.iter().all(|r| r.candidates.len() == 2 && r.candidates[0].scores.consensus == 0.0));
    assert!(t.repairs.iter().all(|r| !r.fallback), "{:?}", t.repairs);
    assert_eq!(a.critical_calls, a.calls.values().sum::<u64>(), "the calls are sequential");
    // Every call of a role has the same system message; after its first call it is cached.
    let requests = model.requests();
    let system = |role: Role| {
        let of: Vec<String> =
            requests.iter().filter(|r| r.role == role).map(|r| r.messages[0].content.clone()).collect();
        assert!(of.windows(2).all(|w| w[0] == w[1]), "{role:?}: the system message varies");
        (of.len() as u64, of.first().map_or(0, |s| colmin_llm::estimate_tokens(s)))
    };
    let per_role: Vec<(u64, u64)> = Role::ALL.iter().map(|r| system(*r)).collect();
    let after_first: u64 = per_role.iter().map(|(calls, tokens)| calls.saturating_sub(1) * tokens).sum();
    assert_eq!((a.cached_prompt_tokens, a.critical_cached_prompt_tokens), (after_first, after_first));
    assert!(a.cached_prompt_tokens > 0 && a.cached_prompt_tokens < a.prompt_tokens);
    // The next negotiation on the same coordinator finds every role's prefix cached.
    let again = n.negotiate(&req).accounting;
    let every: u64 = per_role.iter().map(|(calls, tokens)| calls * tokens).sum();
    assert_eq!(again.cached_prompt_tokens, every);
}

/// The embedded model behind a check of every answer against the schema its request carries.
struct Checked {
    inner: EmbeddedModel,
    roles: std::sync::Mutex<Vec<Role>>,
}

impl ChatModel for Checked {
    fn name(&self) -> &str {
        "checked-embedded"
    }
    fn chat(&self, r: &colmin_llm::ChatRequest) -> Result<colmin_llm::ChatResponse, ChatError> {
        let answer = self.inner.chat(r)?;
        let v: serde_json::Value =
            serde_json::from_str(&answer.text).map_err(|e| ChatError::BadResponse(e.to_string()))?;
        let schema = r.response_schema.as_ref().ok_or(ChatError::Refused("no schema on the request".into()))?;
        conforms(&v, schema, "$").map_err(|e| ChatError::BadResponse(format!("{:?}: {e}", r.role)))?;
        self.roles.lock().unwrap().push(r.role);
        Ok(answer)
    }
}

#[test]
fn every_answer_of_the_embedded_model_fits_the_json_schema_sent_with_its_request() {
    let req = crossing_group();
    let checked = Arc::new(Checked {
        inner: EmbeddedModel::new(colmin_negotiate::EmbeddedParams { self_priority_bias: 0.9, ..Default::default() }),
        roles: Default::default(),
    });
    let m: Arc<dyn ChatModel> = checked.clone();
    let mut params =
        NegotiationParams { tau: 1.01, stop: colmin_negotiate::StopRule::Tau, ..NegotiationParams::paper() };
    params.feedback = colmin_negotiate::params::FeedbackMode::Model;
    let t = ModelNegotiation::new(Variant::Colmin, RoleModels::all(m), params, 1).negotiate(&req);
    // A failed check would be a recorded fallback.
    assert!(t.repairs.iter().all(|r| !r.fallback), "{:?}", t.repairs);
    let roles = checked.roles.lock().unwrap().clone();
    for role in Role::ALL {
        assert!(roles.contains(&role), "{role:?} was never asked");
    }
    // The checker itself rejects what does not fit.
    let s = colmin_negotiate::schemas::schema(Role::Consensus);
    assert!(conforms(&serde_json::json!({"scores": [{"analysis": "x", "score": 50}]}), &s, "$").is_ok());
    assert!(conforms(&serde_json::json!({"scores": [{"analysis": "x", "score": 101}]}), &s, "$").is_err());
    assert!(conforms(&serde_json::json!({"scores": [{"analysis": "x", "score": 50, "extra": 1}]}), &s, "$").is_err());
}
