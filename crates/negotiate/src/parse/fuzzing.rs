//! The bodies of the model-answer fuzz targets (`fuzz/fuzz_targets/parse_*.rs`), shared with the
//! corpus test `crates/bench/tests/fuzz_corpus.rs` so that every input the fuzzer ever kept or crashed on is
//! replayed by `cargo test`. Each takes the raw input: a few header bytes choose the group (which
//! vehicle ids, whose answer, how many candidates), the rest is the model's text (invalid UTF-8
//! replaced, as a model server's text would be). Each panics only when the parser breaks one of
//! its promises, which is what the fuzzer looks for.

use super::{
    candidates as parse_candidates, consensus as parse_consensus, consensus_scores, feedback as parse_feedback,
};
use super::{guidance as parse_guidance, proposals as parse_proposals};
use std::collections::BTreeSet;

/// The conflict group `mask` names: cav1 to cav16, one bit each (none set: cav1 and cav2).
fn group(mask: u16) -> Vec<String> {
    let mask = if mask == 0 { 0b11 } else { mask };
    (0..16).filter(|b| mask & (1 << b) != 0).map(|b| format!("cav{}", b + 1)).collect()
}

fn text(data: &[u8]) -> String {
    String::from_utf8_lossy(data).into_owned()
}

fn check_err(e: &str) {
    assert!(!e.trim().is_empty(), "an error must say what is wrong");
}

/// Header bytes of [`proposals`]: group mask (2, little-endian), speaker, k.
pub const PROPOSALS_HEADER: usize = 4;

/// [`super::proposals`] of the speaker `data[2]` (mod the group size) in the group `data[0..2]`,
/// with k = 1 + `data[3]` mod 8 (the configuration allows 1 to 8).
pub fn proposals(data: &[u8]) {
    let Some((h, rest)) = data.split_first_chunk::<PROPOSALS_HEADER>() else { return };
    let ids = group(u16::from_le_bytes([h[0], h[1]]));
    let me = ids[h[2] as usize % ids.len()].clone();
    let k = 1 + h[3] as usize % 8;
    let text = text(rest);
    match parse_proposals(&text, &me, &ids, k) {
        Ok(p) => {
            assert!(!p.value.is_empty() && p.value.len() <= k, "{} proposals for k = {k}", p.value.len());
            let strategies: BTreeSet<_> = p.value.iter().map(|x| x.strategy).collect();
            assert_eq!(strategies.len(), p.value.len(), "a strategy proposed twice");
            for x in &p.value {
                assert_eq!(x.vehicle, me);
                for id in x.others.keys() {
                    assert!(id != &me && ids.contains(id), "asks of `{id}`, not another member of {ids:?}");
                }
                assert!(x.text.chars().count() <= 400);
            }
            assert_eq!(parse_proposals(&text, &me, &ids, k), Ok(p), "not deterministic");
        }
        Err(e) => check_err(&e),
    }
}

/// Header bytes of [`candidates`]: group mask (2, little-endian), k.
pub const CANDIDATES_HEADER: usize = 3;

/// [`super::candidates`] for the group `data[0..2]` with k = 1 + `data[2]` mod 8.
pub fn candidates(data: &[u8]) {
    let Some((h, rest)) = data.split_first_chunk::<CANDIDATES_HEADER>() else { return };
    let ids = group(u16::from_le_bytes([h[0], h[1]]));
    let k = 1 + h[2] as usize % 8;
    let text = text(rest);
    match parse_candidates(&text, &ids, k) {
        Ok(c) => {
            assert!(!c.value.is_empty() && c.value.len() <= k, "{} candidates for k = {k}", c.value.len());
            for (n, plan) in c.value.iter().enumerate() {
                let named: BTreeSet<&String> = plan.keys().collect();
                assert_eq!(named, ids.iter().collect(), "a plan must give every member an intent, and only them");
                assert!(c.value[..n].iter().all(|p| p != plan), "duplicate candidate kept");
            }
        }
        Err(e) => check_err(&e),
    }
}

/// [`super::consensus`] and [`super::consensus_scores`] (for 1 to 8 plans) of the whole input.
pub fn consensus(data: &[u8]) {
    let text = text(data);
    let check = |(score, analysis): &(f64, String)| {
        assert!(score.is_finite() && (0.0..=1.0).contains(score), "score {score}");
        assert!(analysis.chars().count() <= 400);
    };
    match parse_consensus(&text) {
        Ok(c) => check(&c.value),
        Err(e) => check_err(&e),
    }
    for n in 1..=8 {
        match consensus_scores(&text, n) {
            Ok(c) => {
                assert_eq!(c.value.len(), n, "{} scores for {n} plans", c.value.len());
                assert!(c.value.iter().any(Option::is_some), "no score, yet no error");
                c.value.iter().flatten().for_each(check);
            }
            Err(e) => check_err(&e),
        }
    }
}

/// [`super::feedback`] of the whole input.
pub fn feedback(data: &[u8]) {
    match parse_feedback(&text(data)) {
        Ok(f) => {
            assert!(f.value.len() <= 8, "{} feedback lines", f.value.len());
            for l in &f.value {
                assert!(!l.trim().is_empty() && l.chars().count() <= 300, "feedback line {l:?}");
            }
        }
        Err(e) => check_err(&e),
    }
}

/// Header bytes of [`guidance`]: the rule's length limit (2, little-endian).
pub const GUIDANCE_HEADER: usize = 2;

/// [`super::guidance`] with the rule cut to 1 + `data[0..2]` mod 600 characters (300 by default).
pub fn guidance(data: &[u8]) {
    let Some((h, rest)) = data.split_first_chunk::<GUIDANCE_HEADER>() else { return };
    let max_chars = 1 + u16::from_le_bytes(*h) as usize % 600;
    match parse_guidance(&text(rest), max_chars) {
        Ok(g) => {
            let rule = &g.value.new_rule;
            assert!(!rule.is_empty() && rule.chars().count() <= max_chars, "rule of {} chars", rule.chars().count());
        }
        Err(e) => check_err(&e),
    }
}
