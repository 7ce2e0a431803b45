//! The prompt decoder is the inverse of the prompt builder: every prompt a negotiation sends,
//! decoded, gives back the context it was built from, as far as the prompt states it.

use colmin_llm::{ChatError, ChatModel, ChatRequest, Message, RecordingModel, Role, TypedContext};
use colmin_negotiate::context::{RoleContext, RoundSummary};
use colmin_negotiate::params::FeedbackMode;
use colmin_negotiate::prompts::{build, decode, messages};
use colmin_negotiate::protocol::{Candidate, JudgedPlan, PairSafety, SelfView, VehicleView};
use colmin_negotiate::testing::crossing_group;
use colmin_negotiate::{EmbeddedModel, EmbeddedParams, ModelNegotiation, NegotiationParams, RoleModels, Variant};
use std::sync::Arc;

/// `x` as the prompt writes it, with `d` decimals.
fn written(x: f64, d: usize) -> f64 {
    format!("{x:.d$}").parse().unwrap()
}

fn written_self(s: &SelfView) -> SelfView {
    SelfView {
        speed: written(s.speed, 1),
        distance_to_conflict: written(s.distance_to_conflict, 1),
        eta_s: written(s.eta_s, 2),
        ..s.clone()
    }
}

fn written_other(o: &VehicleView) -> VehicleView {
    VehicleView {
        distance: written(o.distance, 1),
        speed: written(o.speed, 1),
        distance_to_conflict: written(o.distance_to_conflict, 1),
        eta_s: written(o.eta_s, 2),
        ..o.clone()
    }
}

fn written_pairs(pairs: &mut [PairSafety]) {
    for p in pairs {
        p.safety = written(p.safety, 2);
    }
}

/// A candidate as a prompt writes it: no analysis, scores and pairs to 2 decimals.
fn written_candidate(c: &Candidate) -> Candidate {
    let mut c = c.clone();
    c.analysis.clear();
    written_pairs(&mut c.scores.pairwise);
    for x in [&mut c.scores.safety, &mut c.scores.efficiency, &mut c.scores.consensus, &mut c.scores.total] {
        *x = written(*x, 2);
    }
    c
}

/// The history as its text keeps it: no analyses, the pairwise safety of the best
/// plan only, scores to 2 decimals.
fn written_history(h: &[RoundSummary]) -> Arc<Vec<RoundSummary>> {
    let rounds = h.iter().map(|r| {
        let mut r = r.clone();
        for (i, c) in r.candidates.iter_mut().enumerate() {
            c.analysis.clear();
            if i == r.best {
                written_pairs(&mut c.scores.pairwise);
            } else {
                c.scores.pairwise.clear();
            }
            for x in [&mut c.scores.safety, &mut c.scores.efficiency, &mut c.scores.consensus, &mut c.scores.total] {
                *x = written(*x, 2);
            }
        }
        r
    });
    Arc::new(rounds.collect())
}

/// What the decoder should give back for a prompt built from `ctx`: the same context, numbers
/// to the precision the prompt writes them with, the history as its text keeps it. Nothing is
/// filled in: a field the prompt does not write fails the comparison.
fn as_written(ctx: &RoleContext) -> RoleContext {
    let mut ctx = ctx.clone();
    match &mut ctx {
        RoleContext::Negotiator { me, others, best_so_far, .. } => {
            *me = written_self(me);
            *others = others.iter().map(written_other).collect();
            *best_so_far = best_so_far.as_ref().map(written_candidate);
        }
        RoleContext::Candidates { members, .. } => {
            *members = members.iter().map(written_self).collect();
        }
        RoleContext::Consensus { plans, round_messages } => {
            for p in plans {
                p.safety = written(p.safety, 2);
                p.efficiency = written(p.efficiency, 2);
            }
            for m in round_messages {
                m.text.clear();
            }
        }
        RoleContext::ShallowReflection { safety, efficiency, consensus, total, tau, pairwise, .. } => {
            for x in [safety, efficiency, consensus, total, tau] {
                *x = written(*x, 2);
            }
            written_pairs(pairwise);
        }
        RoleContext::DeepReflection { members, history, .. } => {
            *members = members.iter().map(written_self).collect();
            *history = written_history(history);
        }
    }
    ctx
}

/// Every request of a CoLMIN negotiation (model feedback) and a single-intent one (rule
/// feedback) of the crossing group, with stubborn vehicles and tau out of reach: every role,
/// feedback and rules in the prompts.
fn requests() -> Vec<(ChatRequest, RoleContext, String)> {
    let group = crossing_group();
    let mut out = Vec::new();
    for (variant, feedback) in [(Variant::Colmin, FeedbackMode::Model), (Variant::Single, FeedbackMode::Rules)] {
        let spy = Arc::new(RecordingModel::new(EmbeddedModel::new(EmbeddedParams {
            self_priority_bias: 0.9,
            ..Default::default()
        })));
        let model: Arc<dyn ChatModel> = spy.clone();
        let params = NegotiationParams {
            tau: 1.01,
            stop: colmin_negotiate::StopRule::Tau,
            feedback,
            ..NegotiationParams::paper()
        };
        let t = ModelNegotiation::new(variant, RoleModels::all(model), params, 1).negotiate(&group);
        assert!(t.repairs.iter().all(|r| !r.fallback), "{:?}", t.repairs);
        // Each request with the typed context its prompt was rendered from.
        out.extend(spy.seen().into_iter().map(|(r, answer)| {
            let ctx = r.typed.as_ref().and_then(|t| t.get::<RoleContext>()).cloned().expect("a typed context");
            (r, ctx, answer)
        }));
    }
    out
}

#[test]
fn every_prompt_of_a_negotiation_decodes_to_the_context_it_was_built_from() {
    let group = crossing_group();
    let ids: Vec<String> = group.members.iter().map(|m| m.name.to_string()).collect();
    let seen = requests();
    for role in Role::ALL {
        assert!(seen.iter().any(|(r, _, _)| r.role == role), "{role:?} was never asked");
    }
    let with_rule = seen.iter().filter(|(_, c, _)| matches!(c, RoleContext::Negotiator { rule: Some(_), .. }));
    assert!(with_rule.count() > 0, "no prompt carried a rule");
    for (request, ctx, _) in &seen {
        let (system, user) = (&request.messages[0].content, &request.messages[1].content);
        let view = decode(system, user).unwrap_or_else(|e| panic!("{e}:\n{system}\n{user}"));
        assert_eq!(view.ids, ids);
        assert_eq!(view.context, as_written(ctx), "{user}");
        // And the decoded context builds the same prompt again.
        assert_eq!(messages(&build(&view.context, &view.ids)), (system.clone(), user.clone()));
        // Cut anywhere, or with a line doubled, it is an error or a context, never a panic.
        for cut in (0..user.len()).step_by(7).filter(|&c| user.is_char_boundary(c)) {
            let _ = decode(system, &user[..cut]);
            let (head, tail) = user.split_at(cut);
            let _ = decode(system, &format!("{head}\n- {head}{tail}"));
        }
    }
    assert!(seen.len() > 20, "{} prompts", seen.len());
}

#[test]
fn the_embedded_model_answers_from_the_prompt_and_the_seed_only() {
    let model = EmbeddedModel::new(EmbeddedParams { self_priority_bias: 0.9, ..Default::default() });
    // A context of another role and group, to attach as garbage.
    let garbage = RoleContext::Consensus { plans: Vec::new(), round_messages: Vec::new() };
    for (request, ctx, answer) in requests() {
        let seed = request.sampling.seed.expect("the negotiation sets the sampling seed");
        let mut bare = request.clone();
        bare.typed = None;
        bare.context = None;
        let mut wrong = request.clone();
        wrong.typed = Some(TypedContext::new(garbage.clone()));
        wrong.context = Some(serde_json::json!({"role": "consensus"}));
        for r in [&bare, &wrong] {
            assert_eq!(model.chat(r).unwrap().text, answer, "{:?}", request.role);
        }
        // The same as on the context the prompt was built from, to its printed precision.
        assert_eq!(model.answer(&as_written(&ctx), seed).to_string(), answer, "{:?}", request.role);
    }
    // Without a negotiation prompt there is nothing to answer from.
    let e = model.chat(&ChatRequest::new(Role::Consensus, vec![Message::user("hello")])).unwrap_err();
    assert!(matches!(e, ChatError::Refused(m) if m.contains("negotiation prompts only")));
}

#[test]
fn what_is_not_a_negotiation_prompt_does_not_decode() {
    assert!(decode("You are a helpful assistant.", "hi").unwrap_err().contains("none of the roles"));
    let one = JudgedPlan { plan: Default::default(), safety: 1.0, efficiency: 0.5 };
    let ctx = RoleContext::Consensus { plans: vec![one], round_messages: Vec::new() };
    let (system, user) = messages(&build(&ctx, &["cav1".to_string()]));
    assert!(decode(&system, &user).is_ok());
    assert!(decode(&system, "The vehicles: cav1.").unwrap_err().contains("does not follow its template"));
    let crowd: Vec<String> = (0..65).map(|i| format!("cav{i}")).collect();
    let (system_c, user_c) = messages(&build(&ctx, &crowd));
    assert!(decode(&system_c, &user_c).unwrap_err().contains("65 vehicles"));
    let bad = user.replace("0.50", "half");
    assert!(decode(&system, &bad).unwrap_err().contains("`half` is not a number"), "{bad}");
}

// ---------------------------------------------------------------------------------------------
// Random contexts of every role.

mod random {
    use super::*;
    use colmin_drive::{Direction, SpeedIntent};
    use colmin_negotiate::protocol::{NamedPlan, Proposal, RelHeading, Scores, Strategy as Kind};
    use proptest::prelude::*;

    const IDS: [&str; 4] = ["cav1", "cav2", "cav3", "cav4"];

    fn ids() -> Vec<String> {
        IDS.map(String::from).to_vec()
    }

    fn intent() -> impl Strategy<Value = SpeedIntent> {
        prop::sample::select(SpeedIntent::ALL.to_vec())
    }

    fn direction() -> impl Strategy<Value = Direction> {
        prop::sample::select(Direction::ALL.to_vec())
    }

    fn id() -> impl Strategy<Value = String> {
        prop::sample::select(ids())
    }

    fn self_view(id: String) -> impl Strategy<Value = SelfView> {
        (0.0..20.0f64, intent(), direction(), 0.0..120.0f64, 0.0..60.0f64).prop_map(
            move |(speed, intent, d, to, eta)| SelfView {
                id: id.clone(),
                speed,
                intent,
                direction: d,
                distance_to_conflict: to,
                eta_s: eta,
            },
        )
    }

    fn members() -> impl Strategy<Value = Vec<SelfView>> {
        IDS.iter().map(|i| self_view(i.to_string())).collect::<Vec<_>>()
    }

    fn other(me: SelfView) -> impl Strategy<Value = VehicleView> {
        let sectors = ["front", "front-left", "left", "rear-left", "rear", "rear-right", "right", "front-right"];
        let headings = RelHeading::ALL.to_vec();
        (0.0..80.0f64, prop::sample::select(sectors.to_vec()), prop::sample::select(headings)).prop_map(
            move |(distance, sector, heading)| VehicleView {
                id: me.id.clone(),
                distance,
                sector: sector.into(),
                heading,
                speed: me.speed,
                intent: me.intent,
                direction: me.direction,
                distance_to_conflict: me.distance_to_conflict,
                eta_s: me.eta_s,
            },
        )
    }

    fn plan() -> impl Strategy<Value = NamedPlan> {
        prop::collection::btree_map(id(), intent(), 0..=4)
    }

    fn proposal() -> impl Strategy<Value = Proposal> {
        let strategies = prop::sample::select(Kind::ALL.to_vec());
        (id(), strategies, intent(), plan(), "[a-z ,.!]{0,16}").prop_map(|(vehicle, strategy, mine, others, text)| {
            Proposal { vehicle, strategy, my_intent: mine, others, text }
        })
    }

    fn proposals() -> impl Strategy<Value = Vec<Proposal>> {
        prop::collection::vec(proposal(), 0..5)
    }

    fn pairs() -> impl Strategy<Value = Vec<PairSafety>> {
        let b = prop_oneof![id(), Just("obstacle#0".to_string())];
        prop::collection::vec((id(), b, 0.0..1.0f64).prop_map(|(a, b, safety)| PairSafety { a, b, safety }), 0..4)
    }

    fn conflicts() -> impl Strategy<Value = Vec<(String, String)>> {
        prop::collection::vec((id(), id()), 0..4)
    }

    fn feedback() -> impl Strategy<Value = Vec<String>> {
        prop::collection::vec("[a-z][a-z0-9 ,]{0,20}", 0..3)
    }

    fn rule() -> impl Strategy<Value = Option<String>> {
        prop::option::of("cav[1-4] must yield to cav[1-4][a-z ()]{0,12}\\.")
    }

    fn scores() -> impl Strategy<Value = Scores> {
        (0.0..1.0f64, 0.0..1.0f64, 0.0..1.0f64, 0.0..1.0f64, pairs()).prop_map(|(s, e, c, t, pairwise)| Scores {
            safety: s,
            efficiency: e,
            consensus: c,
            total: t,
            pairwise,
        })
    }

    fn candidate() -> impl Strategy<Value = Candidate> {
        (plan(), scores()).prop_map(|(plan, scores)| Candidate { plan, scores, analysis: String::new() })
    }

    fn history() -> impl Strategy<Value = Arc<Vec<RoundSummary>>> {
        let round = (proposals(), prop::collection::vec(candidate(), 1..4), any::<prop::sample::Index>(), feedback());
        prop::collection::vec(round, 0..3).prop_map(|rounds| {
            let rounds = rounds.into_iter().enumerate().map(|(index, (proposals, candidates, best, feedback))| {
                RoundSummary { index, best: best.index(candidates.len()), proposals, candidates, feedback }
            });
            Arc::new(rounds.collect())
        })
    }

    fn negotiator() -> impl Strategy<Value = RoleContext> {
        let others = members().prop_flat_map(|m| m[1..].iter().cloned().map(other).collect::<Vec<_>>());
        let best = prop::option::of(candidate());
        (members(), others, conflicts(), proposals(), (0..3usize, best), feedback(), rule(), 1..=8usize).prop_map(
            |(m, others, conflicts, round_messages, (round, best_so_far), feedback, rule, k)| RoleContext::Negotiator {
                me: m[0].clone(),
                others,
                conflicts,
                round,
                round_messages,
                best_so_far,
                feedback,
                rule,
                k,
            },
        )
    }

    fn context() -> impl Strategy<Value = RoleContext> {
        let candidates = (members(), conflicts(), proposals(), feedback(), rule(), 1..=8usize).prop_map(
            |(members, conflicts, round_messages, feedback, rule, k)| RoleContext::Candidates {
                members,
                conflicts,
                round_messages,
                feedback,
                rule,
                k,
            },
        );
        let judged = (plan(), 0.0..1.0f64, 0.0..1.0f64).prop_map(|(plan, safety, efficiency)| JudgedPlan {
            plan,
            safety,
            efficiency,
        });
        let consensus = (prop::collection::vec(judged, 0..5), proposals())
            .prop_map(|(plans, round_messages)| RoleContext::Consensus { plans, round_messages });
        let shallow = (plan(), scores(), 0.5..1.0f64, 0.0..1.0f64, 0.0..1.0f64).prop_map(|(plan, s, tau, pt, et)| {
            RoleContext::ShallowReflection {
                plan,
                safety: s.safety,
                efficiency: s.efficiency,
                consensus: s.consensus,
                total: s.total,
                tau,
                pairwise: s.pairwise,
                pair_threshold: pt,
                efficiency_threshold: et,
            }
        });
        let deep = (members(), conflicts(), history(), 20..400usize, 0.0..1.0f64).prop_map(
            |(members, conflicts, history, max_chars, pair_threshold)| RoleContext::DeepReflection {
                members,
                conflicts,
                history,
                max_chars,
                pair_threshold,
            },
        );
        prop_oneof![negotiator(), candidates, consensus, shallow, deep]
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

        /// Any context of any role, built into a prompt and decoded, comes back as written:
        /// a field the prompt does not write would come back different.
        #[test]
        fn any_context_decodes_to_itself_as_written(ctx in context()) {
            let (system, user) = messages(&build(&ctx, &ids()));
            let view = decode(&system, &user).map_err(|e| TestCaseError::fail(format!("{e}:\n{user}")))?;
            prop_assert_eq!(view.ids, ids());
            prop_assert_eq!(view.context, as_written(&ctx), "{}", user);
        }
    }
}

#[test]
fn prompts_speak_the_protocols_words_not_the_type_names() {
    use colmin_drive::{Direction, SpeedIntent};
    use colmin_negotiate::protocol::{RelHeading, Strategy};
    // The names a `{:?}` or serde would write for the protocol's enums, where they differ from
    // the words the prompts use.
    let mut type_names: Vec<String> = Vec::new();
    for d in Direction::ALL {
        type_names.push(format!("{d:?}"));
        type_names.push(serde_json::to_string(&d).expect("serialises").trim_matches('"').to_string());
    }
    for h in RelHeading::ALL {
        type_names.push(format!("{h:?}"));
        type_names.push(serde_json::to_string(&h).expect("serialises").trim_matches('"').to_string());
    }
    // Single words stand in English sentences too: only those with a capital inside, or an
    // underscore, are type names for certain.
    type_names.retain(|n| n.contains('_') || n.chars().skip(1).any(|c| c.is_ascii_uppercase()));
    assert!(type_names.len() >= 10, "{type_names:?}");
    let seen = requests();
    let mut words_used = std::collections::BTreeSet::new();
    for (request, _, _) in &seen {
        let text: String = request.messages.iter().map(|m| m.content.as_str()).collect::<Vec<_>>().join("\n");
        for name in &type_names {
            assert!(!text.contains(name.as_str()), "the prompt writes the type name `{name}`:\n{text}");
        }
        for w in Direction::ALL.map(Direction::as_str).into_iter().chain(RelHeading::ALL.map(RelHeading::as_str)) {
            if text.contains(w) {
                words_used.insert(w);
            }
        }
        for w in SpeedIntent::ALL.map(SpeedIntent::as_str).into_iter().chain(Strategy::ALL.map(Strategy::as_str)) {
            if text.contains(w) {
                words_used.insert(w);
            }
        }
    }
    // The protocol's words are what the prompts use instead: the crossing group's directions and
    // relative headings, every speed intent and every strategy.
    for w in ["go straight", "crossing from the left", "STOP", "SLOWER", "KEEP", "FASTER", "aggressive", "alternative"]
    {
        assert!(words_used.contains(w), "no prompt says `{w}`: {words_used:?}");
    }
}
