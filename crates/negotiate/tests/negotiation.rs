//! The negotiation core on hand-built conflict groups: termination, speaking order, the
//! evaluator's formulas, ESRM, LDRM, candidates, repairs and fallbacks, what each prompt
//! carries, and determinism.

use colmin_drive::conflict::{closest_approach, pairwise_safety, ConflictEdge};
use colmin_drive::planner::{plan, Plan, PlannerInput, PlannerParams};
use colmin_drive::{Direction, Intent, SpeedIntent};
use colmin_llm::{ChatError, ChatModel, Role, ScriptedModel};
use colmin_negotiate::evaluator::Evaluator;
use colmin_negotiate::lmin::rule_feedback;
use colmin_negotiate::protocol::{PairSafety, Scores, Transcript};
use colmin_negotiate::{
    EmbeddedModel, Member, ModelNegotiation, NegotiationParams, NegotiationRequest, RoleModels, Variant,
};
use colmin_sim::builders::{four_way, JunctionParams};
use colmin_sim::map::Turn;
use colmin_sim::route::RouteCommand;
use colmin_sim::{ActorId, Route};
use std::sync::Arc;

/// Three CAVs: cav1 from the south and cav2 from the east meet at the crossing (5.25, 5.25)
/// 30 m ahead of both; cav3 follows far behind cav1.
fn group() -> NegotiationRequest<'static> {
    let m = four_way(&JunctionParams::default()).unwrap();
    let straight = [RouteCommand::Turn { turn: Turn::Straight }];
    let routes: Vec<&'static Route> = [("s_in_0", 65.25), ("e_in_0", 54.75), ("s_in_0", 20.0)]
        .iter()
        .map(|(l, o)| &*Box::leak(Box::new(Route::build(&m, l, *o, &straight, None).unwrap())))
        .collect();
    let pp: &'static PlannerParams = Box::leak(Box::new(PlannerParams::default()));
    let input = PlannerInput { s: 0.0, speed: 8.0, d_min: 50.0, n_objects: 2 };
    let plans: Vec<&'static Plan> =
        routes.iter().map(|r| &*Box::leak(Box::new(plan(r, &input, SpeedIntent::Keep, pp)))).collect();
    let names = ["cav1", "cav2", "cav3"];
    let intent = Intent { speed: SpeedIntent::Keep, direction: Direction::GoStraight };
    let members: Vec<Member<'static>> = (0..3)
        .map(|k| Member::at_route_start(ActorId(k as u32), names[k], routes[k], plans[k], input, intent))
        .collect();
    let ap = closest_approach(plans[0], plans[1]).unwrap();
    let edges = vec![ConflictEdge { i: 0, j: 1, safety: pairwise_safety(ap.d_min), approach: ap }];
    NegotiationRequest { time: 3.0, members, edges, planner: pp }
}

fn scripted_negotiation(model: Arc<ScriptedModel>, variant: Variant) -> ModelNegotiation {
    let m: Arc<dyn ChatModel> = model;
    ModelNegotiation::new(variant, RoleModels::all(m), NegotiationParams::default(), 1)
}

fn embedded(variant: Variant, bias: f64) -> ModelNegotiation {
    let params = colmin_negotiate::EmbeddedParams { self_priority_bias: bias, ..Default::default() };
    let m: Arc<dyn ChatModel> = Arc::new(EmbeddedModel::new(params));
    ModelNegotiation::new(variant, RoleModels::all(m), NegotiationParams::default(), 1)
}

const PROPOSAL: &str = r#"{"messages": [{"strategy": "safe", "my_intent": "STOP", "text": "after you"}]}"#;
const CANDIDATES: &str = r#"{"candidates": [{"plan": {"cav1": "FASTER", "cav2": "STOP", "cav3": "KEEP"}}, {"plan": {"cav1": "STOP", "cav2": "FASTER", "cav3": "KEEP"}}]}"#;

/// A scripted model that answers every role with the same texts, consensus `score`.
fn fixed(score: u32) -> Arc<ScriptedModel> {
    let consensus = format!(r#"{{"analysis": "ok", "score": {score}}}"#);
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
    let req = group();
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
    let req = group();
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
    assert!(asked[0].contains("Messages so far this round:\n(none yet)"));
    assert!(asked[1].starts_with("You are cav2") && asked[1].contains("- cav1 [safe]: STOP: \"after you\""));
    assert!(asked[2].contains("- cav2 [safe]"));
}

#[test]
fn safety_and_efficiency_are_computed_from_the_planned_waypoints() {
    let req = group();
    let mut ev = Evaluator::new(&req);
    let p = NegotiationParams::default();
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
    let p = NegotiationParams::default();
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
    let req = group();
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
        // The feedback of the round before reaches rounds 2 and 3, and so does the history.
        assert_eq!(text.contains("- cav1 and cav2 may conflict"), n >= 3, "prompt {n}");
        assert_eq!(text.contains("Round 1:\n- cav1 [safe]: STOP"), n >= 3, "prompt {n}");
        assert_eq!(text.contains("Round 2:"), n >= 6, "prompt {n}");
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
    let req = group();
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
    let req = group();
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
    let req = group();
    let a: Transcript = embedded(Variant::Colmin, 0.5).negotiate(&req);
    let b: Transcript = embedded(Variant::Colmin, 0.5).negotiate(&req);
    assert_eq!(serde_json::to_string(&a).unwrap(), serde_json::to_string(&b).unwrap());
}

#[test]
fn the_consensus_calls_of_a_round_go_out_together_when_asked_and_give_the_same_transcript() {
    use std::sync::atomic::{AtomicUsize, Ordering};
    let req = group();
    let make = || {
        let now = Arc::new(AtomicUsize::new(0));
        let peak = Arc::new(AtomicUsize::new(0));
        let (n2, p2) = (now.clone(), peak.clone());
        let model = Arc::new(ScriptedModel::from_fn("slow", move |r| {
            Ok(match r.role {
                Role::Negotiator => PROPOSAL.to_string(),
                Role::Candidates => CANDIDATES.to_string(),
                Role::Consensus => {
                    let c = n2.fetch_add(1, Ordering::SeqCst) + 1;
                    p2.fetch_max(c, Ordering::SeqCst);
                    std::thread::sleep(std::time::Duration::from_millis(100));
                    n2.fetch_sub(1, Ordering::SeqCst);
                    r#"{"analysis": "ok", "score": 95}"#.to_string()
                }
                _ => "{}".to_string(),
            })
        }));
        (model, peak)
    };
    let (m1, peak1) = make();
    let sequential = scripted_negotiation(m1, Variant::Lmin).negotiate(&req);
    assert_eq!(peak1.load(Ordering::SeqCst), 1);
    let (m2, peak2) = make();
    let mut n = scripted_negotiation(m2, Variant::Lmin);
    n.parallel_consensus = true;
    let parallel = n.negotiate(&req);
    assert_eq!(peak2.load(Ordering::SeqCst), 2, "both candidates' consensus calls at once");
    // The same negotiation, but a batch of concurrent calls is one step of the critical path.
    let (mut seq, mut par) = (sequential, parallel);
    let (s, p) = (std::mem::take(&mut seq.accounting), std::mem::take(&mut par.accounting));
    assert_eq!(serde_json::to_string(&seq).unwrap(), serde_json::to_string(&par).unwrap());
    let (k, rounds) = (2, seq.rounds.len() as u64);
    assert!(rounds >= 1);
    let calls = s.calls.values().sum::<u64>();
    assert_eq!((&p.calls, p.prompt_tokens, p.completion_tokens), (&s.calls, s.prompt_tokens, s.completion_tokens));
    assert_eq!(s.critical_calls, calls, "sequential calls are all on the critical path");
    assert_eq!(p.critical_calls, calls - rounds * (k - 1), "each round's K consensus calls count once");
    assert!(p.critical_prompt_tokens < s.critical_prompt_tokens);
    assert!(p.critical_completion_tokens < s.critical_completion_tokens);
    assert!(p.critical_completion_tokens > 0);
}

/// A minimal JSON-schema check (the subset the role schemas use).
fn conforms(v: &serde_json::Value, s: &serde_json::Value, path: &str) -> Result<(), String> {
    use serde_json::Value;
    if let Some(e) = s.get("enum").and_then(Value::as_array) {
        if !e.contains(v) {
            return Err(format!("{path}: {v} not in {e:?}"));
        }
    }
    if let Some(c) = s.get("const") {
        if c != v {
            return Err(format!("{path}: {v} is not {c}"));
        }
    }
    match s.get("type").and_then(Value::as_str) {
        Some("object") => {
            let o = v.as_object().ok_or(format!("{path}: not an object"))?;
            for k in s.get("required").and_then(Value::as_array).into_iter().flatten() {
                let k = k.as_str().unwrap_or("");
                if !o.contains_key(k) {
                    return Err(format!("{path}: missing `{k}`"));
                }
            }
            let props = s.get("properties").and_then(Value::as_object);
            for (k, x) in o {
                match props.and_then(|p| p.get(k)) {
                    Some(ps) => conforms(x, ps, &format!("{path}.{k}"))?,
                    None => match s.get("additionalProperties") {
                        Some(Value::Bool(false)) => return Err(format!("{path}: unexpected `{k}`")),
                        Some(extra @ Value::Object(_)) => conforms(x, extra, &format!("{path}.{k}"))?,
                        _ => {}
                    },
                }
            }
        }
        Some("array") => {
            let items = v.as_array().ok_or(format!("{path}: not an array"))?;
            let n = items.len() as u64;
            if s.get("minItems").and_then(Value::as_u64).is_some_and(|m| n < m)
                || s.get("maxItems").and_then(Value::as_u64).is_some_and(|m| n > m)
            {
                return Err(format!("{path}: {n} items"));
            }
            let prefix = s.get("prefixItems").and_then(Value::as_array);
            for (i, x) in items.iter().enumerate() {
                match prefix.and_then(|p| p.get(i)) {
                    Some(ps) => conforms(x, ps, &format!("{path}[{i}]"))?,
                    None if s["items"] == Value::Bool(false) => return Err(format!("{path}[{i}]: no item allowed")),
                    None => conforms(x, &s["items"], &format!("{path}[{i}]"))?,
                }
            }
        }
        Some("string") => {
            let t = v.as_str().ok_or(format!("{path}: not a string"))?;
            if s.get("maxLength").and_then(Value::as_u64).is_some_and(|m| t.chars().count() as u64 > m) {
                return Err(format!("{path}: too long"));
            }
        }
        Some("integer") => {
            let n = v.as_i64().ok_or(format!("{path}: not an integer"))?;
            let lo = s.get("minimum").and_then(Value::as_i64).unwrap_or(i64::MIN);
            let hi = s.get("maximum").and_then(Value::as_i64).unwrap_or(i64::MAX);
            if n < lo || n > hi {
                return Err(format!("{path}: {n} out of range"));
            }
        }
        _ => {}
    }
    Ok(())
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
    let req = group();
    let checked = Arc::new(Checked {
        inner: EmbeddedModel::new(colmin_negotiate::EmbeddedParams { self_priority_bias: 0.9, ..Default::default() }),
        roles: Default::default(),
    });
    let m: Arc<dyn ChatModel> = checked.clone();
    let mut params = NegotiationParams { tau: 1.01, ..Default::default() };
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
    assert!(conforms(&serde_json::json!({"analysis": "x", "score": 101}), &s, "$").is_err());
    assert!(conforms(&serde_json::json!({"analysis": "x", "score": 50, "extra": 1}), &s, "$").is_err());
}

/// The embedded model, asked for the constrained schemas a GGUF backend would get; keeps them.
struct Spy {
    inner: EmbeddedModel,
    seen: std::sync::Mutex<Vec<(Role, serde_json::Value, String)>>,
}

impl ChatModel for Spy {
    fn name(&self) -> &str {
        "spy"
    }
    fn constrains_output(&self) -> bool {
        true
    }
    fn chat(&self, r: &colmin_llm::ChatRequest) -> Result<colmin_llm::ChatResponse, ChatError> {
        let schema = r.constraint_schema.clone().ok_or(ChatError::Refused("no constraint schema".into()))?;
        let speaker = match r.typed.as_ref().and_then(|t| t.get::<colmin_negotiate::context::RoleContext>()) {
            Some(colmin_negotiate::context::RoleContext::Negotiator { me, .. }) => me.id.clone(),
            _ => String::new(),
        };
        self.seen.lock().unwrap().push((r.role, schema, speaker));
        self.inner.chat(r)
    }
}

/// The constrained schema of every role, as a negotiation of `group()` sends them.
fn constrained_schemas() -> Vec<(Role, serde_json::Value, String)> {
    let spy = Arc::new(Spy {
        inner: EmbeddedModel::new(colmin_negotiate::EmbeddedParams { self_priority_bias: 0.9, ..Default::default() }),
        seen: Default::default(),
    });
    let m: Arc<dyn ChatModel> = spy.clone();
    let mut params = NegotiationParams { tau: 1.01, ..Default::default() };
    params.feedback = colmin_negotiate::params::FeedbackMode::Model;
    let t = ModelNegotiation::new(Variant::Colmin, RoleModels::all(m), params, 1).negotiate(&group());
    assert!(t.repairs.iter().all(|r| !r.fallback), "{:?}", t.repairs);
    let mut seen = spy.seen.lock().unwrap().clone();
    seen.sort_by(|a, b| a.0.cmp(&b.0).then(a.1.to_string().cmp(&b.1.to_string())));
    seen.dedup();
    for role in Role::ALL {
        assert!(seen.iter().any(|(r, _, _)| *r == role), "{role:?} was never asked");
    }
    seen
}

/// Checks a decoded answer the way the negotiation reads it: it parses with no repair but the
/// dropping of a duplicate candidate (uniqueness is not a JSON-schema constraint the decoder
/// enforces), and it names exactly the group's vehicles.
fn reads_cleanly(role: Role, text: &str, schema: &serde_json::Value, speaker: &str) -> Result<(), String> {
    let v: serde_json::Value = serde_json::from_str(text).map_err(|e| format!("does not parse: {e}: {text}"))?;
    conforms(&v, schema, "$")?;
    let ids: Vec<String> = ["cav1", "cav2", "cav3"].map(String::from).to_vec();
    let repairs = match role {
        Role::Negotiator => {
            let p = colmin_negotiate::parse::proposals(text, speaker, &ids, 4)?;
            if p.value.iter().any(|m| m.others.len() != 2 || m.others.contains_key(speaker)) {
                return Err(format!("asks of a vehicle outside the group: {text}"));
            }
            p.repairs
        }
        Role::Candidates => colmin_negotiate::parse::candidates(text, &ids, 4)?
            .repairs
            .into_iter()
            .filter(|r| !r.contains("same as an earlier candidate") && !r.contains("distinct candidates"))
            .collect(),
        Role::Consensus => colmin_negotiate::parse::consensus(text)?.repairs,
        Role::ShallowReflection => colmin_negotiate::parse::feedback(text)?.repairs,
        Role::DeepReflection => colmin_negotiate::parse::guidance(text, 300)?.repairs,
    };
    if repairs.is_empty() {
        Ok(())
    } else {
        Err(format!("repairs {repairs:?} for {text}"))
    }
}

/// Decodes under `schema` with random logits (every step picks a uniformly random allowed token).
fn random_answer(c: &colmin_local::Constrainer, schema: &serde_json::Value, n_vocab: usize, seed: u64) -> String {
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut logits = move || -> Vec<f32> {
        (0..n_vocab)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                (state >> 40) as f32
            })
            .collect()
    };
    let mut matcher = c.matcher(schema).expect("schema compiles");
    let mut sampler = colmin_local::Sampler::new(0.0, 1.0, seed);
    let first = logits();
    let d = colmin_local::constrain::decode(&mut matcher, first, &mut sampler, 2000, c.eos(), |_| Ok(logits()))
        .expect("decodes");
    assert_eq!(d.stop, colmin_local::Stop::Complete, "answer ran out of budget");
    String::from_utf8_lossy(
        &d.tokens.iter().flat_map(|&t| TINY_BYTES.with(|b| b[t as usize].clone())).collect::<Vec<u8>>(),
    )
    .into_owned()
}

thread_local! {
    static TINY_BYTES: Vec<Vec<u8>> = tiny_token_bytes();
}

/// The bytes of the tiny test vocabulary's tokens (specials marked as toktrie wants).
fn tiny_token_bytes() -> Vec<Vec<u8>> {
    let (tokens, types, _) = colmin_local::testing::tiny_vocab();
    let unmap = |c: char| (0..=255u8).find(|&b| colmin_local::testing::byte_char(b) == c);
    tokens
        .iter()
        .zip(types)
        .map(
            |(t, ty)| {
                if ty == 3 {
                    [&[0xFFu8][..], t.as_bytes()].concat()
                } else {
                    t.chars().filter_map(unmap).collect()
                }
            },
        )
        .collect()
}

#[test]
fn random_logits_decoded_under_each_roles_constrained_schema_always_read_cleanly() {
    let schemas = constrained_schemas();
    let bytes = tiny_token_bytes();
    let c = colmin_local::Constrainer::from_token_bytes(&bytes, 2).expect("constrainer");
    for (role, schema, speaker) in &schemas {
        for seed in 0..12 {
            let text = random_answer(&c, schema, bytes.len(), seed);
            reads_cleanly(*role, &text, schema, speaker).unwrap_or_else(|e| panic!("{role:?} seed {seed}: {e}"));
        }
    }
    // The schemas are tight: the group's ids only, every member's intent, K of each.
    let (_, neg, _) = schemas.iter().find(|(r, _, _)| *r == Role::Negotiator).unwrap();
    assert!(conforms(&serde_json::json!({"messages": []}), neg, "$").is_err());
    let (_, cand, _) = schemas.iter().find(|(r, _, _)| *r == Role::Candidates).unwrap();
    let wrong_id =
        serde_json::json!({"candidates": [{"plan": {"cav1": "STOP", "cav2": "KEEP", "cav9": "KEEP"}, "reason": ""}]});
    assert!(conforms(&wrong_id, cand, "$").is_err());
}
