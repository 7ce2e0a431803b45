//! Structured output, negotiated with each server: the forms a server may accept a JSON schema
//! in ([`OutputForm`]), which of them a [`JsonMode`] allows and in what order, how a refusal is
//! recognised whatever its status code ([`format_refused`]), and what the client remembers per
//! server ([`FormState`]). Also the check of the usage a server reports ([`plausible_usage`]).
//!
//! The forms, in the order [`JsonMode::Auto`] tries them:
//! 1. `json_schema`: `response_format: {"type": "json_schema", "json_schema": {"name", "schema",
//!    "strict": true}}` (OpenAI, vLLM, SGLang, llama.cpp's own `llama-server`);
//! 2. `json_object`: `response_format: {"type": "json_object", "schema": ...}`
//!    (llama-cpp-python's server, which refuses the first with a 500 naming `response_format`);
//! 3. `guided_json`: a top-level `guided_json: <schema>` (vLLM's older extra parameter);
//! 4. `none`: the prompt alone asks for the JSON.
//!
//! A request a server refuses for its form is sent again at once in the next form; the first
//! form a server answers is remembered, and so is every form it refused by name, so later calls
//! go straight to the form that works.
//!
//! A server may also take a form and not constrain the answer: an older vLLM reads
//! `json_object` as plain JSON mode, the schema unread. So an answer in `json_object` that does
//! not fit the schema it was sent with ([`conforms`], from `colmin_llm::schema`; an answer cut off at `max_tokens` is no
//! evidence) is asked again once in `guided_json`, when the mode allows that and the server has
//! not refused it: if that answer fits, `json_object` is remembered as ignored
//! ([`FormState::ignored`]) and `guided_json` is the form from then on; if not (or the server
//! refuses `guided_json`), `json_object` is kept and not put to the test again
//! ([`JsonObjectVerdict`]). Only `json_object` is demoted this way: an odd answer under a form
//! that is known to constrain (`json_schema`, `guided_json`) is a model writing badly, not a
//! form ignored.

use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::{Mutex, MutexGuard};

use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

pub use colmin_llm::schema::{conforms, fits};
use colmin_llm::Usage;

/// How a request asks a server for schema-constrained JSON.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutputForm {
    /// `response_format` of type `json_schema` (OpenAI, vLLM, SGLang, llama.cpp's server).
    JsonSchema,
    /// `response_format` of type `json_object` with a `schema` (llama-cpp-python's server).
    JsonObject,
    /// vLLM's `guided_json` parameter.
    GuidedJson,
    /// Nothing: the prompt asks for JSON in words, the answer is not constrained.
    None,
}

impl OutputForm {
    /// Every form, in the order [`JsonMode::Auto`] tries them.
    pub const ALL: [OutputForm; 4] =
        [OutputForm::JsonSchema, OutputForm::JsonObject, OutputForm::GuidedJson, OutputForm::None];

    /// The name in configuration files and reports: `json_schema`, `json_object`,
    /// `guided_json`, `none`.
    pub fn as_str(self) -> &'static str {
        match self {
            OutputForm::JsonSchema => "json_schema",
            OutputForm::JsonObject => "json_object",
            OutputForm::GuidedJson => "guided_json",
            OutputForm::None => "none",
        }
    }

    /// Whether the answer comes back constrained to the schema.
    pub fn constrains(self) -> bool {
        self != OutputForm::None
    }

    fn index(self) -> u8 {
        match self {
            OutputForm::JsonSchema => 0,
            OutputForm::JsonObject => 1,
            OutputForm::GuidedJson => 2,
            OutputForm::None => 3,
        }
    }

    fn bit(self) -> u8 {
        1 << self.index()
    }

    /// Puts `schema` into a request `body` in this form (named `name` where the form names it).
    pub fn apply(self, body: &mut Value, name: &str, schema: &Value) {
        match self {
            OutputForm::JsonSchema => {
                body["response_format"] =
                    json!({"type": "json_schema", "json_schema": {"name": name, "schema": schema, "strict": true}})
            }
            OutputForm::JsonObject => {
                body["response_format"] = json!({"type": "json_object", "schema": capped_lengths(schema)})
            }
            OutputForm::GuidedJson => body["guided_json"] = schema.clone(),
            OutputForm::None => {}
        }
    }
}

/// The longest `maxLength` llama-cpp-python's server takes. Its JSON-schema converter writes a
/// string of at most n characters as n nested optional groups, and llama.cpp's grammar parser
/// stops at a nesting depth of 256: at `maxLength` 257 or more the grammar fails to parse and
/// the server process dies (a segmentation fault, llama-cpp-python 0.3.38; the deep
/// reflection's rule allows 300 characters).
pub const LLAMA_CPP_PYTHON_MAX_LENGTH: u64 = 256;

/// `schema` with every `maxLength` above [`LLAMA_CPP_PYTHON_MAX_LENGTH`] lowered to it, for
/// the `json_object` form (the answer may then be shorter than the schema elsewhere allows;
/// the parser accepts either).
pub fn capped_lengths(schema: &Value) -> Value {
    match schema {
        Value::Object(map) => Value::Object(
            map.iter()
                .map(|(k, v)| {
                    let v = match (k.as_str(), v.as_u64()) {
                        ("maxLength", Some(n)) if n > LLAMA_CPP_PYTHON_MAX_LENGTH => json!(LLAMA_CPP_PYTHON_MAX_LENGTH),
                        _ => capped_lengths(v),
                    };
                    (k.clone(), v)
                })
                .collect(),
        ),
        Value::Array(items) => Value::Array(items.iter().map(capped_lengths).collect()),
        other => other.clone(),
    }
}

/// Whether, and in which form, to ask the server for schema-constrained JSON.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JsonMode {
    /// Try the forms in order ([`OutputForm::ALL`]), falling back to none; remember what works.
    #[default]
    Auto,
    /// Never send a schema (the prompt still asks for JSON in words).
    Off,
    /// Try the constraining forms in order; a server that refuses them all is an error.
    Required,
    /// Only `response_format` of type `json_schema`; a refusal is an error.
    JsonSchema,
    /// Only `response_format` of type `json_object` with a schema; a refusal is an error.
    JsonObject,
    /// Only `guided_json`; a refusal is an error.
    GuidedJson,
}

impl JsonMode {
    /// Every mode.
    pub const ALL: [JsonMode; 6] = [
        JsonMode::Auto,
        JsonMode::Off,
        JsonMode::Required,
        JsonMode::JsonSchema,
        JsonMode::JsonObject,
        JsonMode::GuidedJson,
    ];

    /// The configuration name: `auto`, `off`, `required`, `json_schema`, `json_object`,
    /// `guided_json`.
    pub fn as_str(self) -> &'static str {
        match self {
            JsonMode::Auto => "auto",
            JsonMode::Off => "off",
            JsonMode::Required => "required",
            JsonMode::JsonSchema => "json_schema",
            JsonMode::JsonObject => "json_object",
            JsonMode::GuidedJson => "guided_json",
        }
    }

    /// The mode called `name`.
    pub fn parse(name: &str) -> Option<JsonMode> {
        JsonMode::ALL.into_iter().find(|m| m.as_str() == name.trim())
    }

    /// The forms this mode allows, in the order they are tried.
    pub fn forms(self) -> &'static [OutputForm] {
        use OutputForm::*;
        match self {
            JsonMode::Auto => &[JsonSchema, JsonObject, GuidedJson, None],
            JsonMode::Off => &[None],
            JsonMode::Required => &[JsonSchema, JsonObject, GuidedJson],
            JsonMode::JsonSchema => &[JsonSchema],
            JsonMode::JsonObject => &[JsonObject],
            JsonMode::GuidedJson => &[GuidedJson],
        }
    }
}

const UNKNOWN: u8 = u8::MAX;

/// What the client found out about whether a server honours the schema of the `json_object`
/// form (see the [module docs](self)).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum JsonObjectVerdict {
    /// Not put to the test yet: no `json_object` answer has failed its schema, or the test
    /// could not be finished (the `guided_json` request failed on the way).
    #[default]
    Untested,
    /// An answer that failed its schema was asked again in `guided_json` and that did no
    /// better (or was refused): `json_object` is kept, and not tested again.
    Kept,
    /// The `guided_json` answer fitted where `json_object`'s did not: `json_object` is ignored.
    Ignored,
}

/// What a client has learnt about one server's structured output: the form it answered, the
/// forms it refused by name, and the forms it took without constraining the answer.
#[derive(Debug)]
pub struct FormState {
    accepted: AtomicU8,
    refused: AtomicU8,
    ignored: AtomicU8,
    /// Held while `json_object` is put to the test, so that one call tests it and the calls
    /// that meet an unfitting answer meanwhile wait for the verdict.
    json_object: Mutex<JsonObjectVerdict>,
}

impl Default for FormState {
    fn default() -> Self {
        FormState {
            accepted: AtomicU8::new(UNKNOWN),
            refused: AtomicU8::new(0),
            ignored: AtomicU8::new(0),
            json_object: Mutex::new(JsonObjectVerdict::Untested),
        }
    }
}

impl FormState {
    /// The form the server last answered a request with a schema in; `None` until one was.
    pub fn accepted(&self) -> Option<OutputForm> {
        let i = self.accepted.load(Ordering::SeqCst);
        OutputForm::ALL.into_iter().find(|f| f.index() == i)
    }

    /// The forms the server refused by name.
    pub fn refused(&self) -> Vec<OutputForm> {
        let bits = self.refused.load(Ordering::SeqCst);
        OutputForm::ALL.into_iter().filter(|f| bits & f.bit() != 0).collect()
    }

    /// The forms the server took without constraining the answer to the schema (only ever
    /// `json_object`, see the [module docs](self)).
    pub fn ignored(&self) -> Vec<OutputForm> {
        let bits = self.ignored.load(Ordering::SeqCst);
        OutputForm::ALL.into_iter().filter(|f| bits & f.bit() != 0).collect()
    }

    /// Whether `form` was refused by name or found ignored.
    pub fn is_out(&self, form: OutputForm) -> bool {
        (self.refused.load(Ordering::SeqCst) | self.ignored.load(Ordering::SeqCst)) & form.bit() != 0
    }

    /// The form to try next among `forms`, skipping those refused or ignored (remembered, or
    /// `skip` in this call): the accepted one when it is allowed, else the first left.
    pub fn next(&self, forms: &[OutputForm], skip: u8) -> Option<OutputForm> {
        let out = self.refused.load(Ordering::SeqCst) | self.ignored.load(Ordering::SeqCst) | skip;
        let open = |f: &OutputForm| forms.contains(f) && out & f.bit() == 0;
        self.accepted().filter(open).or_else(|| forms.iter().copied().find(open))
    }

    /// Records that the server answered in `form` (unless `form` was found ignored: a call
    /// sent in it before that was found does not bring it back), and that the forms in
    /// `suspects` (refused without a reason in this call) were refused after all.
    pub fn answered(&self, form: OutputForm, suspects: u8) {
        if self.ignored.load(Ordering::SeqCst) & form.bit() == 0 {
            self.accepted.store(form.index(), Ordering::SeqCst);
        }
        self.refused.fetch_or(suspects, Ordering::SeqCst);
    }

    /// Records that the server refused `form` by name.
    pub fn refuse(&self, form: OutputForm) {
        self.refused.fetch_or(form.bit(), Ordering::SeqCst);
        let _ = self.accepted.compare_exchange(form.index(), UNKNOWN, Ordering::SeqCst, Ordering::SeqCst);
    }

    /// Records that the server takes `ignored` without constraining the answer, and that
    /// `instead` constrains it: `instead` is the accepted form from now on.
    pub fn ignore(&self, ignored: OutputForm, instead: OutputForm) {
        self.ignored.fetch_or(ignored.bit(), Ordering::SeqCst);
        self.accepted.store(instead.index(), Ordering::SeqCst);
    }

    /// The verdict on `json_object`, held: while a caller holds it, others wait.
    pub fn json_object_verdict(&self) -> MutexGuard<'_, JsonObjectVerdict> {
        self.json_object.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    /// `form`'s bit, for the `skip` and `suspects` sets of one call.
    pub fn bit(form: OutputForm) -> u8 {
        form.bit()
    }
}

/// How a server answered a request in some structured-output form that it did not take.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// The error names the form's field (`response_format`, `json_schema`, `guided_json`...):
    /// this server does not take it.
    Named,
    /// A 400 or 422 that names nothing: the form is suspect until another one works.
    Suspect,
}

/// Whether an error answer to a request carrying a structured-output form refuses that form:
/// a 400 or 422 (named or suspect), another 4xx or a 5xx whose body names the form's field
/// (llama-cpp-python answers an unknown `response_format` type with a 500 naming it). Key,
/// not-found, timeout and rate-limit statuses are never refusals.
pub fn format_refused(status: u16, body: &str) -> Option<Refusal> {
    let named = names_format(body);
    match status {
        401 | 403 | 404 | 408 | 429 => None,
        400 | 422 => Some(if named { Refusal::Named } else { Refusal::Suspect }),
        400..=599 if named => Some(Refusal::Named),
        _ => None,
    }
}

/// Whether an error body names a structured-output field.
pub fn names_format(body: &str) -> bool {
    let lower = body.to_ascii_lowercase();
    ["response_format", "json_schema", "json_object", "guided_json", "structured output"]
        .iter()
        .any(|w| lower.contains(w))
}

/// The slack over `max_tokens` a completion count may have (some servers count the end token).
const COMPLETION_SLACK: u64 = 4;

/// Whether the usage a server reports can be true of a request: at most `max_tokens` (plus a
/// little) completion tokens, and at most 4 times the prompt's own estimate `prompt_estimate`
/// (plus 512 tokens of chat template) prompt tokens. `Err` says what is impossible. (A count
/// below the estimate is not refused: a tokenizer with a larger vocabulary, or a server that
/// leaves out cached tokens, counts fewer; it is an inflated count that would swamp a sum.)
pub fn plausible_usage(usage: &Usage, max_tokens: u32, prompt_estimate: u64) -> Result<(), String> {
    let cap = u64::from(max_tokens) + COMPLETION_SLACK;
    if usage.completion_tokens > cap {
        return Err(format!("{} completion tokens for max_tokens = {max_tokens}", usage.completion_tokens));
    }
    let high = prompt_estimate.saturating_mul(4).saturating_add(512);
    if usage.prompt_tokens > high {
        return Err(format!(
            "{} prompt tokens for a prompt of about {prompt_estimate} (at most {high} expected)",
            usage.prompt_tokens
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refusals_are_recognised_by_name_whatever_the_status() {
        let llama_cpp_python = "1 validation error:\n  {'type': 'literal_error', 'loc': ('body', 'response_format', 'type'), 'msg': \"Input should be 'text' or 'json_object'\"";
        assert_eq!(format_refused(500, llama_cpp_python), Some(Refusal::Named));
        assert_eq!(format_refused(500, "CUDA out of memory"), None);
        assert_eq!(format_refused(400, "context too long"), Some(Refusal::Suspect));
        assert_eq!(format_refused(422, "guided_json: extra fields not permitted"), Some(Refusal::Named));
        assert_eq!(format_refused(409, "json_schema is not supported"), Some(Refusal::Named));
        assert_eq!(format_refused(409, "busy"), None);
        assert_eq!(format_refused(401, "response_format"), None);
        assert_eq!(format_refused(429, "response_format"), None);
    }

    #[test]
    fn the_state_skips_refused_forms_and_keeps_the_accepted_one() {
        let s = FormState::default();
        let auto = JsonMode::Auto.forms();
        assert_eq!(s.next(auto, 0), Some(OutputForm::JsonSchema));
        s.refuse(OutputForm::JsonSchema);
        assert_eq!(s.next(auto, 0), Some(OutputForm::JsonObject));
        assert_eq!(s.next(auto, FormState::bit(OutputForm::JsonObject)), Some(OutputForm::GuidedJson));
        s.answered(OutputForm::GuidedJson, FormState::bit(OutputForm::JsonObject));
        assert_eq!(s.accepted(), Some(OutputForm::GuidedJson));
        assert_eq!(s.refused(), [OutputForm::JsonSchema, OutputForm::JsonObject]);
        assert_eq!(s.next(auto, 0), Some(OutputForm::GuidedJson));
        // A forced mode tries only its form, and nothing once that is refused.
        assert_eq!(s.next(JsonMode::JsonSchema.forms(), 0), None);
        s.refuse(OutputForm::GuidedJson);
        assert_eq!(s.accepted(), None);
        assert_eq!(s.next(auto, 0), Some(OutputForm::None));
        assert_eq!(s.next(JsonMode::Required.forms(), 0), None);
        for m in JsonMode::ALL {
            assert_eq!(JsonMode::parse(m.as_str()), Some(m));
        }
    }

    #[test]
    fn an_ignored_form_is_skipped_and_not_brought_back_by_a_late_answer() {
        let s = FormState::default();
        let auto = JsonMode::Auto.forms();
        s.refuse(OutputForm::JsonSchema);
        s.answered(OutputForm::JsonObject, 0);
        assert_eq!(s.next(auto, 0), Some(OutputForm::JsonObject));
        s.ignore(OutputForm::JsonObject, OutputForm::GuidedJson);
        assert_eq!((s.accepted(), s.ignored()), (Some(OutputForm::GuidedJson), vec![OutputForm::JsonObject]));
        assert_eq!(s.refused(), [OutputForm::JsonSchema], "ignored is not refused");
        assert!(s.is_out(OutputForm::JsonObject) && s.is_out(OutputForm::JsonSchema));
        assert!(!s.is_out(OutputForm::GuidedJson));
        // A call sent in json_object before it was found ignored answers late.
        s.answered(OutputForm::JsonObject, 0);
        assert_eq!(s.accepted(), Some(OutputForm::GuidedJson));
        assert_eq!(s.next(auto, 0), Some(OutputForm::GuidedJson));
        assert_eq!(s.next(JsonMode::JsonObject.forms(), 0), None);
        assert_eq!(*s.json_object_verdict(), JsonObjectVerdict::Untested);
    }

    #[test]
    fn forms_put_the_schema_where_each_dialect_reads_it() {
        let schema = json!({"type": "object"});
        let mut b = json!({});
        OutputForm::JsonObject.apply(&mut b, "consensus", &schema);
        assert_eq!(b, json!({"response_format": {"type": "json_object", "schema": {"type": "object"}}}));
        let mut b = json!({});
        OutputForm::GuidedJson.apply(&mut b, "consensus", &schema);
        assert_eq!(b, json!({"guided_json": {"type": "object"}}));
        let mut b = json!({});
        OutputForm::None.apply(&mut b, "consensus", &schema);
        assert_eq!(b, json!({}));
    }

    #[test]
    fn impossible_usage_is_caught() {
        let u = |p, c| Usage { prompt_tokens: p, completion_tokens: c };
        assert!(plausible_usage(&u(120, 80), 256, 100).is_ok());
        assert!(plausible_usage(&u(120, 260), 256, 100).is_ok(), "an end token over the cap is fine");
        assert!(plausible_usage(&u(120, 72_750_145), 256, 100).unwrap_err().contains("completion"));
        assert!(plausible_usage(&u(5_000_000, 10), 256, 100).unwrap_err().contains("prompt"));
        assert!(plausible_usage(&u(3, 10), 256, 1000).is_ok(), "fewer is possible");
    }
}
