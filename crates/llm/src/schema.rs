//! A check of a JSON value against a JSON schema, in the subset that structured-output schemas
//! use ([`conforms`]), and of a model's answer text ([`fits`]). The HTTP client uses it to tell
//! a server that constrains its answers from one that takes the schema and ignores it; the
//! tests use it to check every role's answers against the role's schema.

use serde_json::Value;

/// Whether the answer `text` fits `schema`: it is one JSON value (surrounding whitespace
/// allowed) that [`conforms`] to it.
pub fn fits(text: &str, schema: &Value) -> bool {
    serde_json::from_str::<Value>(text.trim()).is_ok_and(|v| conforms(&v, schema).is_ok())
}

/// A check of `v` against the JSON schema `s`, in the subset structured-output schemas use:
/// `type` (a name or a list), `enum`, `const`, `anyOf`; for objects `required`, `properties`,
/// `additionalProperties` (`false` or a schema); for arrays `minItems`, `maxItems`,
/// `prefixItems`, `items` (`false` or a schema); for strings `minLength`, `maxLength` (in
/// characters); for numbers `minimum`, `maximum`. Other keywords are not checked (so a value
/// may pass that a full validator refuses, never the other way round). `Err` names the first
/// place, as a path from `$`, where `v` does not fit.
pub fn conforms(v: &Value, s: &Value) -> Result<(), String> {
    conforms_at(v, s, "$")
}

/// [`conforms`] with the paths in its error starting from `path` instead of `$`.
pub fn conforms_at(v: &Value, s: &Value, path: &str) -> Result<(), String> {
    let s = match s {
        Value::Bool(true) => return Ok(()),
        Value::Bool(false) => return Err(format!("{path}: nothing is allowed here")),
        Value::Object(map) => map,
        _ => return Ok(()),
    };
    if let Some(options) = s.get("enum").and_then(Value::as_array) {
        if !options.contains(v) {
            return Err(format!("{path}: {v} is not one of {}", Value::Array(options.clone())));
        }
    }
    if let Some(c) = s.get("const") {
        if c != v {
            return Err(format!("{path}: {v} is not {c}"));
        }
    }
    if let Some(options) = s.get("anyOf").and_then(Value::as_array) {
        if !options.iter().any(|o| conforms_at(v, o, path).is_ok()) {
            return Err(format!("{path}: {v} fits none of anyOf"));
        }
    }
    let types: Vec<&str> = match s.get("type") {
        Some(Value::String(t)) => vec![t.as_str()],
        Some(Value::Array(ts)) => ts.iter().filter_map(Value::as_str).collect(),
        _ => Vec::new(),
    };
    if !types.is_empty() && !types.iter().any(|t| is_type(v, t)) {
        return Err(format!("{path}: {v} is not of type {}", types.join(" or ")));
    }
    match v {
        Value::Object(o) => {
            for key in s.get("required").and_then(Value::as_array).into_iter().flatten() {
                if let Some(key) = key.as_str() {
                    if !o.contains_key(key) {
                        return Err(format!("{path}: `{key}` is missing"));
                    }
                }
            }
            let props = s.get("properties").and_then(Value::as_object);
            for (key, x) in o {
                let inner = format!("{path}.{key}");
                match (props.and_then(|p| p.get(key)), s.get("additionalProperties")) {
                    (Some(ps), _) => conforms_at(x, ps, &inner)?,
                    (None, Some(extra)) => conforms_at(x, extra, &inner)?,
                    (None, None) => {}
                }
            }
        }
        Value::Array(items) => {
            let n = items.len() as u64;
            if s.get("minItems").and_then(Value::as_u64).is_some_and(|m| n < m)
                || s.get("maxItems").and_then(Value::as_u64).is_some_and(|m| n > m)
            {
                return Err(format!("{path}: {n} items"));
            }
            let prefix = s.get("prefixItems").and_then(Value::as_array);
            for (i, x) in items.iter().enumerate() {
                let inner = format!("{path}[{i}]");
                match (prefix.and_then(|p| p.get(i)), s.get("items")) {
                    (Some(ps), _) => conforms_at(x, ps, &inner)?,
                    (None, Some(rest)) => conforms_at(x, rest, &inner)?,
                    (None, None) => {}
                }
            }
        }
        Value::String(t) => {
            let n = t.chars().count() as u64;
            if s.get("maxLength").and_then(Value::as_u64).is_some_and(|m| n > m)
                || s.get("minLength").and_then(Value::as_u64).is_some_and(|m| n < m)
            {
                return Err(format!("{path}: {n} characters"));
            }
        }
        Value::Number(x) => {
            let x = x.as_f64().unwrap_or_default();
            if s.get("minimum").and_then(Value::as_f64).is_some_and(|m| x < m)
                || s.get("maximum").and_then(Value::as_f64).is_some_and(|m| x > m)
            {
                return Err(format!("{path}: {x} is out of range"));
            }
        }
        _ => {}
    }
    Ok(())
}

/// Whether `v` is of the JSON-schema type `t` (an unknown type name admits anything).
fn is_type(v: &Value, t: &str) -> bool {
    match t {
        "object" => v.is_object(),
        "array" => v.is_array(),
        "string" => v.is_string(),
        "boolean" => v.is_boolean(),
        "null" => v.is_null(),
        "number" => v.is_number(),
        "integer" => v.is_i64() || v.is_u64() || v.as_f64().is_some_and(|x| x.fract() == 0.0),
        _ => true,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn answers_are_checked_against_the_schema_subset() {
        let plan = json!({"type": "object", "properties": {"cav1": {"enum": ["STOP", "KEEP"]}},
            "required": ["cav1"], "additionalProperties": false});
        let schema = json!({"type": "object", "required": ["candidates", "why"], "additionalProperties": false,
            "properties": {
                "candidates": {"type": "array", "items": plan, "minItems": 1, "maxItems": 2},
                "why": {"type": "string", "maxLength": 5, "minLength": 1},
                "score": {"type": "integer", "minimum": 0, "maximum": 100},
                "tags": {"type": "array", "prefixItems": [{"const": "a"}], "items": false},
                "extra": {"type": ["string", "null"]},
                "either": {"anyOf": [{"type": "boolean"}, {"type": "number"}]}}});
        let good = json!({"candidates": [{"cav1": "STOP"}], "why": "ok", "score": 7, "tags": ["a"],
            "extra": null, "either": 1.5});
        assert_eq!(conforms(&good, &schema), Ok(()));
        assert!(fits(&format!("  {good}\n"), &schema));
        assert_eq!(conforms(&json!({"candidates": [], "why": "ok"}), &schema), Err("$.candidates: 0 items".into()));
        for (bad, place) in [
            (json!({"candidates": [{"cav1": "STOP"}]}), "`why` is missing"),
            (json!({"candidates": [{"cav1": "GO"}], "why": "ok"}), "$.candidates[0].cav1"),
            (json!({"candidates": [{"cav1": "STOP", "cav9": "STOP"}], "why": "ok"}), "$.candidates[0].cav9"),
            (json!({"candidates": [{"cav1": "STOP"}], "why": "too long"}), "$.why"),
            (json!({"candidates": [{"cav1": "STOP"}], "why": ""}), "$.why"),
            (json!({"candidates": [{"cav1": "STOP"}], "why": "ok", "score": 101}), "$.score"),
            (json!({"candidates": [{"cav1": "STOP"}], "why": "ok", "score": 1.5}), "$.score"),
            (json!({"candidates": [{"cav1": "STOP"}], "why": "ok", "tags": ["a", "b"]}), "$.tags[1]"),
            (json!({"candidates": [{"cav1": "STOP"}], "why": "ok", "tags": ["b"]}), "$.tags[0]"),
            (json!({"candidates": [{"cav1": "STOP"}], "why": "ok", "extra": 3}), "$.extra"),
            (json!({"candidates": [{"cav1": "STOP"}], "why": "ok", "either": "x"}), "$.either"),
            (json!({"candidates": [{"cav1": "STOP"}], "why": "ok", "more": 1}), "$.more"),
            (json!(["not an object"]), "$"),
        ] {
            let e = conforms(&bad, &schema).expect_err(&bad.to_string());
            assert!(e.contains(place), "{bad}: {e}");
        }
        assert!(!fits("Sure! {\"candidates\": []}", &schema), "prose around the JSON");
        assert!(!fits("", &schema));
        assert!(fits("{\"go\": 1}", &json!({"type": "object", "properties": {"go": {"x-unknown": true}}})));
    }
}
