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
            "properties": {"candidates": {"type": "array", "items": {
                "type": "object",
                "properties": {"plan": plan(), "reason": {"type": "string"}},
                "required": ["plan", "reason"],
                "additionalProperties": false
            }}},
            "required": ["candidates"],
            "additionalProperties": false
        }),
        Role::Consensus => json!({
            "type": "object",
            "properties": {"analysis": {"type": "string"}, "score": {"type": "integer", "minimum": 0, "maximum": 100}},
            "required": ["analysis", "score"],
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_schema_requires_the_key_its_parser_reads_and_allows_no_others() {
        // Each schema's required top-level key is the one the parser reads.
        for (role, key) in [
            (Role::Negotiator, "messages"),
            (Role::Candidates, "candidates"),
            (Role::Consensus, "score"),
            (Role::ShallowReflection, "feedback"),
            (Role::DeepReflection, "new_rule"),
        ] {
            let s = schema(role);
            assert!(s["required"].as_array().unwrap().iter().any(|k| k == key), "{role:?}");
            assert_eq!(s["additionalProperties"], false);
        }
    }
}
