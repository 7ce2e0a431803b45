//! The OpenAPI 3 document of the service (`GET /openapi.json`): its endpoints, the request and
//! the answer with every field, and the errors.

use crate::request::{names_of, Limits, MAX_COORDINATE_M, MAX_NAME_CHARS, MAX_SPEED, ROLES};
use serde_json::{json, Map, Value};

/// The document.
pub fn document() -> Value {
    let mut schemas = request_schemas();
    schemas.extend(answer_schemas());
    schemas.extend(service_schemas());
    json!({
        "openapi": "3.0.3",
        "info": {
            "title": "colmin negotiation service",
            "version": env!("CARGO_PKG_VERSION"),
            "description": "CoLMIN's negotiation for a conflict group as a simulator sees it: colmin plans each member, detects the conflicts (pairwise safety below 0.75) and negotiates each connected group. See docs/serve.md."
        },
        "paths": paths(),
        "components": {"schemas": schemas}
    })
}

/// A point: `[x, y]` in metres.
fn point() -> Value {
    json!({
        "type": "array", "items": {"type": "number", "minimum": -MAX_COORDINATE_M, "maximum": MAX_COORDINATE_M},
        "minItems": 2, "maxItems": 2, "description": "[x, y] in metres, in the simulator's frame (x east, y north)"
    })
}

/// A speed intent.
fn intent() -> Value {
    json!({"type": "string", "enum": ["STOP", "SLOWER", "KEEP", "FASTER"]})
}

/// A role's model in a request.
fn model() -> Value {
    json!({
        "type": "string",
        "description": "`server`: the model the operator configured for this role (`colmin serve --config`, the embedded model by default); or a built-in model",
        "enum": ["server", "embedded", "builtin:embedded", "builtin:random", "builtin:aggressive", "builtin:timid"]
    })
}

/// The object of a `json!` object literal.
fn object(v: Value) -> Map<String, Value> {
    match v {
        Value::Object(m) => m,
        _ => Map::new(),
    }
}

/// The endpoints and their answers.
fn paths() -> Value {
    let error_response = |what: &str| json!({"description": what, "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}});
    json!({
        "/v1/negotiate": {"post": {
            "summary": "Negotiate a conflict group",
            "requestBody": {"required": true, "content": {"application/json": {"schema": {"$ref": "#/components/schemas/NegotiateRequest"}}}},
            "responses": {
                "200": {"description": "Every member's intent, the conflicts and the negotiations", "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Answer"}}}},
                "400": error_response("A field is wrong: `error.field` names it (`body` for a body that is not JSON)"),
                "405": error_response("Not POST"),
                "408": error_response("The request did not arrive within the read timeout"),
                "411": error_response("No Content-Length (chunked bodies are not accepted)"),
                "413": error_response("Body over 4 MiB"),
                "431": error_response("Request head over 16 KiB"),
                "500": error_response("An internal error while negotiating this request (the service goes on)"),
                "503": error_response("The queue is full or too many connections are open: retry after `Retry-After` seconds"),
                "504": error_response("The negotiation ran past the time budget")
            }
        }},
        "/health": {"get": {
            "summary": "Whether the service is up, its threads, queue, models and limits",
            "responses": {"200": {"description": "Up", "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Health"}}}}}
        }},
        "/openapi.json": {"get": {
            "summary": "This document",
            "responses": {"200": {"description": "The OpenAPI document", "content": {"application/json": {"schema": {"type": "object"}}}}}
        }}
    })
}

/// The request's schemas: the request, a member, its route and manoeuvres, a perceived object.
fn request_schemas() -> Map<String, Value> {
    let limits = Limits::default();
    let (point, intent, model) = (point(), intent(), model());
    let roles: Map<String, Value> = ROLES.iter().map(|r| (r.to_string(), model.clone())).collect();
    object(json!({
    "NegotiateRequest": {
        "type": "object", "required": ["members"], "additionalProperties": false,
        "properties": {
            "members": {"type": "array", "minItems": 2, "maxItems": limits.max_members, "items": {"$ref": "#/components/schemas/Member"}},
            "objects": {"type": "array", "maxItems": limits.max_objects, "items": {"$ref": "#/components/schemas/Object"}, "description": "Objects the group perceives (each member is given them all, and the other members as CAVs)"},
            "method": {"type": "string", "default": "colmin", "enum": colmin_negotiate::METHODS, "description": "A model-driven method may carry a candidate count: colmin/k=2"},
            "models": {"oneOf": [model, {"type": "object", "additionalProperties": false, "properties": roles}], "default": "server", "description": "One model for every role, or per role (roles left out: `server`)"},
            "params": {"type": "object", "additionalProperties": false, "properties": {
                "negotiation": {"type": "object", "description": "Overrides of the negotiation parameters (tau, max_rounds, deep_after, candidates, w_safety, w_efficiency, w_consensus, esrm_pair_threshold, esrm_efficiency_threshold, rule_max_chars, efficiency_speed, feedback, candidate_plans, interim, apply, late_reversal, speaking, stop, late_rounds, states, late_hold, settled_safety; `states` and `late_hold` are the episode loop's and change nothing here: the service negotiates on the states it is sent): docs/configuration.md"},
                "embedded": {"type": "object", "description": "Overrides of the embedded model's parameters (self_priority_bias, feedback_compliance, rule_compliance, right_turn_penalty_s, lane_change_penalty_s, left_turn_penalty_s)"}
            }},
            "seed": {"type": "integer", "minimum": 0, "default": 0, "description": "Seeds the models' draws: the same request and seed give the same answer"},
            "budget_s": {"type": "number", "exclusiveMinimum": true, "minimum": 0, "maximum": limits.max_budget_s, "default": limits.max_budget_s, "description": "Time budget, seconds from arrival: model calls are not waited for beyond it, groups not reached are listed in `over_budget`"},
            "time": {"type": "number", "minimum": 0, "default": 0, "description": "Simulated time, seconds (the embedded model draws from it with the seed)"}
        }
    },
    "Member": {
        "type": "object", "required": ["name", "position", "heading", "speed", "route"], "additionalProperties": false,
        "properties": {
            "name": {"type": "string", "pattern": format!("^[A-Za-z0-9_-]{{1,{MAX_NAME_CHARS}}}$"), "description": "Unique in the group; what the models call it (cav1, cav2, ...)"},
            "position": point.clone(),
            "heading": {"type": "number", "description": "Radians, counter-clockwise from +x"},
            "speed": {"type": "number", "minimum": 0, "maximum": MAX_SPEED, "description": "m/s"},
            "intent": {"allOf": [intent.clone()], "description": "Its own speed intent; left out: colmin's predictor decides it from what the member perceives"},
            "direction": {"type": "string", "enum": names_of("direction"), "description": "Left out: from the route's manoeuvres near the member"},
            "route": {"$ref": "#/components/schemas/Route"},
            "waypoints": {"type": "array", "minItems": 2, "maxItems": limits.max_waypoints, "items": point.clone(), "description": "Its planned path at the planner's step (0.2 s); left out: planned by colmin from its intent"}
        }
    },
    "Route": {
        "type": "object", "required": ["points"], "additionalProperties": false,
        "properties": {
            "points": {"type": "array", "minItems": 2, "maxItems": limits.max_route_points, "items": point.clone(), "description": "The route's centre line from the member (or behind it) onwards; the member must be within 20 m of it"},
            "maneuvers": {"type": "array", "maxItems": limits.max_maneuvers, "items": {"$ref": "#/components/schemas/Maneuver"}}
        }
    },
    "Maneuver": {
        "type": "object", "required": ["kind", "s0", "s1"], "additionalProperties": false,
        "properties": {
            "kind": {"type": "string", "enum": names_of("maneuver")},
            "s0": {"type": "number", "minimum": 0, "description": "Start, metres along the route's points"},
            "s1": {"type": "number", "minimum": 0, "description": "End, metres along the route's points (not before s0)"}
        }
    },
    "Object": {
        "type": "object", "required": ["kind", "position"], "additionalProperties": false,
        "properties": {
            "kind": {"type": "string", "enum": names_of("kind")},
            "position": point.clone(),
            "heading": {"type": "number", "default": 0},
            "speed": {"type": "number", "minimum": 0, "maximum": MAX_SPEED, "default": 0},
            "length": {"type": "number", "minimum": 0.1, "maximum": 50, "description": "Default by kind: 4.9 (vehicle, static, cav), 1.8 (cyclist), 0.5 (pedestrian)"},
            "width": {"type": "number", "minimum": 0.1, "maximum": 10, "description": "Default by kind: 2.1, 0.6, 0.5"}
        }
    }
    }))
}

/// The answer's schemas: the answer, a member's, a conflict, a negotiation's record.
fn answer_schemas() -> Map<String, Value> {
    let (point, intent) = (point(), intent());
    object(json!({
    "Answer": {
        "type": "object", "required": ["method", "seed", "members", "plan", "conflicts", "negotiations"],
        "properties": {
            "method": {"type": "string"},
            "seed": {"type": "integer"},
            "members": {"type": "array", "items": {"$ref": "#/components/schemas/MemberAnswer"}},
            "plan": {"type": "object", "additionalProperties": intent.clone(), "description": "Each member's intent to drive, by name"},
            "conflicts": {"type": "array", "items": {"$ref": "#/components/schemas/Conflict"}},
            "negotiations": {"type": "array", "items": {"$ref": "#/components/schemas/NegotiationRecord"}},
            "stats": {"type": "object", "description": "The negotiations' process figures summed: rounds, converged, tokens, calls, critical path, fallbacks by role and reason, repairs"},
            "over_budget": {"type": "array", "items": {"type": "array", "items": {"type": "string"}}, "description": "Groups not negotiated: the time budget was spent before their turn"}
        }
    },
    "MemberAnswer": {
        "type": "object", "required": ["name", "own", "negotiated", "intent", "direction"],
        "properties": {
            "name": {"type": "string"},
            "own": intent.clone(),
            "negotiated": {"allOf": [intent.clone()], "description": "What the joint plan gives it (its own where no negotiation included it)"},
            "intent": {"allOf": [intent.clone()], "description": "What it should drive: the more careful of negotiated and own"},
            "direction": {"type": "string", "enum": names_of("direction")},
            "negotiation": {"type": "integer", "description": "Index in negotiations of the one that included it"}
        }
    },
    "Conflict": {
        "type": "object", "required": ["a", "b", "safety", "d_min", "time_s", "point"],
        "properties": {
            "a": {"type": "string"}, "b": {"type": "string"},
            "safety": {"type": "number", "description": "Pairwise safety 1/(1+exp(-2(d-3))), below 0.75"},
            "d_min": {"type": "number", "description": "Clearance between the bodies + 2.5 m at the closest approach"},
            "time_s": {"type": "number", "description": "Seconds to the closest approach"},
            "point": point
        }
    },
    "NegotiationRecord": {
        "type": "object", "required": ["time_s", "members", "initial", "plan", "min_safety", "transcript"],
        "description": "One negotiation, as in transcripts.jsonl (docs/commands.md#results-files)",
        "properties": {
            "time_s": {"type": "number"},
            "members": {"type": "array", "items": {"type": "string"}},
            "initial": {"type": "object", "additionalProperties": intent.clone()},
            "plan": {"type": "object", "additionalProperties": intent.clone()},
            "min_safety": {"type": "number"},
            "predicted": {"type": "object", "properties": {"safety": {"type": "number"}, "efficiency": {"type": "number"}}},
            "transcript": {"type": "object", "description": "Method-specific: rounds, proposals, candidates with their scores, feedback, guidance, repairs, accounting"}
        }
    }
    }))
}

/// The error body and `/health`.
fn service_schemas() -> Map<String, Value> {
    object(json!({
    "Error": {
        "type": "object", "required": ["error"],
        "properties": {"error": {"type": "object", "required": ["status", "message"], "properties": {
            "status": {"type": "integer"},
            "field": {"type": "string", "description": "The request field at fault, e.g. members[1].route.points[3]"},
            "message": {"type": "string"}
        }}}
    },
    "Health": {
        "type": "object", "required": ["status"],
        "properties": {
            "status": {"type": "string", "enum": ["ok"]},
            "version": {"type": "string"},
            "workers": {"type": "integer"}, "queue": {"type": "integer"}, "queued": {"type": "integer"},
            "connections": {"type": "integer"}, "served": {"type": "integer"}, "rejected": {"type": "integer"},
            "methods": {"type": "array", "items": {"type": "string"}},
            "models": {"type": "object", "additionalProperties": {"type": "string"}},
            "limits": {"type": "object"}
        }
    }
    }))
}

#[cfg(test)]
mod tests {
    /// The description of `params.negotiation` names every negotiation parameter there is.
    #[test]
    fn the_negotiation_parameters_description_names_every_parameter() {
        let doc = super::document().to_string();
        let params = serde_json::to_value(colmin_negotiate::NegotiationParams::default()).unwrap_or_default();
        let keys: Vec<&String> = params.as_object().map(|o| o.keys().collect()).unwrap_or_default();
        assert!(keys.len() > 10, "{keys:?}");
        let at = doc.find("Overrides of the negotiation parameters").expect("the description is in the document");
        let description = &doc[at..at + doc[at..].find("docs/configuration.md").unwrap_or(0)];
        for k in keys {
            assert!(description.contains(k.as_str()), "{k} is not in {description}");
        }
    }
}
