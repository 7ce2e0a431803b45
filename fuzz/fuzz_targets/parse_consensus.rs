#![no_main]
//! The consensus score (`parse::consensus`) of the whole input.

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| colmin_negotiate::parse::fuzzing::consensus(data));
