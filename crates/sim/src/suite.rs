//! Finding and loading scenario files: every `*.toml` under a directory, in name order.

use crate::scenario::ScenarioError;
use crate::Scenario;
use std::path::{Path, PathBuf};

/// A suite problem: a file that does not load, a duplicate name, an unknown name.
#[derive(Debug, thiserror::Error)]
pub enum SuiteError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error("{0}: {1}")]
    Io(String, std::io::Error),
    #[error("scenario name `{name}` is used by both {a} and {b}")]
    Duplicate { name: String, a: String, b: String },
    #[error("unknown scenario `{name}` in {dir} (try `colmin list`; {count} scenarios there)")]
    Unknown { name: String, dir: String, count: usize },
    #[error("no scenario files (*.toml) under {0}")]
    Empty(String),
}

fn toml_files(dir: &Path, out: &mut Vec<PathBuf>) -> Result<(), SuiteError> {
    let rd = std::fs::read_dir(dir).map_err(|e| SuiteError::Io(dir.display().to_string(), e))?;
    let mut entries: Vec<PathBuf> = rd.filter_map(|e| e.ok().map(|e| e.path())).collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            toml_files(&p, out)?;
        } else if p.extension().is_some_and(|e| e == "toml") {
            out.push(p);
        }
    }
    Ok(())
}

/// Loads every scenario under `dir` (recursively), sorted by name; names must be unique.
pub fn load_dir(dir: &Path) -> Result<Vec<Scenario>, SuiteError> {
    let mut files = Vec::new();
    toml_files(dir, &mut files)?;
    if files.is_empty() {
        return Err(SuiteError::Empty(dir.display().to_string()));
    }
    let mut out: Vec<Scenario> = Vec::with_capacity(files.len());
    for f in files {
        out.push(Scenario::load(&f)?);
    }
    out.sort_by(|a, b| a.name().cmp(b.name()));
    for w in out.windows(2) {
        if w[0].name() == w[1].name() {
            return Err(SuiteError::Duplicate {
                name: w[0].name().to_string(),
                a: w[0].origin.clone(),
                b: w[1].origin.clone(),
            });
        }
    }
    Ok(out)
}

/// A scenario by name from `dir`, or from a path to a `.toml` file.
pub fn find(dir: &Path, name_or_path: &str) -> Result<Scenario, SuiteError> {
    let as_path = Path::new(name_or_path);
    if name_or_path.ends_with(".toml") || as_path.is_file() {
        return Ok(Scenario::load(as_path)?);
    }
    let all = load_dir(dir)?;
    let count = all.len();
    all.into_iter().find(|s| s.name() == name_or_path).ok_or_else(|| SuiteError::Unknown {
        name: name_or_path.to_string(),
        dir: dir.display().to_string(),
        count,
    })
}
