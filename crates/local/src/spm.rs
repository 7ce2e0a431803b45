//! The SentencePiece-style tokenizer of GGUF files whose `tokenizer.ggml.model` is `llama`
//! (Gemma, Llama 2, Mistral): pieces with scores, `▁` for a space, byte fallback to the `<0xNN>`
//! tokens, and "user defined" pieces (Gemma's runs of newlines, tabs and spaces, a few HTML
//! tags) that are matched whole in the text before anything else.
//!
//! It follows llama.cpp's reading of the same metadata, so that a prompt has the same token ids
//! in colmin as in a llama.cpp server: the text is cut at every user-defined piece (longest
//! pieces first), each remaining stretch has its spaces replaced by `▁` (and, where the file
//! says `add_space_prefix`, one put in front), is split into characters, and the adjacent pair
//! whose joined text is the best-scoring piece is merged, again and again; what no piece covers
//! falls back to its bytes.

use std::collections::{BinaryHeap, HashMap};

/// llama.cpp's token types (`tokenizer.ggml.token_type`).
pub mod kind {
    /// An ordinary piece.
    pub const NORMAL: i32 = 1;
    /// The unknown token.
    pub const UNKNOWN: i32 = 2;
    /// A control token (`<bos>`, `<start_of_turn>`): never read from text.
    pub const CONTROL: i32 = 3;
    /// A piece matched whole in text before the merges (`\n\n`, `<table>`).
    pub const USER_DEFINED: i32 = 4;
    /// An unused slot.
    pub const UNUSED: i32 = 5;
    /// A byte-fallback token `<0xNN>`.
    pub const BYTE: i32 = 6;
}

/// The escaped space of SentencePiece pieces.
pub const SPACE: char = '\u{2581}';

/// A SentencePiece vocabulary, ready to encode text.
#[derive(Debug, Clone)]
pub struct Spm {
    /// Piece text to id (a repeated text keeps its last id, as in llama.cpp).
    ids: HashMap<String, u32>,
    scores: Vec<f32>,
    /// The `<0xNN>` token of each byte.
    bytes: [Option<u32>; 256],
    unknown: Option<u32>,
    /// User-defined pieces, longest first.
    user_defined: Vec<(String, u32)>,
    add_space_prefix: bool,
}

/// The byte a `<0xNN>` piece stands for.
pub fn byte_piece(piece: &str) -> Option<u8> {
    let hex = piece.strip_prefix("<0x")?.strip_suffix('>')?;
    if hex.len() != 2 {
        return None;
    }
    u8::from_str_radix(hex, 16).ok()
}

/// A candidate merge of two adjacent symbols: the best score first, then the leftmost.
#[derive(Debug, PartialEq)]
struct Bigram {
    score: f32,
    left: usize,
    right: usize,
    /// The joined length when queued (a symbol that grew since makes the entry stale).
    len: usize,
}

impl Eq for Bigram {}

impl PartialOrd for Bigram {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Bigram {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.score.total_cmp(&other.score).then_with(|| other.left.cmp(&self.left))
    }
}

/// A run of the text being merged: a byte range, and its neighbours still alive.
#[derive(Debug, Clone, Copy)]
struct Symbol {
    start: usize,
    len: usize,
    prev: Option<usize>,
    next: Option<usize>,
}

impl Spm {
    /// The vocabulary of `tokens` with their `scores` and llama.cpp token `types`.
    pub fn new(tokens: &[String], scores: &[f32], types: &[i32], add_space_prefix: bool) -> Result<Spm, String> {
        if scores.len() != tokens.len() || types.len() != tokens.len() {
            return Err(format!("{} tokens but {} scores and {} token types", tokens.len(), scores.len(), types.len()));
        }
        let mut ids = HashMap::with_capacity(tokens.len());
        let mut bytes = [None; 256];
        let mut unknown = None;
        let mut user_defined = Vec::new();
        for (id, (piece, &kind)) in tokens.iter().zip(types).enumerate() {
            let id = id as u32;
            ids.insert(piece.clone(), id);
            match kind {
                kind::BYTE => {
                    if let Some(b) = byte_piece(piece) {
                        bytes[b as usize] = Some(id);
                    }
                }
                kind::UNKNOWN => unknown = unknown.or(Some(id)),
                kind::USER_DEFINED if !piece.is_empty() => user_defined.push((piece.clone(), id)),
                _ => {}
            }
        }
        // Longest first; equal lengths in id order (a stable sort keeps it).
        user_defined.sort_by_key(|(piece, _)| std::cmp::Reverse(piece.len()));
        Ok(Spm { ids, scores: scores.to_vec(), bytes, unknown, user_defined, add_space_prefix })
    }

    /// Whether a space is put in front of text that follows a special token or starts the
    /// input (`tokenizer.ggml.add_space_prefix`).
    pub fn add_space_prefix(&self) -> bool {
        self.add_space_prefix
    }

    /// The token ids of `text`, with a space prefix where the vocabulary asks for one.
    pub fn encode(&self, text: &str) -> Vec<u32> {
        self.encode_with(text, self.add_space_prefix)
    }

    /// The token ids of `text`; `space_prefix`: put a space in front of each stretch of text
    /// that starts the input or follows a user-defined piece (llama.cpp's rule).
    pub fn encode_with(&self, text: &str, space_prefix: bool) -> Vec<u32> {
        let mut out = Vec::new();
        let mut after_special = true;
        for fragment in self.partition(text) {
            match fragment {
                Fragment::Token(id) => {
                    out.push(id);
                    after_special = true;
                }
                Fragment::Text(t) => {
                    let mut escaped = String::with_capacity(t.len() + 3);
                    if space_prefix && after_special {
                        escaped.push(SPACE);
                    }
                    escaped.extend(t.chars().map(|c| if c == ' ' { SPACE } else { c }));
                    self.merge(&escaped, &mut out);
                    after_special = false;
                }
            }
        }
        out
    }

    /// `text` cut at every occurrence of a user-defined piece, the longest pieces first.
    fn partition<'a>(&self, text: &'a str) -> Vec<Fragment<'a>> {
        let mut fragments = vec![Fragment::Text(text)];
        for (piece, id) in &self.user_defined {
            if !text.contains(piece.as_str()) {
                continue;
            }
            let mut next = Vec::with_capacity(fragments.len() + 2);
            for f in fragments {
                let Fragment::Text(mut rest) = f else {
                    next.push(f);
                    continue;
                };
                while let Some(at) = rest.find(piece.as_str()) {
                    if at > 0 {
                        next.push(Fragment::Text(&rest[..at]));
                    }
                    next.push(Fragment::Token(*id));
                    rest = &rest[at + piece.len()..];
                }
                if !rest.is_empty() {
                    next.push(Fragment::Text(rest));
                }
            }
            fragments = next;
        }
        fragments
    }

    fn queue(
        &self,
        text: &str,
        symbols: &[Symbol],
        left: Option<usize>,
        right: Option<usize>,
        heap: &mut BinaryHeap<Bigram>,
    ) {
        let (Some(l), Some(r)) = (left, right) else { return };
        let (a, b) = (symbols[l], symbols[r]);
        let joined = &text[a.start..b.start + b.len];
        if let Some(&id) = self.ids.get(joined) {
            let score = self.scores.get(id as usize).copied().unwrap_or(f32::NEG_INFINITY);
            heap.push(Bigram { score, left: l, right: r, len: joined.len() });
        }
    }

    /// Appends the tokens of one escaped stretch of text.
    fn merge(&self, text: &str, out: &mut Vec<u32>) {
        if text.is_empty() {
            return;
        }
        let mut symbols: Vec<Symbol> =
            text.char_indices().map(|(start, c)| Symbol { start, len: c.len_utf8(), prev: None, next: None }).collect();
        let n = symbols.len();
        for (i, s) in symbols.iter_mut().enumerate() {
            s.prev = i.checked_sub(1);
            s.next = (i + 1 < n).then_some(i + 1);
        }
        let mut heap = BinaryHeap::new();
        for i in 1..n {
            self.queue(text, &symbols, Some(i - 1), Some(i), &mut heap);
        }
        while let Some(b) = heap.pop() {
            let (l, r) = (symbols[b.left], symbols[b.right]);
            // Stale: one side was merged away or grew since this pair was queued.
            if l.len == 0 || r.len == 0 || l.len + r.len != b.len || l.next != Some(b.right) {
                continue;
            }
            symbols[b.left].len += r.len;
            symbols[b.left].next = r.next;
            symbols[b.right].len = 0;
            if let Some(nx) = r.next {
                symbols[nx].prev = Some(b.left);
            }
            self.queue(text, &symbols, symbols[b.left].prev, Some(b.left), &mut heap);
            self.queue(text, &symbols, Some(b.left), symbols[b.left].next, &mut heap);
        }
        let mut at = Some(0);
        while let Some(i) = at {
            let s = symbols[i];
            self.emit(&text[s.start..s.start + s.len], out);
            at = s.next;
        }
    }

    /// The token of one merged symbol, or its bytes' tokens.
    fn emit(&self, piece: &str, out: &mut Vec<u32>) {
        if let Some(&id) = self.ids.get(piece) {
            out.push(id);
            return;
        }
        for b in piece.bytes() {
            if let Some(id) = self.bytes[b as usize].or(self.unknown) {
                out.push(id);
            }
        }
    }
}

/// A stretch of the input: text still to be merged, or a user-defined piece already matched.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Fragment<'a> {
    Text(&'a str),
    Token(u32),
}

/// The bytes a piece stands for when decoded: `▁` as a space, `<0xNN>` as its byte.
pub fn piece_bytes(piece: &str, kind: i32) -> Vec<u8> {
    if kind == kind::BYTE {
        if let Some(b) = byte_piece(piece) {
            return vec![b];
        }
    }
    piece.replace(SPACE, " ").into_bytes()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vocab() -> Spm {
        // ids: 0 <unk>, 1 <0x41> 'A', 2 '▁', 3 'a', 4 'b', 5 'ab', 6 '▁ab', 7 '\n\n', 8 'c', 9 'bc'
        let tokens: Vec<String> =
            ["<unk>", "<0x41>", "\u{2581}", "a", "b", "ab", "\u{2581}ab", "\n\n", "c", "bc"].map(String::from).to_vec();
        let scores = [0.0, 0.0, -1.0, -2.0, -3.0, -4.0, -5.0, 0.0, -6.0, -1.0];
        let types = [2, 6, 1, 1, 1, 1, 1, 4, 1, 1];
        Spm::new(&tokens, &scores, &types, false).expect("vocab")
    }

    #[test]
    fn merges_the_best_scoring_pair_first() {
        // "abc": "bc" (-1) beats "ab" (-4), so a + bc.
        assert_eq!(vocab().encode("abc"), vec![3, 9]);
        // " ab": "▁ab" is reached through "ab".
        assert_eq!(vocab().encode(" ab"), vec![6]);
    }

    #[test]
    fn falls_back_to_bytes_and_unknown() {
        // 'A' has a byte token; 'Z' has none and becomes <unk>.
        assert_eq!(vocab().encode("AZ"), vec![1, 0]);
    }

    #[test]
    fn user_defined_pieces_are_cut_out_first() {
        assert_eq!(vocab().encode("a\n\nb"), vec![3, 7, 4]);
    }

    #[test]
    fn space_prefix_follows_the_vocabulary() {
        let mut v = vocab();
        v.add_space_prefix = true;
        assert_eq!(v.encode("ab"), vec![6]);
        assert_eq!(v.encode_with("ab", false), vec![5]);
    }

    #[test]
    fn pieces_decode_to_their_bytes() {
        assert_eq!(piece_bytes("\u{2581}ab", kind::NORMAL), b" ab");
        assert_eq!(piece_bytes("<0x0A>", kind::BYTE), b"\n");
    }
}
