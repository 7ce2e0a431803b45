//! The JSON schema of each role's answer, sent with every request so that a server which
//! constrains its output (`response_format` with a JSON schema: vLLM, SGLang, llama.cpp, OpenAI)
//! can only produce an answer of the format the prompt asks for. Strict-mode rules: every object
//! lists all its properties as required and allows no others. Vehicle ids stay free strings
//! here (a schema per group would defeat servers' schema caches); the parser checks them.

use colmin_llm::Role;
use serde_json::{json, Value};

fn intent() -> Value {
    json!({"type": "string", "enum": ["STOP", "SLOWER", "KEEP", "FASTER"]})
}

fn plan() -> Value {
    json!({"type": "object", "additionalProperties": intent()})
}

/// [`schema`] of `role`, built once and shared by every request of the role.
pub fn shared(role: Role) -> std::sync::Arc<Value> {
    static SCHEMAS: std::sync::OnceLock<Vec<std::sync::Arc<Value>>> = std::sync::OnceLock::new();
    let all = SCHEMAS.get_or_init(|| Role::ALL.iter().map(|r| std::sync::Arc::new(schema(*r))).collect());
    let i = Role::ALL.iter().position(|r| *r == role).unwrap_or(0);
    all[i].clone()
}

/// The schema of `role`'s answer.
pub fn schema(role: Role) -> Value {
    match role {
        Role::Negotiator => json!({
            "type": "object",
            "properties": {"messages": {"type": "array", "items": {
                "type": "object",
                "properties": {
                    "strategy": {"type": "string", "enum": ["aggressive", "safe", "compromise", "alternative"]},
                    "my_intent": intent(),
                    "others": plan(),
                    "text": {"type": "string"}
                },
                "required": ["strategy", "my_intent", "others", "text"],
                "additionalProperties": false
            }}},
            "required": ["messages"],
            "additionalProperties": false
        }),
        Role::Candidates => json!({
            "type": "object",
            "properties": {"candidates": {"type": "array", "items": plan()}},
            "required": ["candidates"],
            "additionalProperties": false
        }),
        Role::Consensus => json!({
            "type": "object",
            "properties": {"scores": {"type": "array", "items": {
                "type": "object",
                "properties": {"analysis": {"type": "string"}, "score": {"type": "integer", "minimum": 0, "maximum": 100}},
                "required": ["analysis", "score"],
                "additionalProperties": false
            }}},
            "required": ["scores"],
            "additionalProperties": false
        }),
        Role::ShallowReflection => json!({
            "type": "object",
            "properties": {"feedback": {"type": "array", "items": {"type": "string"}}},
            "required": ["feedback"],
            "additionalProperties": false
        }),
        Role::DeepReflection => json!({
            "type": "object",
            "properties": {
                "mistake": {"type": "string"},
                "new_rule": {"type": "string", "maxLength": 300},
                "trend_analysis": {"type": "string"}
            },
            "required": ["mistake", "new_rule", "trend_analysis"],
            "additionalProperties": false
        }),
    }
}

/// The most characters of a free-text field in a [`constrained`] answer (an analysis, one
/// feedback item); a vehicle's message is bounded tighter, by
/// [`MESSAGE_CHARS`](crate::parse::MESSAGE_CHARS), since later prompts quote it.
pub const TEXT_CHARS: usize = 120;

fn text(max: usize) -> Value {
    json!({"type": "string", "maxLength": max})
}

/// A plan over exactly `ids` (each one's intent, all required, no other key).
fn plan_over(ids: &[&str]) -> Value {
    let props: serde_json::Map<String, Value> = ids.iter().map(|id| (id.to_string(), intent())).collect();
    json!({"type": "object", "properties": props, "required": ids, "additionalProperties": false})
}

fn strict(properties: Value, required: &[&str]) -> Value {
    json!({"type": "object", "properties": properties, "required": required, "additionalProperties": false})
}

/// The tightest schema of the answer to a request with context `ctx`, for backends that compile
/// one per request (the embedded GGUF backend decodes under it) and for servers that constrain
/// their output: the group's own vehicle ids as the only keys of every plan, every member's
/// intent required, exactly K messages or candidates (a negotiator's messages in the order of
/// the strategies the prompt asks for, one each; each candidate a bare plan), and bounded free
/// text, so that a small model's answer always parses, always names the right vehicles and
/// always ends.
pub fn constrained(ctx: &crate::context::RoleContext) -> Value {
    use crate::context::RoleContext as C;
    use crate::protocol::Strategy;
    match ctx {
        C::Negotiator { me, others, k, .. } => {
            let ids: Vec<&str> = others.iter().map(|o| o.id.as_str()).filter(|id| *id != me.id).collect();
            let message = |strategy: Value| {
                strict(
                    json!({"strategy": strategy, "my_intent": intent(), "others": plan_over(&ids), "text": text(crate::parse::MESSAGE_CHARS)}),
                    &["strategy", "my_intent", "others", "text"],
                )
            };
            // One message per strategy, so at most four whatever K is.
            let n = (*k).clamp(1, Strategy::ALL.len());
            let prefix: Vec<Value> =
                Strategy::ALL.iter().take(n).map(|s| message(json!({"type": "string", "const": s.as_str()}))).collect();
            strict(
                json!({"messages": {"type": "array", "prefixItems": prefix, "items": false, "minItems": n, "maxItems": n}}),
                &["messages"],
            )
        }
        C::Candidates { members, k, .. } => {
            let ids: Vec<&str> = members.iter().map(|m| m.id.as_str()).collect();
            let k = (*k).max(1);
            strict(
                json!({"candidates": {"type": "array", "items": plan_over(&ids), "minItems": k, "maxItems": k}}),
                &["candidates"],
            )
        }
        C::Consensus { plans, .. } => {
            let n = plans.len().max(1);
            let item = strict(
                json!({"analysis": text(TEXT_CHARS), "score": {"type": "integer", "minimum": 0, "maximum": 100}}),
                &["analysis", "score"],
            );
            strict(json!({"scores": {"type": "array", "items": item, "minItems": n, "maxItems": n}}), &["scores"])
        }
        C::ShallowReflection { .. } => strict(
            json!({"feedback": {"type": "array", "items": text(TEXT_CHARS), "minItems": 1, "maxItems": 3}}),
            &["feedback"],
        ),
        C::DeepReflection { max_chars, .. } => strict(
            json!({
                "mistake": text(TEXT_CHARS),
                "new_rule": text((*max_chars).clamp(20, 300)),
                "trend_analysis": text(TEXT_CHARS)
            }),
            &["mistake", "new_rule", "trend_analysis"],
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_schema_requires_the_key_its_parser_reads_and_allows_no_others() {
        // Each schema's required top-level key is the one the parser reads.
        for (role, key) in [
            (Role::Negotiator, "messages"),
            (Role::Candidates, "candidates"),
            (Role::Consensus, "scores"),
            (Role::ShallowReflection, "feedback"),
            (Role::DeepReflection, "new_rule"),
        ] {
            let s = schema(role);
            assert!(s["required"].as_array().unwrap().iter().any(|k| k == key), "{role:?}");
            assert_eq!(s["additionalProperties"], false);
        }
    }
}
