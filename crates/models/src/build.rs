//! Building a run's models from its configuration: every role's [`ModelSpec`] becomes a
//! [`ChatModel`] (the embedded rule-based model, a built-in reference model, an
//! OpenAI-compatible server's client, or a GGUF model loaded in-process), optionally wrapped in the record/replay cache ([`Recording`]), and
//! the five go into the [`Backends`] every episode of the run shares.

use crate::cache::CachedModel;
use crate::config::{ModelSpec, ModelsConfig};
use colmin_llm::ChatModel;
use colmin_local::LocalModel;
use colmin_negotiate::reference::{Behaviour, ReferenceModel};
use colmin_negotiate::{Backends, EmbeddedModel, EmbeddedParams, RoleModels};
use colmin_openai::ServerModel;
use std::path::PathBuf;
use std::sync::Arc;

/// Recording or replaying model answers.
#[derive(Debug, Clone, PartialEq)]
pub enum Recording {
    /// Every answer comes from its model.
    None,
    /// Record every server answer into this directory (answer from the cache when present).
    Record(PathBuf),
    /// Answer server requests only from this directory.
    Replay(PathBuf),
}

impl ModelsConfig {
    /// Builds every role's model (`embedded` answers the roles whose model is the embedded one,
    /// with `embedded`'s parameters; the reference models answer in-process and are never
    /// recorded, as the embedded one is not); servers with the same settings share one client, and roles
    /// with the same GGUF model share one loaded copy. The message of an error names the role.
    pub fn build(&self, embedded: &EmbeddedParams, recording: &Recording) -> Result<Backends, String> {
        self.validate()?;
        let mut built = Built { embedded: Arc::new(EmbeddedModel::new(embedded.clone())), models: Vec::new() };
        let models = RoleModels {
            negotiator: built.pick("negotiator", &self.negotiator, recording)?,
            candidates: built.pick("candidates", &self.candidates, recording)?,
            consensus: built.pick("consensus", &self.consensus, recording)?,
            shallow: built.pick("shallow_reflection", &self.shallow_reflection, recording)?,
            deep: built.pick("deep_reflection", &self.deep_reflection, recording)?,
        };
        Ok(Backends { models })
    }
}

/// The models built so far, by their key.
struct Built {
    embedded: Arc<dyn ChatModel>,
    models: Vec<(ModelSpec, Arc<dyn ChatModel>)>,
}

impl Built {
    /// The model of `role`, built once per distinct model.
    fn pick(&mut self, role: &str, spec: &ModelSpec, recording: &Recording) -> Result<Arc<dyn ChatModel>, String> {
        // One key per model, whichever way a local one was written.
        let key = match (spec.local(), spec) {
            (Some(c), _) => ModelSpec::Local(c),
            (None, ModelSpec::Server(_)) => spec.clone(),
            _ => match spec.builtin().and_then(Behaviour::parse) {
                Some(b) => return Ok(Arc::new(ReferenceModel::new(b))),
                None => return Ok(self.embedded.clone()),
            },
        };
        if let Some((_, m)) = self.models.iter().find(|(k, _)| *k == key) {
            return Ok(m.clone());
        }
        let err = |e: &dyn std::fmt::Display| format!("models.{role}: {e}");
        let m: Arc<dyn ChatModel> = match recording {
            Recording::Replay(dir) => Arc::new(CachedModel::replay(&self.name_of(&key), dir).map_err(|e| err(&e))?),
            Recording::Record(dir) => Arc::new(CachedModel::record(self.load(&key, role)?, dir).map_err(|e| err(&e))?),
            Recording::None => self.load(&key, role)?,
        };
        self.models.push((key, m.clone()));
        Ok(m)
    }

    /// Loads a model (connects nothing yet for a server).
    fn load(&self, key: &ModelSpec, role: &str) -> Result<Arc<dyn ChatModel>, String> {
        let err = |e: &dyn std::fmt::Display| format!("models.{role}: {e}");
        match key {
            ModelSpec::Local(c) => Ok(Arc::new(LocalModel::load(c).map_err(|e| err(&e))?)),
            ModelSpec::Server(c) => Ok(Arc::new(ServerModel::new(c.clone()).map_err(|e| err(&e))?)),
            ModelSpec::Named(_) => Ok(self.embedded.clone()),
        }
    }

    /// The name a model's answers are recorded under.
    fn name_of(&self, key: &ModelSpec) -> String {
        match key {
            ModelSpec::Server(c) => c.model.clone(),
            ModelSpec::Local(c) => LocalModel::name_for(c),
            ModelSpec::Named(n) => n.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_models_are_selected_per_role_and_unknown_ones_refused_with_their_role() {
        let models: ModelsConfig = toml::from_str(
            "negotiator = \"builtin:timid\"\ncandidates = \"builtin:random\"\nconsensus = \"builtin:embedded\"",
        )
        .unwrap();
        let b = models.build(&EmbeddedParams::default(), &Recording::None).unwrap();
        assert_eq!(b.models.negotiator.name(), "builtin:timid");
        assert_eq!(b.models.candidates.name(), "builtin:random");
        assert_eq!(b.models.consensus.name(), "embedded-rules", "builtin:embedded is the embedded model");
        assert_eq!(b.models.deep.name(), "embedded-rules");
        let all = ModelsConfig::all(ModelSpec::Named("builtin:aggressive".into()));
        let b = all.build(&EmbeddedParams::default(), &Recording::None).unwrap();
        assert!([&b.models.negotiator, &b.models.shallow, &b.models.deep]
            .iter()
            .all(|m| m.name() == "builtin:aggressive"));
        assert_eq!(ModelSpec::Named("builtin:aggressive".into()).describe(), "builtin:aggressive");
        let bad: ModelsConfig = toml::from_str("shallow_reflection = \"builtin:oracle\"").unwrap();
        let e = bad.build(&EmbeddedParams::default(), &Recording::None).unwrap_err();
        assert!(e.starts_with("models.shallow_reflection = `builtin:oracle`: unknown model"), "{e}");
    }
}
