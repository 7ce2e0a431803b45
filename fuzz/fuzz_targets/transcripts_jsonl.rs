#![no_main]
//! `transcripts.jsonl` (`results::parse_jsonl::<TranscriptLine>`).

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| colmin_bench::fuzzing::transcript_lines(data));
