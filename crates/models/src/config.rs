//! Which model answers each negotiation role, as the configuration file's `[models]` section
//! says: [`ModelSpec`] for one role, [`ModelsConfig`] for the five, with the checks that name
//! the role whose model is wrong.

use colmin_local::LocalConfig;
use colmin_openai::ServerConfig;

/// One role's model: `"embedded"` (the rule-based default), a built-in reference model
/// (`"builtin:random"`, `"builtin:aggressive"`, `"builtin:timid"`: [`colmin_negotiate::reference`];
/// `"builtin:embedded"` is `"embedded"`), `"local:PATH.gguf"` (a GGUF model run in-process), an OpenAI-compatible server (a table with `base_url`, `model` and the
/// client settings of [`ServerConfig`]), or a GGUF model with settings (a table with `gguf` and
/// the settings of [`LocalConfig`]).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(untagged)]
pub enum ModelSpec {
    /// `"embedded"`, `"builtin:NAME"` or `"local:PATH.gguf"`.
    Named(String),
    /// An OpenAI-compatible server.
    Server(ServerConfig),
    /// A GGUF model run in-process, with its settings.
    Local(LocalConfig),
}

impl Default for ModelSpec {
    fn default() -> Self {
        ModelSpec::Named("embedded".into())
    }
}

impl ModelSpec {
    /// A short description for messages and summaries (never a key).
    pub fn describe(&self) -> String {
        match self {
            ModelSpec::Named(n) => n.clone(),
            ModelSpec::Server(c) => format!("{} at {}", c.model, c.base_url),
            ModelSpec::Local(c) => format!("local:{}", c.gguf.display()),
        }
    }

    /// The built-in model this names, by its name after `builtin:` (`embedded` for
    /// `"embedded"` and `"builtin:embedded"`, `random`, `aggressive`, `timid`); `None` for any
    /// other model.
    pub fn builtin(&self) -> Option<&'static str> {
        match self {
            ModelSpec::Named(n) => builtin(n),
            _ => None,
        }
    }

    /// The settings of a GGUF model, written either way (`"local:PATH"` or a `gguf` table).
    pub fn local(&self) -> Option<LocalConfig> {
        match self {
            ModelSpec::Named(n) => n.strip_prefix("local:").map(LocalConfig::new),
            ModelSpec::Local(c) => Some(c.clone()),
            ModelSpec::Server(_) => None,
        }
    }
}

/// The built-in models, by the name they take after `builtin:`.
pub const BUILTIN: [&str; 4] = ["embedded", "random", "aggressive", "timid"];

/// The built-in model `name` names (`"embedded"`, or `"builtin:"` and one of [`BUILTIN`]), as
/// its name after `builtin:`; `None` for any other name.
///
/// ```
/// assert_eq!(colmin_models::config::builtin("builtin:timid"), Some("timid"));
/// assert_eq!(colmin_models::config::builtin("embedded"), Some("embedded"));
/// assert_eq!(colmin_models::config::builtin("builtin:oracle"), None);
/// ```
pub fn builtin(name: &str) -> Option<&'static str> {
    let short = if name == "embedded" { "embedded" } else { name.strip_prefix("builtin:")? };
    BUILTIN.into_iter().find(|b| *b == short)
}

/// The model of each role (`[models]` in the configuration file).
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModelsConfig {
    /// The vehicles' negotiators.
    pub negotiator: ModelSpec,
    /// The evaluator's candidate plans.
    pub candidates: ModelSpec,
    /// The consensus score.
    pub consensus: ModelSpec,
    /// ESRM's feedback (when it is written by a model).
    pub shallow_reflection: ModelSpec,
    /// LDRM's rules.
    pub deep_reflection: ModelSpec,
}

impl ModelsConfig {
    /// The same model for every role.
    pub fn all(spec: ModelSpec) -> ModelsConfig {
        ModelsConfig {
            negotiator: spec.clone(),
            candidates: spec.clone(),
            consensus: spec.clone(),
            shallow_reflection: spec.clone(),
            deep_reflection: spec,
        }
    }

    /// (role, spec) pairs.
    pub fn roles(&self) -> [(&'static str, &ModelSpec); 5] {
        [
            ("negotiator", &self.negotiator),
            ("candidates", &self.candidates),
            ("consensus", &self.consensus),
            ("shallow_reflection", &self.shallow_reflection),
            ("deep_reflection", &self.deep_reflection),
        ]
    }

    /// The five roles' models, mutably, in [`ModelsConfig::roles`]' order.
    pub fn roles_mut(&mut self) -> [&mut ModelSpec; 5] {
        [
            &mut self.negotiator,
            &mut self.candidates,
            &mut self.consensus,
            &mut self.shallow_reflection,
            &mut self.deep_reflection,
        ]
    }

    /// Checks every role's model; the message names the role.
    pub fn validate(&self) -> Result<(), String> {
        for (role, spec) in self.roles() {
            if let Some(c) = spec.local() {
                c.validate().map_err(|e| format!("models.{role} = `{}`: {e}", spec.describe()))?;
                continue;
            }
            match spec {
                ModelSpec::Named(n) if builtin(n).is_some() => {}
                ModelSpec::Named(n) => {
                    return Err(format!(
                    "models.{role} = `{n}`: unknown model (use \"embedded\", \"builtin:random\", \"builtin:aggressive\", \"builtin:timid\", \"local:PATH.gguf\", a server table with base_url and model, or a table with gguf)"
                ))
                }
                ModelSpec::Server(c) => c.validate().map_err(|e| format!("models.{role}: {e}"))?,
                ModelSpec::Local(_) => {}
            }
        }
        Ok(())
    }
}
