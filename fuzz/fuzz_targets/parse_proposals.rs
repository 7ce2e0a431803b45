#![no_main]
//! The negotiator's answer (`parse::proposals`): 4 header bytes pick the group, the speaker and k.

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| colmin_negotiate::parse::fuzzing::proposals(data));
