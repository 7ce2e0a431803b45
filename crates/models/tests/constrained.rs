//! The constrained decoding of the GGUF backend (colmin-local) against the negotiation's role
//! schemas (colmin-negotiate): whatever a model's logits say, an answer decoded under the
//! schema a request carries reads cleanly, with the group's vehicles only.

use colmin_llm::{ChatError, ChatModel, Role};
use colmin_negotiate::testing::{conforms, crossing_group};
use colmin_negotiate::{EmbeddedModel, ModelNegotiation, NegotiationParams, RoleModels, Variant};
use std::sync::Arc;

/// The embedded model, asked for the constrained schemas a GGUF backend would get; keeps them.
struct Spy {
    inner: EmbeddedModel,
    seen: std::sync::Mutex<Vec<(Role, serde_json::Value, String)>>,
}

impl ChatModel for Spy {
    fn name(&self) -> &str {
        "spy"
    }
    fn constrains_output(&self) -> bool {
        true
    }
    fn chat(&self, r: &colmin_llm::ChatRequest) -> Result<colmin_llm::ChatResponse, ChatError> {
        let schema = r.constraint_schema.clone().ok_or(ChatError::Refused("no constraint schema".into()))?;
        let speaker = match r.typed.as_ref().and_then(|t| t.get::<colmin_negotiate::context::RoleContext>()) {
            Some(colmin_negotiate::context::RoleContext::Negotiator { me, .. }) => me.id.clone(),
            _ => String::new(),
        };
        self.seen.lock().unwrap().push((r.role, schema, speaker));
        self.inner.chat(r)
    }
}

/// The constrained schema of every role, as a negotiation of `crossing_group()` sends them.
fn constrained_schemas() -> Vec<(Role, serde_json::Value, String)> {
    let spy = Arc::new(Spy {
        inner: EmbeddedModel::new(colmin_negotiate::EmbeddedParams { self_priority_bias: 0.9, ..Default::default() }),
        seen: Default::default(),
    });
    let m: Arc<dyn ChatModel> = spy.clone();
    // The paper's protocol asks every role, the candidates model included.
    let mut params =
        NegotiationParams { tau: 1.01, stop: colmin_negotiate::StopRule::Tau, ..NegotiationParams::paper() };
    params.feedback = colmin_negotiate::params::FeedbackMode::Model;
    let t = ModelNegotiation::new(Variant::Colmin, RoleModels::all(m), params, 1).negotiate(&crossing_group());
    assert!(t.repairs.iter().all(|r| !r.fallback), "{:?}", t.repairs);
    let mut seen = spy.seen.lock().unwrap().clone();
    seen.sort_by(|a, b| a.0.cmp(&b.0).then(a.1.to_string().cmp(&b.1.to_string())));
    seen.dedup();
    for role in Role::ALL {
        assert!(seen.iter().any(|(r, _, _)| *r == role), "{role:?} was never asked");
    }
    seen
}

/// Checks a decoded answer the way the negotiation reads it: it parses with no repair but the
/// dropping of a duplicate candidate (uniqueness is not a JSON-schema constraint the decoder
/// enforces), and it names exactly the group's vehicles.
fn reads_cleanly(role: Role, text: &str, schema: &serde_json::Value, speaker: &str) -> Result<(), String> {
    let v: serde_json::Value = serde_json::from_str(text).map_err(|e| format!("does not parse: {e}: {text}"))?;
    conforms(&v, schema, "$")?;
    let ids: Vec<String> = ["cav1", "cav2", "cav3"].map(String::from).to_vec();
    let repairs = match role {
        Role::Negotiator => {
            let p = colmin_negotiate::parse::proposals(text, speaker, &ids, 4)?;
            if p.value.iter().any(|m| m.others.len() != 2 || m.others.contains_key(speaker)) {
                return Err(format!("asks of a vehicle outside the group: {text}"));
            }
            p.repairs
        }
        Role::Candidates => colmin_negotiate::parse::candidates(text, &ids, 4)?
            .repairs
            .into_iter()
            .filter(|r| !r.contains("same as an earlier candidate") && !r.contains("distinct candidates"))
            .collect(),
        Role::Consensus => {
            let n = schema["properties"]["scores"]["minItems"].as_u64().unwrap_or(1) as usize;
            colmin_negotiate::parse::consensus_scores(text, n)?.repairs
        }
        Role::ShallowReflection => colmin_negotiate::parse::feedback(text)?.repairs,
        Role::DeepReflection => colmin_negotiate::parse::guidance(text, 300)?.repairs,
    };
    if repairs.is_empty() {
        Ok(())
    } else {
        Err(format!("repairs {repairs:?} for {text}"))
    }
}

/// Decodes under `schema` with random logits (every step picks a uniformly random allowed token).
fn random_answer(c: &colmin_local::Constrainer, schema: &serde_json::Value, n_vocab: usize, seed: u64) -> String {
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut logits = move || -> Vec<f32> {
        (0..n_vocab)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                (state >> 40) as f32
            })
            .collect()
    };
    let mut matcher = c.matcher(schema).expect("schema compiles");
    let mut sampler = colmin_local::Sampler::new(0.0, 1.0, seed);
    let first = logits();
    let d = colmin_local::constrain::decode(&mut matcher, first, &mut sampler, 2000, c.eos(), |_| Ok(logits()))
        .expect("decodes");
    assert_eq!(d.stop, colmin_local::Stop::Complete, "answer ran out of budget");
    String::from_utf8_lossy(
        &d.tokens.iter().flat_map(|&t| TINY_BYTES.with(|b| b[t as usize].clone())).collect::<Vec<u8>>(),
    )
    .into_owned()
}

thread_local! {
    static TINY_BYTES: Vec<Vec<u8>> = tiny_token_bytes();
}

/// The bytes of the tiny test vocabulary's tokens (specials marked as toktrie wants).
fn tiny_token_bytes() -> Vec<Vec<u8>> {
    let (tokens, types, _) = colmin_local::testing::tiny_vocab();
    let unmap = |c: char| (0..=255u8).find(|&b| colmin_local::testing::byte_char(b) == c);
    tokens
        .iter()
        .zip(types)
        .map(
            |(t, ty)| {
                if ty == 3 {
                    [&[0xFFu8][..], t.as_bytes()].concat()
                } else {
                    t.chars().filter_map(unmap).collect()
                }
            },
        )
        .collect()
}

#[test]
fn random_logits_decoded_under_each_roles_constrained_schema_always_read_cleanly() {
    let schemas = constrained_schemas();
    let bytes = tiny_token_bytes();
    let c = colmin_local::Constrainer::from_token_bytes(&bytes, 2).expect("constrainer");
    for (role, schema, speaker) in &schemas {
        for seed in 0..12 {
            let text = random_answer(&c, schema, bytes.len(), seed);
            reads_cleanly(*role, &text, schema, speaker).unwrap_or_else(|e| panic!("{role:?} seed {seed}: {e}"));
        }
    }
    // The schemas are tight: the group's ids only, every member's intent, K of each.
    let (_, neg, _) = schemas.iter().find(|(r, _, _)| *r == Role::Negotiator).unwrap();
    assert!(conforms(&serde_json::json!({"messages": []}), neg, "$").is_err());
    let (_, cand, _) = schemas.iter().find(|(r, _, _)| *r == Role::Candidates).unwrap();
    let wrong_id = serde_json::json!({"candidates": [{"cav1": "STOP", "cav2": "KEEP", "cav9": "KEEP"}]});
    assert!(conforms(&wrong_id, cand, "$").is_err());
}
