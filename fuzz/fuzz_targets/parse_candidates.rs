#![no_main]
//! The evaluator's candidate step (`parse::candidates`): 3 header bytes pick the group and k.

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| colmin_negotiate::parse::fuzzing::candidates(data));
