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
use crate::evaluator::{views, Evaluation, Evaluator};
use crate::hash::negotiation_seed;
use crate::params::{FeedbackMode, NegotiationParams};
use crate::parse;
use crate::protocol::{
    Accounting, Candidate, Guidance, NamedPlan, Proposal, Repair, Round, Scores, SelfView, Strategy, Transcript,
    VehicleView,
};
use crate::{esrm, prompts, Coordination, Coordinator, NegotiationRequest};
use colmin_drive::{JointPlan, SpeedIntent};
use colmin_llm::{ChatError, ChatModel, ChatRequest, ChatResponse, Message, Role, SamplingParams, TypedContext};
use std::sync::Arc;

pub use crate::esrm::rule_feedback;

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

    /// Runs the negotiation for a group and returns its transcript: rounds until the best plan
    /// so far reaches tau, the single-intent variant has no feedback left, or R_max rounds.
    pub fn negotiate(&self, request: &NegotiationRequest) -> Transcript {
        let mut n = Negotiation::start(self, request);
        let mut evaluator = Evaluator::new(request);
        for r in 0..self.params.max_rounds {
            if !n.round(r, &mut evaluator) {
                break;
            }
        }
        n.finish()
    }
}

/// One negotiation in progress: the group as the models see it, what the rounds produced so
/// far, and its model calls.
struct Negotiation<'m> {
    m: &'m ModelNegotiation,
    /// Strategies per vehicle and plans per round (1 in the single-intent variant).
    k: usize,
    selves: Vec<SelfView>,
    /// What each member knows of the others.
    others: Vec<Vec<VehicleView>>,
    ids: Vec<String>,
    /// Pairs of members whose plans conflict.
    conflicts: Vec<(String, String)>,
    /// Speaking order: indices into `selves`.
    order: Vec<usize>,
    rounds: Vec<Round>,
    history: Arc<Vec<RoundSummary>>,
    /// The best plan so far.
    best: Option<Candidate>,
    /// ESRM's feedback on the last round.
    feedback: Vec<String>,
    /// LDRM's latest rule.
    rule: Option<String>,
    overconfident: Vec<String>,
    calls: Calls<'m>,
}

impl<'m> Negotiation<'m> {
    /// The group's views, ids, conflicts and speaking order (ascending sum of distances to the
    /// other members, ties by id), and the negotiation's seed.
    fn start(m: &'m ModelNegotiation, request: &NegotiationRequest) -> Self {
        let k = if m.variant == Variant::Single { 1 } else { m.params.candidates.max(1) };
        let (selves, others) = views(request);
        let ids: Vec<String> = selves.iter().map(|s| s.id.clone()).collect();
        let conflicts = request.edges.iter().map(|e| (ids[e.i].clone(), ids[e.j].clone())).collect();
        let mut order: Vec<usize> = (0..ids.len()).collect();
        let dist_sum = |i: usize| others[i].iter().map(|o| o.distance).sum::<f64>();
        order.sort_by(|&a, &b| dist_sum(a).total_cmp(&dist_sum(b)).then(a.cmp(&b)));
        let seed = negotiation_seed(m.seed, request.time, &ids);
        Negotiation {
            m,
            k,
            selves,
            others,
            ids,
            conflicts,
            order,
            rounds: Vec::new(),
            history: Arc::new(Vec::new()),
            best: None,
            feedback: Vec::new(),
            rule: None,
            overconfident: Vec::new(),
            calls: Calls {
                m,
                seed,
                acc: Accounting::default(),
                repairs: Vec::new(),
                round: 0,
                deadline: deadline(request),
            },
        }
    }

    /// Round `r`: deep reflection, the negotiators, the candidates, their scores, the best plan,
    /// shallow reflection. False when the negotiation ends with it.
    fn round(&mut self, r: usize, evaluator: &mut Evaluator) -> bool {
        let m = self.m;
        self.calls.round = r;
        let guidance = self.deep_reflection(r);
        let proposals = self.speak(r);
        let plans = self.candidates(&proposals);
        let candidates = self.score(plans, &proposals, evaluator);
        let best = (0..candidates.len())
            .max_by(|&a, &b| candidates[a].scores.total.total_cmp(&candidates[b].scores.total).then(b.cmp(&a)))
            .unwrap_or(0);
        let round_best = candidates[best].clone();
        self.note_overconfidence(&round_best);
        if self.best.as_ref().is_none_or(|b| round_best.scores.total > b.scores.total) {
            self.best = Some(round_best.clone());
        }
        let done = self.best.as_ref().is_some_and(|b| b.scores.total >= m.params.tau);
        let feedback =
            if done || m.variant == Variant::Lmin { Vec::new() } else { self.shallow_reflection(&round_best) };
        self.record(r, guidance, proposals, candidates, best, &feedback);
        if done || (m.variant == Variant::Single && feedback.is_empty()) {
            return false;
        }
        self.feedback = feedback;
        true
    }

    /// LDRM: once the negotiation goes beyond k rounds, one call per round over the whole
    /// history; its rule goes into the following prompts.
    fn deep_reflection(&mut self, r: usize) -> Option<Guidance> {
        let p = &self.m.params;
        if self.m.variant != Variant::Colmin || r < p.deep_after || self.history.is_empty() {
            return None;
        }
        let ctx = RoleContext::DeepReflection {
            members: self.selves.clone(),
            conflicts: self.conflicts.clone(),
            history: self.history.clone(),
            max_chars: p.rule_max_chars,
            pair_threshold: p.esrm_pair_threshold,
        };
        let text = self.calls.call(Role::DeepReflection, ctx, &self.ids, None)?;
        match parse::guidance(&text, p.rule_max_chars) {
            Ok(g) => {
                self.calls.repaired(Role::DeepReflection, None, g.repairs);
                self.rule = Some(g.value.new_rule.clone());
                Some(g.value)
            }
            Err(e) => {
                self.calls.fallback(Role::DeepReflection, None, format!("unusable answer ({e}): no new rule"));
                None
            }
        }
    }

    /// The negotiators: the members speak in order, each hearing the round's earlier messages;
    /// one that cannot be understood keeps its own intent.
    fn speak(&mut self, r: usize) -> Vec<Proposal> {
        let mut proposals: Vec<Proposal> = Vec::new();
        for &i in &self.order {
            let me = &self.selves[i];
            let ctx = RoleContext::Negotiator {
                me: me.clone(),
                others: self.others[i].clone(),
                conflicts: self.conflicts.clone(),
                round: r,
                round_messages: proposals.clone(),
                history: self.history.clone(),
                feedback: self.feedback.clone(),
                rule: self.rule.clone(),
                k: self.k,
            };
            let parsed = self
                .calls
                .call(Role::Negotiator, ctx, &self.ids, Some(&me.id))
                .map(|t| parse::proposals(&t, &me.id, &self.ids, self.k));
            match parsed {
                Some(Ok(ps)) => {
                    self.calls.repaired(Role::Negotiator, Some(&me.id), ps.repairs);
                    proposals.extend(ps.value);
                }
                Some(Err(e)) => {
                    let reason = format!("unusable answer ({e}): keeps its own intent");
                    self.calls.fallback(Role::Negotiator, Some(&me.id), reason);
                    proposals.push(keep_own(me));
                }
                None => proposals.push(keep_own(me)),
            }
        }
        proposals
    }

    /// The evaluator's candidate step: K joint plans from the round's messages (all KEEP when
    /// the answer cannot be used).
    fn candidates(&mut self, proposals: &[Proposal]) -> Vec<(NamedPlan, String)> {
        let ctx = RoleContext::Candidates {
            members: self.selves.clone(),
            conflicts: self.conflicts.clone(),
            round_messages: proposals.to_vec(),
            feedback: self.feedback.clone(),
            rule: self.rule.clone(),
            k: self.k,
        };
        let all_keep = |ids: &[String]| {
            vec![(ids.iter().map(|i| (i.clone(), SpeedIntent::Keep)).collect(), "fallback: all KEEP".into())]
        };
        match self.calls.call(Role::Candidates, ctx, &self.ids, None).map(|t| parse::candidates(&t, &self.ids, self.k))
        {
            Some(Ok(c)) => {
                self.calls.repaired(Role::Candidates, None, c.repairs);
                c.value
            }
            Some(Err(e)) => {
                self.calls.fallback(Role::Candidates, None, format!("unusable answer ({e}): all KEEP"));
                all_keep(&self.ids)
            }
            None => all_keep(&self.ids),
        }
    }

    /// Every plan's scores: planned safety and efficiency, then consensus (0 when the answer
    /// cannot be used), and the weighted total.
    fn score(
        &mut self,
        plans: Vec<(NamedPlan, String)>,
        proposals: &[Proposal],
        evaluator: &mut Evaluator,
    ) -> Vec<Candidate> {
        let p = &self.m.params;
        let evals: Vec<Evaluation> = plans.iter().map(|(plan, _)| evaluator.evaluate(plan, p)).collect();
        let requests: Vec<ChatRequest> = plans
            .iter()
            .zip(&evals)
            .map(|((plan, _), ev)| {
                let ctx = RoleContext::Consensus {
                    plan: plan.clone(),
                    round_messages: proposals.to_vec(),
                    safety: ev.safety,
                    efficiency: ev.efficiency,
                };
                self.calls.request(Role::Consensus, ctx, &self.ids)
            })
            .collect();
        let (answers, concurrent) = self.calls.consensus(&requests);
        let mut candidates: Vec<Candidate> = Vec::with_capacity(plans.len());
        for (((plan, reason), ev), answer) in plans.into_iter().zip(evals).zip(answers) {
            let parsed = self.calls.absorb(Role::Consensus, answer, None, !concurrent).map(|t| parse::consensus(&t));
            let (consensus, analysis) = match parsed {
                Some(Ok(c)) => {
                    self.calls.repaired(Role::Consensus, None, c.repairs);
                    c.value
                }
                Some(Err(e)) => {
                    self.calls.fallback(Role::Consensus, None, format!("unusable answer ({e}): consensus 0"));
                    (0.0, String::new())
                }
                None => (0.0, String::new()),
            };
            let total = p.total(ev.safety, ev.efficiency, consensus);
            let scores =
                Scores { safety: ev.safety, efficiency: ev.efficiency, consensus, total, pairwise: ev.pairwise };
            candidates.push(Candidate { plan, reason, scores, analysis });
        }
        candidates
    }

    /// Overconfidence: named in the last feedback, yet the same intent in this round's best plan.
    fn note_overconfidence(&mut self, round_best: &Candidate) {
        let Some(prev) = self.rounds.last() else { return };
        let prev_best = &prev.candidates[prev.best].plan;
        for id in &self.ids {
            if esrm::names(&prev.feedback, id)
                && prev_best.get(id) == round_best.plan.get(id)
                && !self.overconfident.contains(id)
            {
                self.overconfident.push(id.clone());
            }
        }
    }

    /// ESRM: feedback on the round's best plan for the next round, by the rules or by the
    /// shallow-reflection model (the rules when its answer cannot be used).
    fn shallow_reflection(&mut self, best: &Candidate) -> Vec<String> {
        let p = &self.m.params;
        let s = &best.scores;
        if p.feedback == FeedbackMode::Rules {
            return rule_feedback(s, p);
        }
        let ctx = RoleContext::ShallowReflection {
            plan: best.plan.clone(),
            safety: s.safety,
            efficiency: s.efficiency,
            consensus: s.consensus,
            total: s.total,
            tau: p.tau,
            pairwise: s.pairwise.clone(),
            pair_threshold: p.esrm_pair_threshold,
            efficiency_threshold: p.esrm_efficiency_threshold,
        };
        match self.calls.call(Role::ShallowReflection, ctx, &self.ids, None).map(|t| parse::feedback(&t)) {
            Some(Ok(f)) => {
                self.calls.repaired(Role::ShallowReflection, None, f.repairs);
                f.value
            }
            Some(Err(e)) => {
                let reason = format!("unusable answer ({e}): rule-based feedback");
                self.calls.fallback(Role::ShallowReflection, None, reason);
                rule_feedback(s, p)
            }
            None => rule_feedback(s, p),
        }
    }

    /// Keeps round `r` in the transcript and in the history the next prompts show.
    fn record(
        &mut self,
        r: usize,
        guidance: Option<Guidance>,
        proposals: Vec<Proposal>,
        candidates: Vec<Candidate>,
        best: usize,
        feedback: &[String],
    ) {
        self.rounds.push(Round {
            index: r,
            order: self.order.iter().map(|&i| self.ids[i].clone()).collect(),
            proposals: proposals.clone(),
            candidates: candidates.clone(),
            best,
            feedback: feedback.to_vec(),
            guidance,
        });
        Arc::make_mut(&mut self.history).push(RoundSummary {
            index: r,
            proposals,
            candidates,
            best,
            feedback: feedback.to_vec(),
        });
    }

    /// The transcript: the best plan so far is executed (every member's own intent when no
    /// round ran).
    fn finish(self) -> Transcript {
        let own: NamedPlan = self.selves.iter().map(|s| (s.id.clone(), s.intent)).collect();
        let chosen = self.best.unwrap_or_else(|| Candidate {
            plan: own,
            reason: "no round ran".into(),
            scores: Scores { safety: 0.0, efficiency: 0.0, consensus: 0.0, total: 0.0, pairwise: Vec::new() },
            analysis: String::new(),
        });
        Transcript {
            method: self.m.variant.name().to_string(),
            members: self.ids,
            converged: chosen.scores.total >= self.m.params.tau,
            chosen: chosen.plan,
            chosen_scores: chosen.scores,
            rounds: self.rounds,
            overconfident: self.overconfident,
            repairs: self.calls.repairs,
            accounting: self.calls.acc,
        }
    }
}

/// The model calls of one negotiation: the requests, and the accounting of their answers,
/// repairs and fallbacks.
struct Calls<'m> {
    m: &'m ModelNegotiation,
    /// The negotiation's seed, sent as every request's sampling seed.
    seed: u64,
    acc: Accounting,
    repairs: Vec<Repair>,
    /// The round the calls are made in.
    round: usize,
    /// When the plan stops being useful: the request's `budget_s` from the negotiation's start
    /// (every request carries it; a server's client waits and retries no longer).
    deadline: Option<std::time::Instant>,
}

/// The negotiation's deadline: `budget_s` from now.
fn deadline(request: &NegotiationRequest) -> Option<std::time::Instant> {
    let budget = request.budget_s.filter(|b| b.is_finite() && *b >= 0.0)?;
    std::time::Duration::try_from_secs_f64(budget).ok().and_then(|b| std::time::Instant::now().checked_add(b))
}

impl Calls<'_> {
    /// The request of `role` with context `ctx` in a group with vehicle ids `ids`: the prompt
    /// built from the context, the negotiation's seed as the sampling seed (what the embedded
    /// model draws from; a server that honours seeds gets it too), the role's schemas, and the
    /// typed context, which no model reads (test instruments label what they record with it).
    fn request(&self, role: Role, ctx: RoleContext, ids: &[String]) -> ChatRequest {
        let constraint_schema =
            if self.m.models.get(role).constrains_output() { Some(crate::schemas::constrained(&ctx)) } else { None };
        let (system, user) = prompts::messages(&prompts::build(&ctx, ids));
        ChatRequest {
            role,
            messages: vec![Message::system(system), Message::user(user)],
            sampling: SamplingParams { seed: Some(self.seed), ..self.m.sampling.clone() },
            context: None,
            typed: Some(TypedContext::new(ctx)),
            response_schema: Some(crate::schemas::schema(role)),
            constraint_schema,
            deadline: self.deadline,
        }
    }

    /// One model call, accounted for; `None` (a recorded fallback) when the model fails.
    fn call(&mut self, role: Role, ctx: RoleContext, ids: &[String], vehicle: Option<&str>) -> Option<String> {
        let req = self.request(role, ctx, ids);
        let answer = self.m.models.get(role).chat(&req);
        self.absorb(role, answer, vehicle, true)
    }

    /// The consensus calls of a round, whose answers are in candidate order. They do not depend
    /// on each other: with a server model (`parallel_consensus`) they go out together, and the
    /// batch is one step of the critical path (true is returned then).
    fn consensus(&mut self, requests: &[ChatRequest]) -> (Vec<Result<ChatResponse, ChatError>>, bool) {
        let model = self.m.models.get(Role::Consensus);
        let concurrent = self.m.parallel_consensus && requests.len() > 1;
        if !concurrent {
            return (requests.iter().map(|r| model.chat(r)).collect(), false);
        }
        let answers: Vec<Result<ChatResponse, ChatError>> = std::thread::scope(|scope| {
            let handles: Vec<_> = requests.iter().map(|r| scope.spawn(move || model.chat(r))).collect();
            handles
                .into_iter()
                .map(|h| h.join().unwrap_or_else(|_| Err(ChatError::BadResponse("the consensus call panicked".into()))))
                .collect()
        });
        // Its longest prompt and its longest answer (a batching server prefills the prompts
        // together and decodes the answers in lockstep), one call.
        let ok = || answers.iter().filter_map(|a| a.as_ref().ok());
        self.acc.critical_calls += 1;
        self.acc.critical_prompt_tokens += ok().map(|r| r.usage.prompt_tokens).max().unwrap_or(0);
        self.acc.critical_completion_tokens += ok().map(|r| r.usage.completion_tokens).max().unwrap_or(0);
        (answers, true)
    }

    /// Accounts for one answer; `None` (recorded) when the model failed. `critical` is false
    /// for a call that ran concurrently with others (its batch's critical path is accounted
    /// apart).
    fn absorb(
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

fn keep_own(me: &SelfView) -> Proposal {
    Proposal {
        vehicle: me.id.clone(),
        strategy: Strategy::Safe,
        my_intent: me.intent,
        others: NamedPlan::new(),
        text: "(fallback: keeps its own intent)".into(),
    }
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
