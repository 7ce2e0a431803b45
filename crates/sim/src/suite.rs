//! Finding and loading scenario suites, in name order with unique names: the InterDrive suite
//! built into the library ([`builtin`], embedded from `scenarios/interdrive` at build time, so a
//! binary carries it wherever it runs), or every `*.toml` under a directory ([`load_dir`]).
//! [`Source`] is the choice between the two that a command's `--scenarios DIR` makes.

use crate::scenario::ScenarioError;
use crate::Scenario;
use std::path::{Path, PathBuf};

mod embedded {
    include!(concat!(env!("OUT_DIR"), "/builtin_suite.rs"));
}

/// How messages name the built-in suite.
pub const BUILTIN: &str = "the built-in suite";

/// The prefix of a built-in scenario's [`Scenario::origin`], before its path under `scenarios/`
/// (`builtin:interdrive/ic_chaos_01.toml`).
pub const BUILTIN_ORIGIN: &str = "builtin:";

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

/// Where a suite comes from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Source {
    /// The InterDrive suite built into the library ([`builtin`]).
    Builtin,
    /// Every `*.toml` under a directory ([`load_dir`]).
    Dir(PathBuf),
}

impl Source {
    /// The directory of a `--scenarios DIR` option, or the built-in suite without one.
    pub fn from_option(dir: Option<PathBuf>) -> Source {
        dir.map_or(Source::Builtin, Source::Dir)
    }

    /// Every scenario of the suite, sorted by name.
    pub fn load(&self) -> Result<Vec<Scenario>, SuiteError> {
        match self {
            Source::Builtin => builtin(),
            Source::Dir(d) => load_dir(d),
        }
    }

    /// A scenario by name from the suite, or from a path to a `.toml` file.
    pub fn find(&self, name_or_path: &str) -> Result<Scenario, SuiteError> {
        if let Some(path) = as_file(name_or_path) {
            return Ok(Scenario::load(path)?);
        }
        by_name(self.load()?, name_or_path, &self.to_string())
    }
}

impl std::fmt::Display for Source {
    /// [`BUILTIN`], or the directory's path.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Source::Builtin => f.write_str(BUILTIN),
            Source::Dir(d) => write!(f, "{}", d.display()),
        }
    }
}

/// The built-in suite's files: each one's path under `scenarios/` (`/`-separated, e.g.
/// `interdrive/ic_chaos_01.toml`) and its text, in path order.
pub fn builtin_files() -> &'static [(&'static str, &'static str)] {
    embedded::FILES
}

/// Loads the built-in InterDrive suite, sorted by name; each scenario's origin is
/// `builtin:` and its path under `scenarios/`.
pub fn builtin() -> Result<Vec<Scenario>, SuiteError> {
    let mut out = Vec::with_capacity(embedded::FILES.len());
    for (path, text) in embedded::FILES {
        out.push(Scenario::from_toml_str(text, &format!("{BUILTIN_ORIGIN}{path}"))?);
    }
    sorted_unique(out)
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
    sorted_unique(out)
}

/// Sorts by name; a name used twice is an error.
fn sorted_unique(mut all: Vec<Scenario>) -> Result<Vec<Scenario>, SuiteError> {
    all.sort_by(|a, b| a.name().cmp(b.name()));
    for w in all.windows(2) {
        if w[0].name() == w[1].name() {
            return Err(SuiteError::Duplicate {
                name: w[0].name().to_string(),
                a: w[0].origin.clone(),
                b: w[1].origin.clone(),
            });
        }
    }
    Ok(all)
}

/// `name_or_path` as a path, when it names a `.toml` file or any existing file.
fn as_file(name_or_path: &str) -> Option<&Path> {
    let p = Path::new(name_or_path);
    (name_or_path.ends_with(".toml") || p.is_file()).then_some(p)
}

/// The scenario of `all` named `name`; `suite` names `all` in the error.
fn by_name(all: Vec<Scenario>, name: &str, suite: &str) -> Result<Scenario, SuiteError> {
    let count = all.len();
    all.into_iter().find(|s| s.name() == name).ok_or_else(|| SuiteError::Unknown {
        name: name.to_string(),
        dir: suite.to_string(),
        count,
    })
}

/// A scenario by name from `dir`, or from a path to a `.toml` file.
pub fn find(dir: &Path, name_or_path: &str) -> Result<Scenario, SuiteError> {
    Source::Dir(dir.to_path_buf()).find(name_or_path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_built_in_suite_is_the_46_interdrive_routes_named_as_built_in() {
        let all = builtin().unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(all.len(), 46);
        for s in &all {
            let expected = format!("builtin:interdrive/{}.toml", s.name());
            assert_eq!(s.origin, expected);
        }
        let s = Source::Builtin.find("ic_chaos_01").unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(s.origin, "builtin:interdrive/ic_chaos_01.toml");
    }

    #[test]
    fn an_unknown_name_says_which_suite_was_searched() {
        let e = Source::Builtin.find("no_such_route").unwrap_err().to_string();
        assert_eq!(e, "unknown scenario `no_such_route` in the built-in suite (try `colmin list`; 46 scenarios there)");
    }
}
