#![no_main]
//! The JSON extraction and repair layer every parser reads through (`colmin_llm::extract_json`).

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| colmin_llm::extract::fuzzing::extract(data));
