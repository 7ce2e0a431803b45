//! Reading model answers: tolerant in form (the JSON is found inside prose or code fences,
//! trailing commas are forgiven: see `colmin_llm::extract_json`) and strict in meaning: unknown
//! vehicle ids are dropped, illegal intents become the safe choice, missing vehicles get KEEP
//! (REFERENCE section 1), duplicate candidates are dropped. Every repair is returned with its
//! reason so the transcript records it; an answer that cannot be used at all is an error, and
//! the caller substitutes a recorded safe fallback.

use crate::protocol::{Guidance, NamedPlan, Proposal, Strategy};
use colmin_drive::SpeedIntent;
use serde_json::Value;

/// A parsed answer and the repairs it needed.
#[derive(Debug, Clone, PartialEq)]
pub struct Parsed<T> {
    pub value: T,
    pub repairs: Vec<String>,
}

/// The most characters of the free text a negotiator writes (a message's text) and that later
/// prompts quote; longer text is cut there, and the cut recorded as a repair.
pub const MESSAGE_CHARS: usize = 60;

/// The most characters kept of a candidate's reason or a consensus analysis (never quoted in a
/// later prompt, kept in the transcript).
pub const NOTE_CHARS: usize = 120;

/// `s` cut to `max` characters; a repair names `what` when it was longer.
fn capped(s: &str, max: usize, what: &str, repairs: &mut Vec<String>) -> String {
    let s = s.trim();
    if s.chars().count() <= max {
        return s.to_string();
    }
    repairs.push(format!("{what}: text cut to {max} characters"));
    s.chars().take(max).collect()
}

fn extract(text: &str) -> Result<(Value, Vec<String>), String> {
    let e = colmin_llm::extract_json(text).map_err(|e| e.to_string())?;
    Ok((e.value, e.repairs))
}

fn intent_of(v: &Value) -> Option<SpeedIntent> {
    v.as_str().and_then(SpeedIntent::parse)
}

/// Reads a plan object `{"cav1": "STOP", ...}` over `ids`; `fill` gives the intent for a vehicle
/// the plan leaves out (`None`: leave it out).
fn plan_of(v: &Value, ids: &[String], fill: Option<SpeedIntent>, what: &str, repairs: &mut Vec<String>) -> NamedPlan {
    let mut plan = NamedPlan::new();
    if let Some(obj) = v.as_object() {
        for (k, x) in obj {
            let id = k.trim().to_ascii_lowercase().replace([' ', '_'], "");
            if !ids.contains(&id) {
                repairs.push(format!("{what}: dropped unknown vehicle `{k}`"));
                continue;
            }
            match intent_of(x) {
                Some(i) => {
                    plan.insert(id, i);
                }
                None => {
                    repairs.push(format!("{what}: illegal intent {x} for {id}, used KEEP"));
                    plan.insert(id, SpeedIntent::Keep);
                }
            }
        }
    } else if !v.is_null() {
        repairs.push(format!("{what}: not an object, ignored"));
    }
    if let Some(f) = fill {
        for id in ids {
            if !plan.contains_key(id) {
                repairs.push(format!("{what}: {id} missing, given {}", f.as_str()));
                plan.insert(id.clone(), f);
            }
        }
    }
    plan
}

/// The negotiator's answer for `vehicle`: up to `k` proposals, one per strategy.
pub fn proposals(text: &str, vehicle: &str, ids: &[String], k: usize) -> Result<Parsed<Vec<Proposal>>, String> {
    let (v, mut repairs) = extract(text)?;
    let list = v.get("messages").and_then(Value::as_array).or_else(|| v.as_array()).ok_or("no `messages` list")?;
    let others: Vec<String> = ids.iter().filter(|i| *i != vehicle).cloned().collect();
    let mut out: Vec<Proposal> = Vec::new();
    for (n, m) in list.iter().enumerate() {
        let what = format!("message {}", n + 1);
        let Some(my_intent) = m.get("my_intent").and_then(intent_of) else {
            repairs.push(format!("{what}: no legal `my_intent`, dropped"));
            continue;
        };
        let strategy = match m.get("strategy").and_then(Value::as_str).and_then(Strategy::parse) {
            Some(s) => s,
            None => {
                let s = Strategy::ALL[out.len().min(3)];
                repairs.push(format!("{what}: unknown strategy, taken as {}", s.as_str()));
                s
            }
        };
        if out.iter().any(|p| p.strategy == strategy) {
            repairs.push(format!("{what}: second `{}` strategy dropped", strategy.as_str()));
            continue;
        }
        let mut asks = plan_of(m.get("others").unwrap_or(&Value::Null), &others, None, &what, &mut repairs);
        asks.remove(vehicle);
        let text = capped(m.get("text").and_then(Value::as_str).unwrap_or(""), MESSAGE_CHARS, &what, &mut repairs);
        out.push(Proposal { vehicle: vehicle.to_string(), strategy, my_intent, others: asks, text });
    }
    if out.is_empty() {
        return Err("no usable message".into());
    }
    if out.len() > k {
        repairs.push(format!("{} messages, kept the first {k}", out.len()));
        out.truncate(k);
    }
    Ok(Parsed { value: out, repairs })
}

/// The evaluator's candidate step: up to `k` distinct joint plans over `ids` (a missing
/// vehicle gets KEEP; duplicates are dropped). Each candidate is a bare plan, `{"candidates":
/// [{"cav1": "FASTER", "cav2": "STOP"}, ...]}` (a bare list too); the older form with the plan
/// under `plan` and a `reason` beside it is still read, its reason left out.
pub fn candidates(text: &str, ids: &[String], k: usize) -> Result<Parsed<Vec<NamedPlan>>, String> {
    let (v, mut repairs) = extract(text)?;
    let list = v.get("candidates").and_then(Value::as_array).or_else(|| v.as_array()).ok_or("no `candidates` list")?;
    let mut out: Vec<NamedPlan> = Vec::new();
    for (n, c) in list.iter().enumerate() {
        let what = format!("candidate {}", n + 1);
        let plan_v = c.get("plan").filter(|p| p.is_object()).unwrap_or(c);
        let plan = plan_of(plan_v, ids, Some(SpeedIntent::Keep), &what, &mut repairs);
        if out.contains(&plan) {
            repairs.push(format!("{what}: same as an earlier candidate, dropped"));
            continue;
        }
        out.push(plan);
    }
    if out.is_empty() {
        return Err("no usable candidate".into());
    }
    if out.len() > k {
        repairs.push(format!("{} candidates, kept the first {k}", out.len()));
        out.truncate(k);
    } else if out.len() < k {
        repairs.push(format!("only {} distinct candidates of the {k} asked for", out.len()));
    }
    Ok(Parsed { value: out, repairs })
}

/// A plan's consensus score, 0 to 1, and the analysis.
pub type Score = (f64, String);

/// The consensus score, 0 to 1, and the analysis, of a single `{"analysis", "score"}` answer.
pub fn consensus(text: &str) -> Result<Parsed<(f64, String)>, String> {
    let (v, mut repairs) = extract(text)?;
    let value = score_of(&v, &mut repairs)?;
    Ok(Parsed { value, repairs })
}

/// One `{"analysis", "score"}` object: the score 0 to 1 (clamped from 0 to 100) and the analysis.
fn score_of(v: &Value, repairs: &mut Vec<String>) -> Result<(f64, String), String> {
    let raw = v.get("score").ok_or("no `score`")?;
    let score = match raw {
        Value::Number(n) => n.as_f64().ok_or("score is not a number")?,
        Value::String(s) => {
            repairs.push("score given as text".into());
            s.trim().trim_end_matches('%').parse::<f64>().map_err(|_| format!("score `{s}` is not a number"))?
        }
        _ => return Err("score is not a number".into()),
    };
    if !score.is_finite() {
        return Err("score is not finite".into());
    }
    let clamped = score.clamp(0.0, 100.0);
    if clamped != score {
        repairs.push(format!("score {score} clamped to {clamped}"));
    }
    let analysis = v.get("analysis").and_then(Value::as_str).unwrap_or("").chars().take(NOTE_CHARS).collect();
    Ok((clamped / 100.0, analysis))
}

/// The consensus call's answer for `n` plans: `{"scores": [{"analysis", "score"}, ...]}` in the
/// plans' order (a bare list too; a single object is plan 1's). Each plan's score, `None` where
/// the answer has none or an unusable one (the caller falls back for that plan, recorded; the
/// reasons are in the repairs); an error when no plan has a score.
pub fn consensus_scores(text: &str, n: usize) -> Result<Parsed<Vec<Option<Score>>>, String> {
    let (v, mut repairs) = extract(text)?;
    let single = v.get("score").is_some().then(|| vec![v.clone()]);
    let list = match v.get("scores").and_then(Value::as_array).or_else(|| v.as_array()) {
        Some(list) => list.clone(),
        None => single.ok_or("no `scores` list")?,
    };
    if list.len() > n {
        repairs.push(format!("{} scores for {n} plans, kept the first {n}", list.len()));
    }
    let mut out: Vec<Option<Score>> = Vec::with_capacity(n);
    for i in 0..n {
        let what = format!("plan {}", i + 1);
        let Some(item) = list.get(i) else {
            repairs.push(format!("{what}: no score"));
            out.push(None);
            continue;
        };
        let mut own = Vec::new();
        match score_of(item, &mut own) {
            Ok(x) => out.push(Some(x)),
            Err(e) => {
                repairs.push(format!("{what}: {e}"));
                out.push(None);
            }
        }
        repairs.extend(own.into_iter().map(|r| format!("{what}: {r}")));
    }
    if out.iter().all(Option::is_none) {
        return Err(format!("no usable score for any of the {n} plans"));
    }
    Ok(Parsed { value: out, repairs })
}

/// Shallow reflection's feedback lines.
pub fn feedback(text: &str) -> Result<Parsed<Vec<String>>, String> {
    let (v, repairs) = extract(text)?;
    let list = v.get("feedback").ok_or("no `feedback`")?;
    let lines: Vec<String> = match list {
        Value::Array(a) => a.iter().filter_map(Value::as_str).map(|s| s.chars().take(300).collect()).collect(),
        Value::String(s) => vec![s.chars().take(300).collect()],
        _ => return Err("`feedback` is not a list".into()),
    };
    Ok(Parsed { value: lines.into_iter().filter(|l: &String| !l.trim().is_empty()).take(8).collect(), repairs })
}

/// Deep reflection's guidance; the rule is cut to `max_chars` characters.
pub fn guidance(text: &str, max_chars: usize) -> Result<Parsed<Guidance>, String> {
    let (v, mut repairs) = extract(text)?;
    let s = |k: &str| v.get(k).and_then(Value::as_str).map(str::trim).unwrap_or("").to_string();
    let mut new_rule = s("new_rule");
    if new_rule.is_empty() {
        return Err("no `new_rule`".into());
    }
    if new_rule.chars().count() > max_chars {
        repairs.push(format!("rule cut to {max_chars} characters"));
        new_rule = new_rule.chars().take(max_chars).collect();
    }
    Ok(Parsed { value: Guidance { mistake: s("mistake"), new_rule, trend_analysis: s("trend_analysis") }, repairs })
}

#[doc(hidden)]
pub mod fuzzing;

#[cfg(test)]
mod tests {
    use super::*;

    fn ids() -> Vec<String> {
        vec!["cav1".into(), "cav2".into()]
    }

    #[test]
    fn proposals_are_repaired_and_recorded() {
        let text = "Sure!\n```json\n{\"messages\": [\n {\"strategy\": \"aggressive\", \"my_intent\": \"faster\", \"others\": {\"cav2\": \"STOP\", \"cav9\": \"STOP\"}, \"text\": \"I go\"},\n {\"strategy\": \"safe\", \"my_intent\": \"REVERSE\"},\n {\"strategy\": \"aggressive\", \"my_intent\": \"KEEP\"},\n {\"strategy\": \"compromise\", \"my_intent\": \"SLOWER\", \"others\": {\"cav2\": \"FLY\"}},\n]}\n```";
        let p = proposals(text, "cav1", &ids(), 4).unwrap();
        assert_eq!(p.value.len(), 2);
        assert_eq!(p.value[0].my_intent, SpeedIntent::Faster);
        assert_eq!(p.value[0].others.get("cav2"), Some(&SpeedIntent::Stop));
        assert_eq!(p.value[1].others.get("cav2"), Some(&SpeedIntent::Keep));
        let r = p.repairs.join(" | ");
        for needle in [
            "unknown vehicle `cav9`",
            "no legal `my_intent`",
            "second `aggressive`",
            "illegal intent",
            "trailing comma",
        ] {
            assert!(r.contains(needle), "{needle} not in {r}");
        }
        assert!(proposals("I would rather not say.", "cav1", &ids(), 4).is_err());
        assert!(proposals("{\"messages\": []}", "cav1", &ids(), 4).is_err());
    }

    #[test]
    fn candidates_fill_missing_vehicles_with_keep_and_drop_duplicates() {
        let text = r#"{"candidates": [{"cav1": "FASTER"}, {"cav1": "FASTER", "cav2": "KEEP"}, {"cav1": "STOP", "cav2": "FASTER"}]}"#;
        let c = candidates(text, &ids(), 4).unwrap();
        assert_eq!(c.value.len(), 2);
        assert_eq!(c.value[0].get("cav2"), Some(&SpeedIntent::Keep));
        assert_eq!(c.value[1].get("cav1"), Some(&SpeedIntent::Stop));
        assert!(c.repairs.iter().any(|r| r.contains("cav2 missing, given KEEP")));
        assert!(c.repairs.iter().any(|r| r.contains("same as an earlier candidate")));
    }

    #[test]
    fn candidates_are_read_bare_and_in_the_older_form_with_a_plan_and_a_reason() {
        let plan = |a, b| -> NamedPlan { [("cav1".to_string(), a), ("cav2".to_string(), b)].into_iter().collect() };
        let want = vec![plan(SpeedIntent::Faster, SpeedIntent::Stop), plan(SpeedIntent::Stop, SpeedIntent::Faster)];
        let bare = r#"{"candidates": [{"cav1": "FASTER", "cav2": "STOP"}, {"cav1": "STOP", "cav2": "FASTER"}]}"#;
        let old = r#"{"candidates": [{"plan": {"cav1": "FASTER", "cav2": "STOP"}, "reason": "cav1 first"},
            {"plan": {"cav1": "STOP", "cav2": "FASTER"}, "reason": "cav2 first"}]}"#;
        let list = r#"[{"cav1": "FASTER", "cav2": "STOP"}, {"cav1": "STOP", "cav2": "FASTER"}]"#;
        for text in [bare, old, list] {
            let c = candidates(text, &ids(), 2).unwrap();
            assert_eq!(c.value, want, "{text}");
            // The old form's reason is not a vehicle: no repair drops it.
            assert!(c.repairs.is_empty(), "{text}: {:?}", c.repairs);
        }
    }

    #[test]
    fn consensus_scores_are_read_clamped_or_refused() {
        assert_eq!(consensus(r#"{"analysis": "fine", "score": 85}"#).unwrap().value.0, 0.85);
        let c = consensus(r#"{"score": "140%"}"#).unwrap();
        assert_eq!(c.value.0, 1.0);
        assert_eq!(c.repairs.len(), 2);
        assert!(consensus(r#"{"score": "high"}"#).is_err());
        assert!(consensus(r#"{"analysis": "no score"}"#).is_err());
    }

    #[test]
    fn one_consensus_answer_scores_every_plan_and_a_missing_score_is_none() {
        let text = r#"{"scores": [{"analysis": "ok", "score": 90}, {"analysis": "x", "score": "high"}]}"#;
        let c = consensus_scores(text, 3).unwrap();
        assert_eq!(c.value, [Some((0.9, "ok".to_string())), None, None]);
        assert!(c.repairs.iter().any(|r| r.starts_with("plan 2: score `high`")), "{:?}", c.repairs);
        assert!(c.repairs.iter().any(|r| r == "plan 3: no score"), "{:?}", c.repairs);
        // A single object is plan 1's; too many scores are cut; none usable is an error.
        assert_eq!(consensus_scores(r#"{"score": 50}"#, 2).unwrap().value, [Some((0.5, String::new())), None]);
        let many = consensus_scores(r#"[{"score": 10}, {"score": 20}, {"score": 30}]"#, 2).unwrap();
        assert_eq!(many.value.len(), 2);
        assert!(many.repairs[0].contains("kept the first 2"));
        assert!(consensus_scores(r#"{"scores": [{"analysis": "no score"}]}"#, 1).is_err());
        assert!(consensus_scores("no json", 1).is_err());
    }

    #[test]
    fn a_long_message_text_is_cut_and_recorded() {
        let long = "y".repeat(200);
        let text = format!(r#"{{"messages": [{{"strategy": "safe", "my_intent": "STOP", "text": "{long}"}}]}}"#);
        let p = proposals(&text, "cav1", &ids(), 4).unwrap();
        assert_eq!(p.value[0].text.chars().count(), MESSAGE_CHARS);
        assert!(p.repairs.iter().any(|r| r.contains("text cut to 60")), "{:?}", p.repairs);
    }

    #[test]
    fn guidance_rule_is_cut_to_300_characters() {
        let long = "x".repeat(400);
        let g = guidance(&format!("{{\"mistake\": \"m\", \"new_rule\": \"{long}\", \"trend_analysis\": \"t\"}}"), 300)
            .unwrap();
        assert_eq!(g.value.new_rule.chars().count(), 300);
        assert!(guidance(r#"{"mistake": "m"}"#, 300).is_err());
        assert_eq!(feedback(r#"{"feedback": ["a", "", "b"]}"#).unwrap().value, vec!["a", "b"]);
    }
}
