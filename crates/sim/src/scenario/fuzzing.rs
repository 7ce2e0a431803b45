//! The body of the `scenario` fuzz target (`fuzz/fuzz_targets/scenario.rs`), shared with the
//! corpus test `crates/bench/tests/fuzz_corpus.rs`. It panics only when loading a scenario, or building and
//! stepping the world of one that loaded, breaks a promise.

use super::{Scenario, Traffic};
use crate::world::SimParams;

/// How many 20 Hz frames a scenario that loads is stepped, with and without participants.
pub const STEPS: usize = 10;

/// [`Scenario::from_toml_str`] of the input as text (invalid UTF-8 replaced); a scenario that
/// loads is instantiated with and without participants and stepped [`STEPS`] frames, and every
/// actor stays at a finite position. An error names the origin and says what is wrong.
pub fn scenario(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    match Scenario::from_toml_str(&text, "fuzz.toml") {
        Ok(s) => {
            assert!((1..=16).contains(&s.routes.len()) && s.routes.len() == s.file.cav.len());
            let timeout = s.timeout_s();
            assert!(timeout.is_finite() && timeout > 0.0, "timeout {timeout} s");
            for traffic in [Traffic::None, Traffic::Participants] {
                let mut ep = match s.instantiate_with(traffic, data.len() as u64, SimParams::default()) {
                    Ok(ep) => ep,
                    Err(e) => {
                        assert!(!e.message.trim().is_empty());
                        continue;
                    }
                };
                assert_eq!(ep.cavs.len(), s.routes.len());
                assert!(ep.world.actors().len() >= ep.cavs.len() + s.file.statics.len());
                for _ in 0..STEPS {
                    ep.world.step();
                }
                for a in ep.world.actors() {
                    assert!(a.pos.x.is_finite() && a.pos.y.is_finite(), "{:?} at {:?}", a.kind, a.pos);
                }
            }
        }
        Err(e) => {
            assert_eq!(e.origin, "fuzz.toml");
            assert!(!e.field.trim().is_empty() && !e.message.trim().is_empty(), "{e:?}");
        }
    }
}
