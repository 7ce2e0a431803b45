//! Tolerant extraction of the JSON a model meant from the text it wrote.
//!
//! Models wrap JSON in code fences, surround it with prose, leave trailing commas and comments,
//! or get cut off by the token limit. [`extract_json`] finds the value, applies a small set of
//! safe repairs, and says which ones it applied; it never guesses at missing content (a value
//! cut off mid-way is [`ExtractError::Truncated`]).
//!
//! How the value is found, in order:
//! 1. The whole text (trimmed, less a leading byte-order mark) parses as JSON: that is the value.
//! 2. A fenced block (```` ```json ... ``` ```` or ```` ``` ... ``` ````) holds an object or
//!    array (or its whole content parses as JSON): the first such block wins, even over unfenced
//!    JSON earlier in the text (a fence is the model saying "this is the answer"). Fences that lie
//!    inside the strings of an unfenced value are not fences.
//! 3. Otherwise the first complete top-level object or array in the text. Candidates start at
//!    `{` followed by a quote, `}` or a comment, or at `[` followed by something that can start
//!    a JSON value, and are delimited by bracket matching that respects strings and escapes. A
//!    candidate that is complete but does not parse is skipped as a whole (its inner brackets are
//!    not tried); one that is still open at the end of the text means the output was truncated.
//!
//! Repairs (each reported once, with the texts in [`repair`]): removing a code fence, dropping
//! text before and after the value, taking the first of several values, removing trailing commas
//! before `}` or `]`, removing `//` and `/* */` comments, converting `'single-quoted'` strings
//! (where a key or value may start), reading “smart-quoted” strings as strings, escaping raw
//! newlines, tabs and other control characters inside strings, and removing a leading
//! byte-order mark. Repairs only ever touch text outside JSON strings, except the escaping of
//! control characters, so string contents come through unchanged.

use serde_json::Value;

/// The largest model output [`extract_json`] reads, in bytes (64 KiB).
pub const MAX_MODEL_OUTPUT_BYTES: usize = 64 * 1024;

/// The notes [`extract_json`] puts in [`Extracted::repairs`].
pub mod repair {
    /// A leading U+FEFF was removed.
    pub const BYTE_ORDER_MARK: &str = "removed byte-order mark";
    /// The value came from inside a ```` ``` ```` fenced block.
    pub const CODE_FENCE: &str = "removed code fence";
    /// There was other text before the value.
    pub const TEXT_BEFORE: &str = "dropped text before JSON";
    /// There was other text after the value.
    pub const TEXT_AFTER: &str = "dropped text after JSON";
    /// Another complete JSON value followed the one taken.
    pub const FIRST_OF_SEVERAL: &str = "took the first of several JSON values";
    /// A comma directly before `}` or `]` was removed.
    pub const TRAILING_COMMA: &str = "removed trailing comma";
    /// `//` or `/* */` comments were removed.
    pub const COMMENTS: &str = "removed comments";
    /// `'single-quoted'` strings were rewritten with double quotes.
    pub const SINGLE_QUOTES: &str = "converted single-quoted strings";
    /// Strings delimited by “ and ” were rewritten with double quotes.
    pub const SMART_QUOTES: &str = "replaced smart quotes";
    /// Raw newlines, tabs or other control characters inside strings were escaped.
    pub const CONTROL_CHARACTERS: &str = "escaped control characters in strings";
}

/// The value found in a model's text, and the repairs it took to read it.
#[derive(Debug, Clone, PartialEq)]
pub struct Extracted {
    /// The JSON value.
    pub value: Value,
    /// What was changed to read it (texts from [`repair`]), in no particular order; empty when
    /// the text was exactly JSON.
    pub repairs: Vec<String>,
}

impl Extracted {
    /// Whether the text was read without any repair.
    pub fn is_clean(&self) -> bool {
        self.repairs.is_empty()
    }

    /// Whether the repair `note` (one of [`repair`]) was applied.
    pub fn has_repair(&self, note: &str) -> bool {
        self.repairs.iter().any(|r| r == note)
    }
}

/// Why no JSON value could be read from a model's text.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ExtractError {
    /// Nothing in the text looks like JSON.
    #[error("no JSON found in the model output")]
    NoJson,
    /// A JSON value starts but the text ends before it is complete.
    #[error("the model output ends inside a JSON value (truncated)")]
    Truncated,
    /// The text is longer than [`MAX_MODEL_OUTPUT_BYTES`].
    #[error("the model output is {bytes} bytes, over the {limit}-byte limit", limit = MAX_MODEL_OUTPUT_BYTES)]
    TooLarge {
        /// The length of the text, in bytes.
        bytes: usize,
    },
    /// Something JSON-like is there but does not parse even after repairs.
    #[error("malformed JSON in the model output: {0}")]
    Malformed(String),
}

/// Finds the JSON value a model meant in `text` (see the [module docs](self) for the rules).
///
/// ```
/// use colmin_llm::extract::{extract_json, repair};
/// let got = extract_json("Sure! Here is the plan: {\"cav1\": \"STOP\",} Hope this helps").unwrap();
/// assert_eq!(got.value["cav1"], "STOP");
/// assert!(got.has_repair(repair::TEXT_BEFORE));
/// assert!(got.has_repair(repair::TRAILING_COMMA));
/// ```
pub fn extract_json(text: &str) -> Result<Extracted, ExtractError> {
    if text.len() > MAX_MODEL_OUTPUT_BYTES {
        return Err(ExtractError::TooLarge { bytes: text.len() });
    }
    let mut notes = Notes::default();
    let body = match text.strip_prefix('\u{feff}') {
        Some(rest) => {
            notes.add(repair::BYTE_ORDER_MARK);
            rest
        }
        None => text,
    };
    let trimmed = body.trim();
    if trimmed.is_empty() {
        return Err(ExtractError::NoJson);
    }
    if let Ok(value) = serde_json::from_str::<Value>(trimmed) {
        return Ok(notes.finish(value));
    }

    let bytes = body.as_bytes();
    let unfenced = find_value(bytes, 0, bytes.len());
    for fence in fences(body) {
        if let Ok(w) = &unfenced {
            if (w.start..w.end).contains(&fence.open_start) {
                continue;
            }
        }
        let found = match find_value(bytes, fence.content_start, fence.content_end) {
            Ok(found) => found,
            Err(ExtractError::Truncated) => return Err(ExtractError::Truncated),
            Err(_) => match parse_whole(body, fence.content_start, fence.content_end) {
                Some(found) => found,
                None => continue,
            },
        };
        notes.add(repair::CODE_FENCE);
        let clean_before =
            body[..fence.open_start].trim().is_empty() && body[fence.content_start..found.start].trim().is_empty();
        if !clean_before {
            notes.add(repair::TEXT_BEFORE);
        }
        let clean_after = if found.end <= fence.content_end {
            body[found.end..fence.content_end].trim().is_empty() && body[fence.close_end..].trim().is_empty()
        } else {
            body[found.end..].trim().is_empty()
        };
        if !clean_after {
            notes.add(repair::TEXT_AFTER);
        }
        return Ok(notes.found(bytes, found));
    }

    let found = unfenced?;
    if !body[..found.start].trim().is_empty() {
        notes.add(repair::TEXT_BEFORE);
    }
    if !body[found.end..].trim().is_empty() {
        notes.add(repair::TEXT_AFTER);
    }
    Ok(notes.found(bytes, found))
}

/// Repair notes collected so far.
#[derive(Default)]
struct Notes(Vec<String>);

impl Notes {
    fn add(&mut self, note: &str) {
        if !self.0.iter().any(|n| n == note) {
            self.0.push(note.to_string());
        }
    }

    fn finish(self, value: Value) -> Extracted {
        Extracted { value, repairs: self.0 }
    }

    /// Finishes with `found`, noting its own repairs and whether another value follows it.
    fn found(mut self, bytes: &[u8], found: Found) -> Extracted {
        for note in found.repairs {
            self.add(note);
        }
        if find_value(bytes, found.end, bytes.len()).is_ok() {
            self.add(repair::FIRST_OF_SEVERAL);
        }
        self.finish(found.value)
    }
}

/// A value found at `start..end` (byte offsets) of the text.
struct Found {
    value: Value,
    start: usize,
    end: usize,
    repairs: Vec<&'static str>,
}

/// A fenced block: the opening ```` ``` ```` at `open_start`, the content, and the end of the
/// closing fence (the end of the text when the fence is never closed).
struct Fence {
    open_start: usize,
    content_start: usize,
    content_end: usize,
    close_end: usize,
}

/// The fenced blocks of `body`, pairing ```` ``` ```` markers in order.
fn fences(body: &str) -> Vec<Fence> {
    let mut out = Vec::new();
    let mut pos = 0;
    while let Some(offset) = body[pos..].find("```") {
        let open_start = pos + offset;
        let mut content_start = open_start + 3;
        // An info string (```json) runs up to whitespace or the start of the value.
        let info = body[content_start..]
            .bytes()
            .take_while(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'+' | b'-' | b'.'))
            .count();
        let after_info = body.as_bytes().get(content_start + info);
        if after_info.is_none_or(|b| b.is_ascii_whitespace() || matches!(b, b'{' | b'[')) {
            content_start += info;
        }
        match body[content_start..].find("```") {
            Some(len) => {
                let content_end = content_start + len;
                out.push(Fence { open_start, content_start, content_end, close_end: content_end + 3 });
                pos = content_end + 3;
            }
            None => {
                out.push(Fence { open_start, content_start, content_end: body.len(), close_end: body.len() });
                break;
            }
        }
    }
    out
}

/// The whole of `body[start..end]`, trimmed, as JSON (a scalar in a fence, say).
fn parse_whole(body: &str, start: usize, end: usize) -> Option<Found> {
    let content = &body[start..end];
    let trimmed = content.trim_start();
    let start = start + (content.len() - trimmed.len());
    let trimmed = trimmed.trim_end();
    if trimmed.is_empty() {
        return None;
    }
    let value = serde_json::from_str::<Value>(trimmed).ok()?;
    Some(Found { value, start, end: start + trimmed.len(), repairs: Vec::new() })
}

const LEFT_QUOTE: &[u8] = "\u{201c}".as_bytes();
const RIGHT_QUOTE: &[u8] = "\u{201d}".as_bytes();

fn smart_quote_at(s: &[u8], i: usize) -> bool {
    s[i..].starts_with(LEFT_QUOTE) || s[i..].starts_with(RIGHT_QUOTE)
}

/// Whether the `{` or `[` at `s[i]` may start a JSON value (rather than being prose).
fn is_candidate(s: &[u8], i: usize) -> bool {
    let mut j = i + 1;
    while j < s.len() && s[j].is_ascii_whitespace() {
        j += 1;
    }
    let Some(&next) = s.get(j) else {
        // An opening bracket at the very end: output cut off right after it.
        return true;
    };
    let rest = &s[j..];
    let common = matches!(next, b'"' | b'\'' | b'/') || smart_quote_at(s, j);
    match s[i] {
        b'{' => common || next == b'}',
        _ => {
            common
                || matches!(next, b'{' | b'[' | b']' | b'-' | b'0'..=b'9')
                || rest.starts_with(b"true")
                || rest.starts_with(b"false")
                || rest.starts_with(b"null")
        }
    }
}

/// The first value whose candidate starts in `from..starts_before` (the candidate itself may
/// run past `starts_before`).
fn find_value(s: &[u8], from: usize, starts_before: usize) -> Result<Found, ExtractError> {
    let mut first_error: Option<String> = None;
    let mut i = from;
    while i < starts_before.min(s.len()) {
        if matches!(s[i], b'{' | b'[') && is_candidate(s, i) {
            match scan(s, i) {
                Scan::Closed { end, text, repairs } => match serde_json::from_str::<Value>(&text) {
                    Ok(value) => return Ok(Found { value, start: i, end, repairs }),
                    Err(e) => {
                        first_error.get_or_insert_with(|| e.to_string());
                        i = end;
                        continue;
                    }
                },
                Scan::Unclosed => return Err(ExtractError::Truncated),
                Scan::Mismatch { at } => {
                    first_error.get_or_insert_with(|| {
                        format!("`{}` at byte {at} does not close the bracket opened at byte {i}", s[at] as char)
                    });
                    i = at + 1;
                    continue;
                }
            }
        }
        i += 1;
    }
    Err(first_error.map_or(ExtractError::NoJson, ExtractError::Malformed))
}

fn note(repairs: &mut Vec<&'static str>, r: &'static str) {
    if !repairs.contains(&r) {
        repairs.push(r);
    }
}

/// The result of bracket-matching from an opening bracket.
enum Scan {
    /// The value closes at `end` (exclusive); `text` is it with repairs applied.
    Closed { end: usize, text: String, repairs: Vec<&'static str> },
    /// The text ends inside the value.
    Unclosed,
    /// The closing bracket at `at` does not match the innermost open one.
    Mismatch { at: usize },
}

/// Which kind of string is being copied.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Quote {
    Double,
    Single,
    Smart,
}

/// Matches brackets from the `{` or `[` at `s[start]`, respecting strings and escapes and
/// skipping comments, and copies the value with the repairs applied.
fn scan(s: &[u8], start: usize) -> Scan {
    let mut out: Vec<u8> = Vec::new();
    let mut repairs: Vec<&'static str> = Vec::new();
    let mut stack: Vec<u8> = Vec::new();
    // Where in `out` a comma waits to see whether a closing bracket follows it.
    let mut pending_comma: Option<usize> = None;
    // The last significant byte outside strings (decides where a single quote opens a string).
    let mut last = 0u8;
    let mut i = start;
    while i < s.len() {
        let b = s[i];
        let quote = match b {
            b'"' => Some((Quote::Double, 1)),
            b'\'' if matches!(last, b'{' | b'[' | b',' | b':') => Some((Quote::Single, 1)),
            0xE2 if smart_quote_at(s, i) => Some((Quote::Smart, LEFT_QUOTE.len())),
            _ => None,
        };
        if let Some((kind, len)) = quote {
            match kind {
                Quote::Double => {}
                Quote::Single => note(&mut repairs, repair::SINGLE_QUOTES),
                Quote::Smart => note(&mut repairs, repair::SMART_QUOTES),
            }
            match copy_string(s, i + len, kind, &mut out) {
                Some((next, escaped)) => {
                    if escaped {
                        note(&mut repairs, repair::CONTROL_CHARACTERS);
                    }
                    i = next;
                }
                None => return Scan::Unclosed,
            }
            pending_comma = None;
            last = b'"';
            continue;
        }
        match b {
            b'/' if s.get(i + 1) == Some(&b'/') => {
                note(&mut repairs, repair::COMMENTS);
                while i < s.len() && s[i] != b'\n' {
                    i += 1;
                }
            }
            b'/' if s.get(i + 1) == Some(&b'*') => {
                note(&mut repairs, repair::COMMENTS);
                match s[i + 2..].windows(2).position(|w| w == b"*/") {
                    Some(p) => i += 2 + p + 2,
                    None => return Scan::Unclosed,
                }
                out.push(b' ');
            }
            b'{' | b'[' => {
                stack.push(if b == b'{' { b'}' } else { b']' });
                out.push(b);
                pending_comma = None;
                last = b;
                i += 1;
            }
            b'}' | b']' => {
                if stack.last() != Some(&b) {
                    return Scan::Mismatch { at: i };
                }
                stack.pop();
                if let Some(at) = pending_comma.take() {
                    out.remove(at);
                    note(&mut repairs, repair::TRAILING_COMMA);
                }
                out.push(b);
                last = b;
                i += 1;
                if stack.is_empty() {
                    return match String::from_utf8(out) {
                        Ok(text) => Scan::Closed { end: i, text, repairs },
                        // Only ASCII bytes and whole characters are ever changed, so this does
                        // not happen; treat it as a value that does not parse.
                        Err(_) => Scan::Closed { end: i, text: String::new(), repairs },
                    };
                }
            }
            b',' => {
                pending_comma = Some(out.len());
                out.push(b);
                last = b;
                i += 1;
            }
            b' ' | b'\t' | b'\n' | b'\r' => {
                out.push(b);
                i += 1;
            }
            _ => {
                out.push(b);
                pending_comma = None;
                last = b;
                i += 1;
            }
        }
    }
    Scan::Unclosed
}

/// Copies the string whose content starts at `s[i]` into `out` as a double-quoted JSON string.
/// Returns the index after its closing quote and whether control characters were escaped, or
/// `None` when the text ends inside it.
fn copy_string(s: &[u8], mut i: usize, kind: Quote, out: &mut Vec<u8>) -> Option<(usize, bool)> {
    let mut escaped = false;
    out.push(b'"');
    loop {
        let b = *s.get(i)?;
        match b {
            b'"' if kind == Quote::Double => {
                out.push(b'"');
                return Some((i + 1, escaped));
            }
            b'\'' if kind == Quote::Single => {
                out.push(b'"');
                return Some((i + 1, escaped));
            }
            0xE2 if kind == Quote::Smart && smart_quote_at(s, i) => {
                out.push(b'"');
                return Some((i + RIGHT_QUOTE.len(), escaped));
            }
            b'\\' => {
                let next = *s.get(i + 1)?;
                if next == b'\'' && kind != Quote::Double {
                    // \' is not a JSON escape; outside double quotes it means a plain quote.
                    out.push(b'\'');
                } else {
                    out.push(b'\\');
                    out.push(next);
                }
                i += 2;
            }
            b'"' => {
                out.extend_from_slice(b"\\\"");
                i += 1;
            }
            b'\n' => {
                out.extend_from_slice(b"\\n");
                escaped = true;
                i += 1;
            }
            b'\r' => {
                out.extend_from_slice(b"\\r");
                escaped = true;
                i += 1;
            }
            b'\t' => {
                out.extend_from_slice(b"\\t");
                escaped = true;
                i += 1;
            }
            0x00..=0x1f => {
                out.extend_from_slice(format!("\\u{b:04x}").as_bytes());
                escaped = true;
                i += 1;
            }
            _ => {
                out.push(b);
                i += 1;
            }
        }
    }
}

#[doc(hidden)]
pub mod fuzzing;

#[cfg(test)]
mod tests;
