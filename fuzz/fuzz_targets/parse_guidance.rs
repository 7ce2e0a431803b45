#![no_main]
//! Deep reflection's guidance (`parse::guidance`): 2 header bytes pick the rule's length limit.

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| colmin_negotiate::parse::fuzzing::guidance(data));
