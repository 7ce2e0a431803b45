//! The body of the `extract_json` fuzz target (`fuzz/fuzz_targets/extract_json.rs`), shared with
//! the corpus test `crates/bench/tests/fuzz_corpus.rs`. It panics only when [`extract_json`] breaks one of its
//! promises.

use super::{extract_json, repair, ExtractError, MAX_MODEL_OUTPUT_BYTES};

const NOTES: [&str; 10] = [
    repair::BYTE_ORDER_MARK,
    repair::CODE_FENCE,
    repair::TEXT_BEFORE,
    repair::TEXT_AFTER,
    repair::FIRST_OF_SEVERAL,
    repair::TRAILING_COMMA,
    repair::COMMENTS,
    repair::SINGLE_QUOTES,
    repair::SMART_QUOTES,
    repair::CONTROL_CHARACTERS,
];

/// [`extract_json`] of the input as text (invalid UTF-8 replaced, as a model server's text would
/// be): repairs are the documented notes, each once; text that is JSON as it stands is read
/// exactly, without repairs; an error says what is wrong; the same text reads the same.
pub fn extract(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    let got = extract_json(&text);
    match &got {
        Ok(e) => {
            for (n, r) in e.repairs.iter().enumerate() {
                assert!(NOTES.contains(&r.as_str()), "undocumented repair note {r:?}");
                assert!(!e.repairs[..n].contains(r), "repair note {r:?} given twice");
            }
            let body = text.strip_prefix('\u{feff}').unwrap_or(&text);
            if let Ok(v) = serde_json::from_str::<serde_json::Value>(body.trim()) {
                assert_eq!(e.value, v, "plain JSON not read as it stands");
                assert!(e.repairs.iter().all(|r| r == repair::BYTE_ORDER_MARK), "plain JSON repaired: {:?}", e.repairs);
            }
        }
        Err(err) => {
            assert!(!err.to_string().trim().is_empty());
            if text.len() > MAX_MODEL_OUTPUT_BYTES {
                assert_eq!(*err, ExtractError::TooLarge { bytes: text.len() });
            }
        }
    }
    assert_eq!(extract_json(&text), got, "not deterministic");
}
