#![no_main]
//! `timings.jsonl` (`results::parse_jsonl::<TimingLine>`).

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| colmin_bench::fuzzing::timing_lines(data));
