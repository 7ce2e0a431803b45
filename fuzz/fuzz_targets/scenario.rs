#![no_main]
//! Scenario files (`Scenario::from_toml_str`); one that loads is instantiated and stepped.

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| colmin_sim::scenario::fuzzing::scenario(data));
