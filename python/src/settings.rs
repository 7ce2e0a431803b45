//! What the Python arguments name, built once: the scenario (by suite name or file), the
//! configuration (a TOML file or text), the models of the roles (shared by every environment
//! and episode of the same configuration, so a GGUF model loads once per process), the
//! coordinator's name and the CAVs the policy drives.

use crate::world::{ActionKind, Settings};
use colmin_bench::config::Config;
use colmin_models::{ModelSpec, ModelsConfig, Recording};
use colmin_negotiate::Backends;
use colmin_sim::{Scenario, Traffic};
use std::sync::{Arc, Mutex};

/// The arguments of an environment, as Python passed them.
pub struct Args {
    pub scenario: String,
    pub traffic: String,
    pub coordinator: String,
    pub config: Option<String>,
    pub models: Option<String>,
    pub controlled: Option<Vec<String>>,
    pub action: String,
    pub max_objects: usize,
    pub record: bool,
}

/// The traffic setting by name.
pub fn traffic(name: &str) -> Result<Traffic, String> {
    match name {
        "none" => Ok(Traffic::None),
        "participants" => Ok(Traffic::Participants),
        other => Err(format!("traffic `{other}`: expected \"none\" or \"participants\"")),
    }
}

/// A scenario of the built-in suite by name, or from a `.toml` file.
pub fn scenario(name: &str) -> Result<Scenario, String> {
    colmin_bench::suite::Source::Builtin.find(name).map_err(|e| e.to_string())
}

/// The configuration: the defaults, a TOML file's path, or TOML text (anything with a newline
/// or an `=` in it).
pub fn config(spec: Option<&str>) -> Result<Config, String> {
    let config = match spec {
        None => Config::default(),
        Some(text) if text.contains('\n') || text.contains('=') => {
            Config::from_toml_str(text).map_err(|e| format!("config: {e}"))?
        }
        Some(path) => Config::load(std::path::Path::new(path)).map_err(|e| e.to_string())?,
    };
    config.validate().map_err(|e| format!("config: {e}"))?;
    Ok(config)
}

/// The models of the roles from a JSON text: a string names one model for every role
/// (`"embedded"`, `"builtin:random"`, `"local:PATH.gguf"`), an object with role keys is a
/// `[models]` table, any other object one model's table (a server's `base_url` and `model`, or
/// a `gguf` path with its settings) for every role.
pub fn models(json: &str) -> Result<ModelsConfig, String> {
    let v: serde_json::Value = serde_json::from_str(json).map_err(|e| format!("models: {e}"))?;
    const ROLES: [&str; 5] = ["negotiator", "candidates", "consensus", "shallow_reflection", "deep_reflection"];
    let m = match &v {
        serde_json::Value::Object(o) if o.keys().any(|k| ROLES.contains(&k.as_str())) => {
            serde_json::from_value::<ModelsConfig>(v.clone()).map_err(|e| format!("models: {e}"))?
        }
        _ => ModelsConfig::all(serde_json::from_value::<ModelSpec>(v.clone()).map_err(|e| format!("models: {e}"))?),
    };
    m.validate().map_err(|e| format!("models: {e}"))?;
    Ok(m)
}

/// The models of `config`, built once per process for each distinct configuration of models.
pub fn backends(config: &Config) -> Result<Backends, String> {
    static BUILT: Mutex<Vec<(String, Backends)>> = Mutex::new(Vec::new());
    let key = serde_json::to_string(&(&config.models, &config.embedded)).map_err(|e| e.to_string())?;
    let mut built = BUILT.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    if let Some((_, b)) = built.iter().find(|(k, _)| *k == key) {
        return Ok(b.clone());
    }
    let b = config.models.build(&config.embedded, &Recording::None)?;
    built.push((key, b.clone()));
    Ok(b)
}

/// The CAV indices named (`cav1`, ...; all of them without a list), in order.
fn controlled(scenario: &Scenario, names: Option<&[String]>, all: &[String]) -> Result<Vec<usize>, String> {
    let Some(names) = names else { return Ok((0..all.len()).collect()) };
    let mut out = Vec::with_capacity(names.len());
    for n in names {
        let k = all
            .iter()
            .position(|c| c == n)
            .ok_or_else(|| format!("agent `{n}`: {} has the CAVs {}", scenario.name(), all.join(", ")))?;
        if out.contains(&k) {
            return Err(format!("agent `{n}` is named twice"));
        }
        out.push(k);
    }
    Ok(out)
}

/// Everything an environment's worlds share.
pub fn settings(a: &Args) -> Result<Arc<Settings>, String> {
    let scenario = scenario(&a.scenario)?;
    let traffic = traffic(&a.traffic)?;
    let mut config = config(a.config.as_deref())?;
    if let Some(m) = &a.models {
        config.models = models(m)?;
    }
    let action = ActionKind::parse(&a.action)?;
    if a.max_objects == 0 || a.max_objects > 256 {
        return Err(format!("max_objects {}: must be 1..=256", a.max_objects));
    }
    let backends = backends(&config)?;
    // The coordinator's name is checked here, once.
    colmin_negotiate::coordinator_with(&a.coordinator, &config.methods(), 0, &backends).map_err(|e| e.to_string())?;
    let episode = scenario.instantiate_with(traffic, 0, config.sim.clone()).map_err(|e| e.to_string())?;
    let names: Vec<String> = episode.cavs.iter().map(|c| c.name.clone()).collect();
    let controlled = controlled(&scenario, a.controlled.as_deref(), &names)?;
    Ok(Arc::new(Settings {
        scenario: Arc::new(scenario),
        traffic,
        config: Arc::new(config),
        backends,
        method: a.coordinator.clone(),
        controlled,
        action,
        max_objects: a.max_objects,
        record: a.record,
    }))
}
