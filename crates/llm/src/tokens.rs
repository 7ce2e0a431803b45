//! A deterministic estimate of BPE token counts, for backends that report no usage.
//!
//! The estimate imitates the GPT-style pre-tokenisers (the regular expressions that split text
//! before byte-pair merges) and then charges each piece what a vocabulary of about 100k entries
//! typically charges for it:
//!
//! | piece | tokens |
//! |---|---|
//! | a run of letters of length *n* (one space before it is absorbed) | 1 if *n* ≤ 8, else ⌈*n*/4⌉ − 1 |
//! | an English contraction (`'s`, `'t`, `'re`, `'ve`, `'m`, `'ll`, `'d`), wherever it occurs | 1 |
//! | a run of ASCII digits of length *n* | ⌈*n*/3⌉ (digits are merged in groups of up to 3) |
//! | a run of other ASCII symbols/punctuation of length *n* | ⌈*n*/2⌉ |
//! | a CJK, kana or hangul character (U+3000 and above), an emoji or other non-ASCII symbol | 1 each |
//! | a run of whitespace, less the one space absorbed by the next piece | 1 if anything is left |
//!
//! Non-ASCII letters below U+3000 (accented Latin, Greek, Cyrillic, ...) are part of letter runs
//! and count double towards *n*, since they take two UTF-8 bytes and merge less often.
//!
//! It is an estimate: typical English prose and JSON land within about ±20% of `cl100k`
//! counts. It never depends on anything but the text, so runs are reproducible. On the
//! negotiation's own traffic (one three-round negotiation of two CAVs with the embedded model,
//! 13 calls: `cargo test -p colmin-negotiate --test token_estimate -- --nocapture`) the
//! prompts are 6,213 estimated against 5,941 `cl100k` tokens (+5 %) and the compact JSON
//! answers 1,150 against 918 (+25 %: a run such as `":"` or `","` is charged two tokens, which
//! `cl100k` encodes as one), so modelled decode times are on the long side. Counting with
//! `cl100k` instead is tens of times slower (a one-off timing, release build: 1.37 ms against
//! 24 us for those texts).
//!
//! For exact counts of a real BPE vocabulary, [`count_tokens`] and [`count_prompt_tokens`]
//! use OpenAI's `cl100k_base` encoding (the `tiktoken-rs` crate, whose vocabulary is compiled
//! into the binary: no download, no network). The HTTP backend uses them when a server reports
//! no usage ([`UsageSource::Counted`](crate::UsageSource::Counted)). They count `cl100k_base`
//! tokens, not the serving model's own vocabulary, so for other model families they are close
//! but not exact.

use std::sync::OnceLock;

use crate::chat::Message;

/// Tokens the chat template adds around each message (role markers, separators).
pub const TOKENS_PER_MESSAGE: u64 = 4;

/// Tokens the chat template adds to prime the assistant's reply, once per prompt.
pub const REPLY_PRIMING_TOKENS: u64 = 3;

#[derive(Clone, Copy, PartialEq, Eq)]
enum Class {
    Space,
    Letter,
    Digit,
    Symbol,
    /// Counted one token per character, never merged.
    Single,
}

fn class(c: char) -> Class {
    if c.is_whitespace() {
        Class::Space
    } else if c.is_ascii_digit() {
        Class::Digit
    } else if c.is_ascii() {
        if c.is_ascii_alphabetic() {
            Class::Letter
        } else {
            Class::Symbol
        }
    } else if c.is_alphabetic() && (c as u32) < 0x3000 {
        Class::Letter
    } else {
        Class::Single
    }
}

/// [`class`] of every ASCII byte, looked up on the fast path.
const ASCII_CLASS: [Class; 128] = {
    let mut t = [Class::Symbol; 128];
    let mut i = 0;
    while i < 128 {
        let c = i as u8;
        t[i] = if matches!(c, b' ' | 9..=13) {
            Class::Space
        } else if c.is_ascii_digit() {
            Class::Digit
        } else if c.is_ascii_alphabetic() {
            Class::Letter
        } else {
            Class::Symbol
        };
        i += 1;
    }
    t
};

fn letter_tokens(units: u64) -> u64 {
    if units <= 8 {
        1
    } else {
        units.div_ceil(4) - 1
    }
}

const CONTRACTIONS: [&str; 7] = ["'ll", "'re", "'ve", "'s", "'t", "'m", "'d"];

/// A deterministic estimate of how many BPE tokens `text` is (see the [module docs](self) for
/// the method). The empty string is 0 tokens.
///
/// ```
/// use colmin_llm::estimate_tokens;
/// assert_eq!(estimate_tokens(""), 0);
/// assert_eq!(estimate_tokens("STOP"), 1);
/// assert_eq!(estimate_tokens("Hello, world!"), 4);
/// ```
pub fn estimate_tokens(text: &str) -> u64 {
    if text.is_ascii() {
        estimate_ascii(text.as_bytes())
    } else {
        estimate_chars(text)
    }
}

/// A unit of text the estimate walks over: an ASCII byte (the fast path: prompts are mostly
/// ASCII and need no decoding) or a `char`.
trait Unit: Copy {
    fn class(self) -> Class;
    /// How much a unit counts towards a letter run (non-ASCII letters count double).
    fn letter_units(self) -> u64;
    /// Equality with an ASCII byte, ignoring case.
    fn eq_ascii_ignore_case(self, b: u8) -> bool;
}

impl Unit for u8 {
    fn class(self) -> Class {
        ASCII_CLASS[(self & 0x7f) as usize]
    }
    fn letter_units(self) -> u64 {
        1
    }
    fn eq_ascii_ignore_case(self, b: u8) -> bool {
        self.eq_ignore_ascii_case(&b)
    }
}

impl Unit for char {
    fn class(self) -> Class {
        class(self)
    }
    fn letter_units(self) -> u64 {
        if self.is_ascii() {
            1
        } else {
            2
        }
    }
    fn eq_ascii_ignore_case(self, b: u8) -> bool {
        self.eq_ignore_ascii_case(&(b as char))
    }
}

/// The count over ASCII bytes.
fn estimate_ascii(b: &[u8]) -> u64 {
    estimate_units(b)
}

/// The count over decoded characters.
fn estimate_chars(text: &str) -> u64 {
    estimate_units(&text.chars().collect::<Vec<char>>())
}

fn estimate_units<U: Unit>(u: &[U]) -> u64 {
    let mut tokens = 0u64;
    let mut i = 0;
    let run = |i: &mut usize, c: Class| {
        let start = *i;
        while *i < u.len() && u[*i].class() == c {
            *i += 1;
        }
        *i - start
    };
    while i < u.len() {
        match u[i].class() {
            Class::Space => {
                let mut len = run(&mut i, Class::Space);
                // A single space before the next piece belongs to that piece.
                if i < u.len() && u[i - 1].eq_ascii_ignore_case(b' ') {
                    len -= 1;
                }
                if len > 0 {
                    tokens += 1;
                }
            }
            Class::Letter => {
                let mut units = 0u64;
                while i < u.len() && u[i].class() == Class::Letter {
                    units += u[i].letter_units();
                    i += 1;
                }
                tokens += letter_tokens(units);
            }
            Class::Digit => tokens += (run(&mut i, Class::Digit) as u64).div_ceil(3),
            Class::Symbol => {
                if u[i].eq_ascii_ignore_case(b'\'') {
                    let rest = &u[i..u.len().min(i + 3)];
                    let hit = CONTRACTIONS.iter().find(|k| {
                        let k = k.as_bytes();
                        rest.len() >= k.len() && rest.iter().zip(k).all(|(x, &y)| x.eq_ascii_ignore_case(y))
                    });
                    if let Some(contraction) = hit {
                        tokens += 1;
                        i += contraction.len();
                        continue;
                    }
                }
                tokens += (run(&mut i, Class::Symbol) as u64).div_ceil(2);
            }
            Class::Single => {
                tokens += 1;
                i += 1;
            }
        }
    }
    tokens
}

/// A deterministic estimate of the prompt tokens of a chat: each message's content
/// ([`estimate_tokens`]) plus [`TOKENS_PER_MESSAGE`] (4) for its template markers, plus
/// [`REPLY_PRIMING_TOKENS`] (3) once for the assistant's reply header. No messages: 0.
///
/// ```
/// use colmin_llm::{estimate_prompt_tokens, Message};
/// assert_eq!(estimate_prompt_tokens(&[]), 0);
/// assert_eq!(estimate_prompt_tokens(&[Message::user("STOP")]), 1 + 4 + 3);
/// ```
pub fn estimate_prompt_tokens(messages: &[Message]) -> u64 {
    if messages.is_empty() {
        return 0;
    }
    messages.iter().map(|m| estimate_tokens(&m.content) + TOKENS_PER_MESSAGE).sum::<u64>() + REPLY_PRIMING_TOKENS
}

/// The `cl100k_base` tokenizer, built once on first use (`None` if it could not be built,
/// which does not happen with the vocabulary bundled in the binary).
fn cl100k() -> Option<&'static tiktoken_rs::CoreBPE> {
    static BPE: OnceLock<Option<tiktoken_rs::CoreBPE>> = OnceLock::new();
    BPE.get_or_init(|| tiktoken_rs::cl100k_base().ok()).as_ref()
}

/// The exact number of `cl100k_base` BPE tokens of `text` (special tokens are not
/// recognised: `<|endoftext|>` counts as the plain text it is), or `None` if the tokenizer is
/// not available. The first call builds the tokenizer (a fraction of a second).
///
/// ```
/// use colmin_llm::count_tokens;
/// assert_eq!(count_tokens(""), Some(0));
/// assert_eq!(count_tokens("Hello, world!"), Some(4));
/// ```
pub fn count_tokens(text: &str) -> Option<u64> {
    let bpe = cl100k()?;
    Some(bpe.encode_ordinary(text).len() as u64)
}

/// The prompt tokens of a chat counted with [`count_tokens`], with the same per-message
/// template overhead as [`estimate_prompt_tokens`] ([`TOKENS_PER_MESSAGE`] per message,
/// [`REPLY_PRIMING_TOKENS`] once); no messages: 0. `None` if the tokenizer is not available.
pub fn count_prompt_tokens(messages: &[Message]) -> Option<u64> {
    if messages.is_empty() {
        return Some(0);
    }
    let mut total = REPLY_PRIMING_TOKENS;
    for m in messages {
        total += count_tokens(&m.content)? + TOKENS_PER_MESSAGE;
    }
    Some(total)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ascii_fast_path_counts_like_the_general_one() {
        let samples = [
            "",
            "STOP",
            "Hello, world!",
            "I'll go first; you're next, aren't you? It's 12345 m away...",
            "{\"messages\": [{\"strategy\": \"aggressive\", \"my_intent\": \"FASTER\"}]}\n\n  end",
            "  leading and trailing  ",
            "'S 'LL x'd 'q",
        ];
        for s in samples {
            assert_eq!(estimate_ascii(s.as_bytes()), estimate_chars(s), "{s:?}");
        }
        for c in 0u8..128 {
            assert!(ASCII_CLASS[c as usize] == class(c as char), "byte {c}");
        }
    }

    #[test]
    fn empty_and_single_words() {
        assert_eq!(estimate_tokens(""), 0);
        assert_eq!(estimate_tokens("STOP"), 1);
        assert_eq!(estimate_tokens("FASTER"), 1);
        assert_eq!(estimate_tokens("   "), 1);
    }

    #[test]
    fn long_words_split() {
        // 8 letters: one token; 9..=12: 2; 13..=16: 3.
        assert_eq!(estimate_tokens("yielding"), 1);
        assert_eq!(estimate_tokens("negotiate"), 2);
        assert_eq!(estimate_tokens("intersection"), 2);
        assert_eq!(estimate_tokens("intersections"), 3);
        // 34 letters: ceil(34/4) - 1 = 8.
        assert_eq!(estimate_tokens("supercalifragilisticexpialidocious"), 8);
    }

    #[test]
    fn sentence_hand_counted() {
        // The | ego | vehicle | yields | at | the | intersection (2) | . => 9
        assert_eq!(estimate_tokens("The ego vehicle yields at the intersection."), 9);
        // Hello | , | world | ! => 4
        assert_eq!(estimate_tokens("Hello, world!"), 4);
        // It | 's | cav | 2 | 's | turn | . => 7
        assert_eq!(estimate_tokens("It's cav2's turn."), 7);
        // don | 't => 2 ; it | 's | x => 3 (contractions split anywhere, as in GPT-2's regex)
        assert_eq!(estimate_tokens("don't"), 2);
        assert_eq!(estimate_tokens("it'sx"), 3);
    }

    #[test]
    fn numbers_and_json() {
        assert_eq!(estimate_tokens("7"), 1);
        assert_eq!(estimate_tokens("123456"), 2);
        assert_eq!(estimate_tokens("1234567"), 3);
        // 3 | . | 5 => 3
        assert_eq!(estimate_tokens("3.5"), 3);
        // {" | speed | ": | 12 | } => 5
        assert_eq!(estimate_tokens(r#"{"speed": 12}"#), 5);
    }

    #[test]
    fn whitespace_and_newlines() {
        // a | b: the single space is absorbed.
        assert_eq!(estimate_tokens("a b"), 2);
        // a | "  " (two of three spaces) | b
        assert_eq!(estimate_tokens("a   b"), 3);
        // a | \n | b
        assert_eq!(estimate_tokens("a\nb"), 3);
        // trailing space stands alone
        assert_eq!(estimate_tokens("a "), 2);
    }

    #[test]
    fn non_ascii() {
        // Each CJK character is a token.
        assert_eq!(estimate_tokens("你好世界"), 4);
        // café: 3 ASCII + é (2 units) = 5 units -> 1
        assert_eq!(estimate_tokens("café"), 1);
        // Emoji: one each.
        assert_eq!(estimate_tokens("ok 🚗🚕"), 3);
    }

    #[test]
    fn deterministic_and_monotone_under_concatenation() {
        let a = "cav1 proposes: STOP, then FASTER after cav2 clears zone 3.";
        assert_eq!(estimate_tokens(a), estimate_tokens(a));
        let doubled = format!("{a}\n{a}");
        assert!(estimate_tokens(&doubled) >= 2 * estimate_tokens(a));
    }

    #[test]
    fn prompt_overhead() {
        assert_eq!(estimate_prompt_tokens(&[]), 0);
        let messages = [Message::system("STOP"), Message::user("Hello, world!")];
        assert_eq!(estimate_prompt_tokens(&messages), (1 + 4) + (4 + 4) + 3);
        assert_eq!(estimate_prompt_tokens(&[Message::assistant("")]), 4 + 3);
    }

    #[test]
    fn bpe_counts_are_exact_cl100k() {
        // Known cl100k_base counts.
        assert_eq!(count_tokens("Hello, world!"), Some(4));
        assert_eq!(count_tokens("hello world"), Some(2));
        assert_eq!(count_tokens(""), Some(0));
        assert_eq!(count_prompt_tokens(&[]), Some(0));
        assert_eq!(count_prompt_tokens(&[Message::user("hello world")]), Some(2 + 4 + 3));
        // The estimate is in the same range on prose.
        let text = "The ego vehicle yields at the intersection while cav2 turns left.";
        let (counted, estimated) = (count_tokens(text).unwrap_or(0), estimate_tokens(text));
        assert!(counted.abs_diff(estimated) * 5 <= counted, "{counted} vs {estimated}");
    }
}
