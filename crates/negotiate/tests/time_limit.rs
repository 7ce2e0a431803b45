//! A negotiation with a time limit (`negotiation.late_rounds`): a round whose plan could not
//! arrive while it is still of use is not started, the transcript and figures say so, and
//! nothing changes without a limit, with `late_rounds = "run"` or once tau is reached.

use colmin_llm::{ChatModel, Role, ScriptedModel};
use colmin_negotiate::testing::crossing_group;
use colmin_negotiate::{
    CallTime, Coordinator, LateRounds, LatencyModel, ModelNegotiation, NegotiationParams, RoleModels, RoundClock,
    TimeLimit, Variant,
};
use std::sync::Arc;

/// A model whose every consensus score is `score`: 0 never converges, 100 converges at once.
fn fixed(score: u32) -> Arc<dyn ChatModel> {
    let consensus =
        format!(r#"{{"scores": [{{"analysis": "ok", "score": {score}}}, {{"analysis": "ok", "score": {score}}}]}}"#);
    Arc::new(ScriptedModel::from_fn("fixed", move |r| {
        Ok(match r.role {
            Role::Negotiator => r#"{"messages": [{"strategy": "safe", "my_intent": "STOP", "others": {}, "text": "after you"}]}"#.to_string(),
            Role::Candidates => r#"{"candidates": [{"cav1": "FASTER", "cav2": "STOP", "cav3": "KEEP"}, {"cav1": "STOP", "cav2": "FASTER", "cav3": "KEEP"}]}"#.to_string(),
            Role::Consensus => consensus.clone(),
            Role::ShallowReflection => r#"{"feedback": ["cav1 and cav2 may conflict"]}"#.to_string(),
            Role::DeepReflection => r#"{"mistake": "m", "new_rule": "cav2 must yield to cav1", "trend_analysis": "t"}"#.to_string(),
        })
    }))
}

/// A clock on which a call on the critical path costs one second and tokens nothing (plus
/// `per_round_s` a round).
fn per_call(per_round_s: f64) -> RoundClock {
    let calls = CallTime::Modelled(LatencyModel {
        prefill_tokens_per_s: 1e15,
        cached_prefill_tokens_per_s: 1e15,
        decode_tokens_per_s: 1e15,
        per_call_s: 1.0,
    });
    RoundClock { calls, per_round_s }
}

/// The wall clock, with `per_round_s` a round.
fn wall(per_round_s: f64) -> RoundClock {
    RoundClock { calls: CallTime::Wall, per_round_s }
}

fn negotiation(score: u32, late_rounds: LateRounds) -> ModelNegotiation {
    // The paper's protocol: a round of the three-member group is 3 negotiators in turn, the
    // candidates call and the consensus call, 5 sequential calls.
    let params = NegotiationParams { late_rounds, ..NegotiationParams::paper() };
    ModelNegotiation::new(Variant::Colmin, RoleModels::all(fixed(score)), params, 1)
}

fn rounds_within(useful_s: f64, clock: RoundClock, late_rounds: LateRounds, score: u32) -> (usize, Option<String>) {
    let mut req = crossing_group();
    req.time_limit = Some(TimeLimit { useful_s, clock });
    let t = negotiation(score, late_rounds).negotiate(&req);
    (t.rounds.len(), t.out_of_time)
}

#[test]
fn a_round_that_would_end_after_the_limit_is_not_started() {
    // Round 1 ends at 5 s; a second round would end at 10 s at the earliest.
    let (rounds, why) = rounds_within(9.0, per_call(0.0), LateRounds::Skip, 0);
    assert_eq!(rounds, 1);
    let why = why.expect("the transcript says why it ended");
    assert!(why.contains("1 round(s) took 5.00 s") && why.contains("10.00 s") && why.contains("9.00 s"), "{why}");
    // Two rounds fit in 10.5 s, not a third (at least 15 s).
    let (rounds, why) = rounds_within(10.5, per_call(0.0), LateRounds::Skip, 0);
    assert_eq!(rounds, 2, "{why:?}");
    // The V2X delay of each round counts: 6 s a round, so 10.5 s holds one.
    assert_eq!(rounds_within(10.5, per_call(1.0), LateRounds::Skip, 0).0, 1);
    // With time enough, R_max rounds and no word of time.
    assert_eq!(rounds_within(100.0, per_call(0.0), LateRounds::Skip, 0), (3, None));
}

#[test]
fn without_a_limit_with_run_or_at_tau_nothing_changes() {
    let free = negotiation(0, LateRounds::Skip).negotiate(&crossing_group());
    assert_eq!((free.rounds.len(), free.out_of_time.as_deref()), (3, None));
    assert_eq!(rounds_within(1.0, per_call(0.0), LateRounds::Run, 0), (3, None));
    // A first round that reaches tau ends the negotiation for that reason, not for time.
    assert_eq!(rounds_within(1.0, per_call(0.0), LateRounds::Skip, 100), (1, None));
    // The plan and transcript of a negotiation with time enough are the unlimited one's.
    let mut req = crossing_group();
    req.time_limit = Some(TimeLimit { useful_s: 1e9, clock: per_call(0.0) });
    let limited = negotiation(0, LateRounds::Skip).negotiate(&req);
    assert_eq!(serde_json::to_value(&limited).unwrap(), serde_json::to_value(&free).unwrap());
}

#[test]
fn the_wall_clock_and_the_figures_count_it() {
    // Wall time: no round ends before it started, so a limit of 0 s holds one round.
    let (rounds, why) = rounds_within(0.0, wall(0.0), LateRounds::Skip, 0);
    assert_eq!(rounds, 1);
    assert!(why.is_some_and(|w| w.starts_with("out of time: 1 round(s) took")));
    // The wall clock counts each round's fixed cost too: 6 s a round, so 10 s hold one round
    // and 13 s two.
    assert_eq!(rounds_within(10.0, wall(6.0), LateRounds::Skip, 0).0, 1);
    assert_eq!(rounds_within(13.0, wall(6.0), LateRounds::Skip, 0).0, 2);
    let mut req = crossing_group();
    req.time_limit = Some(TimeLimit { useful_s: 9.0, clock: per_call(0.0) });
    let c = negotiation(0, LateRounds::Skip).coordinate(&req).expect("a coordination");
    let st = c.stats.expect("figures");
    assert_eq!((st.rounds, st.out_of_time, st.converged), (1, 1, 0));
    assert!(c.transcript["out_of_time"].as_str().is_some_and(|w| w.starts_with("out of time")));
    // Recorded only when it happened: a transcript without it has no such key.
    req.time_limit = None;
    let c = negotiation(0, LateRounds::Skip).coordinate(&req).expect("a coordination");
    assert!(c.transcript.get("out_of_time").is_none());
    assert_eq!(c.stats.map(|s| s.out_of_time), Some(0));
}

#[test]
fn the_clock_counts_calls_tokens_and_rounds() {
    let m = LatencyModel {
        prefill_tokens_per_s: 1000.0,
        cached_prefill_tokens_per_s: 10_000.0,
        decode_tokens_per_s: 100.0,
        per_call_s: 0.5,
    };
    let st = colmin_negotiate::NegotiationStats {
        rounds: 2,
        critical_prompt_tokens: 3000,
        critical_cached_prompt_tokens: 1000,
        critical_completion_tokens: 200,
        critical_calls: 4,
        ..Default::default()
    };
    // 2,000 uncached at 1,000/s, 1,000 cached at 10,000/s, 200 at 100/s, 4 calls at 0.5 s.
    assert!((m.calls_s(&st) - (2.0 + 0.1 + 2.0 + 2.0)).abs() < 1e-12);
    let modelled = RoundClock { calls: CallTime::Modelled(m), per_round_s: 0.2 };
    assert!((modelled.seconds(Some(&st), 99.0) - (6.1 + 0.4)).abs() < 1e-12, "wall time does not count");
    // The rounds' cost counts at least once; no figures, no call time.
    assert!((modelled.seconds(None, 99.0) - 0.2).abs() < 1e-12);
    // Wall time with its rounds' cost; no time at all but the rounds'.
    assert!((wall(0.2).seconds(Some(&st), 3.0) - 3.4).abs() < 1e-12);
    let ideal = RoundClock { calls: CallTime::None, per_round_s: 0.0 };
    assert_eq!(ideal.seconds(Some(&st), 3.0), 0.0);
    assert!(!ideal.passes_time() && RoundClock { per_round_s: 0.1, ..ideal }.passes_time() && wall(0.0).passes_time());
}

#[test]
fn a_single_intent_negotiation_that_esrm_ends_is_not_called_out_of_time() {
    // Under `single` a round after which ESRM has nothing to say ends the negotiation, time or
    // no time; with feedback by rules that is known before the limit is looked at.
    let single = |limit: Option<f64>| {
        let mut req = crossing_group();
        req.time_limit = limit.map(|useful_s| TimeLimit { useful_s, clock: per_call(0.0) });
        let params = NegotiationParams { late_rounds: LateRounds::Skip, ..NegotiationParams::paper() };
        ModelNegotiation::new(Variant::Single, RoleModels::all(fixed(0)), params, 1).negotiate(&req)
    };
    let free = single(None);
    let first = &free.rounds[0];
    let esrm = colmin_negotiate::lmin::rule_feedback(&first.candidates[first.best].scores, &NegotiationParams::paper());
    // The fixture's first round: a safe, efficient enough best plan, no consensus.
    assert!(esrm.is_empty() && !free.converged, "{esrm:?}");
    assert_eq!(free.rounds.len(), 1, "ESRM had nothing to say");
    // With half a second for a 5-second round: one round, ended by ESRM, not by time.
    let limited = single(Some(0.5));
    assert_eq!((limited.rounds.len(), limited.out_of_time.as_deref()), (1, None));
    // The same round under `colmin` (which goes on without feedback) is ended by time.
    let mut req = crossing_group();
    req.time_limit = Some(TimeLimit { useful_s: 0.5, clock: per_call(0.0) });
    assert!(negotiation(0, LateRounds::Skip).negotiate(&req).out_of_time.is_some());
}

/// Every model call of a negotiation carries its time budget as a deadline (what a server's
/// client waits and retries no longer than): `budget_s` from the negotiation's start, on
/// every role's requests; none without a budget, or with one that is not a duration.
#[test]
fn every_call_carries_the_negotiations_budget_as_its_deadline() {
    let deadlines = |budget_s: Option<f64>| {
        let spy = Arc::new(colmin_llm::RecordingModel::new(colmin_negotiate::EmbeddedModel::default()));
        let model: Arc<dyn ChatModel> = spy.clone();
        let mut group = crossing_group();
        group.budget_s = budget_s;
        let before = std::time::Instant::now();
        ModelNegotiation::new(Variant::Colmin, RoleModels::all(model), NegotiationParams::paper(), 1).negotiate(&group);
        let after = std::time::Instant::now();
        let seen = spy.seen();
        let roles: std::collections::BTreeSet<&str> = seen.iter().map(|(r, _)| r.role.as_str()).collect();
        assert!(roles.len() >= 3, "negotiator, candidates and consensus at least: {roles:?}");
        (before, after, seen.into_iter().map(|(r, _)| r.deadline).collect::<Vec<_>>())
    };
    let budget = std::time::Duration::from_secs(30);
    let (before, after, with) = deadlines(Some(30.0));
    assert!(with.len() > 3);
    for d in &with {
        let d = d.expect("a deadline on every call");
        assert!(d >= before + budget && d <= after + budget, "30 s from the negotiation's start");
    }
    assert!(with.windows(2).all(|w| w[0] == w[1]), "one deadline for the whole negotiation");
    for budget_s in [None, Some(f64::INFINITY), Some(f64::NAN), Some(-1.0)] {
        let (_, _, without) = deadlines(budget_s);
        assert!(without.iter().all(Option::is_none), "{budget_s:?}");
    }
}
