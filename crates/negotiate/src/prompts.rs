//! The prompts, both ways: [`build`] writes a request's prompt from its role's context, and
//! [`decode`] reads a prompt back into that context ([`PromptView`]). The built-in models (the
//! embedded rule-based model, the fault-injecting fake server) answer from the decoded prompt,
//! so whatever they use is in the text a language model gets.
//!
//! The templates, one per role, are text files in `prompts/` at the repository root, embedded
//! into the binary. `{{name}}` placeholders are filled from the round's data ([`render`]); the
//! lines inside a placeholder's value (a vehicle, a message, a pair, a plan of the history)
//! have templates of their own here. [`unrender`] inverts [`render`] on a template, so the
//! decoder follows the templates and cannot drift from them. Every template asks for a fixed
//! JSON format, which [`crate::parse`] reads.

use crate::context::{RoleContext, RoundSummary};
use crate::protocol::{
    Candidate, JudgedPlan, NamedPlan, PairSafety, Proposal, RelHeading, Scores, SelfView, Strategy, VehicleView,
};
use colmin_drive::{Direction, SpeedIntent};
use colmin_llm::Role;
use std::sync::Arc;

/// The template of a role.
pub fn template(role: Role) -> &'static str {
    match role {
        Role::Negotiator => include_str!("../../../prompts/negotiator.txt"),
        Role::Candidates => include_str!("../../../prompts/candidates.txt"),
        Role::Consensus => include_str!("../../../prompts/consensus.txt"),
        Role::ShallowReflection => include_str!("../../../prompts/shallow_reflection.txt"),
        Role::DeepReflection => include_str!("../../../prompts/deep_reflection.txt"),
    }
}

/// The line of a template between the role's instructions (the system message: the same in
/// every request of the role, so that a model server's or the GGUF backend's prefix cache
/// reads them once) and the state of the negotiation (the user message).
pub const STATE_MARKER: &str = "\n[state]\n";

/// A rendered prompt's instructions and state (all state when it has no marker).
pub fn split(prompt: &str) -> (&str, &str) {
    prompt.split_once(STATE_MARKER).unwrap_or(("", prompt))
}

/// The system message (the role's instructions) and the user message (the state) of a
/// rendered prompt.
pub fn messages(prompt: &str) -> (String, String) {
    let (instructions, state) = split(prompt);
    (instructions.to_string(), state.to_string())
}

/// The byte offset of the first occurrence of `needle` in `haystack`, as `str::find` gives it:
/// a scan for the needle's first byte and a comparison there. The needles here are a few bytes
/// long (`{{`, `}}`, a template's literals), for which `str::find`'s two-way searcher costs more
/// to build than the search (it was a sixth of a negotiation round's instructions). A match
/// starts at the needle's first byte, never a UTF-8 continuation byte, so at a char boundary.
pub(crate) fn find_str(haystack: &str, needle: &str) -> Option<usize> {
    let (h, n) = (haystack.as_bytes(), needle.as_bytes());
    let Some(&first) = n.first() else { return Some(0) };
    let last_start = h.len().checked_sub(n.len())?;
    let mut at = 0;
    while at <= last_start {
        at += h[at..=last_start].iter().position(|&b| b == first)?;
        if &h[at..at + n.len()] == n {
            return Some(at);
        }
        at += 1;
    }
    None
}

/// Fills `{{key}}` placeholders; a placeholder without a value is left visible (a template bug
/// shows in the prompt rather than silently disappearing).
pub fn render(template: &str, vars: &[(&str, String)]) -> String {
    let mut out = String::with_capacity(template.len() + 256);
    let vars: Vec<(&str, V)> = vars.iter().map(|(k, v)| (*k, V::S(v))).collect();
    render_into(&mut out, template, &vars);
    out
}

/// The values of `template`'s placeholders in `text`, which [`render`] made from it: the
/// inverse of [`render`]. Each value runs to the first occurrence of the text that follows its
/// placeholder in the template (to the end of `text` for the last one, which must end as the
/// template does), so a value that contains that text is cut there. `None` when `text` does not
/// follow the template; two placeholders with nothing between them are not told apart (`None`).
pub fn unrender<'a>(template: &'a str, text: &'a str) -> Option<Vec<(&'a str, &'a str)>> {
    let (first, mut rest) = match find_str(template, "{{") {
        Some(i) => (&template[..i], &template[i..]),
        None => return (template == text).then(Vec::new),
    };
    let mut text = text.strip_prefix(first)?;
    let mut out = Vec::new();
    while let Some(after) = rest.strip_prefix("{{") {
        let end = find_str(after, "}}")?;
        let key = &after[..end];
        let tail = &after[end + 2..];
        let (literal, next) = match find_str(tail, "{{") {
            Some(i) => (&tail[..i], &tail[i..]),
            None => (tail, ""),
        };
        if next.is_empty() {
            out.push((key, text.strip_suffix(literal)?));
            return Some(out);
        }
        if literal.is_empty() {
            return None;
        }
        let at = find_str(text, literal)?;
        out.push((key, &text[..at]));
        text = &text[at + literal.len()..];
        rest = next;
    }
    (text.is_empty()).then_some(out)
}

// ---------------------------------------------------------------------------------------------
// The lines inside the placeholders' values.

/// Another member, in the negotiator's prompt.
const OTHER_LINE: &str = "- {{id}}: {{sector}} {{distance}} m, {{heading}}, {{speed}} m/s, intent {{intent}}, {{direction}}, conflict point in {{to_conflict}} m ({{eta}} s)";
/// The asking vehicle's direction, in the negotiator's prompt.
const MY_DIRECTION: &str = "{{direction}}, conflict point in {{to_conflict}} m ({{eta}} s)";
/// A member, in the evaluator's and the deep reflection's situation.
const SITUATION_LINE: &str =
    "- {{id}}: {{speed}} m/s, {{intent}}, {{direction}}, conflict point in {{to_conflict}} m ({{eta}} s)";
/// A pair of members whose paths conflict.
const CONFLICT_LINE: &str = "- {{a}} and {{b}}";
/// A message of a round (`intents`: its own intent, then `, asks PLAN` when it asks anything).
const PROPOSAL_LINE: &str = "- {{vehicle}} [{{strategy}}]: {{intents}}: \"{{text}}\"";
/// A message of a round as the consensus call reads it: the intents, not the text.
const INTENTS_LINE: &str = "- {{vehicle}} [{{strategy}}]: {{intents}}";
/// A plan for the consensus call to score, with its planned scores.
const JUDGED_LINE: &str = "- plan {{n}}: {{plan}} (safety {{safety}}, efficiency {{efficiency}})";
/// The best plan so far, in the negotiator's prompt.
const BEST_SO_FAR_LINE: &str =
    "{{plan}}: safety {{safety}}, efficiency {{efficiency}}, consensus {{consensus}}, total {{total}}";
/// Its pairwise safety (the pairs joined by `, `), on the next line when it has any.
const BEST_SO_FAR_PAIRS: &str = "pair safety: {{pairs}}";
/// What a message asks of the others, after its own intent.
const ASKS: &str = ", asks ";
/// A pair's safety, in the shallow reflection's prompt.
const PAIR_LINE: &str = "- {{a}} and {{b}}: {{safety}}";
/// A round's header in the history.
const ROUND_LINE: &str = "Round {{n}}:";
/// A candidate of a round in the history (` (best)` follows the best one's).
const PLAN_LINE: &str = "  plan {{n}}: {{plan}} -> S {{safety}} E {{efficiency}} C {{consensus}} total {{total}}";
/// A round's messages in the history when they are the earlier round `n`'s, every one.
const SAME_MESSAGES: &str = "- the same messages as in round {{n}}";
/// The mark of a round's best candidate.
const BEST: &str = " (best)";
/// The pairwise safety of a round's best candidate in the history (the pairs joined by `, `).
const BEST_PAIRS_LINE: &str = "  pair safety of plan {{n}}: {{pairs}}";
/// A pair's safety in [`BEST_PAIRS_LINE`].
const PAIR_ENTRY: &str = "{{a}} and {{b}} {{safety}}";
/// A round's feedback in the history (the lines joined by `; `).
const FEEDBACK_LINE: &str = "  feedback: {{feedback}}";

/// What an empty list, or no rule, is written as.
const NONE: &str = "(none)";
/// No message yet this round.
const NO_MESSAGE: &str = "(none yet)";
/// No round yet.
const FIRST_ROUND: &str = "(first round)";

/// A placeholder's value as [`render_into`] writes it straight into the prompt: text, a number
/// with one or two decimals, an integer, a number as `Display` writes it, or a part of the
/// negotiation's state in its prompt form (a plan, a list of lines).
pub(crate) enum V<'a> {
    S(&'a str),
    F1(f64),
    F2(f64),
    N(usize),
    D(f64),
    /// `cav1 FASTER, cav2 STOP`.
    Plan(&'a NamedPlan),
    /// A message's own intent, then `, asks PLAN` when it asks anything.
    Intents(&'a Proposal),
    /// Items joined by a separator.
    Joined(&'a [String], &'a str),
    /// Pairwise safety entries joined by `, `.
    PairEntries(&'a [PairSafety]),
    /// `- line` for each, or `(none)`.
    Lines(&'a [String]),
    /// One line a pair's safety.
    PairLines(&'a [PairSafety]),
    /// The asking vehicle's direction and conflict point.
    MyDirection(&'a SelfView),
    Others(&'a [VehicleView]),
    Situation(&'a [SelfView]),
    Conflicts(&'a [(String, String)]),
    /// A round's messages with their text.
    Proposals(&'a [Proposal]),
    /// A round's messages without their text.
    ProposalIntents(&'a [Proposal]),
    Judged(&'a [JudgedPlan]),
    BestSoFar(&'a Option<Candidate>),
    History(&'a [RoundSummary]),
}

impl V<'_> {
    fn write(&self, out: &mut String) {
        use std::fmt::Write;
        // Writing to a String cannot fail: the `fmt::Result`s are `Ok`.
        match *self {
            V::F1(x) => {
                let _ = write!(out, "{x:.1}");
            }
            V::F2(x) => {
                let _ = write!(out, "{x:.2}");
            }
            V::N(n) => {
                let _ = write!(out, "{n}");
            }
            V::D(x) => {
                let _ = write!(out, "{x}");
            }
            V::S(s) => out.push_str(s),
            V::Plan(p) => plan_into(out, p),
            V::Intents(p) => intents_into(out, p),
            V::Joined(items, sep) => joined_into(out, items, sep),
            V::PairEntries(pairs) => pair_entries_into(out, pairs),
            V::Lines(lines) => lines_or_into(out, lines, NONE),
            V::PairLines(pairs) => lines_into(out, pairs, pair_line_into),
            V::MyDirection(me) => render_into(
                out,
                MY_DIRECTION,
                &[
                    ("direction", V::S(me.direction.as_str())),
                    ("to_conflict", V::F1(me.distance_to_conflict)),
                    ("eta", V::F2(me.eta_s)),
                ],
            ),
            V::Others(others) => lines_into(out, others, other_into),
            V::Situation(members) => lines_into(out, members, situation_into),
            V::Conflicts(conflicts) => conflicts_into(out, conflicts),
            V::Proposals(ps) => proposals_into(out, ps),
            V::ProposalIntents(ps) => intents_text_into(out, ps),
            V::Judged(plans) => judged_into(out, plans),
            V::BestSoFar(best) => best_so_far_into(out, best),
            V::History(h) => history_into(out, h),
        }
    }
}

/// [`render`] into `out`, each value written where its placeholder stands: no string is made
/// for a value (the prompts are built at every call of a negotiation).
pub(crate) fn render_into(out: &mut String, template: &str, vars: &[(&str, V)]) {
    let mut rest = template;
    while let Some(start) = find_str(rest, "{{") {
        out.push_str(&rest[..start]);
        let after = &rest[start + 2..];
        match find_str(after, "}}") {
            Some(end) => {
                let key = &after[..end];
                match vars.iter().find(|(k, _)| *k == key) {
                    Some((_, v)) => v.write(out),
                    None => {
                        out.push_str("{{");
                        out.push_str(key);
                        out.push_str("}}");
                    }
                }
                rest = &after[end + 2..];
            }
            None => {
                out.push_str(&rest[start..]);
                rest = "";
            }
        }
    }
    out.push_str(rest);
}

/// `items`, each written by `line`, one a line.
fn lines_into<T>(out: &mut String, items: &[T], line: impl Fn(&mut String, &T)) {
    for (i, x) in items.iter().enumerate() {
        if i > 0 {
            out.push('\n');
        }
        line(out, x);
    }
}

/// A joint plan as the prompts write it: `cav1 FASTER, cav2 STOP`, by vehicle id.
pub fn plan_text(p: &NamedPlan) -> String {
    let mut s = String::new();
    plan_into(&mut s, p);
    s
}

fn plan_into(out: &mut String, p: &NamedPlan) {
    for (i, (k, v)) in p.iter().enumerate() {
        if i > 0 {
            out.push_str(", ");
        }
        out.push_str(k);
        out.push(' ');
        out.push_str(v.as_str());
    }
}

/// A round's messages, one line each (`(none yet)` when there are none).
pub fn proposals_text(ps: &[Proposal]) -> String {
    let mut s = String::new();
    proposals_into(&mut s, ps);
    s
}

fn proposals_into(out: &mut String, ps: &[Proposal]) {
    if ps.is_empty() {
        out.push_str(NO_MESSAGE);
    } else {
        lines_into(out, ps, proposal_into);
    }
}

/// Its own intent, then `, asks PLAN` when it asks anything.
fn intents_into(out: &mut String, p: &Proposal) {
    out.push_str(p.my_intent.as_str());
    if !p.others.is_empty() {
        out.push_str(ASKS);
        plan_into(out, &p.others);
    }
}

fn proposal_into(out: &mut String, p: &Proposal) {
    render_into(
        out,
        PROPOSAL_LINE,
        &[
            ("vehicle", V::S(&p.vehicle)),
            ("strategy", V::S(p.strategy.as_str())),
            ("intents", V::Intents(p)),
            ("text", V::S(&p.text)),
        ],
    );
}

/// A round's messages without their text, as the consensus call reads them.
fn intents_text_into(out: &mut String, ps: &[Proposal]) {
    if ps.is_empty() {
        out.push_str(NO_MESSAGE);
        return;
    }
    lines_into(out, ps, |o, p| {
        render_into(
            o,
            INTENTS_LINE,
            &[("vehicle", V::S(&p.vehicle)), ("strategy", V::S(p.strategy.as_str())), ("intents", V::Intents(p))],
        )
    });
}

/// The plans the consensus call scores, one line each, numbered from 1.
fn judged_into(out: &mut String, plans: &[JudgedPlan]) {
    if plans.is_empty() {
        out.push_str(NONE);
        return;
    }
    for (i, p) in plans.iter().enumerate() {
        if i > 0 {
            out.push('\n');
        }
        render_into(
            out,
            JUDGED_LINE,
            &[
                ("n", V::N(i + 1)),
                ("plan", V::Plan(&p.plan)),
                ("safety", V::F2(p.safety)),
                ("efficiency", V::F2(p.efficiency)),
            ],
        );
    }
}

/// Pairwise safety entries joined by `, `.
fn pair_entries_into(out: &mut String, pairs: &[PairSafety]) {
    for (i, p) in pairs.iter().enumerate() {
        if i > 0 {
            out.push_str(", ");
        }
        render_into(out, PAIR_ENTRY, &[("a", V::S(&p.a)), ("b", V::S(&p.b)), ("safety", V::F2(p.safety))]);
    }
}

/// The best plan so far with its scores and pairwise safety (`(first round)` before any).
fn best_so_far_into(out: &mut String, best: &Option<Candidate>) {
    let Some(c) = best else {
        out.push_str(FIRST_ROUND);
        return;
    };
    let sc = &c.scores;
    render_into(
        out,
        BEST_SO_FAR_LINE,
        &[
            ("plan", V::Plan(&c.plan)),
            ("safety", V::F2(sc.safety)),
            ("efficiency", V::F2(sc.efficiency)),
            ("consensus", V::F2(sc.consensus)),
            ("total", V::F2(sc.total)),
        ],
    );
    if !sc.pairwise.is_empty() {
        out.push('\n');
        render_into(out, BEST_SO_FAR_PAIRS, &[("pairs", V::PairEntries(&sc.pairwise))]);
    }
}

/// The rounds so far: each round's messages (one line when they are the round before's, every
/// one), its candidate plans with their scores, its feedback (`(first round)` before the first).
pub fn history_text(h: &[RoundSummary]) -> String {
    let mut s = String::new();
    history_into(&mut s, h);
    s
}

fn history_into(s: &mut String, h: &[RoundSummary]) {
    if h.is_empty() {
        s.push_str(FIRST_ROUND);
        return;
    }
    for (i, r) in h.iter().enumerate() {
        render_into(s, ROUND_LINE, &[("n", V::N(r.index + 1))]);
        s.push('\n');
        match i.checked_sub(1).map(|j| &h[j]).filter(|p| !r.proposals.is_empty() && p.proposals == r.proposals) {
            Some(earlier) => render_into(s, SAME_MESSAGES, &[("n", V::N(earlier.index + 1))]),
            None => proposals_into(s, &r.proposals),
        }
        s.push('\n');
        for (i, c) in r.candidates.iter().enumerate() {
            let sc = &c.scores;
            render_into(
                s,
                PLAN_LINE,
                &[
                    ("n", V::N(i + 1)),
                    ("plan", V::Plan(&c.plan)),
                    ("safety", V::F2(sc.safety)),
                    ("efficiency", V::F2(sc.efficiency)),
                    ("consensus", V::F2(sc.consensus)),
                    ("total", V::F2(sc.total)),
                ],
            );
            if i == r.best {
                s.push_str(BEST);
            }
            s.push('\n');
        }
        if let Some(c) = r.candidates.get(r.best).filter(|c| !c.scores.pairwise.is_empty()) {
            render_into(s, BEST_PAIRS_LINE, &[("n", V::N(r.best + 1)), ("pairs", V::PairEntries(&c.scores.pairwise))]);
            s.push('\n');
        }
        if !r.feedback.is_empty() {
            render_into(s, FEEDBACK_LINE, &[("feedback", V::Joined(&r.feedback, "; "))]);
            s.push('\n');
        }
    }
}

fn joined_into(out: &mut String, items: &[String], sep: &str) {
    for (i, x) in items.iter().enumerate() {
        if i > 0 {
            out.push_str(sep);
        }
        out.push_str(x);
    }
}

/// `- line` for each of `v`, one a line, or `none` when there are none.
fn lines_or_into(out: &mut String, v: &[String], none: &str) {
    if v.is_empty() {
        out.push_str(none);
    } else {
        lines_into(out, v, |o, l| {
            o.push_str("- ");
            o.push_str(l);
        });
    }
}

fn other_into(out: &mut String, o: &VehicleView) {
    render_into(
        out,
        OTHER_LINE,
        &[
            ("id", V::S(&o.id)),
            ("distance", V::F1(o.distance)),
            ("sector", V::S(&o.sector)),
            ("heading", V::S(o.heading.as_str())),
            ("speed", V::F1(o.speed)),
            ("intent", V::S(o.intent.as_str())),
            ("direction", V::S(o.direction.as_str())),
            ("to_conflict", V::F1(o.distance_to_conflict)),
            ("eta", V::F2(o.eta_s)),
        ],
    );
}

fn situation_into(out: &mut String, s: &SelfView) {
    render_into(
        out,
        SITUATION_LINE,
        &[
            ("id", V::S(&s.id)),
            ("speed", V::F1(s.speed)),
            ("intent", V::S(s.intent.as_str())),
            ("direction", V::S(s.direction.as_str())),
            ("to_conflict", V::F1(s.distance_to_conflict)),
            ("eta", V::F2(s.eta_s)),
        ],
    );
}

fn pair_line_into(out: &mut String, p: &PairSafety) {
    render_into(out, PAIR_LINE, &[("a", V::S(&p.a)), ("b", V::S(&p.b)), ("safety", V::F2(p.safety))]);
}

/// The conflicting pairs, one line each (`(none)` when there are none).
fn conflicts_into(out: &mut String, conflicts: &[(String, String)]) {
    if conflicts.is_empty() {
        out.push_str(NONE);
        return;
    }
    lines_into(out, conflicts, |o, (a, b)| render_into(o, CONFLICT_LINE, &[("a", V::S(a)), ("b", V::S(b))]));
}

// ---------------------------------------------------------------------------------------------
// Building.

/// The prompt of a request with context `ctx` in a group with vehicle ids `ids` (in order).
/// Everything the context holds is written, except the consensus analyses of the history's
/// plans (and of the best plan so far) and the pairwise safety of a round's plans other than its
/// best; the consensus prompt writes the round's messages without their text.
pub fn build(ctx: &RoleContext, ids: &[String]) -> String {
    let (role, vars) = values(ctx, ids);
    let mut out = String::with_capacity(4096);
    render_into(&mut out, template(role), &vars);
    out
}

/// The role of a request with context `ctx`, and the values of its template's placeholders.
fn values<'a>(ctx: &'a RoleContext, ids: &'a [String]) -> (Role, Vec<(&'static str, V<'a>)>) {
    let ids = ("ids", V::Joined(ids, ", "));
    let rule = |r: &'a Option<String>| V::S(r.as_deref().unwrap_or(NONE));
    match ctx {
        RoleContext::Negotiator { me, others, conflicts, round, round_messages, best_so_far, feedback, rule: r, k } => {
            (
                Role::Negotiator,
                vec![
                    ("vehicle", V::S(&me.id)),
                    ("round", V::N(round + 1)),
                    ("speed", V::F1(me.speed)),
                    ("intent", V::S(me.intent.as_str())),
                    ("direction", V::MyDirection(me)),
                    ("others", V::Others(others)),
                    ("conflicts", V::Conflicts(conflicts)),
                    ("round_messages", V::Proposals(round_messages)),
                    ("best_so_far", V::BestSoFar(best_so_far)),
                    ("feedback", V::Lines(feedback)),
                    ("rule", rule(r)),
                    ("k", V::N(*k)),
                    ids,
                ],
            )
        }
        RoleContext::Candidates { members, conflicts, round_messages, feedback, rule: r, k } => (
            Role::Candidates,
            vec![
                ids,
                ("situation", V::Situation(members)),
                ("conflicts", V::Conflicts(conflicts)),
                ("round_messages", V::Proposals(round_messages)),
                ("feedback", V::Lines(feedback)),
                ("rule", rule(r)),
                ("k", V::N(*k)),
            ],
        ),
        RoleContext::Consensus { plans, round_messages } => (
            Role::Consensus,
            vec![ids, ("round_messages", V::ProposalIntents(round_messages)), ("plans", V::Judged(plans))],
        ),
        RoleContext::ShallowReflection {
            plan,
            safety,
            efficiency,
            consensus,
            total,
            tau,
            pairwise,
            pair_threshold,
            efficiency_threshold,
        } => (
            Role::ShallowReflection,
            vec![
                ids,
                ("plan", V::Plan(plan)),
                ("safety", V::F2(*safety)),
                ("efficiency", V::F2(*efficiency)),
                ("consensus", V::F2(*consensus)),
                ("total", V::F2(*total)),
                ("tau", V::F2(*tau)),
                ("pairwise", V::PairLines(pairwise)),
                ("pair_threshold", V::D(*pair_threshold)),
                ("efficiency_threshold", V::D(*efficiency_threshold)),
            ],
        ),
        RoleContext::DeepReflection { members, conflicts, history, max_chars, pair_threshold } => (
            Role::DeepReflection,
            vec![
                ids,
                ("rounds", V::N(history.len())),
                ("situation", V::Situation(members)),
                ("conflicts", V::Conflicts(conflicts)),
                ("pair_threshold", V::D(*pair_threshold)),
                ("history", V::History(history)),
                ("max_chars", V::N(*max_chars)),
            ],
        ),
    }
}

// ---------------------------------------------------------------------------------------------
// Decoding.

/// A prompt read back: its role's context and the group's ids.
///
/// A prompt says everything its context holds but what no model is asked to read: the
/// consensus analyses of the history's plans (empty when decoded) and the pairwise safety of a round's
/// plans other than its best (none). Numbers have the precision the prompt writes them with
/// (speeds and distances 0.1, times and scores 0.01), and a feedback line of the history that
/// holds `; ` comes back as two.
#[derive(Debug, Clone, PartialEq)]
pub struct PromptView {
    /// The group's vehicle ids, in the order the prompt lists them.
    pub ids: Vec<String>,
    /// The role's context.
    pub context: RoleContext,
}

impl PromptView {
    /// The role the prompt is for.
    pub fn role(&self) -> Role {
        match self.context {
            RoleContext::Negotiator { .. } => Role::Negotiator,
            RoleContext::Candidates { .. } => Role::Candidates,
            RoleContext::Consensus { .. } => Role::Consensus,
            RoleContext::ShallowReflection { .. } => Role::ShallowReflection,
            RoleContext::DeepReflection { .. } => Role::DeepReflection,
        }
    }
}

/// Reads a request's system and user messages back into what [`build`] made them from. The
/// role is the one whose instructions the system message holds; the error says what does not
/// follow the templates. Text a model wrote (messages, feedback, rules) is read back as written
/// unless it contains a line of the prompt's structure.
pub fn decode(instructions: &str, user: &str) -> Result<PromptView, String> {
    for role in Role::ALL {
        let (head, state) = split(template(role));
        let Some(mut vars) = unrender(head, instructions) else { continue };
        let body =
            unrender(state, user).ok_or_else(|| format!("the {role} prompt's state does not follow its template"))?;
        vars.extend(body);
        let v = Vars(vars);
        let ids = read_ids(v.get("ids")?);
        if ids.len() > MAX_DECODED_IDS {
            return Err(format!("{} vehicles: more than a conflict group has", ids.len()));
        }
        let context = match role {
            Role::Negotiator => negotiator(&v)?,
            Role::Candidates => candidates(&v)?,
            Role::Consensus => RoleContext::Consensus {
                plans: read_judged(v.get("plans")?)?,
                round_messages: read_intents(v.get("round_messages")?)?,
            },
            Role::ShallowReflection => shallow_reflection(&v)?,
            Role::DeepReflection => deep_reflection(&v)?,
        };
        return Ok(PromptView { ids, context });
    }
    Err("the instructions are none of the roles'".into())
}

/// The most vehicles a decoded prompt may name (groups are a handful; the decoder reads prompts
/// from anyone who can reach the fake server).
pub const MAX_DECODED_IDS: usize = 64;

/// The placeholders' values of a prompt.
struct Vars<'a>(Vec<(&'a str, &'a str)>);

impl<'a> Vars<'a> {
    fn get(&self, key: &str) -> Result<&'a str, String> {
        self.0.iter().find(|(k, _)| *k == key).map(|(_, v)| *v).ok_or_else(|| format!("no `{key}`"))
    }
    fn number<T: std::str::FromStr>(&self, key: &str) -> Result<T, String> {
        number(self.get(key)?, key)
    }
}

fn number<T: std::str::FromStr>(text: &str, what: &str) -> Result<T, String> {
    text.trim().parse().map_err(|_| format!("{what} `{text}` is not a number"))
}

/// The values of a line template, as [`Vars`].
fn line<'a>(template: &'a str, text: &'a str) -> Result<Vars<'a>, String> {
    unrender(template, text).map(Vars).ok_or_else(|| format!("`{text}` does not follow `{template}`"))
}

/// Every pair of `ids`, in order (`(a, b)` with `a` listed before `b`).
pub fn all_pairs(ids: &[String]) -> Vec<(String, String)> {
    let mut out = Vec::new();
    for (i, a) in ids.iter().enumerate() {
        for b in &ids[i + 1..] {
            out.push((a.clone(), b.clone()));
        }
    }
    out
}

fn read_ids(text: &str) -> Vec<String> {
    text.split(", ").filter(|s| !s.is_empty()).map(str::to_string).collect()
}

fn read_intent(text: &str) -> Result<SpeedIntent, String> {
    SpeedIntent::parse(text).ok_or_else(|| format!("`{text}` is not a speed intent"))
}

fn read_direction(text: &str) -> Result<Direction, String> {
    Direction::ALL.into_iter().find(|d| d.as_str() == text).ok_or_else(|| format!("`{text}` is not a direction"))
}

fn read_heading(text: &str) -> Result<RelHeading, String> {
    RelHeading::ALL
        .into_iter()
        .find(|h| h.as_str() == text)
        .ok_or_else(|| format!("`{text}` is not a relative heading"))
}

fn read_rule(text: &str) -> Option<String> {
    (text != NONE).then(|| text.to_string())
}

/// `- ` lines (`none` for no line); a line without the dash continues the one before.
fn read_lines(text: &str, none: &str) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    if text == none {
        return out;
    }
    for l in text.lines() {
        match (l.strip_prefix("- "), out.last_mut()) {
            (Some(item), _) => out.push(item.to_string()),
            (None, Some(last)) => {
                last.push('\n');
                last.push_str(l);
            }
            (None, None) => out.push(l.to_string()),
        }
    }
    out
}

fn read_plan(text: &str) -> Result<NamedPlan, String> {
    let mut plan = NamedPlan::new();
    for part in text.split(", ").filter(|p| !p.is_empty()) {
        let (id, intent) = part.rsplit_once(' ').ok_or_else(|| format!("`{part}` is not `id INTENT`"))?;
        plan.insert(id.to_string(), read_intent(intent)?);
    }
    Ok(plan)
}

/// Whether a line starts a message of a round (`- id [strategy]: `).
fn starts_message(l: &str) -> bool {
    l.strip_prefix("- ").and_then(|r| r.split_once(" [")).is_some_and(|(_, r)| r.contains("]: "))
}

fn read_proposals(text: &str) -> Result<Vec<Proposal>, String> {
    if text == NO_MESSAGE {
        return Ok(Vec::new());
    }
    // A message's text may run over several lines.
    let mut messages: Vec<String> = Vec::new();
    for l in text.lines() {
        match messages.last_mut() {
            Some(last) if !starts_message(l) => {
                last.push('\n');
                last.push_str(l);
            }
            _ => messages.push(l.to_string()),
        }
    }
    messages.iter().map(|m| read_proposal(m)).collect()
}

fn read_proposal(text: &str) -> Result<Proposal, String> {
    let v = line(PROPOSAL_LINE, text)?;
    let (mine, asks) = split_intents(v.get("intents")?);
    let strategy = v.get("strategy")?;
    Ok(Proposal {
        vehicle: v.get("vehicle")?.to_string(),
        strategy: Strategy::parse(strategy).ok_or_else(|| format!("`{strategy}` is not a strategy"))?,
        my_intent: read_intent(mine)?,
        others: read_plan(asks)?,
        text: v.get("text")?.to_string(),
    })
}

/// The messages of [`intents_text`] (their text is empty).
fn read_intents(text: &str) -> Result<Vec<Proposal>, String> {
    if text == NO_MESSAGE {
        return Ok(Vec::new());
    }
    text.lines()
        .map(|l| {
            let v = line(INTENTS_LINE, l)?;
            let strategy = v.get("strategy")?;
            let (mine, asks) = split_intents(v.get("intents")?);
            Ok(Proposal {
                vehicle: v.get("vehicle")?.to_string(),
                strategy: Strategy::parse(strategy).ok_or_else(|| format!("`{strategy}` is not a strategy"))?,
                my_intent: read_intent(mine)?,
                others: read_plan(asks)?,
                text: String::new(),
            })
        })
        .collect()
}

fn split_intents(intents: &str) -> (&str, &str) {
    intents.split_once(ASKS).unwrap_or((intents, ""))
}

/// The plans of [`judged_text`], numbered from 1 in order.
fn read_judged(text: &str) -> Result<Vec<JudgedPlan>, String> {
    if text == NONE {
        return Ok(Vec::new());
    }
    text.lines()
        .enumerate()
        .map(|(i, l)| {
            let v = line(JUDGED_LINE, l)?;
            if v.number::<usize>("n")? != i + 1 {
                return Err(format!("`{l}` is not plan {}", i + 1));
            }
            Ok(JudgedPlan {
                plan: read_plan(v.get("plan")?)?,
                safety: v.number("safety")?,
                efficiency: v.number("efficiency")?,
            })
        })
        .collect()
}

/// The best plan so far of [`best_so_far_text`].
fn read_best_so_far(text: &str) -> Result<Option<Candidate>, String> {
    if text == FIRST_ROUND {
        return Ok(None);
    }
    let (head, pairs) = match text.split_once('\n') {
        Some((head, pairs)) => (head, Some(line(BEST_SO_FAR_PAIRS, pairs)?.get("pairs")?)),
        None => (text, None),
    };
    let v = line(BEST_SO_FAR_LINE, head)?;
    let pairwise = pairs.map(read_pair_entries).transpose()?.unwrap_or_default();
    Ok(Some(Candidate {
        plan: read_plan(v.get("plan")?)?,
        scores: Scores {
            safety: v.number("safety")?,
            efficiency: v.number("efficiency")?,
            consensus: v.number("consensus")?,
            total: v.number("total")?,
            pairwise,
        },
        analysis: String::new(),
    }))
}

fn read_self(v: &Vars) -> Result<SelfView, String> {
    Ok(SelfView {
        id: v.get("id")?.to_string(),
        speed: v.number("speed")?,
        intent: read_intent(v.get("intent")?)?,
        direction: read_direction(v.get("direction")?)?,
        distance_to_conflict: v.number("to_conflict")?,
        eta_s: v.number("eta")?,
    })
}

fn read_situation(text: &str) -> Result<Vec<SelfView>, String> {
    text.lines().map(|l| line(SITUATION_LINE, l).and_then(|s| read_self(&s))).collect()
}

fn read_conflicts(text: &str) -> Result<Vec<(String, String)>, String> {
    if text == NONE {
        return Ok(Vec::new());
    }
    text.lines()
        .map(|l| {
            let v = line(CONFLICT_LINE, l)?;
            Ok((v.get("a")?.to_string(), v.get("b")?.to_string()))
        })
        .collect()
}

/// The pairs of a [`BEST_PAIRS_LINE`]: `a and b 0.42, ...`.
fn read_pair_entries(text: &str) -> Result<Vec<PairSafety>, String> {
    text.split(", ")
        .map(|e| {
            let (pair, safety) = e.rsplit_once(' ').ok_or_else(|| format!("`{e}` is not `a and b SAFETY`"))?;
            let (a, b) = pair.split_once(" and ").ok_or_else(|| format!("`{e}` is not `a and b SAFETY`"))?;
            Ok(PairSafety { a: a.to_string(), b: b.to_string(), safety: number(safety, "a pair's safety")? })
        })
        .collect()
}

fn read_other(text: &str) -> Result<VehicleView, String> {
    let v = line(OTHER_LINE, text)?;
    let s = read_self(&v)?;
    Ok(VehicleView {
        id: s.id,
        distance: v.number("distance")?,
        sector: v.get("sector")?.to_string(),
        heading: read_heading(v.get("heading")?)?,
        speed: s.speed,
        intent: s.intent,
        direction: s.direction,
        distance_to_conflict: s.distance_to_conflict,
        eta_s: s.eta_s,
    })
}

fn is_plan_line(l: &str) -> bool {
    unrender(PLAN_LINE, l.strip_suffix(BEST).unwrap_or(l)).is_some()
}

fn read_history(text: &str) -> Result<Vec<RoundSummary>, String> {
    let mut rounds: Vec<RoundSummary> = Vec::new();
    if text == FIRST_ROUND {
        return Ok(rounds);
    }
    let structure = |l: &&str| {
        is_plan_line(l)
            || unrender(BEST_PAIRS_LINE, l).is_some()
            || unrender(FEEDBACK_LINE, l).is_some()
            || unrender(ROUND_LINE, l).is_some()
    };
    let mut lines = text.lines().peekable();
    // Each round: its header, its messages, its plans, its feedback.
    while let Some(header) = lines.next() {
        let n: usize = line(ROUND_LINE, header)?.number("n")?;
        let mut messages: Vec<&str> = Vec::new();
        while let Some(l) = lines.next_if(|l| !structure(l)) {
            messages.push(l);
        }
        let proposals = match messages.as_slice() {
            [one] if unrender(SAME_MESSAGES, one).is_some() => {
                let same: usize = line(SAME_MESSAGES, one)?.number("n")?;
                let earlier = rounds.iter().find(|r| r.index + 1 == same).ok_or("the same messages as no round")?;
                earlier.proposals.clone()
            }
            _ => read_proposals(&messages.join("\n"))?,
        };
        let mut round = RoundSummary {
            index: n.checked_sub(1).ok_or("round 0 in the history")?,
            proposals,
            candidates: Vec::new(),
            best: 0,
            feedback: Vec::new(),
        };
        while let Some(l) = lines.next_if(|l| is_plan_line(l)) {
            if l.ends_with(BEST) {
                round.best = round.candidates.len();
            }
            round.candidates.push(history_plan(l.strip_suffix(BEST).unwrap_or(l))?);
        }
        if let Some(l) = lines.next_if(|l| unrender(BEST_PAIRS_LINE, l).is_some()) {
            let v = line(BEST_PAIRS_LINE, l)?;
            let n: usize = v.number("n")?;
            let c = n.checked_sub(1).and_then(|i| round.candidates.get_mut(i)).ok_or("pairs of no plan")?;
            c.scores.pairwise = read_pair_entries(v.get("pairs")?)?;
        }
        if let Some(l) = lines.next_if(|l| unrender(FEEDBACK_LINE, l).is_some()) {
            round.feedback = line(FEEDBACK_LINE, l)?.get("feedback")?.split("; ").map(str::to_string).collect();
        }
        rounds.push(round);
    }
    Ok(rounds)
}

fn history_plan(text: &str) -> Result<Candidate, String> {
    let v = line(PLAN_LINE, text)?;
    let (safety, efficiency, consensus, total) =
        (v.number("safety")?, v.number("efficiency")?, v.number("consensus")?, v.number("total")?);
    Ok(Candidate {
        plan: read_plan(v.get("plan")?)?,
        scores: Scores { safety, efficiency, consensus, total, pairwise: Vec::new() },
        analysis: String::new(),
    })
}

fn negotiator(v: &Vars) -> Result<RoleContext, String> {
    let d = line(MY_DIRECTION, v.get("direction")?)?;
    let me = SelfView {
        id: v.get("vehicle")?.to_string(),
        speed: v.number("speed")?,
        intent: read_intent(v.get("intent")?)?,
        direction: read_direction(d.get("direction")?)?,
        distance_to_conflict: d.number("to_conflict")?,
        eta_s: d.number("eta")?,
    };
    let others = v.get("others")?.lines().map(read_other).collect::<Result<Vec<_>, _>>()?;
    let round: usize = v.number("round")?;
    Ok(RoleContext::Negotiator {
        me,
        others,
        conflicts: read_conflicts(v.get("conflicts")?)?,
        round: round.checked_sub(1).ok_or("round 0")?,
        round_messages: read_proposals(v.get("round_messages")?)?,
        best_so_far: read_best_so_far(v.get("best_so_far")?)?,
        feedback: read_lines(v.get("feedback")?, NONE),
        rule: read_rule(v.get("rule")?),
        k: v.number("k")?,
    })
}

fn candidates(v: &Vars) -> Result<RoleContext, String> {
    Ok(RoleContext::Candidates {
        members: read_situation(v.get("situation")?)?,
        conflicts: read_conflicts(v.get("conflicts")?)?,
        round_messages: read_proposals(v.get("round_messages")?)?,
        feedback: read_lines(v.get("feedback")?, NONE),
        rule: read_rule(v.get("rule")?),
        k: v.number("k")?,
    })
}

fn shallow_reflection(v: &Vars) -> Result<RoleContext, String> {
    let pairwise = v
        .get("pairwise")?
        .lines()
        .map(|l| {
            let p = line(PAIR_LINE, l)?;
            Ok(PairSafety { a: p.get("a")?.to_string(), b: p.get("b")?.to_string(), safety: p.number("safety")? })
        })
        .collect::<Result<_, String>>()?;
    Ok(RoleContext::ShallowReflection {
        plan: read_plan(v.get("plan")?)?,
        safety: v.number("safety")?,
        efficiency: v.number("efficiency")?,
        consensus: v.number("consensus")?,
        total: v.number("total")?,
        tau: v.number("tau")?,
        pairwise,
        pair_threshold: v.number("pair_threshold")?,
        efficiency_threshold: v.number("efficiency_threshold")?,
    })
}

fn deep_reflection(v: &Vars) -> Result<RoleContext, String> {
    Ok(RoleContext::DeepReflection {
        members: read_situation(v.get("situation")?)?,
        conflicts: read_conflicts(v.get("conflicts")?)?,
        history: Arc::new(read_history(v.get("history")?)?),
        max_chars: v.number("max_chars")?,
        pair_threshold: v.number("pair_threshold")?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_template_asks_for_json_and_renders_its_placeholders() {
        for role in Role::ALL {
            let t = template(role);
            assert!(t.contains("Answer with JSON only"), "{role:?}");
            assert!(t.contains("{{ids}}"), "{role:?} names the vehicles");
            // The instructions are the same for every group and round: only the state varies.
            let (instructions, state) = split(t);
            assert!(!instructions.is_empty() && !state.is_empty(), "{role:?}");
            let fixed = render(instructions, &[("k", "4".into()), ("max_chars", "300".into())]);
            assert!(!fixed.contains("{{"), "{role:?} instructions depend on the round: {fixed}");
            assert!(instructions.contains("Answer with JSON only"), "{role:?}");
        }
        assert_eq!(render("a {{x}} b {{y}} {{z", &[("x", "1".into()), ("y", "2".into())]), "a 1 b 2 {{z");
        assert_eq!(render("{{missing}}", &[]), "{{missing}}");
    }

    #[test]
    fn find_str_finds_what_str_find_finds() {
        let hay = "a {{b}} c}} é{{ {{ü}}, m away (ahead), 1 m, 1 m away ({{sector}})";
        let needles = ["{{", "}}", ", ", " m away (", "é", "ü}}", "", "x", "{{sector}})", "a {{", ")", "))"];
        for start in 0..=hay.len() {
            let Some(h) = hay.get(start..) else { continue };
            for n in needles {
                assert_eq!(find_str(h, n), h.find(n), "{h:?} {n:?}");
            }
        }
        assert_eq!(find_str("", ""), Some(0));
        assert_eq!(find_str("ab", "abc"), None);
    }

    #[test]
    fn unrender_inverts_render() {
        let t = "You are {{me}}. Ids: {{ids}}.\nSaid:\n{{said}}";
        let vars = [("me", "cav1".to_string()), ("ids", "cav1, cav2".into()), ("said", "- a: \"x. y\"\n- b".into())];
        let text = render(t, &vars);
        let back = unrender(t, &text).unwrap();
        assert_eq!(back, vars.iter().map(|(k, v)| (*k, v.as_str())).collect::<Vec<_>>());
        // The last value runs to the end, which must end as the template does.
        assert_eq!(unrender("a {{x}}!", "a b!c!").unwrap(), [("x", "b!c")]);
        assert!(unrender("a {{x}}!", "a b").is_none());
        assert!(unrender("a {{x}}", "b c").is_none());
        assert_eq!(unrender("plain", "plain").unwrap(), []);
        assert!(unrender("plain", "plane").is_none());
        // Adjacent placeholders cannot be told apart.
        assert!(unrender("{{a}}{{b}}", "xy").is_none());
        // A value that holds the text after its placeholder is cut there (and the rest fails).
        assert!(unrender("{{a}}, {{b}}.", "x, y, z.").unwrap() == [("a", "x"), ("b", "y, z")]);
    }

    #[test]
    fn a_round_that_repeats_the_round_before_is_one_line_of_the_history() {
        let said = |intent: SpeedIntent| Proposal {
            vehicle: "cav1".into(),
            strategy: Strategy::Aggressive,
            my_intent: intent,
            others: [("cav2".to_string(), SpeedIntent::Stop)].into_iter().collect(),
            text: "I go first; cav2, stop.".into(),
        };
        let round = |index: usize, intent: SpeedIntent| RoundSummary {
            index,
            proposals: vec![said(intent), Proposal { vehicle: "cav2".into(), ..said(SpeedIntent::Stop) }],
            candidates: Vec::new(),
            best: 0,
            feedback: Vec::new(),
        };
        let h = [round(0, SpeedIntent::Faster), round(1, SpeedIntent::Faster), round(2, SpeedIntent::Keep)];
        let text = history_text(&h);
        // Round 2 is written as a reference to round 1; round 3 differs and is written out.
        assert_eq!(text.matches("I go first; cav2, stop.").count(), 4, "{text}");
        assert!(text.contains("Round 2:\n- the same messages as in round 1\n"), "{text}");
        assert_eq!(read_history(&text).unwrap(), h);
        // A reference to a round the history does not hold is an error, not an empty round.
        let bad = text.replace("as in round 1", "as in round 7");
        assert!(read_history(&bad).unwrap_err().contains("no round"), "{bad}");
    }

    #[test]
    fn the_line_readers_read_what_the_line_writers_write() {
        let p = Proposal {
            vehicle: "cav2".into(),
            strategy: Strategy::Compromise,
            my_intent: SpeedIntent::Slower,
            others: [("cav1".to_string(), SpeedIntent::Faster), ("cav3".to_string(), SpeedIntent::Stop)]
                .into_iter()
                .collect(),
            text: "I slow: \"after you\",\nthen go.".into(),
        };
        let alone = Proposal { others: NamedPlan::new(), text: String::new(), ..p.clone() };
        let text = proposals_text(&[p.clone(), alone.clone()]);
        assert_eq!(read_proposals(&text).unwrap(), [p, alone]);
        assert_eq!(read_proposals(&proposals_text(&[])).unwrap(), []);
        let lines_or = |v: &[String]| {
            let mut s = String::new();
            lines_or_into(&mut s, v, NONE);
            s
        };
        assert_eq!(read_lines(&lines_or(&["a".into(), "b\nc".into()]), NONE), ["a", "b\nc"]);
        assert!(read_lines(&lines_or(&[]), NONE).is_empty());
        assert_eq!(read_plan("").unwrap(), NamedPlan::new());
        assert!(read_plan("cav1 FLY").is_err());
        assert_eq!(read_ids("cav1, cav2"), ["cav1", "cav2"]);
    }
}
