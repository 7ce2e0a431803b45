//! LMin, ESRM and LDRM: CoLMIN's negotiation, and CoLMDriver's single-intent negotiation as a
//! variant of the same loop.
//!
//! A round: the members speak, each proposing K strategies while seeing the best plan so far
//! with its scores (the history as the negotiators get it), the last feedback and any
//! deep-reflection rule. In turn (`negotiation.speaking = "in_turn"`, the paper's and the
//! default) they speak one after another in ascending sum of distances to the others, each
//! hearing the round's earlier messages; at once (`"at_once"`) their calls run together and
//! none hears this round's messages. The evaluator turns the round into K distinct joint plans
//! (bare plans, no model-written reason); each plan is planned into waypoints for every member
//! and scored for safety and efficiency; one consensus call scores all K plans under a fixed
//! rubric; the total is wS S + wE E + wC C. The best plan so far is kept across rounds; the
//! negotiation stops when it reaches tau or after R_max rounds (with `negotiation.stop =
//! "no_gain"` also after a round whose best plan scores no higher than the earlier rounds'
//! best), and the best plan is executed either way. Without consensus, ESRM turns the scores
//! into feedback for the next round (by rules by default: no call); once the negotiation goes
//! beyond k rounds, LDRM makes one call per round over the history (each round's messages,
//! best plan and feedback) and its rule goes into the following prompts.
//!
//! **The critical path.** The sequential calls of a round are N + 2 in turn (N members), 3 at
//! once, plus LDRM's one. Every call counts in the totals (`calls`, `prompt_tokens`,
//! `completion_tokens`); on the critical path (`critical_*`, what modelled latency charges) a
//! single call and a concurrent batch each count once, the batch as one call of its longest
//! prompt and its longest answer.
//!
//! **Cached prompt prefixes.** Each role's system message is the same bytes in every call of
//! that role (its instructions; everything variable is in the user message), so a server's
//! prefix cache (vLLM's automatic prefix caching, SGLang's radix cache, llama.cpp's slots) or
//! the in-process KV reuse holds it after the first call. The accounting counts a call's system
//! message as cached on every call of its role after the role's first call on this coordinator
//! (one per episode and method: its models serve the episode's negotiations one after another),
//! so the count is deterministic whatever runs beside it; the first call of each role pays the
//! whole prompt.

use crate::aggregate;
use crate::context::{RoleContext, RoundSummary};
use crate::evaluator::{views, Evaluation, Evaluator};
use crate::hash::negotiation_seed;
use crate::params::{CandidatePlans, FeedbackMode, LateRounds, NegotiationParams, Speaking, StopRule};
use crate::parse;
use crate::protocol::{
    Accounting, Candidate, Guidance, JudgedPlan, NamedPlan, Proposal, Repair, Round, Scores, SelfView, Strategy,
    Transcript, VehicleView,
};
use crate::{esrm, prompts, Coordination, Coordinator, NegotiationRequest, RoundClock, TimeLimit};
use colmin_drive::{JointPlan, SpeedIntent};
use colmin_llm::{ChatError, ChatModel, ChatRequest, ChatResponse, Message, Role, SamplingParams, TypedContext};
use std::sync::{Arc, Mutex};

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
    /// The roles called so far on this coordinator, with their system message's tokens: a
    /// later call of the role finds that prefix cached (see the module docs).
    warm: Mutex<[Option<u64>; 5]>,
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
            warm: Mutex::new([None; 5]),
        }
    }

    /// Runs the negotiation for a group and returns its transcript: rounds until the best plan
    /// so far reaches tau, the single-intent variant has no feedback left, or R_max rounds.
    pub fn negotiate(&self, request: &NegotiationRequest) -> Transcript {
        self.negotiate_by_rounds(request).0
    }

    /// [`negotiate`](Self::negotiate), with the best plan so far and the figures so far at the
    /// end of each round (by vehicle name), for an anytime negotiation.
    pub fn negotiate_by_rounds(&self, request: &NegotiationRequest) -> (Transcript, Vec<RoundSnapshot>) {
        let mut n = Negotiation::start(self, request);
        let mut evaluator = Evaluator::new(request);
        for r in 0..self.params.max_rounds {
            if !n.round(r, &mut evaluator) {
                break;
            }
        }
        let snapshots = std::mem::take(&mut n.snapshots);
        (n.finish(), snapshots)
    }
}

/// The best plan so far when a round ended, and the negotiation's figures up to then.
#[derive(Debug, Clone)]
pub struct RoundSnapshot {
    pub round: usize,
    pub plan: NamedPlan,
    pub stats: crate::NegotiationStats,
    /// Wall seconds since the negotiation started.
    pub wall_s: f64,
}

/// A negotiation's process figures from its accounting and repairs so far.
fn stats_of(
    acc: &Accounting,
    repairs: &[Repair],
    rounds: usize,
    converged: bool,
    overconfident: usize,
) -> crate::NegotiationStats {
    let calls: u64 = acc.calls.values().sum();
    let mut fallback_reasons = std::collections::BTreeMap::new();
    for r in repairs.iter().filter(|r| r.fallback) {
        *fallback_reasons.entry(format!("{}: {}", r.role, crate::reason_class(&r.reason))).or_default() += 1;
    }
    crate::NegotiationStats {
        negotiations: 1,
        rounds: rounds as u64,
        converged: u64::from(converged),
        overconfident: overconfident as u64,
        prompt_tokens: acc.prompt_tokens,
        completion_tokens: acc.completion_tokens,
        calls,
        critical_prompt_tokens: acc.critical_prompt_tokens,
        critical_completion_tokens: acc.critical_completion_tokens,
        critical_calls: acc.critical_calls,
        cached_prompt_tokens: acc.cached_prompt_tokens,
        critical_cached_prompt_tokens: acc.critical_cached_prompt_tokens,
        fallbacks: acc.fallbacks.clone(),
        repairs: repairs.iter().filter(|r| !r.fallback).count() as u64,
        usage_sources: if acc.usage_source.is_empty() {
            Default::default()
        } else {
            [(acc.usage_source.clone(), 1)].into_iter().collect()
        },
        fallback_reasons,
        all_failed: u64::from(calls > 0 && acc.fallbacks.values().sum::<u64>() >= calls),
        out_of_time: 0,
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
    /// The best plan so far at each round's end (for an anytime negotiation).
    snapshots: Vec<RoundSnapshot>,
    started: std::time::Instant,
    /// The highest total any joint plan of the group could score (consensus counted perfect),
    /// once a stopping rule needed it.
    bound: Option<f64>,
    /// The request's time limit: how long the plan stays of use, and by which clock.
    time_limit: Option<TimeLimit>,
    /// Why the negotiation ended before a round whose plan would have come too late.
    out_of_time: Option<String>,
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
            snapshots: Vec::new(),
            started: std::time::Instant::now(),
            bound: None,
            time_limit: request.time_limit.filter(|l| l.useful_s.is_finite() && l.clock.passes_time()),
            out_of_time: None,
        }
    }

    /// Round `r`: deep reflection, the negotiators, the candidates, their scores, the best plan,
    /// shallow reflection. False when the negotiation ends with it.
    fn round(&mut self, r: usize, evaluator: &mut Evaluator) -> bool {
        let m = self.m;
        self.calls.round = r;
        let round_start_s = self.time_limit.map_or(0.0, |l| self.elapsed_s(l.clock, r));
        let guidance = self.deep_reflection(r);
        let proposals = self.speak(r);
        let plans = self.candidates(&proposals);
        let candidates = self.score(plans, &proposals, evaluator);
        let best = (0..candidates.len())
            .max_by(|&a, &b| candidates[a].scores.total.total_cmp(&candidates[b].scores.total).then(b.cmp(&a)))
            .unwrap_or(0);
        let round_best = candidates[best].clone();
        self.note_overconfidence(&round_best);
        let gained = self.best.as_ref().is_none_or(|b| round_best.scores.total > b.scores.total);
        if gained {
            self.best = Some(round_best.clone());
        }
        let reached = self.best.as_ref().is_some_and(|b| b.scores.total >= m.params.tau);
        // Short of tau, the stopping rule may end it (`negotiation.stop`), and so may its time
        // limit (`negotiation.late_rounds`), before any reflection is asked for.
        let mut done = reached || self.hopeless(gained, evaluator);
        // The single-intent variant also ends when ESRM has nothing to say; with feedback by
        // rules (no call) that is known first, and is then why it ends, not its time.
        let by_rules = (!done && m.variant == Variant::Single && m.params.feedback == FeedbackMode::Rules)
            .then(|| rule_feedback(&round_best.scores, &m.params));
        let ends_anyway = by_rules.as_ref().is_some_and(Vec::is_empty);
        if !done && !ends_anyway && r + 1 < m.params.max_rounds {
            self.out_of_time = self.next_round_too_late(round_start_s);
            done = self.out_of_time.is_some();
        }
        let feedback = if done || m.variant == Variant::Lmin {
            Vec::new()
        } else {
            by_rules.unwrap_or_else(|| self.shallow_reflection(&round_best))
        };
        self.record(r, guidance, proposals, candidates, best, &feedback);
        if done || (m.variant == Variant::Single && feedback.is_empty()) {
            return false;
        }
        self.feedback = feedback;
        true
    }

    /// The negotiation's time after `rounds` rounds on `clock`, as its plan's arrival would be
    /// timed now ([`RoundClock::seconds`] of its critical path so far and its wall time); 0
    /// before its first round.
    fn elapsed_s(&self, clock: RoundClock, rounds: usize) -> f64 {
        if rounds == 0 {
            return 0.0;
        }
        let acc = &self.calls.acc;
        let st = crate::NegotiationStats {
            rounds: rounds as u64,
            critical_prompt_tokens: acc.critical_prompt_tokens,
            critical_completion_tokens: acc.critical_completion_tokens,
            critical_calls: acc.critical_calls,
            critical_cached_prompt_tokens: acc.critical_cached_prompt_tokens,
            ..Default::default()
        };
        clock.seconds(Some(&st), self.started.elapsed().as_secs_f64())
    }

    /// Why the next round is not started, when its plan could not arrive while it is still of
    /// use (`negotiation.late_rounds = "skip"` and a time limit): the time so far and the
    /// round just ended (from `round_start_s`), taken again as the estimate of the next
    /// round's (its prompts are longer; its cached prefixes can make it a little shorter),
    /// pass the limit.
    fn next_round_too_late(&self, round_start_s: f64) -> Option<String> {
        let limit = self.time_limit.filter(|_| self.m.params.late_rounds == LateRounds::Skip)?;
        let rounds = self.rounds.len() + 1;
        let now = self.elapsed_s(limit.clock, rounds);
        let round = (now - round_start_s).max(0.0);
        (now + round > limit.useful_s).then(|| {
            format!(
                "out of time: {rounds} round(s) took {now:.2} s, and another would end at about {:.2} s, past the {:.2} s limit",
                now + round,
                limit.useful_s
            )
        })
    }

    /// Whether the stopping rule ends a negotiation that has not reached tau after this round
    /// (`gained`: its best plan beat the earlier rounds'). The evaluator's bound on what any
    /// joint plan could score is computed once, when first needed: under `exhausted` only
    /// once the best plan so far has a perfect consensus, since below that the best plan
    /// itself, with a perfect consensus, would score more.
    fn hopeless(&mut self, gained: bool, evaluator: &mut Evaluator) -> bool {
        let p = &self.m.params;
        match p.stop {
            StopRule::Tau => false,
            StopRule::NoGain => !gained,
            StopRule::Reachable => {
                let settled = self.best.as_ref().is_some_and(|b| b.scores.safety >= p.settled_safety);
                settled && *self.bound.get_or_insert_with(|| evaluator.best_possible(p).total) < p.tau
            }
            StopRule::Exhausted => match &self.best {
                Some(best) if best.scores.consensus >= 1.0 => {
                    best.scores.total >= *self.bound.get_or_insert_with(|| evaluator.best_possible(p).total)
                }
                _ => false,
            },
        }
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

    /// The negotiators: in turn, the members speak in order, each hearing the round's earlier
    /// messages; at once, their calls run together and none hears this round's messages. One
    /// that cannot be understood keeps its own intent.
    fn speak(&mut self, r: usize) -> Vec<Proposal> {
        let mut proposals: Vec<Proposal> = Vec::new();
        match self.m.params.speaking {
            Speaking::InTurn => {
                for i in self.order.clone() {
                    let ctx = self.negotiator_context(i, r, &proposals);
                    let vehicle = self.selves[i].id.clone();
                    let answer = self.calls.call(Role::Negotiator, ctx, &self.ids, Some(&vehicle));
                    proposals.extend(self.read_proposals(i, answer));
                }
            }
            Speaking::AtOnce => {
                let asks: Vec<(RoleContext, Option<String>)> = self
                    .order
                    .iter()
                    .map(|&i| (self.negotiator_context(i, r, &[]), Some(self.selves[i].id.clone())))
                    .collect();
                let answers = self.calls.batch(Role::Negotiator, asks, &self.ids);
                for (k, answer) in answers.into_iter().enumerate() {
                    proposals.extend(self.read_proposals(self.order[k], answer));
                }
            }
        }
        proposals
    }

    /// What member `i` is told in round `r`, with `heard` the round's messages it hears.
    fn negotiator_context(&self, i: usize, r: usize, heard: &[Proposal]) -> RoleContext {
        RoleContext::Negotiator {
            me: self.selves[i].clone(),
            others: self.others[i].clone(),
            conflicts: self.conflicts.clone(),
            round: r,
            round_messages: heard.to_vec(),
            best_so_far: self.best.clone(),
            feedback: self.feedback.clone(),
            rule: self.rule.clone(),
            k: self.k,
        }
    }

    /// Member `i`'s messages from its answer (`None`: the call failed, recorded), or its own
    /// intent kept when the answer cannot be used (recorded).
    fn read_proposals(&mut self, i: usize, answer: Option<String>) -> Vec<Proposal> {
        let me = &self.selves[i];
        match answer.map(|t| parse::proposals(&t, &me.id, &self.ids, self.k)) {
            Some(Ok(ps)) => {
                self.calls.repaired(Role::Negotiator, Some(&me.id), ps.repairs);
                ps.value
            }
            Some(Err(e)) => {
                let reason = format!("unusable answer ({e}): keeps its own intent");
                self.calls.fallback(Role::Negotiator, Some(&me.id), reason);
                vec![keep_own(me)]
            }
            None => vec![keep_own(me)],
        }
    }

    /// The evaluator's candidate step: K joint plans from the round's messages, by the
    /// candidates model (all KEEP when the answer cannot be used) or, under
    /// `candidate_plans = "rules"`, by [`aggregate::candidate_plans`] without a call.
    fn candidates(&mut self, proposals: &[Proposal]) -> Vec<NamedPlan> {
        if self.m.params.candidate_plans == CandidatePlans::Rules {
            return aggregate::candidate_plans(self.ids.iter().map(String::as_str), proposals, self.k);
        }
        let ctx = RoleContext::Candidates {
            members: self.selves.clone(),
            conflicts: self.conflicts.clone(),
            round_messages: proposals.to_vec(),
            feedback: self.feedback.clone(),
            rule: self.rule.clone(),
            k: self.k,
        };
        let all_keep = |ids: &[String]| vec![ids.iter().map(|i| (i.clone(), SpeedIntent::Keep)).collect()];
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

    /// Every plan's scores: planned safety and efficiency, then consensus from one call for all
    /// the plans (0 for a plan the answer gives no usable score, recorded), and the weighted
    /// total.
    fn score(&mut self, plans: Vec<NamedPlan>, proposals: &[Proposal], evaluator: &mut Evaluator) -> Vec<Candidate> {
        let p = &self.m.params;
        let evals: Vec<Evaluation> = plans.iter().map(|plan| evaluator.evaluate(plan, p)).collect();
        let ctx = RoleContext::Consensus {
            plans: plans
                .iter()
                .zip(&evals)
                .map(|(plan, ev)| JudgedPlan { plan: plan.clone(), safety: ev.safety, efficiency: ev.efficiency })
                .collect(),
            round_messages: proposals.iter().map(|p| Proposal { text: String::new(), ..p.clone() }).collect(),
        };
        let n = plans.len();
        let parsed = self.calls.call(Role::Consensus, ctx, &self.ids, None).map(|t| parse::consensus_scores(&t, n));
        let scores: Vec<Option<(f64, String)>> = match parsed {
            Some(Ok(c)) => {
                self.calls.repaired(Role::Consensus, None, c.repairs);
                c.value
            }
            Some(Err(e)) => {
                self.calls.fallback(Role::Consensus, None, format!("unusable answer ({e}): consensus 0"));
                vec![Some((0.0, String::new())); n]
            }
            None => vec![Some((0.0, String::new())); n],
        };
        let mut candidates: Vec<Candidate> = Vec::with_capacity(n);
        for (i, ((plan, ev), score)) in plans.into_iter().zip(evals).zip(scores).enumerate() {
            let (consensus, analysis) = score.unwrap_or_else(|| {
                self.calls.fallback(Role::Consensus, None, format!("no usable score for plan {}: consensus 0", i + 1));
                (0.0, String::new())
            });
            let total = p.total(ev.safety, ev.efficiency, consensus);
            let scores =
                Scores { safety: ev.safety, efficiency: ev.efficiency, consensus, total, pairwise: ev.pairwise };
            candidates.push(Candidate { plan, scores, analysis });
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
            at_once: self.m.params.speaking == Speaking::AtOnce,
            proposals: proposals.clone(),
            candidates: candidates.clone(),
            best,
            feedback: feedback.to_vec(),
            guidance,
        });
        Arc::make_mut(&mut self.history).push(RoundSummary {
            index: r,
            proposals,
            candidates: candidates.get(best).cloned().into_iter().collect(),
            best: 0,
            feedback: feedback.to_vec(),
        });
        if let Some(b) = &self.best {
            let converged = b.scores.total >= self.m.params.tau;
            let stats =
                stats_of(&self.calls.acc, &self.calls.repairs, self.rounds.len(), converged, self.overconfident.len());
            let wall_s = self.started.elapsed().as_secs_f64();
            self.snapshots.push(RoundSnapshot { round: r, plan: b.plan.clone(), stats, wall_s });
        }
    }

    /// The transcript: the best plan so far is executed (every member's own intent when no
    /// round ran).
    fn finish(self) -> Transcript {
        let own: NamedPlan = self.selves.iter().map(|s| (s.id.clone(), s.intent)).collect();
        let chosen = self.best.unwrap_or_else(|| Candidate {
            plan: own,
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
            out_of_time: self.out_of_time,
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
            response_schema: Some(crate::schemas::shared(role)),
            constraint_schema,
            deadline: self.deadline,
        }
    }

    /// One model call, accounted for; `None` (a recorded fallback) when the model fails.
    fn call(&mut self, role: Role, ctx: RoleContext, ids: &[String], vehicle: Option<&str>) -> Option<String> {
        self.batch(role, vec![(ctx, vehicle.map(String::from))], ids).pop().flatten()
    }

    /// Calls of `role` made together, one per context (with the vehicle each speaks for), on
    /// scoped threads when there are several; their answers in the contexts' order, `None`
    /// (a recorded fallback) where the model failed. Every call counts in the totals; the
    /// batch counts once on the critical path, as one call of its longest prompt and its
    /// longest answer (a single call is a batch of one). The calls of a batch are sent
    /// together, so a prefix cache holds the role's system message for all of them or for
    /// none: as it was before the batch.
    fn batch(&mut self, role: Role, asks: Vec<(RoleContext, Option<String>)>, ids: &[String]) -> Vec<Option<String>> {
        if asks.is_empty() {
            return Vec::new();
        }
        let (contexts, vehicles): (Vec<RoleContext>, Vec<Option<String>>) = asks.into_iter().unzip();
        let requests: Vec<ChatRequest> = contexts.into_iter().map(|ctx| self.request(role, ctx, ids)).collect();
        let cached = self.cached_prefix(role, &requests[0]);
        let model = self.m.models.get(role);
        // Together on threads of their own, unless the model answers on the calling thread in
        // microseconds (the same answers either way: each call depends only on its request).
        let answers: Vec<Result<ChatResponse, ChatError>> = if requests.len() == 1 || !model.concurrent() {
            requests.iter().map(|r| model.chat(r)).collect()
        } else {
            std::thread::scope(|scope| {
                let calls: Vec<_> = requests.iter().map(|r| scope.spawn(move || model.chat(r))).collect();
                calls
                    .into_iter()
                    .map(|c| c.join().unwrap_or_else(|_| Err(ChatError::BadResponse("the model call panicked".into()))))
                    .collect()
            })
        };
        let mut critical = (0u64, 0u64, 0u64);
        let mut texts = Vec::with_capacity(answers.len());
        for (answer, vehicle) in answers.into_iter().zip(&vehicles) {
            let (text, usage) = self.absorb(role, answer, vehicle.as_deref(), cached);
            if let Some((prompt, completion, cached)) = usage {
                if prompt > critical.0 {
                    (critical.0, critical.2) = (prompt, cached);
                }
                critical.1 = critical.1.max(completion);
            }
            texts.push(text);
        }
        self.acc.critical_calls += 1;
        self.acc.critical_prompt_tokens += critical.0;
        self.acc.critical_completion_tokens += critical.1;
        self.acc.critical_cached_prompt_tokens += critical.2;
        texts
    }

    /// The prompt tokens of `req` a prefix cache holds: its system message, once an earlier
    /// call of `role` on this coordinator has sent it (0 on the role's first call).
    fn cached_prefix(&self, role: Role, req: &ChatRequest) -> u64 {
        let i = Role::ALL.iter().position(|r| *r == role).unwrap_or(0);
        let mut warm = self.m.warm.lock().unwrap_or_else(|p| p.into_inner());
        match warm[i] {
            Some(tokens) => tokens,
            None => {
                let system = req.messages.first().map_or("", |m| m.content.as_str());
                warm[i] = Some(colmin_llm::estimate_tokens(system));
                0
            }
        }
    }

    /// Accounts for one answer in the totals, `cached` of its prompt tokens held by a prefix
    /// cache; its text and its (prompt, completion, cached) tokens for the critical path, or
    /// `None` (recorded) when the model failed.
    fn absorb(
        &mut self,
        role: Role,
        answer: Result<ChatResponse, ChatError>,
        vehicle: Option<&str>,
        cached: u64,
    ) -> (Option<String>, Option<(u64, u64, u64)>) {
        *self.acc.calls.entry(role.as_str().to_string()).or_default() += 1;
        match answer {
            Ok(r) => {
                let cached = cached.min(r.usage.prompt_tokens);
                self.acc.prompt_tokens += r.usage.prompt_tokens;
                self.acc.completion_tokens += r.usage.completion_tokens;
                self.acc.cached_prompt_tokens += cached;
                let by_role = self.acc.role_tokens.entry(role.as_str().to_string()).or_default();
                by_role[0] += r.usage.prompt_tokens;
                by_role[1] += r.usage.completion_tokens;
                let src = r.usage_source.as_str();
                if self.acc.usage_source.is_empty() {
                    self.acc.usage_source = src.to_string();
                } else if self.acc.usage_source != src {
                    self.acc.usage_source = "mixed".to_string();
                }
                (Some(r.text), Some((r.usage.prompt_tokens, r.usage.completion_tokens, cached)))
            }
            Err(e) => {
                self.fallback(role, vehicle, format!("model error: {e}"));
                (None, None)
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
        let (t, snapshots) = self.negotiate_by_rounds(request);
        let joint = |named: &NamedPlan| {
            let mut plan = JointPlan::default();
            for m in &request.members {
                if let Some(i) = named.get(m.name) {
                    plan.0.insert(m.vehicle, *i);
                }
            }
            plan
        };
        let plan = joint(&t.chosen);
        let mut stats = stats_of(&t.accounting, &t.repairs, t.rounds.len(), t.converged, t.overconfident.len());
        stats.out_of_time = u64::from(t.out_of_time.is_some());
        let rounds = snapshots
            .into_iter()
            .map(|s| crate::RoundPlan { round: s.round, plan: joint(&s.plan), stats: s.stats, wall_s: s.wall_s })
            .collect();
        let transcript = serde_json::to_value(&t).unwrap_or(serde_json::Value::Null);
        Some(Coordination { plan, transcript, stats: Some(stats), rounds })
    }
}
