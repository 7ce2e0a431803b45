#![no_main]
//! `results.jsonl` (`results::parse_jsonl::<ResultLine>`, the body of `read_jsonl`).

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| colmin_bench::fuzzing::result_lines(data));
