//! The competent answers on prompts the negotiation builds, the spoilt ones, and the typed
//! reading of requests.

use super::*;
use colmin_drive::{Direction, SpeedIntent};
use colmin_llm::{ChatModel, RecordingModel, Role};
use colmin_negotiate::context::{RoleContext, RoundSummary};
use colmin_negotiate::params::FeedbackMode;
use colmin_negotiate::parse;
use colmin_negotiate::prompts::all_pairs;
use colmin_negotiate::prompts::{build, messages};
use colmin_negotiate::protocol::{
    Candidate, JudgedPlan, NamedPlan, PairSafety, Proposal, RelHeading, Scores, SelfView, Strategy, VehicleView,
};
use colmin_negotiate::{EmbeddedModel, ModelNegotiation, NegotiationParams, RoleModels, Variant};
use colmin_openai::testserver::{FakeReply, FakeRequest};
use serde_json::json;
use std::sync::Arc;

fn ids(n: usize) -> Vec<String> {
    (1..=n).map(|i| format!("cav{i}")).collect()
}

/// The fake server's answer to the prompt built from `ctx`.
fn answer_to(ctx: &RoleContext, ids: &[String]) -> Answer {
    let (system, user) = messages(&build(ctx, ids));
    answer(&system, &user, None)
}

/// `n` vehicles coming to the conflict point, the last listed the nearest.
fn selves(n: usize) -> Vec<SelfView> {
    ids(n)
        .into_iter()
        .enumerate()
        .map(|(i, id)| SelfView {
            id,
            speed: 5.0,
            intent: SpeedIntent::Keep,
            direction: if i % 2 == 0 { Direction::GoStraight } else { Direction::TurnLeft },
            distance_to_conflict: 30.0 - i as f64,
            eta_s: (30.0 - i as f64) / 5.0,
        })
        .collect()
}

fn seen_from(s: &SelfView) -> VehicleView {
    VehicleView {
        id: s.id.clone(),
        distance: 10.0,
        sector: "front".into(),
        heading: RelHeading::Opposite,
        speed: s.speed,
        intent: s.intent,
        direction: s.direction,
        distance_to_conflict: s.distance_to_conflict,
        eta_s: s.eta_s,
    }
}

fn safe(vehicle: &str) -> Proposal {
    Proposal {
        vehicle: vehicle.into(),
        strategy: Strategy::Safe,
        my_intent: SpeedIntent::Stop,
        others: NamedPlan::new(),
        text: "after you".into(),
    }
}

/// Every negotiator of a group of `n` answers with `min(k, 4)` messages asking every other.
fn negotiators_answer_cleanly(n: usize, k: usize) {
    let group = selves(n);
    let ids = ids(n);
    for (i, me) in group.iter().enumerate() {
        let ctx = RoleContext::Negotiator {
            me: me.clone(),
            others: group.iter().filter(|o| o.id != me.id).map(seen_from).collect(),
            conflicts: all_pairs(&ids),
            round: 0,
            round_messages: group[..i].iter().map(|s| safe(&s.id)).collect(),
            best_so_far: None,
            feedback: Vec::new(),
            rule: None,
            k,
        };
        let a = answer_to(&ctx, &ids);
        assert_eq!(a.role, Some(Role::Negotiator));
        let text = a.value.to_string();
        let p = parse::proposals(&text, &me.id, &ids, k).unwrap();
        assert!(p.repairs.is_empty(), "{:?}", p.repairs);
        assert_eq!(p.value.len(), k.min(4));
        assert!(p.value.iter().all(|m| m.others.len() == n - 1), "{text}");
    }
}

/// K distinct candidates, from the messages: the first choices first (the last vehicle goes
/// first, the others stop), then their gentler form (the others only slow down).
fn candidates_answer_cleanly(n: usize, k: usize) {
    let ids = ids(n);
    let last = ids[n - 1].clone();
    let mut said: Vec<Proposal> = ids[..n - 1]
        .iter()
        .map(|id| Proposal { others: [(last.clone(), SpeedIntent::Faster)].into_iter().collect(), ..safe(id) })
        .collect();
    said.push(Proposal {
        vehicle: last.clone(),
        strategy: Strategy::Aggressive,
        my_intent: SpeedIntent::Faster,
        others: ids[..n - 1].iter().map(|id| (id.clone(), SpeedIntent::Stop)).collect(),
        text: "me first".into(),
    });
    let ctx = RoleContext::Candidates {
        members: selves(n),
        conflicts: all_pairs(&ids),
        round_messages: said,
        feedback: Vec::new(),
        rule: None,
        k,
    };
    let text = answer_to(&ctx, &ids).value.to_string();
    let c = parse::candidates(&text, &ids, k).unwrap();
    assert!(c.repairs.is_empty(), "{:?}", c.repairs);
    assert_eq!(c.value.len(), k);
    let yielding = |others: SpeedIntent| -> NamedPlan {
        ids.iter().map(|id| (id.clone(), if *id == last { SpeedIntent::Faster } else { others })).collect()
    };
    assert_eq!(c.value[0], yielding(SpeedIntent::Stop), "{text}");
    if k > 1 {
        assert_eq!(c.value[1], yielding(SpeedIntent::Slower), "{text}");
    }
}

/// Consensus, shallow and deep reflection of a group of `n`.
fn reflections_answer_cleanly(n: usize) {
    let ids = ids(n);
    let said: Vec<Proposal> = ids.iter().map(|id| safe(id)).collect();
    let all_stop: NamedPlan = ids.iter().map(|id| (id.clone(), SpeedIntent::Stop)).collect();
    let all_go: NamedPlan = ids.iter().map(|id| (id.clone(), SpeedIntent::Faster)).collect();
    let judged = |plan: &NamedPlan| JudgedPlan { plan: plan.clone(), safety: 1.0, efficiency: 0.5 };
    let ctx = RoleContext::Consensus { plans: vec![judged(&all_stop), judged(&all_go)], round_messages: said.clone() };
    let c = parse::consensus_scores(&answer_to(&ctx, &ids).value.to_string(), 2).unwrap();
    assert!(c.repairs.is_empty());
    assert_eq!(c.value[0].as_ref().map(|s| s.0), Some(1.0), "every vehicle gets its first choice");
    assert_eq!(c.value[1].as_ref().map(|s| s.0), Some(0.1), "every vehicle is given what it did not propose");
    let pair = |safety| vec![PairSafety { a: ids[0].clone(), b: ids[1].clone(), safety }];
    for (efficiency, safety, expected) in [(0.9, 0.42, 1), (0.3, 0.9, 1), (0.9, 0.9, 0), (0.3, 0.42, 2)] {
        let ctx = RoleContext::ShallowReflection {
            plan: all_stop.clone(),
            safety,
            efficiency,
            consensus: 1.0,
            total: 0.5,
            tau: 0.85,
            pairwise: pair(safety),
            pair_threshold: 0.7,
            efficiency_threshold: 0.4,
        };
        let f = parse::feedback(&answer_to(&ctx, &ids).value.to_string()).unwrap();
        assert_eq!(f.value.len(), expected, "{:?}", f.value);
        if safety < 0.7 {
            let (a, b) = (&ids[0], &ids[1]);
            assert_eq!(
                f.value[0],
                format!("vehicles {a} (STOP) and {b} (STOP) may conflict: one should yield, the other pass faster")
            );
        }
    }
    let scores = Scores { safety: 0.3, efficiency: 0.5, consensus: 0.5, total: 0.4, pairwise: Vec::new() };
    let round = RoundSummary {
        index: 0,
        proposals: said,
        candidates: vec![Candidate { plan: all_stop, scores, analysis: String::new() }],
        best: 0,
        feedback: vec!["some vehicles can go faster".into()],
    };
    let ctx = RoleContext::DeepReflection {
        members: selves(n),
        conflicts: all_pairs(&ids),
        history: Arc::new(vec![round]),
        max_chars: 300,
        pair_threshold: 0.7,
    };
    let g = parse::guidance(&answer_to(&ctx, &ids).value.to_string(), 300).unwrap();
    assert!(g.repairs.is_empty());
    assert!(!g.value.new_rule.is_empty());
}

#[test]
fn answers_parse_without_repairs_for_any_group() {
    for n in [2usize, 3, 5, 8] {
        for k in [1usize, 2, 4, 8] {
            negotiators_answer_cleanly(n, k);
            candidates_answer_cleanly(n, k);
        }
        reflections_answer_cleanly(n);
    }
}

#[test]
fn the_fake_server_answers_as_the_embedded_model_on_what_the_prompt_says() {
    let group = colmin_negotiate::testing::crossing_group();
    // The embedded model, with the fake server's parameters, keeping every request and answer.
    let recorder = Arc::new(RecordingModel::new(EmbeddedModel::new(competent_params())));
    let model: Arc<dyn ChatModel> = recorder.clone();
    let params = NegotiationParams {
        tau: 1.01,
        stop: colmin_negotiate::StopRule::Tau,
        feedback: FeedbackMode::Model,
        // The paper's protocol asks every role, the candidates model included.
        ..NegotiationParams::paper()
    };
    let t = ModelNegotiation::new(Variant::Colmin, RoleModels::all(model), params, 1).negotiate(&group);
    assert!(t.repairs.iter().all(|r| !r.fallback), "{:?}", t.repairs);
    let seen = recorder.seen();
    let mut roles = Vec::new();
    for (request, embedded) in seen.iter() {
        let (system, user) = (&request.messages[0].content, &request.messages[1].content);
        let fake = answer(system, user, None);
        assert_eq!(fake.role, Some(request.role));
        roles.push(request.role);
        let embedded: serde_json::Value = serde_json::from_str(embedded).unwrap();
        if request.role == Role::Candidates {
            // The fake server pads the list to K; the embedded model's plans come first.
            let listed = embedded["candidates"].as_array().map_or(0, Vec::len);
            assert_eq!(
                fake.value["candidates"].as_array().map(|c| &c[..listed]),
                embedded["candidates"].as_array().map(|c| &c[..])
            );
        } else {
            assert_eq!(fake.value, embedded, "{:?}", request.role);
        }
    }
    for role in Role::ALL {
        assert!(roles.contains(&role), "{role:?} was never asked");
    }
}

#[test]
fn spoilt_answers_are_repaired_not_fallen_back_from() {
    let ids = ids(2);
    let group = selves(2);
    for k in [1usize, 4] {
        let ctx = RoleContext::Negotiator {
            me: group[1].clone(),
            others: vec![seen_from(&group[0])],
            conflicts: all_pairs(&ids),
            round: 0,
            round_messages: Vec::new(),
            best_so_far: None,
            feedback: Vec::new(),
            rule: None,
            k,
        };
        let a = answer_to(&ctx, &ids);
        let spoilt = wrong_ids(a.role, &a.value).to_string();
        let p = parse::proposals(&spoilt, "cav2", &ids, k).unwrap();
        assert!(p.repairs.iter().any(|r| r.contains("unknown vehicle `ghost9`")), "{:?}", p.repairs);
        let ctx = RoleContext::Candidates {
            members: group.clone(),
            conflicts: all_pairs(&ids),
            round_messages: Vec::new(),
            feedback: Vec::new(),
            rule: None,
            k,
        };
        let a = answer_to(&ctx, &ids);
        let c = parse::candidates(&wrong_ids(a.role, &a.value).to_string(), &ids, k).unwrap();
        assert!(c.repairs.iter().any(|r| r.contains("illegal intent")), "{:?}", c.repairs);
    }
    let spoilt = wrong_ids(Some(Role::Consensus), &json!({"scores": [{"analysis": "a", "score": 50}]}));
    assert_eq!(parse::consensus_scores(&spoilt.to_string(), 1).unwrap().repairs.len(), 2);
    let deep = json!({"mistake": "m", "new_rule": "r", "trend_analysis": "t"});
    let g = parse::guidance(&wrong_ids(Some(Role::DeepReflection), &deep).to_string(), 300).unwrap();
    assert!(g.repairs.iter().any(|r| r.contains("rule cut")));
}

#[test]
fn prompts_that_are_not_the_negotiations_get_the_probes_object_or_ok() {
    let probe = answer(
        "You are the consensus of a negotiation.",
        "Reply with exactly this JSON object and nothing else: {\"x\": 1}",
        Some("consensus"),
    );
    assert_eq!((probe.role, probe.value), (None, json!({"x": 1})));
    let named = answer("hello", "", Some("consensus"));
    assert_eq!((named.role, named.value), (Some(Role::Consensus), json!({"ok": true})));
    assert_eq!(answer("hello", "", None).role, None);
    // The instructions of a role with a state that does not follow its template.
    let (system, _) =
        messages(&build(&RoleContext::Consensus { plans: Vec::new(), round_messages: Vec::new() }, &ids(2)));
    assert_eq!(answer(&system, "garbage", None).value, json!({"ok": true}));
}

fn post(body: &str) -> FakeRequest {
    FakeRequest {
        method: "POST".into(),
        path: "/v1/chat/completions".into(),
        headers: Vec::new(),
        body: serde_json::from_str(body).unwrap_or(serde_json::Value::Null),
        raw_body: body.into(),
    }
}

#[test]
fn a_chat_request_is_read_as_typed_data() {
    let r: ChatCompletion = serde_json::from_str(
        r#"{"model": "m", "temperature": 0, "messages": [{"role": "system", "content": null}, {"role": "user", "content": "u"}, {"role": "user", "content": "v"}],
            "response_format": {"type": "json_schema", "json_schema": {"name": "consensus", "schema": {}}}}"#,
    )
    .unwrap();
    assert_eq!((r.message("system"), r.message("user"), r.message("assistant")), ("", "u", ""));
    assert_eq!(r.schema_name(), Some("consensus"));
    let bare: ChatCompletion = serde_json::from_str("{}").unwrap();
    assert_eq!((bare.model.as_str(), bare.schema_name()), ("", None));

    let chaos = Chaos::new("m", 0, 0.0, Vec::new(), None);
    let status = |reply: FakeReply| match reply {
        FakeReply::Json { status, .. } => status,
        other => panic!("{other:?}"),
    };
    assert_eq!(status(chaos.reply(&post("not json"))), 400);
    assert_eq!(
        status(chaos.reply(&post(r#"{"model": "m", "messages": [{"role": "user", "content": ["parts"]}]}"#))),
        400
    );
    assert_eq!(status(chaos.reply(&post(r#"{"model": "other", "messages": []}"#))), 404);
    assert_eq!(status(chaos.reply(&post(r#"{"model": "m", "messages": [{"role": "user", "content": "hi"}]}"#))), 200);
    let summary = chaos.summary();
    assert_eq!((summary["requests"].as_u64(), summary["chat_calls"].as_u64()), (Some(4), Some(1)));
    assert_eq!(summary["wrong_model"], 1);
}
