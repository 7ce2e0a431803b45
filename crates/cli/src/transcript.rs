//! A negotiation transcript as readable text, round by round: who spoke in which order (or at
//! once) and what they proposed, the candidate joint plans with S, E, C and total and the
//! consensus call's analysis, the feedback, the deep reflection's rule, when each plan arrived
//! and whether it was applied, the interim plan, and the plan executed (or why it was not).

use colmin_bench::episode::NegotiationRecord;
use colmin_negotiate::protocol::{NamedPlan, Transcript};
use std::fmt::Write;

fn plan(p: &NamedPlan) -> String {
    p.iter().map(|(k, v)| format!("{k} {}", v.as_str())).collect::<Vec<_>>().join(", ")
}

/// The text of one negotiation record.
pub fn render(n: &NegotiationRecord) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "\n=== negotiation at {:.1} s: {} ===", n.time_s, n.members.join(", "));
    let Ok(t) = serde_json::from_value::<Transcript>(n.transcript.clone()) else {
        // Not a model-driven method: show its own record.
        let _ = writeln!(out, "{}", serde_json::to_string_pretty(&n.transcript).unwrap_or_default());
        return out;
    };
    if n.ahead_s > 0.0 {
        let _ = writeln!(
            out,
            "   held on the states predicted for {:.2} s ahead, when its first round's plan was expected to arrive",
            n.ahead_s
        );
    }
    for r in &t.rounds {
        let how = if r.at_once { "speaking at once" } else { "speaking order" };
        let _ = writeln!(out, "-- round {} ({how} {})", r.index + 1, r.order.join(", "));
        if let Some(g) = &r.guidance {
            let _ = writeln!(out, "   deep reflection: mistake: {}", g.mistake);
            let _ = writeln!(out, "   rule: {}", g.new_rule);
            let _ = writeln!(out, "   trend: {}", g.trend_analysis);
        }
        for p in &r.proposals {
            let asks = if p.others.is_empty() { String::new() } else { format!(" (asks {})", plan(&p.others)) };
            let _ = writeln!(
                out,
                "   {} [{}] {}{}: \"{}\"",
                p.vehicle.to_uppercase(),
                p.strategy.as_str(),
                p.my_intent.as_str(),
                asks,
                p.text
            );
        }
        for (i, c) in r.candidates.iter().enumerate() {
            let _ = writeln!(
                out,
                "   plan {}{}: {}  S {:.2} E {:.2} C {:.2} total {:.3}  ({})",
                i + 1,
                if i == r.best { "*" } else { " " },
                plan(&c.plan),
                c.scores.safety,
                c.scores.efficiency,
                c.scores.consensus,
                c.scores.total,
                if c.analysis.is_empty() { "no analysis" } else { c.analysis.as_str() }
            );
        }
        for f in &r.feedback {
            let _ = writeln!(out, "   feedback: {f}");
        }
    }
    for a in &n.arrivals {
        let which = a.round.map_or("the final plan".to_string(), |r| format!("round {r}'s best plan"));
        let what = a.refused.as_deref().map_or("applied".to_string(), |w| format!("not applied: {w}"));
        let _ = writeln!(out, "   at {:.2} s {which} arrived: {what}", a.time_s);
    }
    if !n.interim.is_empty() {
        let interim: Vec<String> = n.interim.iter().map(|(k, v)| format!("{k} {}", v.as_str())).collect();
        let _ = writeln!(out, "   interim plan: {}", interim.join(", "));
    }
    let verdict = match &n.not_executed {
        Some(why) => format!("-> not executed ({why}{}): {}", round_plans_applied(n), plan(&t.chosen)),
        None => format!("-> executed: {}", plan(&t.chosen)),
    };
    let _ = writeln!(
        out,
        "{verdict} (total {:.3}, {}); {} model calls, {} + {} tokens ({})",
        t.chosen_scores.total,
        if t.converged { "converged" } else { "best so far, no consensus" },
        t.accounting.calls.values().sum::<u64>(),
        t.accounting.prompt_tokens,
        t.accounting.completion_tokens,
        // Empty when no call got an answer to count.
        if t.accounting.usage_source.is_empty() { "no answer" } else { t.accounting.usage_source.as_str() }
    );
    if let Some(why) = &t.out_of_time {
        let _ = writeln!(out, "   ended {why}");
    }
    if !t.overconfident.is_empty() {
        let _ = writeln!(out, "   overconfident: {}", t.overconfident.join(", "));
    }
    for r in &t.repairs {
        let _ = writeln!(
            out,
            "   {} in round {} ({}{}): {}",
            if r.fallback { "fallback" } else { "repair" },
            r.round + 1,
            r.role,
            r.vehicle.as_deref().map(|v| format!(", {v}")).unwrap_or_default(),
            r.reason
        );
    }
    out
}

/// What a negotiation whose final plan did not take effect still applied: `; round 1's plan
/// took effect at 2.02 s` for each round's best plan that did (`apply = "each_round"`), or
/// nothing.
pub fn round_plans_applied(n: &NegotiationRecord) -> String {
    n.arrivals
        .iter()
        .filter(|a| a.refused.is_none())
        .filter_map(|a| a.round.map(|r| format!("; round {r}'s plan took effect at {:.2} s", a.time_s)))
        .collect()
}
