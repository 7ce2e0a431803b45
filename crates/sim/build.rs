//! Embeds the InterDrive suite in the library: walks `scenarios/interdrive` of the workspace
//! (every `*.toml`, in path order) and writes `OUT_DIR/builtin_suite.rs`, a table of each file's
//! path under `scenarios/` and its text (`include_str!`), which `colmin_sim::suite::builtin` loads. A
//! binary built from this crate then carries its suite with it: what a run reads does not depend
//! on the directory it is started in nor on the source tree still being there.

use std::fmt::Write;
use std::path::{Path, PathBuf};

/// The embedded suite's folder, under the workspace's `scenarios/`.
const SUITE: &str = "interdrive";

fn toml_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let rd = std::fs::read_dir(dir).unwrap_or_else(|e| panic!("cannot list {}: {e}", dir.display()));
    let mut entries: Vec<PathBuf> =
        rd.map(|e| e.unwrap_or_else(|e| panic!("cannot list {}: {e}", dir.display())).path()).collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            toml_files(&p, out);
        } else if p.extension().is_some_and(|e| e == "toml") {
            out.push(p);
        }
    }
}

fn main() {
    let manifest = std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR");
    let root = Path::new(&manifest).join("../../scenarios");
    let root = root.canonicalize().unwrap_or_else(|e| panic!("colmin-sim embeds the suite of {}: {e}", root.display()));
    let suite = root.join(SUITE);
    println!("cargo:rerun-if-changed=build.rs");
    // A directory: cargo reruns this script when any file under it changes, is added or removed.
    println!("cargo:rerun-if-changed={}", suite.display());
    let mut files = Vec::new();
    toml_files(&suite, &mut files);
    assert!(!files.is_empty(), "no scenario files (*.toml) under {}", suite.display());
    let mut src = String::from(
        "/// The built-in suite's files: each one's path under `scenarios/` (`/`-separated) and its\n\
         /// text, in path order.\n\
         pub(crate) const FILES: &[(&str, &str)] = &[\n",
    );
    for f in &files {
        let rel = f.strip_prefix(&root).expect("under the scenarios folder");
        let name: Vec<String> = rel.components().map(|c| c.as_os_str().to_string_lossy().into_owned()).collect();
        let path = f.to_str().unwrap_or_else(|| panic!("{}: not a UTF-8 path", f.display()));
        let _ = writeln!(src, "    ({:?}, include_str!({:?})),", name.join("/"), path);
    }
    src.push_str("];\n");
    let out = Path::new(&std::env::var("OUT_DIR").expect("cargo sets OUT_DIR")).join("builtin_suite.rs");
    std::fs::write(&out, src).unwrap_or_else(|e| panic!("cannot write {}: {e}", out.display()));
}
