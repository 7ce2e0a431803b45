//! The faults: the ways a call fails ([`Fault`]), what the client makes of each ([`Effect`]),
//! and the draw that picks a call's fault from the seed, the body's hash and the attempt
//! ([`draw`]).

/// What the client does with a fault, as the README's client section describes it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Effect {
    /// A status or transport failure: retried; a fallback only when every attempt fails.
    Retried,
    /// A 2xx the client cannot read as a chat completion: not retried, a fallback
    /// (`model error`).
    ModelError,
    /// A chat completion whose text the negotiation cannot use: a fallback (`unusable answer`).
    Unusable,
    /// A chat completion whose text the negotiation repairs (recorded repairs, no fallback).
    Repaired,
}

impl Effect {
    /// The name in the log.
    pub fn name(self) -> &'static str {
        match self {
            Effect::Retried => "retried",
            Effect::ModelError => "model_error",
            Effect::Unusable => "unusable",
            Effect::Repaired => "repaired",
        }
    }
}

/// The ways a call fails.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Fault {
    /// `500 Internal Server Error`.
    Http500,
    /// `503 Service Unavailable`.
    Http503,
    /// `429 Too Many Requests` with `Retry-After: 0`.
    RateLimitedNow,
    /// `429 Too Many Requests` with `Retry-After: 1`.
    RateLimitedOneSecond,
    /// The connection closed without an answer.
    ConnectionClosed,
    /// A `200` whose body stops half-way (the connection closes before `Content-Length`).
    BodyCutOff,
    /// No answer at all until the client gives up (its `timeout_s`).
    Hang,
    /// Prose, no JSON.
    Prose,
    /// The right JSON inside prose and a markdown code fence.
    FencedJson,
    /// The JSON cut off half-way (`finish_reason: length`).
    TruncatedJson,
    /// An empty answer.
    EmptyAnswer,
    /// Unknown vehicle ids, illegal intents, out-of-range values.
    WrongIds,
    /// An answer over the extractor's 64 KiB limit.
    OversizedAnswer,
    /// A body over the client's 4 MiB limit.
    HugeBody,
    /// A `200` JSON body that is not a chat completion.
    NotOpenai,
}

impl Fault {
    /// Every kind, in the order of the draw.
    pub const ALL: [Fault; 15] = [
        Fault::Http500,
        Fault::Http503,
        Fault::RateLimitedNow,
        Fault::RateLimitedOneSecond,
        Fault::ConnectionClosed,
        Fault::BodyCutOff,
        Fault::Hang,
        Fault::Prose,
        Fault::FencedJson,
        Fault::TruncatedJson,
        Fault::EmptyAnswer,
        Fault::WrongIds,
        Fault::OversizedAnswer,
        Fault::HugeBody,
        Fault::NotOpenai,
    ];

    /// The name in the log and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Fault::Http500 => "http_500",
            Fault::Http503 => "http_503",
            Fault::RateLimitedNow => "http_429_retry_after_0",
            Fault::RateLimitedOneSecond => "http_429_retry_after_1",
            Fault::ConnectionClosed => "connection_closed",
            Fault::BodyCutOff => "body_cut_off",
            Fault::Hang => "hang",
            Fault::Prose => "prose",
            Fault::FencedJson => "fenced_json",
            Fault::TruncatedJson => "truncated_json",
            Fault::EmptyAnswer => "empty_answer",
            Fault::WrongIds => "wrong_ids",
            Fault::OversizedAnswer => "oversized_answer",
            Fault::HugeBody => "huge_body",
            Fault::NotOpenai => "not_openai",
        }
    }

    /// The kind called `name`.
    pub fn parse(name: &str) -> Option<Fault> {
        Fault::ALL.into_iter().find(|f| f.name() == name.trim())
    }

    /// The kinds `names` name, each once, in their order; the error names an unknown one.
    pub fn parse_list(names: &[String]) -> Result<Vec<Fault>, String> {
        let mut kinds = Vec::new();
        for name in names {
            let Some(f) = Fault::parse(name) else {
                let all: Vec<&str> = Fault::ALL.iter().map(|f| f.name()).collect();
                return Err(format!("{name}: unknown kind (the kinds: {})", all.join(", ")));
            };
            if !kinds.contains(&f) {
                kinds.push(f);
            }
        }
        Ok(kinds)
    }

    /// What the client makes of it.
    pub fn effect(self) -> Effect {
        match self {
            Fault::Http500
            | Fault::Http503
            | Fault::RateLimitedNow
            | Fault::RateLimitedOneSecond
            | Fault::ConnectionClosed
            | Fault::BodyCutOff
            | Fault::Hang => Effect::Retried,
            Fault::HugeBody | Fault::NotOpenai => Effect::ModelError,
            Fault::Prose | Fault::TruncatedJson | Fault::EmptyAnswer | Fault::OversizedAnswer => Effect::Unusable,
            Fault::FencedJson | Fault::WrongIds => Effect::Repaired,
        }
    }
}

/// SplitMix64's finaliser: a bijective mix of 64 bits.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The fault of the attempt `attempt` of a call whose body hashes to `body`, under `seed`, with
/// `rate` of the calls failing and `kinds` to choose from; `None`: a good answer.
pub fn draw(seed: u64, body: u64, attempt: u32, rate: f64, kinds: &[Fault]) -> Option<Fault> {
    if kinds.is_empty() {
        return None;
    }
    let h = mix(seed ^ mix(body ^ mix(u64::from(attempt))));
    let u = (h >> 11) as f64 / (1u64 << 53) as f64;
    if u < rate {
        Some(kinds[(mix(h) % kinds.len() as u64) as usize])
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_draw_is_a_function_of_seed_body_and_attempt_at_the_rate_asked() {
        let kinds = Fault::ALL.to_vec();
        let n = 20_000u64;
        let faults: Vec<Option<Fault>> = (0..n).map(|b| draw(1, mix(b), 0, 0.3, &kinds)).collect();
        let rate = faults.iter().filter(|f| f.is_some()).count() as f64 / n as f64;
        assert!((rate - 0.3).abs() < 0.02, "{rate}");
        for kind in Fault::ALL {
            assert!(faults.contains(&Some(kind)), "{kind:?} never drawn");
        }
        assert_eq!(faults, (0..n).map(|b| draw(1, mix(b), 0, 0.3, &kinds)).collect::<Vec<_>>());
        // A retry is a fresh draw; another seed another run.
        let retried: Vec<Option<Fault>> = (0..n).map(|b| draw(1, mix(b), 1, 0.3, &kinds)).collect();
        assert_ne!(faults, retried);
        assert!((0..n).all(|b| draw(1, mix(b), 0, 0.0, &kinds).is_none()));
        assert!((0..n).all(|b| draw(1, mix(b), 0, 1.0, &kinds).is_some()));
        assert_eq!(draw(1, 5, 0, 1.0, &[Fault::Hang]), Some(Fault::Hang));
        for f in Fault::ALL {
            assert_eq!(Fault::parse(f.name()), Some(f));
        }
        let names: Vec<String> = ["hang", " prose", "hang"].map(String::from).to_vec();
        assert_eq!(Fault::parse_list(&names), Ok(vec![Fault::Hang, Fault::Prose]));
        assert!(Fault::parse_list(&["gremlins".to_string()]).unwrap_err().contains("gremlins: unknown kind"));
    }
}
