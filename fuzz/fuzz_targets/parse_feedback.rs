#![no_main]
//! Shallow reflection's feedback (`parse::feedback`) of the whole input.

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| colmin_negotiate::parse::fuzzing::feedback(data));
