//! LMin, ESRM and LDRM: CoLMIN's negotiation, and CoLMDriver's single-intent negotiation as a
//! variant of the same loop.
//!
//! A round: the members speak in order (ascending sum of distances to the others), each
//! proposing K strategies while seeing the round's earlier messages, the history, the last
//! feedback and any deep-reflection rule; the evaluator turns the round into K distinct joint
//! plans; each plan is planned into waypoints for every member and scored for safety and
//! efficiency; the consensus model scores each plan under a fixed rubric; the total is
//! wS S + wE E + wC C. The best plan so far is kept across rounds; the negotiation stops when it
//! reaches tau or after R_max rounds, and the best plan is executed either way. Without
//! consensus, ESRM turns the scores into feedback for the next round; once the negotiation goes
//! beyond k rounds, LDRM makes one call per round over the whole history and its rule goes into
//! the following prompts.

use crate::context::{RoleContext, RoundSummary};
use crate::evaluator::{views, Evaluator};
use crate::params::{FeedbackMode, NegotiationParams};
use crate::parse;
use crate::prompts::{render, template};
use crate::protocol::{
    Accounting, Candidate, Guidance, NamedPlan, Proposal, Repair, Round, Scores, SelfView, Strategy, Transcript,
};
use crate::{Coordination, Coordinator, NegotiationRequest};
use colmin_drive::{JointPlan, SpeedIntent};
use colmin_llm::{ChatError, ChatModel, ChatRequest, ChatResponse, Message, Role, SamplingParams, TypedContext};
use std::sync::Arc;

/// Which modules run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variant {
    /// One message per vehicle per round, one joint plan, feedback, stop when no suggestion is
    /// left (CoLMDriver).
    Single,
    /// Multi-intent negotiation without feedback.
    Lmin,
    /// Plus shallow reflection.
    LminEsrm,
    /// Plus deep reflection: CoLMIN.
    Colmin,
}

impl Variant {
    pub fn name(self) -> &'static str {
        match self {
            Variant::Single => "single",
            Variant::Lmin => "lmin",
            Variant::LminEsrm => "lmin+esrm",
            Variant::Colmin => "colmin",
        }
    }
}

/// One model per role.
#[derive(Clone)]
pub struct RoleModels {
    pub negotiator: Arc<dyn ChatModel>,
    pub candidates: Arc<dyn ChatModel>,
    pub consensus: Arc<dyn ChatModel>,
    pub shallow: Arc<dyn ChatModel>,
    pub deep: Arc<dyn ChatModel>,
}

impl RoleModels {
    /// The same model for every role.
    pub fn all(m: Arc<dyn ChatModel>) -> RoleModels {
        RoleModels { negotiator: m.clone(), candidates: m.clone(), consensus: m.clone(), shallow: m.clone(), deep: m }
    }
    fn get(&self, role: Role) -> &dyn ChatModel {
        match role {
            Role::Negotiator => self.negotiator.as_ref(),
            Role::Candidates => self.candidates.as_ref(),
            Role::Consensus => self.consensus.as_ref(),
            Role::ShallowReflection => self.shallow.as_ref(),
            Role::DeepReflection => self.deep.as_ref(),
        }
    }
}

/// A model-driven negotiation method.
pub struct ModelNegotiation {
    pub variant: Variant,
    /// The method's name in results (the variant's, or with a candidate suffix, `colmin/k=2`).
    pub name: String,
    pub params: NegotiationParams,
    pub models: RoleModels,
    pub sampling: SamplingParams,
    /// Seed for the models' draws, mixed with the time and members of each negotiation.
    pub seed: u64,
    /// Send the K consensus calls of a round at once (for server models, so that the server
    /// batches them); answers are taken in candidate order either way.
    pub parallel_consensus: bool,
}

struct Run<'m> {
    m: &'m ModelNegotiation,
    acc: Accounting,
    repairs: Vec<Repair>,
    round: usize,
}

impl Run<'_> {
    /// One model call; `None` (recorded) when the model fails.
    fn request(&self, role: Role, prompt: String, ctx: RoleContext) -> ChatRequest {
        let constraint_schema =
            if self.m.models.get(role).constrains_output() { Some(crate::schemas::constrained(&ctx)) } else { None };
        let (instructions, state) = crate::prompts::split(&prompt);
        ChatRequest {
            role,
            messages: vec![
                Message::system(format!(
                    "You negotiate for connected autonomous vehicles. Answer with JSON only.\n\n{instructions}"
                )),
                Message::user(state),
            ],
            sampling: self.m.sampling.clone(),
            context: None,
            typed: Some(TypedContext::new(ctx)),
            response_schema: Some(crate::schemas::schema(role)),
            constraint_schema,
        }
    }
    /// Accounts for one answer; `None` (recorded) when the model failed.
    fn absorb(&mut self, role: Role, answer: Result<ChatResponse, ChatError>, vehicle: Option<&str>) -> Option<String> {
        self.absorb_on(role, answer, vehicle, true)
    }
    /// As `absorb`; `critical` is false for a call that ran concurrently with others (its
    /// batch's critical path is added by the caller).
    fn absorb_on(
        &mut self,
        role: Role,
        answer: Result<ChatResponse, ChatError>,
        vehicle: Option<&str>,
        critical: bool,
    ) -> Option<String> {
        *self.acc.calls.entry(role.as_str().to_string()).or_default() += 1;
        if critical {
            self.acc.critical_calls += 1;
        }
        match answer {
            Ok(r) => {
                self.acc.prompt_tokens += r.usage.prompt_tokens;
                self.acc.completion_tokens += r.usage.completion_tokens;
                if critical {
                    self.acc.critical_prompt_tokens += r.usage.prompt_tokens;
                    self.acc.critical_completion_tokens += r.usage.completion_tokens;
                }
                let src = r.usage_source.as_str();
                if self.acc.usage_source.is_empty() {
                    self.acc.usage_source = src.to_string();
                } else if self.acc.usage_source != src {
                    self.acc.usage_source = "mixed".to_string();
                }
                Some(r.text)
            }
            Err(e) => {
                self.fallback(role, vehicle, format!("model error: {e}"));
                None
            }
        }
    }
    /// One model call; `None` (recorded) when the model fails.
    fn call(&mut self, role: Role, prompt: String, ctx: RoleContext, vehicle: Option<&str>) -> Option<String> {
        let req = self.request(role, prompt, ctx);
        let answer = self.m.models.get(role).chat(&req);
        self.absorb(role, answer, vehicle)
    }
    fn fallback(&mut self, role: Role, vehicle: Option<&str>, reason: String) {
        *self.acc.fallbacks.entry(role.as_str().to_string()).or_default() += 1;
        self.repairs.push(Repair {
            role: role.as_str().into(),
            round: self.round,
            vehicle: vehicle.map(String::from),
            reason,
            fallback: true,
        });
    }
    fn repaired(&mut self, role: Role, vehicle: Option<&str>, reasons: Vec<String>) {
        for reason in reasons {
            self.repairs.push(Repair {
                role: role.as_str().into(),
                round: self.round,
                vehicle: vehicle.map(String::from),
                reason,
                fallback: false,
            });
        }
    }
}

fn plan_text(p: &NamedPlan) -> String {
    p.iter().map(|(k, v)| format!("{k} {}", v.as_str())).collect::<Vec<_>>().join(", ")
}

fn proposals_text(ps: &[Proposal]) -> String {
    if ps.is_empty() {
        return "(none yet)".into();
    }
    ps.iter()
        .map(|p| {
            let asks = if p.others.is_empty() { String::new() } else { format!(", asks {}", plan_text(&p.others)) };
            format!("- {} [{}]: {}{}: \"{}\"", p.vehicle, p.strategy.as_str(), p.my_intent.as_str(), asks, p.text)
        })
        .collect::<Vec<_>>()
        .join("\n")
}

fn history_text(h: &[RoundSummary]) -> String {
    if h.is_empty() {
        return "(first round)".into();
    }
    h.iter()
        .map(|r| {
            let mut s = format!("Round {}:\n{}\n", r.index + 1, proposals_text(&r.proposals));
            for (i, c) in r.candidates.iter().enumerate() {
                s.push_str(&format!(
                    "  plan {}: {} -> S {:.2} E {:.2} C {:.2} total {:.2}{}\n",
                    i + 1,
                    plan_text(&c.plan),
                    c.scores.safety,
                    c.scores.efficiency,
                    c.scores.consensus,
                    c.scores.total,
                    if i == r.best { " (best)" } else { "" }
                ));
            }
            if !r.feedback.is_empty() {
                s.push_str(&format!("  feedback: {}\n", r.feedback.join("; ")));
            }
            s
        })
        .collect()
}

fn lines_or(v: &[String], none: &str) -> String {
    if v.is_empty() {
        none.to_string()
    } else {
        v.iter().map(|l| format!("- {l}")).collect::<Vec<_>>().join("\n")
    }
}

/// ESRM's rule-based feedback (REFERENCE section 1): for each pair below the pair threshold,
/// "vehicles i and j may conflict: one should yield, the other pass faster"; if efficiency is
/// below its threshold, "some vehicles can go faster".
pub fn rule_feedback(scores: &Scores, params: &NegotiationParams) -> Vec<String> {
    let mut out: Vec<String> = scores
        .pairwise
        .iter()
        .filter(|p| p.safety < params.esrm_pair_threshold)
        .map(|p| {
            if p.b.starts_with("obstacle") {
                format!("vehicle {} may hit an obstacle ({}): it should slow down or stop", p.a, p.b)
            } else {
                format!("vehicles {} and {} may conflict: one should yield, the other pass faster", p.a, p.b)
            }
        })
        .collect();
    if scores.efficiency < params.esrm_efficiency_threshold {
        out.push("some vehicles can go faster".into());
    }
    out
}

fn mix(seed: u64, t: f64, ids: &[String]) -> u64 {
    let mut h = seed ^ 0x9E37_79B9_7F4A_7C15 ^ ((t * 1000.0).round() as i64 as u64);
    for id in ids {
        for b in id.bytes() {
            h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
        }
    }
    h
}

impl ModelNegotiation {
    /// A negotiation of `variant` with these models and parameters, default sampling, named
    /// after the variant.
    pub fn new(variant: Variant, models: RoleModels, params: NegotiationParams, seed: u64) -> Self {
        ModelNegotiation {
            variant,
            name: variant.name().to_string(),
            params,
            models,
            sampling: SamplingParams::default(),
            seed,
            parallel_consensus: false,
        }
    }

    /// Runs the negotiation for a group and returns its transcript.
    pub fn negotiate(&self, request: &NegotiationRequest) -> Transcript {
        let p = &self.params;
        let k = if self.variant == Variant::Single { 1 } else { p.candidates.max(1) };
        let (selves, others) = views(request);
        let ids: Vec<String> = selves.iter().map(|s| s.id.clone()).collect();
        let conflicts: Vec<(String, String)> =
            request.edges.iter().map(|e| (ids[e.i].clone(), ids[e.j].clone())).collect();
        // Speaking order: ascending sum of distances to the other members (ties by id).
        let mut order: Vec<usize> = (0..ids.len()).collect();
        let dist_sum = |i: usize| others[i].iter().map(|o| o.distance).sum::<f64>();
        order.sort_by(|&a, &b| dist_sum(a).total_cmp(&dist_sum(b)).then(a.cmp(&b)));
        let seed = mix(self.seed, request.time, &ids);
        let mut run = Run { m: self, acc: Accounting::default(), repairs: Vec::new(), round: 0 };
        let mut evaluator = Evaluator::new(request);
        let mut rounds: Vec<Round> = Vec::new();
        let mut history: Arc<Vec<RoundSummary>> = Arc::new(Vec::new());
        let mut best: Option<Candidate> = None;
        let mut feedback: Vec<String> = Vec::new();
        let mut rule: Option<String> = None;
        let mut overconfident: Vec<String> = Vec::new();
        let own: NamedPlan = selves.iter().map(|s| (s.id.clone(), s.intent)).collect();
        for r in 0..p.max_rounds {
            run.round = r;
            // LDRM: once the negotiation goes beyond k rounds, one call per round.
            let mut guidance: Option<Guidance> = None;
            let history_txt = history_text(&history);
            if self.variant == Variant::Colmin && r >= p.deep_after && !history.is_empty() {
                let ctx = RoleContext::DeepReflection {
                    members: selves.clone(),
                    conflicts: conflicts.clone(),
                    history: history.clone(),
                    max_chars: p.rule_max_chars,
                };
                let prompt = render(
                    template(Role::DeepReflection),
                    &[("ids", ids.join(", ")), ("rounds", r.to_string()), ("history", history_txt.clone())],
                );
                if let Some(text) = run.call(Role::DeepReflection, prompt, ctx, None) {
                    match parse::guidance(&text, p.rule_max_chars) {
                        Ok(g) => {
                            run.repaired(Role::DeepReflection, None, g.repairs);
                            rule = Some(g.value.new_rule.clone());
                            guidance = Some(g.value);
                        }
                        Err(e) => {
                            run.fallback(Role::DeepReflection, None, format!("unusable answer ({e}): no new rule"))
                        }
                    }
                }
            }
            // Negotiator: members speak in order.
            let mut proposals: Vec<Proposal> = Vec::new();
            for &i in &order {
                let me = &selves[i];
                let ctx = RoleContext::Negotiator {
                    me: me.clone(),
                    others: others[i].clone(),
                    conflicts: conflicts.clone(),
                    round: r,
                    round_messages: proposals.clone(),
                    history: history.clone(),
                    feedback: feedback.clone(),
                    rule: rule.clone(),
                    k,
                    seed,
                };
                let prompt =
                    negotiator_prompt(me, &others[i], &proposals, &history_txt, &feedback, rule.as_deref(), k, &ids);
                let parsed = run
                    .call(Role::Negotiator, prompt, ctx, Some(&me.id))
                    .map(|t| parse::proposals(&t, &me.id, &ids, k));
                match parsed {
                    Some(Ok(ps)) => {
                        run.repaired(Role::Negotiator, Some(&me.id), ps.repairs);
                        proposals.extend(ps.value);
                    }
                    Some(Err(e)) => {
                        run.fallback(
                            Role::Negotiator,
                            Some(&me.id),
                            format!("unusable answer ({e}): keeps its own intent"),
                        );
                        proposals.push(keep_own(me));
                    }
                    None => proposals.push(keep_own(me)),
                }
            }
            // Evaluator, candidate step.
            let ctx = RoleContext::Candidates {
                members: selves.clone(),
                conflicts: conflicts.clone(),
                round_messages: proposals.clone(),
                feedback: feedback.clone(),
                rule: rule.clone(),
                k,
            };
            let situation = selves
                .iter()
                .map(|s| {
                    format!(
                        "- {}: {:.1} m/s, {}, {}, {:.1} m to the conflict point",
                        s.id,
                        s.speed,
                        s.intent.as_str(),
                        s.direction.as_str(),
                        s.distance_to_conflict
                    )
                })
                .collect::<Vec<_>>()
                .join("\n");
            let prompt = render(
                template(Role::Candidates),
                &[
                    ("ids", ids.join(", ")),
                    ("situation", situation),
                    ("round_messages", proposals_text(&proposals)),
                    ("feedback", lines_or(&feedback, "(none)")),
                    ("rule", rule.clone().unwrap_or_else(|| "(none)".into())),
                    ("k", k.to_string()),
                ],
            );
            let plans: Vec<(NamedPlan, String)> = match run
                .call(Role::Candidates, prompt, ctx, None)
                .map(|t| parse::candidates(&t, &ids, k))
            {
                Some(Ok(c)) => {
                    run.repaired(Role::Candidates, None, c.repairs);
                    c.value
                }
                Some(Err(e)) => {
                    run.fallback(Role::Candidates, None, format!("unusable answer ({e}): all KEEP"));
                    vec![(ids.iter().map(|i| (i.clone(), SpeedIntent::Keep)).collect(), "fallback: all KEEP".into())]
                }
                None => {
                    vec![(ids.iter().map(|i| (i.clone(), SpeedIntent::Keep)).collect(), "fallback: all KEEP".into())]
                }
            };
            // Scores: planned safety and efficiency, then consensus. The consensus calls of the
            // K candidates do not depend on each other: with a server model they go out together.
            let evals: Vec<_> = plans.iter().map(|(plan, _)| evaluator.evaluate(plan, p)).collect();
            let requests: Vec<ChatRequest> = plans
                .iter()
                .zip(&evals)
                .map(|((plan, _), ev)| {
                    let ctx = RoleContext::Consensus {
                        plan: plan.clone(),
                        round_messages: proposals.clone(),
                        safety: ev.safety,
                        efficiency: ev.efficiency,
                    };
                    let prompt = render(
                        template(Role::Consensus),
                        &[
                            ("ids", ids.join(", ")),
                            ("round_messages", proposals_text(&proposals)),
                            ("plan", plan_text(plan)),
                            ("safety", format!("{:.2}", ev.safety)),
                            ("efficiency", format!("{:.2}", ev.efficiency)),
                        ],
                    );
                    run.request(Role::Consensus, prompt, ctx)
                })
                .collect();
            let model = self.models.get(Role::Consensus);
            let concurrent = self.parallel_consensus && requests.len() > 1;
            let answers: Vec<Result<ChatResponse, ChatError>> = if concurrent {
                std::thread::scope(|scope| {
                    let handles: Vec<_> = requests.iter().map(|r| scope.spawn(move || model.chat(r))).collect();
                    handles
                        .into_iter()
                        .map(|h| {
                            h.join()
                                .unwrap_or_else(|_| Err(ChatError::BadResponse("the consensus call panicked".into())))
                        })
                        .collect()
                })
            } else {
                requests.iter().map(|r| model.chat(r)).collect()
            };
            if concurrent {
                // The batch is one step of the critical path: its longest prompt and its longest
                // answer (a batching server prefills the prompts together and decodes the
                // answers in lockstep), one call.
                let ok = || answers.iter().filter_map(|a| a.as_ref().ok());
                run.acc.critical_calls += 1;
                run.acc.critical_prompt_tokens += ok().map(|r| r.usage.prompt_tokens).max().unwrap_or(0);
                run.acc.critical_completion_tokens += ok().map(|r| r.usage.completion_tokens).max().unwrap_or(0);
            }
            let mut candidates: Vec<Candidate> = Vec::with_capacity(plans.len());
            for (((plan, reason), ev), answer) in plans.into_iter().zip(evals).zip(answers) {
                let (consensus, analysis) =
                    match run.absorb_on(Role::Consensus, answer, None, !concurrent).map(|t| parse::consensus(&t)) {
                        Some(Ok(c)) => {
                            run.repaired(Role::Consensus, None, c.repairs);
                            c.value
                        }
                        Some(Err(e)) => {
                            run.fallback(Role::Consensus, None, format!("unusable answer ({e}): consensus 0"));
                            (0.0, String::new())
                        }
                        None => (0.0, String::new()),
                    };
                let total = p.total(ev.safety, ev.efficiency, consensus);
                let scores =
                    Scores { safety: ev.safety, efficiency: ev.efficiency, consensus, total, pairwise: ev.pairwise };
                candidates.push(Candidate { plan, reason, scores, analysis });
            }
            let best_i = (0..candidates.len())
                .max_by(|&a, &b| candidates[a].scores.total.total_cmp(&candidates[b].scores.total).then(b.cmp(&a)))
                .unwrap_or(0);
            let round_best = candidates[best_i].clone();
            // Overconfidence: named in the last feedback, yet the same intent in this round's best plan.
            if let Some(prev) = rounds.last() {
                let prev_best = &prev.candidates[prev.best].plan;
                for id in &ids {
                    let named = prev.feedback.iter().any(|f| f.split(|c: char| !c.is_alphanumeric()).any(|w| w == id));
                    if named && prev_best.get(id) == round_best.plan.get(id) && !overconfident.contains(id) {
                        overconfident.push(id.clone());
                    }
                }
            }
            if best.as_ref().is_none_or(|b| round_best.scores.total > b.scores.total) {
                best = Some(round_best.clone());
            }
            let done = best.as_ref().is_some_and(|b| b.scores.total >= p.tau);
            // ESRM.
            let new_feedback = if done || self.variant == Variant::Lmin {
                Vec::new()
            } else {
                self.shallow_reflection(&mut run, &round_best, &ids)
            };
            rounds.push(Round {
                index: r,
                order: order.iter().map(|&i| ids[i].clone()).collect(),
                proposals: proposals.clone(),
                candidates: candidates.clone(),
                best: best_i,
                feedback: new_feedback.clone(),
                guidance,
            });
            Arc::make_mut(&mut history).push(RoundSummary {
                index: r,
                proposals,
                candidates,
                best: best_i,
                feedback: new_feedback.clone(),
            });
            if done || (self.variant == Variant::Single && new_feedback.is_empty()) {
                break;
            }
            feedback = new_feedback;
        }
        let chosen_c = best.unwrap_or_else(|| Candidate {
            plan: own.clone(),
            reason: "no round ran".into(),
            scores: Scores { safety: 0.0, efficiency: 0.0, consensus: 0.0, total: 0.0, pairwise: Vec::new() },
            analysis: String::new(),
        });
        Transcript {
            method: self.variant.name().to_string(),
            members: ids,
            converged: chosen_c.scores.total >= p.tau,
            chosen: chosen_c.plan,
            chosen_scores: chosen_c.scores,
            rounds,
            overconfident,
            repairs: run.repairs,
            accounting: run.acc,
        }
    }

    fn shallow_reflection(&self, run: &mut Run, best: &Candidate, ids: &[String]) -> Vec<String> {
        let p = &self.params;
        match p.feedback {
            FeedbackMode::Rules => rule_feedback(&best.scores, p),
            FeedbackMode::Model => {
                let s = &best.scores;
                let ctx = RoleContext::ShallowReflection {
                    plan: best.plan.clone(),
                    safety: s.safety,
                    efficiency: s.efficiency,
                    consensus: s.consensus,
                    total: s.total,
                    pairwise: s.pairwise.clone(),
                    pair_threshold: p.esrm_pair_threshold,
                    efficiency_threshold: p.esrm_efficiency_threshold,
                };
                let pairwise = s
                    .pairwise
                    .iter()
                    .map(|x| format!("- {} and {}: {:.2}", x.a, x.b, x.safety))
                    .collect::<Vec<_>>()
                    .join("\n");
                let prompt = render(
                    template(Role::ShallowReflection),
                    &[
                        ("ids", ids.join(", ")),
                        ("plan", plan_text(&best.plan)),
                        ("safety", format!("{:.2}", s.safety)),
                        ("efficiency", format!("{:.2}", s.efficiency)),
                        ("consensus", format!("{:.2}", s.consensus)),
                        ("total", format!("{:.2}", s.total)),
                        ("tau", format!("{:.2}", p.tau)),
                        ("pairwise", pairwise),
                    ],
                );
                match run.call(Role::ShallowReflection, prompt, ctx, None).map(|t| parse::feedback(&t)) {
                    Some(Ok(f)) => {
                        run.repaired(Role::ShallowReflection, None, f.repairs);
                        f.value
                    }
                    Some(Err(e)) => {
                        run.fallback(
                            Role::ShallowReflection,
                            None,
                            format!("unusable answer ({e}): rule-based feedback"),
                        );
                        rule_feedback(s, p)
                    }
                    None => rule_feedback(s, p),
                }
            }
        }
    }
}

fn keep_own(me: &SelfView) -> Proposal {
    Proposal {
        vehicle: me.id.clone(),
        strategy: Strategy::Safe,
        my_intent: me.intent,
        others: NamedPlan::new(),
        text: "(fallback: keeps its own intent)".into(),
    }
}

#[allow(clippy::too_many_arguments)]
fn negotiator_prompt(
    me: &SelfView,
    others: &[crate::protocol::VehicleView],
    round: &[Proposal],
    history: &str,
    feedback: &[String],
    rule: Option<&str>,
    k: usize,
    ids: &[String],
) -> String {
    let others_text = others
        .iter()
        .map(|o| {
            format!(
                "- {}: {:.1} m away ({}), heading {:?}, {:.1} m/s, intent {}, {}, {:.1} m to the conflict point",
                o.id,
                o.distance,
                o.sector,
                o.heading,
                o.speed,
                o.intent.as_str(),
                o.direction.as_str(),
                o.distance_to_conflict
            )
        })
        .collect::<Vec<_>>()
        .join("\n");
    render(
        template(Role::Negotiator),
        &[
            ("vehicle", me.id.clone()),
            ("speed", format!("{:.1}", me.speed)),
            ("intent", me.intent.as_str().into()),
            ("direction", format!("{}, {:.1} m to the conflict point", me.direction.as_str(), me.distance_to_conflict)),
            ("others", others_text),
            ("round_messages", proposals_text(round)),
            ("history", history.to_string()),
            ("feedback", lines_or(feedback, "(none)")),
            ("rule", rule.unwrap_or("(none)").to_string()),
            ("k", k.to_string()),
            ("ids", ids.join(", ")),
        ],
    )
}

impl Coordinator for ModelNegotiation {
    fn name(&self) -> &str {
        &self.name
    }
    fn coordinate(&mut self, request: &NegotiationRequest) -> Option<Coordination> {
        let t = self.negotiate(request);
        let mut plan = JointPlan::default();
        for m in &request.members {
            if let Some(i) = t.chosen.get(m.name) {
                plan.0.insert(m.vehicle, *i);
            }
        }
        let stats = crate::NegotiationStats {
            negotiations: 1,
            rounds: t.rounds.len() as u64,
            converged: u64::from(t.converged),
            overconfident: t.overconfident.len() as u64,
            prompt_tokens: t.accounting.prompt_tokens,
            completion_tokens: t.accounting.completion_tokens,
            calls: t.accounting.calls.values().sum(),
            critical_prompt_tokens: t.accounting.critical_prompt_tokens,
            critical_completion_tokens: t.accounting.critical_completion_tokens,
            critical_calls: t.accounting.critical_calls,
            fallbacks: t.accounting.fallbacks.clone(),
            repairs: t.repairs.iter().filter(|r| !r.fallback).count() as u64,
            usage_sources: if t.accounting.usage_source.is_empty() {
                Default::default()
            } else {
                [(t.accounting.usage_source.clone(), 1)].into_iter().collect()
            },
        };
        let transcript = serde_json::to_value(&t).unwrap_or(serde_json::Value::Null);
        Some(Coordination { plan, transcript, stats: Some(stats) })
    }
}
