//! The prompt decoder is the inverse of the prompt builder: every prompt a negotiation sends,
//! decoded, gives back the context it was built from, as far as the prompt states it.

use colmin_drive::{Direction, SpeedIntent};
use colmin_llm::{ChatError, ChatModel, ChatRequest, ChatResponse};
use colmin_negotiate::context::{RoleContext, RoundSummary};
use colmin_negotiate::params::FeedbackMode;
use colmin_negotiate::prompts::all_pairs;
use colmin_negotiate::prompts::{build, decode, messages};
use colmin_negotiate::protocol::{SelfView, VehicleView};
use colmin_negotiate::testing::crossing_group;
use colmin_negotiate::{EmbeddedModel, EmbeddedParams, ModelNegotiation, NegotiationParams, RoleModels, Variant};
use std::sync::{Arc, Mutex};

/// The embedded model; keeps every request's messages and typed context.
struct Spy {
    inner: EmbeddedModel,
    seen: Mutex<Vec<(String, String, RoleContext)>>,
}

impl ChatModel for Spy {
    fn name(&self) -> &str {
        "spy"
    }
    fn chat(&self, r: &ChatRequest) -> Result<ChatResponse, ChatError> {
        let ctx = r
            .typed
            .as_ref()
            .and_then(|t| t.get::<RoleContext>())
            .cloned()
            .ok_or(ChatError::Refused("untyped".into()))?;
        self.seen.lock().unwrap().push((r.messages[0].content.clone(), r.messages[1].content.clone(), ctx));
        self.inner.chat(r)
    }
}

/// `x` as the prompt writes it, with `d` decimals.
fn written(x: f64, d: usize) -> f64 {
    format!("{x:.d$}").parse().unwrap()
}

fn eta(distance: f64, speed: f64) -> f64 {
    (distance / speed.max(1.0) * 100.0).round() / 100.0
}

fn written_self(s: &SelfView) -> SelfView {
    let (speed, d) = (written(s.speed, 1), written(s.distance_to_conflict, 1));
    SelfView { speed, distance_to_conflict: d, eta_s: eta(d, speed), ..s.clone() }
}

fn written_other(o: &VehicleView) -> VehicleView {
    let (speed, d) = (written(o.speed, 1), written(o.distance_to_conflict, 1));
    VehicleView { distance: written(o.distance, 1), speed, distance_to_conflict: d, eta_s: eta(d, speed), ..o.clone() }
}

/// The history as its text keeps it: no reasons, analyses or pairwise safety, scores to 2 decimals.
fn written_history(h: &[RoundSummary]) -> Arc<Vec<RoundSummary>> {
    let rounds = h.iter().map(|r| {
        let mut r = r.clone();
        for c in &mut r.candidates {
            c.reason.clear();
            c.analysis.clear();
            c.scores.pairwise.clear();
            for x in [&mut c.scores.safety, &mut c.scores.efficiency, &mut c.scores.consensus, &mut c.scores.total] {
                *x = written(*x, 2);
            }
        }
        r
    });
    Arc::new(rounds.collect())
}

/// What the decoder should give back for a prompt built from `ctx` (see `PromptView`).
fn as_written(ctx: &RoleContext, ids: &[String]) -> RoleContext {
    let defaults = NegotiationParams::default();
    let mut ctx = ctx.clone();
    match &mut ctx {
        RoleContext::Negotiator { me, others, conflicts, history, seed, .. } => {
            *me = written_self(me);
            *others = others.iter().map(written_other).collect();
            *conflicts = all_pairs(ids);
            *history = written_history(history);
            *seed = 0;
        }
        RoleContext::Candidates { members, conflicts, .. } => {
            *members = members.iter().map(written_self).collect();
            *conflicts = all_pairs(ids);
        }
        RoleContext::Consensus { safety, efficiency, .. } => {
            *safety = written(*safety, 2);
            *efficiency = written(*efficiency, 2);
        }
        RoleContext::ShallowReflection {
            safety,
            efficiency,
            consensus,
            total,
            tau,
            pairwise,
            efficiency_threshold,
            ..
        } => {
            for x in [safety, efficiency, consensus, total, tau] {
                *x = written(*x, 2);
            }
            for p in pairwise {
                p.safety = written(p.safety, 2);
            }
            *efficiency_threshold = defaults.esrm_efficiency_threshold;
        }
        RoleContext::DeepReflection { members, conflicts, history, pair_threshold, .. } => {
            for m in members {
                *m = SelfView {
                    id: m.id.clone(),
                    speed: 0.0,
                    intent: SpeedIntent::Keep,
                    direction: Direction::FollowLane,
                    distance_to_conflict: 0.0,
                    eta_s: 0.0,
                };
            }
            *conflicts = all_pairs(ids);
            *history = written_history(history);
            *pair_threshold = defaults.esrm_pair_threshold;
        }
    }
    ctx
}

#[test]
fn every_prompt_of_a_negotiation_decodes_to_the_context_it_was_built_from() {
    let group = crossing_group();
    let ids: Vec<String> = group.members.iter().map(|m| m.name.to_string()).collect();
    let mut decoded = 0;
    for (variant, feedback) in [(Variant::Colmin, FeedbackMode::Model), (Variant::Single, FeedbackMode::Rules)] {
        // Stubborn vehicles, tau out of reach: every role, feedback and rules in the prompts.
        let spy = Arc::new(Spy {
            inner: EmbeddedModel::new(EmbeddedParams { self_priority_bias: 0.9, ..Default::default() }),
            seen: Mutex::new(Vec::new()),
        });
        let model: Arc<dyn ChatModel> = spy.clone();
        let params = NegotiationParams { tau: 1.01, feedback, ..Default::default() };
        let t = ModelNegotiation::new(variant, RoleModels::all(model), params, 1).negotiate(&group);
        assert!(t.repairs.iter().all(|r| !r.fallback), "{:?}", t.repairs);
        for (system, user, ctx) in spy.seen.lock().unwrap().iter() {
            let view = decode(system, user).unwrap_or_else(|e| panic!("{e}:\n{system}\n{user}"));
            assert_eq!(view.ids, ids);
            assert_eq!(view.context, as_written(ctx, &ids), "{user}");
            // And the decoded context builds the same prompt again.
            assert_eq!(messages(&build(&view.context, &view.ids)), (system.clone(), user.clone()));
            // Cut anywhere, or with a line doubled, it is an error or a context, never a panic.
            for cut in (0..user.len()).step_by(7).filter(|&c| user.is_char_boundary(c)) {
                let _ = decode(system, &user[..cut]);
                let (head, tail) = user.split_at(cut);
                let _ = decode(system, &format!("{head}\n- {head}{tail}"));
            }
            decoded += 1;
        }
    }
    assert!(decoded > 20, "{decoded} prompts");
}

#[test]
fn what_is_not_a_negotiation_prompt_does_not_decode() {
    assert!(decode("You are a helpful assistant.", "hi").unwrap_err().contains("none of the roles"));
    let ctx =
        RoleContext::Consensus { plan: Default::default(), round_messages: Vec::new(), safety: 1.0, efficiency: 0.5 };
    let (system, user) = messages(&build(&ctx, &["cav1".to_string()]));
    assert!(decode(&system, &user).is_ok());
    assert!(decode(&system, "The vehicles: cav1.").unwrap_err().contains("does not follow its template"));
    let crowd: Vec<String> = (0..65).map(|i| format!("cav{i}")).collect();
    let (system_c, user_c) = messages(&build(&ctx, &crowd));
    assert!(decode(&system_c, &user_c).unwrap_err().contains("65 vehicles"));
    let bad = user.replace("0.50", "half");
    assert!(decode(&system, &bad).unwrap_err().contains("`half` is not a number"), "{bad}");
}
