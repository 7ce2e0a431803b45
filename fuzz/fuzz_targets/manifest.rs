#![no_main]
//! `run.json`, the results directory's manifest (`serde_json::from_str::<Manifest>`).

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| colmin_bench::fuzzing::manifest(data));
