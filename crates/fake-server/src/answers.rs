//! The competent answers: the chat-completions request read as typed data ([`ChatCompletion`]),
//! and the embedded model's answer on its messages ([`answer`]: the embedded model decodes the
//! prompt with the negotiation's own decoder, [`colmin_negotiate::prompts::decode`], as it does
//! in process), with [`competent_params`]. So the fake server follows the embedded model's
//! rules (one priority rule: ETA plus a class penalty, one ESRM rule set), on what the prompt
//! says. Also the competent answer spoilt in repairable ways ([`wrong_ids`]).

use colmin_drive::SpeedIntent;
use colmin_llm::Role;
use colmin_negotiate::context::RoleContext;
use colmin_negotiate::prompts::{decode, PromptView};
use colmin_negotiate::{EmbeddedModel, EmbeddedParams};
use colmin_openai::PROBE_MARKER;
use serde::Deserialize;
use serde_json::{json, Value};

/// A chat-completions request body, as far as the fake server reads it (other fields, such as
/// the sampling settings, are ignored).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct ChatCompletion {
    /// The model asked for.
    #[serde(default)]
    pub model: String,
    /// The conversation.
    #[serde(default)]
    pub messages: Vec<ChatMessage>,
    /// The answer's format (a JSON schema, when the client sends one).
    #[serde(default)]
    pub response_format: Option<ResponseFormat>,
}

/// One message of a [`ChatCompletion`].
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct ChatMessage {
    /// `system`, `user` or `assistant`.
    pub role: String,
    /// Its text (`null` reads as empty).
    #[serde(default)]
    pub content: Option<String>,
}

/// A [`ChatCompletion`]'s `response_format`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct ResponseFormat {
    /// `json_schema`'s name: the role, as colmin's client names its schemas.
    #[serde(default)]
    pub json_schema: Option<NamedSchema>,
}

/// The name of a [`ResponseFormat`]'s schema.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct NamedSchema {
    /// The schema's name.
    #[serde(default)]
    pub name: Option<String>,
}

impl ChatCompletion {
    /// The text of the first message with `role` (`system`, `user`), or "".
    pub fn message(&self, role: &str) -> &str {
        self.messages.iter().find(|m| m.role == role).and_then(|m| m.content.as_deref()).unwrap_or_default()
    }

    /// The name of the answer's schema, if the request has one.
    pub fn schema_name(&self) -> Option<&str> {
        self.response_format.as_ref()?.json_schema.as_ref()?.name.as_deref()
    }
}

/// What a request gets when nothing goes wrong.
#[derive(Debug, Clone, PartialEq)]
pub struct Answer {
    /// The negotiation role it is for: decoded from the prompt, else the schema's name; `None`
    /// for anything else (`colmin doctor`'s probes, a person with curl).
    pub role: Option<Role>,
    /// The answer, as the JSON its role asks for.
    pub value: Value,
}

/// The competent answer to a request with these messages: the embedded model's (every vehicle
/// following the traffic rules) on the decoded prompt, with K distinct candidates; a probe's
/// JSON object to a `colmin doctor` probe; `{"ok": true}` to anything else.
pub fn answer(system: &str, user: &str, schema_name: Option<&str>) -> Answer {
    match decode(system, user) {
        Ok(view) => Answer { role: Some(view.role()), value: competent(&view) },
        Err(_) => {
            let probe = user.contains(PROBE_MARKER);
            let role = if probe { None } else { Role::ALL.into_iter().find(|r| Some(r.as_str()) == schema_name) };
            Answer { role, value: other(system, user) }
        }
    }
}

/// The most candidates an answer is padded to (the negotiation asks for at most 8).
const MAX_CANDIDATES: usize = 64;

/// The embedded model's parameters for a competent server: no vehicle claims a priority it has
/// not, and every vehicle follows feedback and rules. With these, no answer depends on a draw,
/// so the request's seed does not matter.
pub fn competent_params() -> EmbeddedParams {
    EmbeddedParams {
        self_priority_bias: 0.0,
        feedback_compliance: 1.0,
        rule_compliance: 1.0,
        ..EmbeddedParams::default()
    }
}

/// The embedded model's answer on what the prompt says, every vehicle following the rules.
fn competent(view: &PromptView) -> Value {
    let mut value = EmbeddedModel::new(competent_params()).answer(&view.context, 0);
    if let RoleContext::Candidates { members, k, .. } = &view.context {
        let ids: Vec<&str> = members.iter().map(|m| m.id.as_str()).collect();
        pad_candidates(&mut value, &ids, (*k).min(MAX_CANDIDATES));
    }
    value
}

/// Adds distinct plans to a candidates answer until it has `k` (the embedded model may find
/// fewer, which the client records as a repair): every combination of intents in turn.
fn pad_candidates(value: &mut Value, ids: &[&str], k: usize) {
    let Some(list) = value.get_mut("candidates").and_then(Value::as_array_mut) else { return };
    let combinations = 4u64.checked_pow(ids.len() as u32).unwrap_or(u64::MAX);
    let mut c = 0u64;
    while list.len() < k && c < combinations {
        let mut x = c;
        let plan: serde_json::Map<String, Value> = ids
            .iter()
            .map(|id| {
                let intent = SpeedIntent::ALL[(x % 4) as usize];
                x /= 4;
                (id.to_string(), json!(intent.as_str()))
            })
            .collect();
        let plan = Value::Object(plan);
        if !list.iter().any(|c| c["plan"] == plan) {
            list.push(json!({"plan": plan, "reason": "another combination"}));
        }
        c += 1;
    }
}

/// `colmin doctor`'s probe asks for an exact JSON object: that; anything else gets `{"ok": true}`.
fn other(system: &str, user: &str) -> Value {
    [user, system]
        .iter()
        .find_map(|t| t.split_once(PROBE_MARKER).and_then(|(_, rest)| serde_json::from_str(rest.trim()).ok()))
        .unwrap_or_else(|| json!({"ok": true}))
}

/// The competent answer spoilt as [`Fault::WrongIds`](crate::Fault::WrongIds): unknown
/// vehicles, illegal intents, out-of-range values, in a form the negotiation can still repair.
pub fn wrong_ids(role: Option<Role>, answer: &Value) -> Value {
    let mut v = answer.clone();
    let ghost = "ghost9";
    match role {
        Some(Role::Negotiator) => {
            if let Some(list) = v.get_mut("messages").and_then(Value::as_array_mut) {
                let n = list.len();
                for (i, m) in list.iter_mut().enumerate() {
                    if let Some(others) = m.get_mut("others").and_then(Value::as_object_mut) {
                        if i == 0 {
                            if let Some((_, x)) = others.iter_mut().next() {
                                *x = json!("FLY");
                            }
                        }
                        others.insert(ghost.into(), json!("STOP"));
                    }
                    if n > 1 && i == n - 1 {
                        m["my_intent"] = json!("REVERSE");
                    }
                }
            }
        }
        Some(Role::Candidates) => {
            if let Some(list) = v.get_mut("candidates").and_then(Value::as_array_mut) {
                for (i, c) in list.iter_mut().enumerate() {
                    // A bare plan (the negotiation's form), or one under `plan` (the older).
                    let plan = if c.get("plan").is_some_and(Value::is_object) { c.get_mut("plan") } else { Some(c) };
                    if let Some(plan) = plan.and_then(Value::as_object_mut) {
                        if i == 0 {
                            if let Some((_, x)) = plan.iter_mut().next() {
                                *x = json!("TELEPORT");
                            }
                        }
                        plan.insert(ghost.into(), json!("FASTER"));
                    }
                }
            }
        }
        Some(Role::Consensus) => {
            if let Some(first) = v.get_mut("scores").and_then(Value::as_array_mut).and_then(|l| l.first_mut()) {
                first["score"] = json!("140");
            }
        }
        Some(Role::ShallowReflection) => {
            v = json!({"feedback": [format!("vehicles {ghost} and cav0 may conflict: one should yield"), 7]});
        }
        Some(Role::DeepReflection) => {
            let rule = v.get("new_rule").and_then(Value::as_str).unwrap_or_default().to_string();
            v["new_rule"] = json!(format!("{ghost} must yield to everyone. {rule} {}", "Repeat it. ".repeat(40)));
        }
        None => {
            v = json!({"ok": "maybe", ghost: true});
        }
    }
    v
}
