//! How the members speak (`negotiation.speaking`: in turn or at once), how the critical path
//! counts the calls of each, and when a negotiation stops (`negotiation.stop`: tau, or no gain).

use colmin_llm::{estimate_prompt_tokens, ChatError, ChatModel, ChatRequest, ChatResponse, Role, ScriptedModel};
use colmin_negotiate::testing::crossing_group;
use colmin_negotiate::{EmbeddedModel, ModelNegotiation, NegotiationParams, RoleModels, Speaking, StopRule, Variant};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const PROPOSAL: &str = r#"{"messages": [{"strategy": "safe", "my_intent": "STOP", "text": "after you"}]}"#;
const CANDIDATES: &str = r#"{"candidates": [{"cav1": "FASTER", "cav2": "STOP", "cav3": "KEEP"}, {"cav1": "STOP", "cav2": "FASTER", "cav3": "KEEP"}]}"#;

/// Answers every role with fixed texts; the consensus score of both plans is `score(n)` on the
/// n-th consensus call (from 0).
fn scripted(score: impl Fn(u32) -> u32 + Send + Sync + 'static) -> Arc<ScriptedModel> {
    scripted_with(CANDIDATES.to_string(), score)
}

/// As [`scripted`], with `candidates` as the candidates call's answer.
fn scripted_with(candidates: String, score: impl Fn(u32) -> u32 + Send + Sync + 'static) -> Arc<ScriptedModel> {
    let consensus_calls = AtomicU32::new(0);
    Arc::new(ScriptedModel::from_fn("fixed", move |r| {
        Ok(match r.role {
            Role::Negotiator => PROPOSAL.to_string(),
            Role::Candidates => candidates.clone(),
            Role::Consensus => {
                let s = score(consensus_calls.fetch_add(1, Ordering::SeqCst));
                format!(r#"{{"scores": [{{"analysis": "ok", "score": {s}}}, {{"analysis": "ok", "score": {s}}}]}}"#)
            }
            Role::ShallowReflection => r#"{"feedback": ["cav1 and cav2 may conflict"]}"#.to_string(),
            Role::DeepReflection => {
                r#"{"mistake": "m", "new_rule": "cav2 must yield to cav1.", "trend_analysis": "flat"}"#.to_string()
            }
        })
    }))
}

/// A model that takes `delay` over each negotiator call and records when each call ran.
struct Slow {
    inner: Arc<ScriptedModel>,
    delay: Duration,
    spans: Mutex<Vec<(Instant, Instant)>>,
}

impl ChatModel for Slow {
    fn name(&self) -> &str {
        "slow"
    }
    fn chat(&self, request: &ChatRequest) -> Result<ChatResponse, ChatError> {
        let start = Instant::now();
        if request.role == Role::Negotiator {
            std::thread::sleep(self.delay);
        }
        let answer = self.inner.chat(request);
        if request.role == Role::Negotiator {
            self.spans.lock().unwrap().push((start, Instant::now()));
        }
        answer
    }
}

fn negotiation(model: Arc<dyn ChatModel>, variant: Variant, params: NegotiationParams) -> ModelNegotiation {
    ModelNegotiation::new(variant, RoleModels::all(model), params, 1)
}

fn speaking(speaking: Speaking) -> NegotiationParams {
    NegotiationParams { speaking, ..NegotiationParams::paper() }
}

/// The negotiator calls of one round of `slow` (the first three: crossing_group has three
/// members), by start time.
fn first_round_spans(slow: &Slow) -> Vec<(Instant, Instant)> {
    let mut spans: Vec<(Instant, Instant)> = slow.spans.lock().unwrap().iter().take(3).copied().collect();
    spans.sort();
    spans
}

#[test]
fn at_once_the_negotiator_calls_of_a_round_overlap_in_time_and_in_turn_they_follow_each_other() {
    let req = crossing_group();
    let delay = Duration::from_millis(150);
    let slow = Arc::new(Slow { inner: scripted(|_| 100), delay, spans: Mutex::new(Vec::new()) });
    let t = negotiation(slow.clone(), Variant::Colmin, speaking(Speaking::AtOnce)).negotiate(&req);
    assert_eq!(t.rounds.len(), 1);
    assert!(t.rounds[0].at_once);
    let spans = first_round_spans(&slow);
    assert_eq!(spans.len(), 3);
    let first_end = spans.iter().map(|s| s.1).min().unwrap();
    assert!(spans.iter().all(|s| s.0 < first_end), "every call starts before the first one ends: {spans:?}");

    let slow = Arc::new(Slow { inner: scripted(|_| 100), delay, spans: Mutex::new(Vec::new()) });
    let t = negotiation(slow.clone(), Variant::Colmin, speaking(Speaking::InTurn)).negotiate(&req);
    assert!(!t.rounds[0].at_once);
    let spans = first_round_spans(&slow);
    assert!(spans.windows(2).all(|w| w[1].0 >= w[0].1), "each call starts after the one before ends: {spans:?}");
}

#[test]
fn at_once_no_negotiator_hears_this_rounds_messages_but_each_hears_the_earlier_rounds_best_plan() {
    let req = crossing_group();
    let model = scripted(|_| 0);
    let t = negotiation(model.clone(), Variant::Colmin, speaking(Speaking::AtOnce)).negotiate(&req);
    assert_eq!(t.rounds.len(), 3);
    let prompts = model.requests_for(Role::Negotiator);
    assert_eq!(prompts.len(), 9);
    for (n, r) in prompts.iter().enumerate() {
        let text = r.last_user_text().unwrap_or("");
        assert!(text.contains("Messages this round:\n(none yet)"), "prompt {n}: {text}");
        assert!(!text.contains("[safe]: STOP"), "prompt {n} quotes a message: {text}");
        assert_eq!(!text.contains("(first round)"), n >= 3, "prompt {n}: the best plan so far from round 2 on");
    }
    // Every member still speaks every round, in the recorded order.
    assert!(t.rounds.iter().all(|r| r.proposals.len() == 3 && r.order == ["cav1", "cav2", "cav3"]));
}

#[test]
fn a_concurrent_batch_counts_once_on_the_critical_path_as_its_longest_prompt_and_answer() {
    let req = crossing_group();
    for speaking_mode in [Speaking::InTurn, Speaking::AtOnce] {
        let model = scripted(|_| 0);
        let t = negotiation(model.clone(), Variant::Colmin, speaking(speaking_mode)).negotiate(&req);
        let a = &t.accounting;
        let requests = model.requests();
        let prompt = |r: &ChatRequest| estimate_prompt_tokens(&r.messages);
        let completion = colmin_llm::estimate_tokens(PROPOSAL);
        // Totals count every call: 3 rounds of 3 negotiators, candidates, consensus; LDRM once.
        assert_eq!(a.calls.values().sum::<u64>(), 16, "{speaking_mode:?}");
        assert_eq!(a.calls.get("negotiator"), Some(&9));
        assert_eq!(a.prompt_tokens, requests.iter().map(prompt).sum::<u64>(), "{speaking_mode:?}");
        let others: u64 = requests.iter().filter(|r| r.role != Role::Negotiator).map(prompt).sum();
        let negotiators: Vec<u64> = model.requests_for(Role::Negotiator).iter().map(prompt).collect();
        // Where the tokens go: by role, adding up to the totals.
        let by_role = a.role_tokens.values().fold([0, 0], |s, x| [s[0] + x[0], s[1] + x[1]]);
        assert_eq!(by_role, [a.prompt_tokens, a.completion_tokens]);
        assert_eq!(a.role_tokens["negotiator"], [negotiators.iter().sum::<u64>(), 9 * completion]);
        match speaking_mode {
            Speaking::InTurn => {
                assert_eq!(a.critical_calls, 16);
                assert_eq!(a.critical_prompt_tokens, a.prompt_tokens);
                assert_eq!(a.critical_completion_tokens, a.completion_tokens);
            }
            Speaking::AtOnce => {
                // Per round one batch of three calls: one call on the critical path.
                assert_eq!(a.critical_calls, 3 * 3 + 1);
                let longest: u64 = negotiators.chunks(3).map(|b| *b.iter().max().unwrap()).sum();
                assert_eq!(a.critical_prompt_tokens, others + longest);
                assert_eq!(a.critical_completion_tokens, a.completion_tokens - 3 * 2 * completion);
                // The batch is sent together: the role's prefix is cached from the second
                // batch on, for each of its calls, and once on the critical path.
                let system = colmin_llm::estimate_tokens(&model.requests_for(Role::Negotiator)[0].messages[0].content);
                let cached_negotiators = 6 * system;
                let critical_cached_negotiators = 2 * system;
                let cached_others = a.cached_prompt_tokens - cached_negotiators;
                assert_eq!(a.critical_cached_prompt_tokens, cached_others + critical_cached_negotiators);
            }
        }
    }
}

#[test]
fn speaking_at_once_is_deterministic_and_the_embedded_model_still_converges() {
    let req = crossing_group();
    let run = || {
        let m: Arc<dyn ChatModel> = Arc::new(EmbeddedModel::default());
        let t = negotiation(m, Variant::Colmin, speaking(Speaking::AtOnce)).negotiate(&req);
        serde_json::to_string(&t).unwrap()
    };
    let a = run();
    assert_eq!(a, run());
    let t: colmin_negotiate::protocol::Transcript = serde_json::from_str(&a).unwrap();
    assert!(t.converged && t.chosen_scores.safety > 0.9, "{:?}", t.chosen_scores);
    assert!(t.repairs.is_empty(), "{:?}", t.repairs);
}

#[test]
fn the_no_gain_rule_ends_a_negotiation_whose_round_does_not_beat_the_rounds_before() {
    let req = crossing_group();
    let stop = |stop| NegotiationParams { stop, ..NegotiationParams::paper() };
    // The same answers every round: round 2 brings nothing, and the negotiation ends with it.
    let t = negotiation(scripted(|_| 0), Variant::Colmin, stop(StopRule::NoGain)).negotiate(&req);
    assert_eq!(t.rounds.len(), 2);
    assert!(t.rounds[1].feedback.is_empty(), "no feedback for a round that is not coming");
    assert!(!t.converged);
    // The paper's rule runs R_max rounds on the same answers.
    assert_eq!(negotiation(scripted(|_| 0), Variant::Colmin, stop(StopRule::Tau)).negotiate(&req).rounds.len(), 3);
    // A round that scores higher goes on.
    let t = negotiation(scripted(|n| 10 * (n + 1)), Variant::Colmin, stop(StopRule::NoGain)).negotiate(&req);
    assert_eq!(t.rounds.len(), 3);
    // Tau still ends it in the first round.
    let t = negotiation(scripted(|_| 100), Variant::Colmin, stop(StopRule::NoGain)).negotiate(&req);
    assert!(t.converged && t.rounds.len() == 1);
}

/// Answers every role with fixed texts, the candidates `candidates`, every consensus 100.
fn agreeing(candidates: String) -> Arc<ScriptedModel> {
    scripted_with(candidates, |_| 100)
}

#[test]
fn the_exhausted_rule_ends_a_negotiation_once_no_plan_could_beat_its_best_and_executes_what_tau_would() {
    let req = crossing_group();
    let run = |stop, tau, model| {
        negotiation(model, Variant::Colmin, NegotiationParams { stop, tau, ..NegotiationParams::paper() })
            .negotiate(&req)
    };
    let bound = colmin_negotiate::evaluator::Evaluator::new(&req).best_possible(&NegotiationParams::default());
    // Tau out of reach; the first candidate is the best joint plan, with a perfect consensus.
    let tau = 1.0;
    let best: serde_json::Map<String, serde_json::Value> =
        ["cav1", "cav2", "cav3"].iter().zip(&bound.plan).map(|(id, i)| (id.to_string(), i.as_str().into())).collect();
    let best_first =
        serde_json::json!({"candidates": [best, {"cav1": "STOP", "cav2": "STOP", "cav3": "STOP"}]}).to_string();
    let t = run(StopRule::Exhausted, tau, agreeing(best_first.clone()));
    assert!(bound.total < tau, "{bound:?}");
    assert_eq!(t.chosen_scores.total, bound.total, "{:?}", t.chosen_scores);
    assert_eq!(t.rounds.len(), 1, "no later round could beat it");
    assert!(t.rounds[0].feedback.is_empty(), "no feedback for a round that is not coming");
    let paper = run(StopRule::Tau, tau, agreeing(best_first));
    assert_eq!(paper.rounds.len(), 3);
    assert_eq!((&t.chosen, &t.chosen_scores, t.converged), (&paper.chosen, &paper.chosen_scores, paper.converged));
    // A best plan below the bound (only the all-stop plan is offered) goes on to R_max.
    let worse = r#"{"candidates": [{"cav1": "STOP", "cav2": "STOP", "cav3": "STOP"}]}"#;
    let t = run(StopRule::Exhausted, tau, agreeing(worse.to_string()));
    assert!(t.chosen_scores.total < bound.total);
    assert_eq!(t.rounds.len(), 3);
}

#[test]
fn the_reachable_rule_ends_a_negotiation_that_cannot_converge_once_its_plan_is_conflict_free() {
    let req = crossing_group();
    let bound = colmin_negotiate::evaluator::Evaluator::new(&req).best_possible(&NegotiationParams::default());
    let run = |tau, candidates: &str| {
        let p = NegotiationParams { stop: StopRule::Reachable, tau, ..NegotiationParams::paper() };
        negotiation(agreeing(candidates.to_string()), Variant::Colmin, p).negotiate(&req)
    };
    // Everyone stops: conflict-free, though not the best plan.
    let stop = r#"{"candidates": [{"cav1": "STOP", "cav2": "STOP", "cav3": "STOP"}]}"#;
    // cav1 and cav2 keep their speeds into their crossing: a conflict.
    let keep = r#"{"candidates": [{"cav1": "KEEP", "cav2": "KEEP", "cav3": "KEEP"}]}"#;
    // Tau just above what any plan could score: one round, with a conflict-free plan that is
    // not the best.
    let t = run(bound.total + 0.01, stop);
    assert_eq!(t.rounds.len(), 1);
    assert!(!t.converged && t.chosen_scores.total < bound.total);
    assert!(t.chosen_scores.safety >= 0.75, "{:?}", t.chosen_scores);
    // The same, but the only plan offered is a conflict: the rounds go on for a safer one.
    let t = run(bound.total + 0.01, keep);
    assert!(t.chosen_scores.safety < 0.75, "{:?}", t.chosen_scores);
    assert_eq!(t.rounds.len(), 3);
    // Tau within reach of some plan (not of the one offered): R_max rounds.
    let t = run(bound.total - 0.01, stop);
    assert!(!t.converged);
    assert_eq!(t.rounds.len(), 3);
}

#[test]
fn the_new_settings_are_read_by_name_and_default_to_at_once_and_exhausted() {
    let p: NegotiationParams = serde_json::from_str(r#"{"speaking": "at_once", "stop": "no_gain"}"#).unwrap();
    assert_eq!((p.speaking, p.stop), (Speaking::AtOnce, StopRule::NoGain));
    let v = serde_json::to_value(&p).unwrap();
    assert_eq!((v["speaking"].as_str(), v["stop"].as_str()), (Some("at_once"), Some("no_gain")));
    let d = NegotiationParams::default();
    // All at once (one sequential call a round for the negotiators), the paper's order in its
    // protocol; the paper's stopping rule less the rounds that cannot change the plan.
    assert_eq!((d.speaking, d.stop), (Speaking::AtOnce, StopRule::Exhausted));
    assert_eq!(NegotiationParams::paper().speaking, Speaking::InTurn);
    for (name, rule) in [("tau", StopRule::Tau), ("exhausted", StopRule::Exhausted), ("reachable", StopRule::Reachable)]
    {
        let p: NegotiationParams = serde_json::from_str(&format!(r#"{{"stop": "{name}"}}"#)).unwrap();
        assert_eq!((p.stop, p.stop.as_str()), (rule, name));
    }
    // A configuration without them (an older one) reads as the defaults.
    assert_eq!(serde_json::from_str::<NegotiationParams>("{}").unwrap(), d);
    assert!(serde_json::from_str::<NegotiationParams>(r#"{"speaking": "shouting"}"#).is_err());
}

/// The embedded model, claiming to gain from threads or not, recording the thread of each
/// negotiator call.
struct ThreadSpy {
    inner: EmbeddedModel,
    concurrent: bool,
    threads: Mutex<Vec<std::thread::ThreadId>>,
}

impl ChatModel for ThreadSpy {
    fn name(&self) -> &str {
        "thread-spy"
    }
    fn chat(&self, request: &ChatRequest) -> Result<ChatResponse, ChatError> {
        if request.role == Role::Negotiator {
            self.threads.lock().unwrap().push(std::thread::current().id());
        }
        self.inner.chat(request)
    }
    fn concurrent(&self) -> bool {
        self.concurrent
    }
}

#[test]
fn a_round_spoken_at_once_runs_on_threads_only_for_a_model_that_gains_from_them() {
    let req = crossing_group();
    let here = std::thread::current().id();
    let mut transcripts = Vec::new();
    for concurrent in [true, false] {
        let spy = Arc::new(ThreadSpy { inner: EmbeddedModel::default(), concurrent, threads: Mutex::new(Vec::new()) });
        let model: Arc<dyn ChatModel> = spy.clone();
        let t = negotiation(model, Variant::Colmin, speaking(Speaking::AtOnce)).negotiate(&req);
        let threads = spy.threads.lock().unwrap().clone();
        assert!(threads.len() >= 3, "{} negotiator calls", threads.len());
        if concurrent {
            assert!(threads.iter().all(|t| *t != here), "a batch of a concurrent model runs on threads of its own");
        } else {
            assert!(threads.iter().all(|t| *t == here), "an in-process model's batch runs on the calling thread");
        }
        transcripts.push(serde_json::to_string(&t).unwrap());
    }
    // The same negotiation either way.
    assert_eq!(transcripts[0], transcripts[1]);
    // The built-in models answer on the calling thread.
    assert!(!EmbeddedModel::default().concurrent());
}
