//! [`doctor`]: checks that an OpenAI-compatible server is usable for every negotiation role,
//! and says in one line what is wrong when it is not.
//!
//! It lists the server's models (`GET /models`), then sends each [`Role`] a tiny probe (a
//! prompt asking for `{"ok": true}`, with a tiny JSON schema), timing it and checking that the
//! answer is JSON ([`extract_json`]) and whether the server took the schema
//! (and in which structured-output form, [`crate::forms`]). Failures are retried at most once
//! (whatever `max_retries` says), and the probes are skipped when the listing shows the server
//! is unreachable or refuses the key, so a dead server is diagnosed in seconds. The report's
//! [`Display`](fmt::Display) is its detail lines; [`DoctorReport::problem`] is the one line
//! that says what is wrong (the command-line tool prints it once, as its error), and the
//! structured-output forms the server refused are a line of their own.
//! [`doctor_each_endpoint`] checks each of a configuration's base URLs on its own (a client of
//! several fails over, which would hide a dead one).
//! [`crate::profile()`] measures a server's latency profile.
//!
//! ```
//! use colmin_openai::testserver::{FakeReply, FakeServer};
//! use colmin_openai::{doctor, ServerConfig};
//!
//! let server = FakeServer::start(|request| match request.path.as_str() {
//!     "/v1/models" => FakeReply::models(&["tiny"]),
//!     _ => FakeReply::chat("{\"ok\": true}"),
//! });
//! let report = doctor(&ServerConfig::new(server.url(), "tiny"));
//! assert_eq!(report.problem(), None);
//! assert_eq!(report.probes.len(), 5);
//! println!("{report}");
//! ```

use std::fmt;
use std::time::Instant;

use serde::{Deserialize, Serialize};
use serde_json::json;

use crate::client::{BaseUrls, OutputForm, ServerConfig, ServerError, ServerErrorKind, ServerModel};
use colmin_llm::{extract_json, ChatRequest, Message, Role, SamplingParams, Usage, UsageSource};

/// What one probe got back.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProbeAnswer {
    /// The text the model wrote.
    pub text: String,
    /// Tokens used.
    pub usage: Usage,
    /// Where the token counts came from.
    pub usage_source: UsageSource,
    /// The model that answered, as the server named it.
    pub model: String,
    /// Whether [`extract_json`] found a JSON value in the text.
    pub parsed_json: bool,
}

/// One role's probe.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Probe {
    /// The role probed.
    pub role: Role,
    /// How long the request took, retries included, in milliseconds.
    pub latency_ms: f64,
    /// The answer, or why there was none.
    pub outcome: Result<ProbeAnswer, ServerError>,
    /// Whether the server constrains answers to a schema, as known after this probe (`None`:
    /// not known; `json_mode = "off"` never sends one).
    pub json_mode: Option<bool>,
    /// The structured-output form the server answered in, as known after this probe.
    pub form: Option<OutputForm>,
}

/// What [`doctor`] found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DoctorReport {
    /// The base URL checked.
    pub base_url: String,
    /// The model configured.
    pub model: String,
    /// The name of the API key's environment variable.
    pub api_key_env: String,
    /// Whether that variable is set (to something non-empty).
    pub api_key_set: bool,
    /// Why the configuration is unusable, if it is (then nothing was sent).
    pub config_error: Option<String>,
    /// The models the server lists, or why they could not be listed; `None` if not asked.
    pub models: Option<Result<Vec<String>, ServerError>>,
    /// How long listing the models took, in milliseconds.
    pub models_latency_ms: f64,
    /// One probe per role, in [`Role::ALL`] order; empty when they were skipped.
    pub probes: Vec<Probe>,
    /// The structured-output forms the server refused by name during the probes (in
    /// [`OutputForm::ALL`] order); empty when it refused none.
    #[serde(default)]
    pub refused_forms: Vec<OutputForm>,
    /// The forms the server took without constraining the answer (`json_object` read as plain
    /// JSON mode, found when `guided_json`'s answer fitted where its did not); empty when none.
    #[serde(default)]
    pub ignored_forms: Vec<OutputForm>,
}

/// What a probe says just before the JSON object it asks for (a server that recognises probes,
/// such as the fault-injecting fake server, answers them with that object).
pub const PROBE_MARKER: &str = "Reply with exactly this JSON object and nothing else:";

/// A probe request for `role`: asks for `{"ok": true}` with a matching schema.
pub fn probe_request(role: Role) -> ChatRequest {
    let mut request = ChatRequest::new(
        role,
        vec![
            Message::system(format!("You are the {role} of a negotiation between vehicles. Answer with JSON only.")),
            Message::user(format!("This is a connectivity check. {PROBE_MARKER} {{\"ok\": true}}")),
        ],
    )
    .with_sampling(SamplingParams { temperature: 0.0, top_p: 1.0, max_tokens: 32, seed: Some(0) });
    request.response_schema = Some(
        json!({
            "type": "object",
            "properties": {"ok": {"type": "boolean"}},
            "required": ["ok"],
            "additionalProperties": false
        })
        .into(),
    );
    request
}

fn millis(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1000.0
}

/// Checks the server `config` points at for every role (see the [module docs](self)).
pub fn doctor(config: &ServerConfig) -> DoctorReport {
    doctor_roles(config, &Role::ALL)
}

/// Checks the server `config` points at for `roles` (one probe each, in that order): what a
/// run's configuration uses it for.
pub fn doctor_roles(config: &ServerConfig, roles: &[Role]) -> DoctorReport {
    let mut report = DoctorReport {
        base_url: config.base().to_string(),
        model: config.model.clone(),
        api_key_env: config.api_key_env.clone(),
        api_key_set: config.api_key_set(),
        config_error: None,
        models: None,
        models_latency_ms: 0.0,
        probes: Vec::new(),
        refused_forms: Vec::new(),
        ignored_forms: Vec::new(),
    };
    let mut patient = config.clone();
    patient.max_retries = patient.max_retries.min(1);
    let model = match ServerModel::build(patient) {
        Ok(model) => model,
        Err(e) => {
            report.config_error = Some(e.message);
            return report;
        }
    };
    let start = Instant::now();
    let models = model.list_models_detailed();
    report.models_latency_ms = millis(start);
    let hopeless = matches!(
        &models,
        Err(e) if matches!(e.kind, ServerErrorKind::Unreachable | ServerErrorKind::Timeout | ServerErrorKind::Unauthorized)
    );
    report.models = Some(models);
    if hopeless {
        return report;
    }
    for &role in roles {
        let request = probe_request(role);
        let start = Instant::now();
        let outcome = model.chat_detailed(&request).map(|r| ProbeAnswer {
            parsed_json: extract_json(&r.text).is_ok(),
            text: r.text,
            usage: r.usage,
            usage_source: r.usage_source,
            model: r.model,
        });
        report.probes.push(Probe {
            role,
            latency_ms: millis(start),
            outcome,
            json_mode: model.json_mode_supported(),
            form: model.output_form(),
        });
    }
    report.refused_forms = model.refused_forms();
    report.ignored_forms = model.ignored_forms();
    report
}

/// [`doctor_roles`] for each of the base URLs `config` lists, on its own (a configuration of
/// that URL alone): one report per URL, in the configuration's order. A client of several
/// endpoints fails over from a dead one to a live one, so only this shows each endpoint's
/// state.
pub fn doctor_each_endpoint(config: &ServerConfig, roles: &[Role]) -> Vec<DoctorReport> {
    let urls = config.base_url.all();
    if urls.len() < 2 {
        return vec![doctor_roles(config, roles)];
    }
    urls.into_iter()
        .map(|url| doctor_roles(&ServerConfig { base_url: BaseUrls::One(url.to_string()), ..config.clone() }, roles))
        .collect()
}

/// `text` on one line, at most `n` characters.
fn short(text: &str, n: usize) -> String {
    let line = text.split_whitespace().collect::<Vec<_>>().join(" ");
    match line.char_indices().nth(n) {
        Some((i, _)) => format!("{}...", &line[..i]),
        None => line,
    }
}

impl DoctorReport {
    /// The models listed, if the listing worked.
    pub fn listed(&self) -> Option<&[String]> {
        match &self.models {
            Some(Ok(list)) => Some(list),
            _ => None,
        }
    }

    /// The structured-output form the server answered the probes in (the last probe's).
    pub fn form(&self) -> Option<OutputForm> {
        self.probes.iter().rev().find_map(|p| p.form)
    }

    /// Every error met, the listing's first.
    fn errors(&self) -> impl Iterator<Item = &ServerError> {
        let listing = match &self.models {
            Some(Err(e)) => Some(e),
            _ => None,
        };
        listing.into_iter().chain(self.probes.iter().filter_map(|p| p.outcome.as_ref().err()))
    }

    /// What is wrong, in one line; `None` when every probe got a JSON answer.
    ///
    /// In order: an invalid configuration; an unreachable or silent server (with the URL); a
    /// refused API key (naming its variable); an unknown model (with up to 5 of the ids the
    /// server lists) or a wrong base URL; any other failed probe; answers that are not JSON.
    pub fn problem(&self) -> Option<String> {
        if let Some(e) = &self.config_error {
            return Some(e.clone());
        }
        let url = &self.base_url;
        if let Some(e) = self.errors().find(|e| e.kind == ServerErrorKind::Unreachable) {
            return Some(format!("cannot reach the server at {url}: {}", e.message));
        }
        if let Some(e) = self.errors().find(|e| e.kind == ServerErrorKind::Timeout) {
            return Some(format!("the server at {url} does not answer in time: {}", e.message));
        }
        if self.errors().any(|e| e.kind == ServerErrorKind::Unauthorized) {
            let status = self.errors().find_map(|e| e.status).filter(|s| *s == 403).unwrap_or(401);
            let state = if self.api_key_set { "it is set, but the server refuses it" } else { "it is not set" };
            return Some(format!("{status}: the server wants an API key: check ${} ({state})", self.api_key_env));
        }
        let probe_404 = self.probes.iter().any(|p| matches!(&p.outcome, Err(e) if e.kind == ServerErrorKind::NotFound));
        if probe_404 {
            return Some(match self.listed() {
                Some(list) if !list.contains(&self.model) => {
                    let shown: Vec<&str> = list.iter().take(5).map(String::as_str).collect();
                    let more = if list.len() > 5 { format!(" (and {} more)", list.len() - 5) } else { String::new() };
                    if shown.is_empty() {
                        format!("unknown model `{}`: the server at {url} lists no models", self.model)
                    } else {
                        format!("unknown model `{}`: the server at {url} has {}{more}", self.model, shown.join(", "))
                    }
                }
                Some(_) => format!(
                    "the server at {url} lists model `{}` but has no chat/completions endpoint there: wrong base URL?",
                    self.model
                ),
                None => format!(
                    "nothing found at {url}: unknown model `{}` or wrong base URL (it usually ends in /v1)",
                    self.model
                ),
            });
        }
        if let Some(p) = self.probes.iter().find(|p| p.outcome.is_err()) {
            if let Err(e) = &p.outcome {
                return Some(format!("the {} probe failed: {}", p.role, e.message));
            }
        }
        if let Some(p) = self.probes.iter().find(|p| matches!(&p.outcome, Ok(a) if !a.parsed_json)) {
            if let Ok(a) = &p.outcome {
                return Some(format!(
                    "the model's answers are not JSON (the {} probe got: \"{}\")",
                    p.role,
                    short(&a.text, 80)
                ));
            }
        }
        None
    }
}

impl fmt::Display for DoctorReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let key = if self.api_key_set { "set" } else { "not set" };
        writeln!(f, "server  {}", self.base_url)?;
        writeln!(f, "model   {}", self.model)?;
        writeln!(f, "api key ${} ({key})", self.api_key_env)?;
        if let Some(e) = &self.config_error {
            writeln!(f, "config  {e}")?;
        }
        match &self.models {
            None => {}
            Some(Ok(list)) => {
                let shown: Vec<&str> = list.iter().take(8).map(String::as_str).collect();
                let more = if list.len() > 8 { format!(", ... ({} in all)", list.len()) } else { String::new() };
                let listed = if list.contains(&self.model) { "" } else { "; the configured model is not among them" };
                writeln!(
                    f,
                    "models  {} listed in {:.0} ms: {}{more}{listed}",
                    list.len(),
                    self.models_latency_ms,
                    shown.join(", ")
                )?;
            }
            Some(Err(e)) => writeln!(f, "models  not listed ({:.0} ms): {}", self.models_latency_ms, e.message)?,
        }
        if self.probes.is_empty() && self.models.is_some() && self.config_error.is_none() {
            writeln!(f, "probes  skipped")?;
        }
        if !self.refused_forms.is_empty() || !self.ignored_forms.is_empty() {
            let names = |forms: &[OutputForm]| forms.iter().map(|f| f.as_str()).collect::<Vec<_>>().join(", ");
            let mut parts = Vec::new();
            if !self.refused_forms.is_empty() {
                parts.push(format!("refused {}", names(&self.refused_forms)));
            }
            if !self.ignored_forms.is_empty() {
                parts.push(format!("ignored {}", names(&self.ignored_forms)));
            }
            if let Some(form) = self.form() {
                parts.push(format!("answered in {}", form.as_str()));
            }
            writeln!(f, "forms   {}", parts.join("; "))?;
        }
        for p in &self.probes {
            let json_mode = match p.form {
                Some(form) => format!("structured output {}", form.as_str()),
                None => "structured output not tried".to_string(),
            };
            match &p.outcome {
                Ok(a) => writeln!(
                    f,
                    "probe   {:<18} {:>7.0} ms  {:<24}  {}  {json_mode}  \"{}\"",
                    p.role.as_str(),
                    p.latency_ms,
                    format!(
                        "{}+{} tokens ({})",
                        a.usage.prompt_tokens,
                        a.usage.completion_tokens,
                        a.usage_source.as_str()
                    ),
                    if a.parsed_json { "JSON ok " } else { "not JSON" },
                    short(&a.text, 40)
                )?,
                Err(e) => {
                    writeln!(f, "probe   {:<18} {:>7.0} ms  failed: {}", p.role.as_str(), p.latency_ms, e.message)?
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testserver::{config_for, Dialect, FakeReply, FakeServer, MODEL};

    #[test]
    fn invalid_configuration_is_reported_without_sending() {
        let report = doctor(&ServerConfig::new("localhost:8000", "m"));
        assert!(report.models.is_none());
        assert!(report.problem().unwrap_or_default().contains("http://"));
        assert!(report.to_string().contains("config"));
    }

    #[test]
    fn probe_requests_have_a_schema() {
        for role in Role::ALL {
            let r = probe_request(role);
            assert_eq!(r.role, role);
            assert!(r.response_schema.is_some());
            assert!(r.last_user_text().unwrap_or_default().contains("{\"ok\": true}"));
        }
    }

    /// A server of `dialect` answering `{"ok": true}` (or refusing the form as it does).
    fn dialect_server(dialect: Dialect) -> FakeServer {
        FakeServer::start(move |req| {
            if req.path == "/v1/models" {
                return FakeReply::models(&[MODEL]);
            }
            match dialect.judge(&req.body) {
                Ok(_) => FakeReply::chat("{\"ok\": true}"),
                Err(refusal) => refusal,
            }
        })
    }

    #[test]
    fn refused_forms_are_reported_with_the_form_answered_in() {
        // llama-cpp-python's server refuses `json_schema` (a 500 naming `response_format`) and
        // takes `json_object`.
        let server = dialect_server(Dialect::LlamaCppPython);
        let report = doctor(&config_for(&server.url()));
        assert_eq!(report.problem(), None, "{report}");
        assert_eq!(report.refused_forms, [OutputForm::JsonSchema]);
        let text = report.to_string();
        let lines: Vec<&str> = text.lines().filter(|l| l.starts_with("forms ")).collect();
        assert_eq!(lines, ["forms   refused json_schema; answered in json_object"], "{text}");
        // Kept through JSON, and a report written before the field existed still reads.
        let json = serde_json::to_value(&report).expect("a report serialises");
        assert_eq!(json["refused_forms"], serde_json::json!(["json_schema"]));
        let mut old = json.clone();
        old.as_object_mut().expect("an object").remove("refused_forms");
        let read: DoctorReport = serde_json::from_value(old).expect("an older report reads");
        assert!(read.refused_forms.is_empty());
        // A server that takes the first form refuses nothing, and no line says otherwise.
        let server = dialect_server(Dialect::OpenAi);
        let report = doctor(&config_for(&server.url()));
        assert!(report.refused_forms.is_empty());
        assert!(!report.to_string().contains("forms "), "{report}");
    }

    #[test]
    fn a_form_the_server_ignores_is_reported_beside_the_refused_ones() {
        // An older vLLM: `json_schema` is a 400, `json_object` is plain JSON mode (here its
        // answer breaks the schema), `guided_json` constrains.
        let server = FakeServer::start(|req| {
            if req.path == "/v1/models" {
                return FakeReply::models(&[MODEL]);
            }
            match Dialect::GuidedJsonOnly.judge(&req.body) {
                Ok(true) => FakeReply::chat("{\"ok\": true}"),
                Ok(false) => FakeReply::chat("{\"ok\": \"yes\"}"),
                Err(refusal) => refusal,
            }
        });
        let report = doctor(&config_for(&server.url()));
        assert_eq!(report.problem(), None, "{report}");
        assert_eq!(report.refused_forms, [OutputForm::JsonSchema]);
        assert_eq!(report.ignored_forms, [OutputForm::JsonObject]);
        assert_eq!(report.form(), Some(OutputForm::GuidedJson));
        let text = report.to_string();
        let lines: Vec<&str> = text.lines().filter(|l| l.starts_with("forms ")).collect();
        assert_eq!(lines, ["forms   refused json_schema; ignored json_object; answered in guided_json"], "{text}");
        let json = serde_json::to_value(&report).expect("a report serialises");
        let mut old = json.clone();
        old.as_object_mut().expect("an object").remove("ignored_forms");
        let read: DoctorReport = serde_json::from_value(old).expect("an older report reads");
        assert!(read.ignored_forms.is_empty());
    }

    #[test]
    fn each_endpoint_is_checked_on_its_own() {
        let live = dialect_server(Dialect::OpenAi);
        let dead = {
            let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("a free port");
            let port = listener.local_addr().expect("its address").port();
            format!("http://127.0.0.1:{port}/v1")
        };
        let mut config = config_for(&live.url());
        config.base_url = BaseUrls::Many(vec![live.url(), format!("{dead}/")]);
        // Together, failover hides the dead one...
        assert_eq!(doctor_roles(&config, &[Role::Negotiator, Role::Consensus]).problem(), None);
        // ... on its own, it is found, and named.
        let reports = doctor_each_endpoint(&config, &[Role::Negotiator, Role::Consensus]);
        let urls: Vec<&str> = reports.iter().map(|r| r.base_url.as_str()).collect();
        assert_eq!(urls, [live.url(), dead.clone()]);
        assert_eq!(reports[0].problem(), None, "{}", reports[0]);
        let problem = reports[1].problem().unwrap_or_default();
        assert!(problem.contains("cannot reach") && problem.contains(&dead), "{problem}");
        // One URL: one report, as before.
        assert_eq!(doctor_each_endpoint(&config_for(&live.url()), &[Role::Negotiator]).len(), 1);
    }
}
