//! The evaluator's candidate step by rules (`negotiation.candidate_plans = "rules"`): up to K
//! distinct joint plans from a round's messages, without a model call. It is exactly what the embedded
//! candidates model answers (which calls it), so with the embedded model the two settings
//! choose the same plans and differ only in the call, its tokens and its time.

use crate::protocol::{NamedPlan, Proposal};
use colmin_drive::SpeedIntent;

/// Up to K distinct joint plans for `members` from the round's messages, and only from them:
/// what everyone proposed first, then each message's joint plan by rank (every vehicle's first
/// message, then its second, ...; a vehicle a message does not mention keeps its own first
/// choice), each plan with a STOP followed by its gentler form (SLOWER for STOP); the first `k`
/// distinct, at least one. Messages that give fewer than K distinct plans give fewer: nothing is
/// added but the messages' plans and their gentler forms (a negotiator whose messages all say
/// the same, with no STOP, gets one plan, its own). A member that said nothing counts as KEEP.
pub fn candidate_plans<'a>(
    members: impl IntoIterator<Item = &'a str>,
    messages: &[Proposal],
    k: usize,
) -> Vec<NamedPlan> {
    let first: NamedPlan = members
        .into_iter()
        .map(|id| (id.to_string(), first_choice(messages, id).unwrap_or(SpeedIntent::Keep)))
        .collect();
    // Each plan followed by its gentler form (who stops only slows): the pair spans one
    // order of passing at two costs, so K plans cover both orders early.
    let mut pool: Vec<NamedPlan> = Vec::new();
    let mut push = |plan: NamedPlan| {
        if plan.values().any(|i| *i == SpeedIntent::Stop) {
            let soft = plan.iter().map(|(id, i)| (id.clone(), gentler(*i))).collect();
            pool.push(plan);
            pool.push(soft);
        } else {
            pool.push(plan);
        }
    };
    push(first.clone());
    for p in by_rank(messages) {
        let mut plan = first.clone();
        for (id, intent) in p.others.iter().chain(std::iter::once((&p.vehicle, &p.my_intent))) {
            if let Some(x) = plan.get_mut(id) {
                *x = *intent;
            }
        }
        push(plan);
    }
    let mut out: Vec<NamedPlan> = Vec::new();
    for plan in pool {
        if out.contains(&plan) {
            continue;
        }
        out.push(plan);
        if out.len() >= k.max(1) {
            break;
        }
    }
    out
}

/// SLOWER for STOP, any other intent as it is.
fn gentler(i: SpeedIntent) -> SpeedIntent {
    if i == SpeedIntent::Stop {
        SpeedIntent::Slower
    } else {
        i
    }
}

/// The messages by rank: every vehicle's first message (in speaking order), then every
/// vehicle's second, ...
fn by_rank(messages: &[Proposal]) -> Vec<&Proposal> {
    let mut ranked: Vec<(usize, usize, &Proposal)> = Vec::new();
    let mut count: std::collections::BTreeMap<&str, usize> = Default::default();
    for (i, p) in messages.iter().enumerate() {
        let n = count.entry(p.vehicle.as_str()).or_default();
        ranked.push((*n, i, p));
        *n += 1;
    }
    ranked.sort_by_key(|&(rank, i, _)| (rank, i));
    ranked.into_iter().map(|(_, _, p)| p).collect()
}

/// A vehicle's first message's own intent.
pub fn first_choice(messages: &[Proposal], id: &str) -> Option<SpeedIntent> {
    messages.iter().find(|p| p.vehicle == id).map(|p| p.my_intent)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::Strategy;
    use std::collections::BTreeMap;
    use SpeedIntent::*;

    fn says(vehicle: &str, mine: SpeedIntent, others: &[(&str, SpeedIntent)]) -> Proposal {
        Proposal {
            vehicle: vehicle.into(),
            strategy: Strategy::Safe,
            my_intent: mine,
            others: others.iter().map(|(id, i)| (id.to_string(), *i)).collect::<BTreeMap<_, _>>(),
            text: String::new(),
        }
    }

    fn plan(entries: &[(&str, SpeedIntent)]) -> NamedPlan {
        entries.iter().map(|(id, i)| (id.to_string(), *i)).collect()
    }

    #[test]
    fn plans_start_from_the_first_choices_then_each_message_by_rank_with_its_gentler_form() {
        // Both want to go first; each then offers to yield.
        let messages = [
            says("cav1", Faster, &[("cav2", Stop)]),
            says("cav1", Stop, &[("cav2", Faster)]),
            says("cav2", Faster, &[("cav1", Stop)]),
            says("cav2", Stop, &[("cav1", Faster)]),
        ];
        let plans = candidate_plans(["cav1", "cav2"], &messages, 8);
        assert_eq!(
            plans,
            [
                plan(&[("cav1", Faster), ("cav2", Faster)]), // the first choices
                plan(&[("cav1", Faster), ("cav2", Stop)]),   // cav1's first message
                plan(&[("cav1", Faster), ("cav2", Slower)]), // its gentler form
                plan(&[("cav1", Stop), ("cav2", Faster)]),   // cav2's first message
                plan(&[("cav1", Slower), ("cav2", Faster)]),
            ]
        );
        // The second-rank messages repeat these plans, and nothing else is added: five
        // distinct plans although K is 8. With K = 4, the first four.
        assert_eq!(candidate_plans(["cav1", "cav2"], &messages, 4), plans[..4]);
    }

    #[test]
    fn at_most_k_and_at_least_one_plan_only_from_the_messages_and_a_silent_member_keeps() {
        let messages = [says("cav1", Stop, &[("cav2", Faster)])];
        // The first choices (cav2 said nothing: KEEP), its gentler form, cav1's message's plan
        // and its gentler form.
        let all = [
            plan(&[("cav1", Stop), ("cav2", Keep), ("cav3", Keep)]),
            plan(&[("cav1", Slower), ("cav2", Keep), ("cav3", Keep)]),
            plan(&[("cav1", Stop), ("cav2", Faster), ("cav3", Keep)]),
            plan(&[("cav1", Slower), ("cav2", Faster), ("cav3", Keep)]),
        ];
        for k in [0, 1, 2, 3, 4, 5] {
            let plans = candidate_plans(["cav1", "cav2", "cav3"], &messages, k);
            assert_eq!(plans, all[..k.clamp(1, 4)], "k = {k}");
        }
        // A message's wish for a vehicle outside the group is not a plan's.
        let stray = [says("cav1", Keep, &[("cav9", Stop)])];
        let plans = candidate_plans(["cav1", "cav2"], &stray, 4);
        assert_eq!(plans, [plan(&[("cav1", Keep), ("cav2", Keep)])]);
        // Every message the same (a negotiator that always answers FASTER for everyone): one
        // plan, the one it proposed; no plan it did not propose is made up for it.
        let same = [says("cav1", Faster, &[("cav2", Faster)]), says("cav2", Faster, &[("cav1", Faster)])];
        assert_eq!(candidate_plans(["cav1", "cav2"], &same, 4), [plan(&[("cav1", Faster), ("cav2", Faster)])]);
        // No message at all: everyone KEEP.
        assert_eq!(candidate_plans(["cav1", "cav2"], &[], 4), [plan(&[("cav1", Keep), ("cav2", Keep)])]);
    }
}
