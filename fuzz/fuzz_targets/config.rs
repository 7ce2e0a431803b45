#![no_main]
//! Configuration files (`Config::from_toml_str`, the path of `Config::load`), round-tripped through JSON and TOML.

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| colmin_bench::fuzzing::config(data));
