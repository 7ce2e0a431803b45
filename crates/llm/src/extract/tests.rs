use super::*;
use serde_json::json;

fn ok(text: &str) -> Extracted {
    match extract_json(text) {
        Ok(e) => e,
        Err(e) => panic!("extract_json({text:?}) failed: {e}"),
    }
}

fn err(text: &str) -> ExtractError {
    match extract_json(text) {
        Ok(e) => panic!("extract_json({text:?}) should fail, got {:?}", e.value),
        Err(e) => e,
    }
}

fn sorted(repairs: &[String]) -> Vec<&str> {
    let mut v: Vec<&str> = repairs.iter().map(String::as_str).collect();
    v.sort_unstable();
    v
}

#[test]
fn plain_json_needs_no_repair() {
    let e = ok(r#"{"cav1": "STOP", "cav2": {"speed": 3.5, "lane": [1, 2]}}"#);
    assert_eq!(e.value, json!({"cav1": "STOP", "cav2": {"speed": 3.5, "lane": [1, 2]}}));
    assert!(e.is_clean());
    let e = ok("  \n[1, 2, 3]\n ");
    assert_eq!(e.value, json!([1, 2, 3]));
    assert!(e.is_clean());
    // Whole-text scalars are JSON too.
    assert_eq!(ok("42").value, json!(42));
    assert_eq!(ok("\"yield\"").value, json!("yield"));
}

#[test]
fn fenced_with_language() {
    let e = ok("```json\n{\"action\": \"yield\"}\n```");
    assert_eq!(e.value, json!({"action": "yield"}));
    assert_eq!(e.repairs, vec![repair::CODE_FENCE]);
}

#[test]
fn fenced_without_language_and_with_prose() {
    let e = ok("Here you go:\n```\n{\"a\": 1}\n```\nLet me know!");
    assert_eq!(e.value, json!({"a": 1}));
    assert_eq!(
        sorted(&e.repairs),
        sorted(&[repair::CODE_FENCE.into(), repair::TEXT_BEFORE.into(), repair::TEXT_AFTER.into()])
    );
    // Fence and value on one line.
    let e = ok("```json{\"a\": 2}```");
    assert_eq!(e.value, json!({"a": 2}));
    assert_eq!(e.repairs, vec![repair::CODE_FENCE]);
    // A scalar in a fence.
    let e = ok("The answer:\n```\ntrue\n```");
    assert_eq!(e.value, json!(true));
    assert!(e.has_repair(repair::CODE_FENCE) && e.has_repair(repair::TEXT_BEFORE));
}

#[test]
fn prose_before_and_after() {
    let e = ok("Sure! Here is the plan: {\"cav1\": \"STOP\", \"cav2\": \"GO\"} Hope this helps");
    assert_eq!(e.value, json!({"cav1": "STOP", "cav2": "GO"}));
    assert_eq!(sorted(&e.repairs), vec![repair::TEXT_AFTER, repair::TEXT_BEFORE]);
    let e = ok("Plan: [\"STOP\", \"GO\"]");
    assert_eq!(e.value, json!(["STOP", "GO"]));
    assert_eq!(e.repairs, vec![repair::TEXT_BEFORE]);
}

#[test]
fn prose_brackets_are_not_json() {
    // `{x}` and `[see below]` cannot start JSON; a quoted-looking fragment that fails to parse
    // is skipped as a whole.
    let e = ok("I'll use the format {action} [see below] `{\"action\": ...}`: {\"action\": \"go\"}");
    assert_eq!(e.value, json!({"action": "go"}));
    assert!(e.has_repair(repair::TEXT_BEFORE));
}

#[test]
fn fenced_block_wins_over_inline_code_before_it() {
    let e = ok("Use `{}` for no change. Answer:\n```json\n{\"a\": 1}\n```");
    assert_eq!(e.value, json!({"a": 1}));
    assert!(e.has_repair(repair::CODE_FENCE));
}

#[test]
fn fences_inside_strings_are_not_fences() {
    let text = "Result: {\"code\": \"```py\\nx = [1]\\n```\", \"ok\": true} done";
    let e = ok(text);
    assert_eq!(e.value, json!({"code": "```py\nx = [1]\n```", "ok": true}));
    assert!(!e.has_repair(repair::CODE_FENCE));
    // And inside a real fence.
    let e = ok("```json\n{\"code\": \"```\", \"n\": [2]}\n```");
    assert_eq!(e.value, json!({"code": "```", "n": [2]}));
    assert!(e.has_repair(repair::CODE_FENCE));
}

#[test]
fn braces_and_escaped_quotes_inside_strings() {
    let e = ok(r#"note {"say": "use {braces} and [brackets] }}]]", "q": "he said \"hi\" \\", "n": {"m": {}}}"#);
    assert_eq!(e.value["say"], json!("use {braces} and [brackets] }}]]"));
    assert_eq!(e.value["q"], json!("he said \"hi\" \\"));
    assert_eq!(e.value["n"], json!({"m": {}}));
}

#[test]
fn top_level_arrays() {
    let e = ok("Candidates:\n[{\"cav1\": \"STOP\"}, {\"cav1\": \"GO\"}]\n");
    assert_eq!(e.value, json!([{"cav1": "STOP"}, {"cav1": "GO"}]));
    assert_eq!(ok("[]").value, json!([]));
    assert_eq!(ok("x: [[1], [2, [3]]]").value, json!([[1], [2, [3]]]));
}

#[test]
fn two_objects_take_the_first() {
    let e = ok("{\"a\": 1}\n{\"b\": 2}");
    assert_eq!(e.value, json!({"a": 1}));
    assert!(e.has_repair(repair::FIRST_OF_SEVERAL));
    assert!(e.has_repair(repair::TEXT_AFTER));
    // Trailing prose that is not JSON is not a second value.
    let e = ok("{\"a\": 1} and {that} is all");
    assert!(!e.has_repair(repair::FIRST_OF_SEVERAL));
}

#[test]
fn unicode_content() {
    let e = ok("Voilà ✓ {\"note\": \"车辆让行 🚗\", \"ß\": \"é\"} — fin");
    assert_eq!(e.value, json!({"note": "车辆让行 🚗", "ß": "é"}));
    assert_eq!(ok(r#"{"esc": "\u00e9\ud83d\ude97"}"#).value, json!({"esc": "é🚗"}));
}

#[test]
fn trailing_commas() {
    let e = ok("{\"a\": [1, 2, ], \"b\": {\"c\": 3,\n},\n}");
    assert_eq!(e.value, json!({"a": [1, 2], "b": {"c": 3}}));
    assert_eq!(e.repairs, vec![repair::TRAILING_COMMA]);
    // A comma in a string is not touched.
    let e = ok("{\"a\": \",]\", }");
    assert_eq!(e.value, json!({"a": ",]"}));
    // A doubled comma is not a trailing comma.
    assert!(matches!(err("{\"a\": [1,,]}"), ExtractError::Malformed(_)));
}

#[test]
fn comments() {
    let e = ok("{\n  // who goes first\n  \"cav1\": \"GO\", /* then */ \"cav2\": \"STOP\" // done\n}");
    assert_eq!(e.value, json!({"cav1": "GO", "cav2": "STOP"}));
    assert_eq!(e.repairs, vec![repair::COMMENTS]);
    // Slashes inside strings are content.
    let e = ok(r#"{"url": "http://x/*y*/", "c": 1, // last
}"#);
    assert_eq!(e.value, json!({"url": "http://x/*y*/", "c": 1}));
    assert_eq!(sorted(&e.repairs), vec![repair::COMMENTS, repair::TRAILING_COMMA]);
}

#[test]
fn single_quoted_strings() {
    let e = ok("{'cav1': 'STOP', 'why': 'it\\'s \"late\"', \"ok\": 'yes'}");
    assert_eq!(e.value, json!({"cav1": "STOP", "why": "it's \"late\"", "ok": "yes"}));
    assert_eq!(e.repairs, vec![repair::SINGLE_QUOTES]);
    // An apostrophe inside a double-quoted string stays as it is.
    assert!(ok("{\"why\": \"it's fine\"}").is_clean());
}

#[test]
fn smart_quotes() {
    let e = ok("{“action”: “yield”, “speed”: 2}");
    assert_eq!(e.value, json!({"action": "yield", "speed": 2}));
    assert_eq!(e.repairs, vec![repair::SMART_QUOTES]);
    // Smart quotes inside an ordinary string are content.
    let e = ok("{\"said\": \"“after you”\"}");
    assert_eq!(e.value, json!({"said": "“after you”"}));
    assert!(e.is_clean());
}

#[test]
fn byte_order_mark() {
    let e = ok("\u{feff}{\"a\": 1}");
    assert_eq!(e.value, json!({"a": 1}));
    assert_eq!(e.repairs, vec![repair::BYTE_ORDER_MARK]);
    let e = ok("\u{feff}```json\n{\"a\": 1,}\n```");
    assert_eq!(sorted(&e.repairs), vec![repair::BYTE_ORDER_MARK, repair::CODE_FENCE, repair::TRAILING_COMMA]);
}

#[test]
fn control_characters_in_strings() {
    let e = ok("{\"reason\": \"line one\nline\ttwo\"}");
    assert_eq!(e.value, json!({"reason": "line one\nline\ttwo"}));
    assert_eq!(e.repairs, vec![repair::CONTROL_CHARACTERS]);
}

#[test]
fn truncated() {
    for text in [
        "{\"cav1\": \"STOP\", \"cav2\": {\"speed\": 3",
        "Here is the plan: {\"cav1\": \"ST",
        "```json\n{\"a\": [1, 2",
        "```json\n{\"a\": [1, 2\n```",
        "{\"a\": 1, /* a comment that never ends",
        "[",
        "Plan: {",
        "{\"a\": \"escape at the end \\",
    ] {
        assert_eq!(err(text), ExtractError::Truncated, "{text:?}");
    }
    // A complete inner value of a cut-off object is not taken.
    assert_eq!(err("{\"a\": [1, 2], \"b\": "), ExtractError::Truncated);
}

#[test]
fn no_json() {
    for text in ["", "   \n", "STOP", "I cannot decide {yet}.", "cav1 yields [after cav2]", "```\nno json here\n```"] {
        assert_eq!(err(text), ExtractError::NoJson, "{text:?}");
    }
}

#[test]
fn malformed() {
    assert!(matches!(err("{\"a\" 1}"), ExtractError::Malformed(_)));
    let e = err("Plan: {\"a\": [1, 2}");
    assert!(matches!(&e, ExtractError::Malformed(m) if m.contains("does not close")), "{e}");
    assert!(e.to_string().starts_with("malformed JSON"));
}

#[test]
fn too_large() {
    let big = format!("{{\"pad\": \"{}\"}}", "x".repeat(MAX_MODEL_OUTPUT_BYTES));
    assert_eq!(err(&big), ExtractError::TooLarge { bytes: big.len() });
    assert!(err(&big).to_string().contains("65536"));
    // Exactly at the limit is read.
    let pad = MAX_MODEL_OUTPUT_BYTES - "{\"pad\": \"\"}".len();
    let edge = format!("{{\"pad\": \"{}\"}}", "x".repeat(pad));
    assert_eq!(edge.len(), MAX_MODEL_OUTPUT_BYTES);
    assert!(ok(&edge).is_clean());
}

#[test]
fn pathological_nesting_is_fast_and_safe() {
    let open = "[".repeat(30_000);
    assert_eq!(err(&open), ExtractError::Truncated);
    let deep = format!("x {}{}", "[".repeat(30_000), "]".repeat(30_000));
    assert!(matches!(err(&deep), ExtractError::Malformed(_)));
    let many = "{\"a\" 1} ".repeat(7_000);
    assert!(matches!(err(&many), ExtractError::Malformed(_)));
}

// ---- property-style round trip ----------------------------------------------------------

/// SplitMix64: a tiny deterministic generator for test inputs.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }

    fn chance(&mut self, percent: usize) -> bool {
        self.below(100) < percent
    }

    fn pick<'a>(&mut self, items: &[&'a str]) -> &'a str {
        items[self.below(items.len())]
    }
}

const STRING_PIECES: &[&str] = &[
    "a", "Z", "cav", " ", "{", "}", "[", "]", "\"", "\\", "'", "//", "/*", "*/", ",", ":", ",}", ",]", "é", "你", "🚗",
    "\n", "\t", "“", "”", "```", "true", "1",
];

fn gen_string(rng: &mut Rng) -> String {
    (0..rng.below(6)).map(|_| rng.pick(STRING_PIECES)).collect()
}

fn gen_value(rng: &mut Rng, depth: usize) -> Value {
    let kinds = if depth == 0 { 4 } else { 7 };
    match rng.below(kinds) {
        0 => Value::Null,
        1 => Value::Bool(rng.chance(50)),
        2 => {
            if rng.chance(50) {
                json!(rng.below(2_000_001) as i64 - 1_000_000)
            } else {
                // Quarters are exact in binary and print short, so they round-trip.
                json!((rng.below(4001) as f64 - 2000.0) / 4.0)
            }
        }
        3 => Value::String(gen_string(rng)),
        4 | 5 => {
            let mut map = serde_json::Map::new();
            for _ in 0..rng.below(4) {
                map.insert(gen_string(rng), gen_value(rng, depth - 1));
            }
            Value::Object(map)
        }
        _ => Value::Array((0..rng.below(4)).map(|_| gen_value(rng, depth - 1)).collect()),
    }
}

/// Inserts trailing commas (and sometimes comments) outside strings of serialised JSON.
fn mangle(rng: &mut Rng, json: &str) -> String {
    let mut out = String::new();
    let mut in_string = false;
    let mut escaped = false;
    let mut last_significant = ' ';
    for c in json.chars() {
        if in_string {
            out.push(c);
            if escaped {
                escaped = false;
            } else if c == '\\' {
                escaped = true;
            } else if c == '"' {
                in_string = false;
                last_significant = '"';
            }
            continue;
        }
        match c {
            '"' => in_string = true,
            '}' | ']' if !matches!(last_significant, '{' | '[') && rng.chance(50) => {
                out.push_str(rng.pick(&[",", ", ", ",\n", ",\n  "]));
            }
            ',' | '{' if rng.chance(10) => {
                out.push(c);
                out.push_str(rng.pick(&[" /* note */ ", " // note\n"]));
                last_significant = c;
                continue;
            }
            _ => {}
        }
        if !c.is_whitespace() {
            last_significant = c;
        }
        out.push(c);
    }
    out
}

const PROSE_BEFORE: &[&str] = &[
    "",
    "Sure!",
    "Here is the plan:",
    "I think {x} is fine, so:",
    "cav1 yields (after [cav2]). It's settled:\n",
    "Voilà — “the answer”:",
    "Answer\n\n",
];
const PROSE_AFTER: &[&str] = &["", "Hope this helps.", "\nLet me know if {x} changes.", " (see [notes])", "…"];

#[test]
fn property_round_trip_through_prose_fences_and_commas() {
    let mut rng = Rng(0xC0_1A_11);
    for case in 0..2_000 {
        let value = if rng.chance(50) {
            Value::Object((0..1 + rng.below(4)).map(|_| (gen_string(&mut rng), gen_value(&mut rng, 3))).collect())
        } else {
            Value::Array((0..rng.below(4)).map(|_| gen_value(&mut rng, 3)).collect())
        };
        let serialised =
            match if rng.chance(50) { serde_json::to_string(&value) } else { serde_json::to_string_pretty(&value) } {
                Ok(s) => s,
                Err(e) => panic!("serialise: {e}"),
            };
        let body = if rng.chance(60) { mangle(&mut rng, &serialised) } else { serialised };
        let fenced = match rng.below(3) {
            0 => body.clone(),
            1 => format!("```json\n{body}\n```"),
            _ => format!("```\n{body}\n```"),
        };
        let sep = |rng: &mut Rng| rng.pick(&[" ", "\n", "\n\n"]);
        let text =
            format!("{}{}{}{}{}", rng.pick(PROSE_BEFORE), sep(&mut rng), fenced, sep(&mut rng), rng.pick(PROSE_AFTER));
        match extract_json(&text) {
            Ok(got) => assert_eq!(got.value, value, "case {case}: {text}"),
            Err(e) => panic!("case {case}: {e} for {text}"),
        }
    }
}

#[test]
fn arbitrary_text_never_panics() {
    const PIECES: &[&str] = &[
        "{", "}", "[", "]", "\"", "'", "“", "”", "\\", "/", "*", "//", "/*", "*/", ",", ":", "```", "```json", "\n",
        " ", "a", "1", "-", "true", "null", "é", "🚗", "\u{feff}", "\u{1}", "…",
    ];
    let mut rng = Rng(7);
    for _ in 0..20_000 {
        let text: String = (0..rng.below(40)).map(|_| rng.pick(PIECES)).collect();
        if let Ok(got) = extract_json(&text) {
            // Whatever was taken is a real JSON value.
            assert!(serde_json::to_string(&got.value).is_ok());
        }
    }
}
