//! The one hash behind the negotiation's deterministic draws: 64-bit FNV-1a ([`fnv1a_from`], from
//! `colmin_sim::rng`, which derives its random streams with it too), from which the seed of a
//! negotiation ([`negotiation_seed`]), the embedded model's draws
//! ([`unit()`]) and the fake server's body hashes ([`fnv1a`]) are made. The functions keep the
//! exact bits of the three hashes they replace (the benchmark's transcripts depend on them), as
//! the tests check against those hashes written out.

pub use colmin_sim::rng::{fnv1a, fnv1a_from, FNV_OFFSET, FNV_PRIME};

/// The seed of one negotiation: the method's seed, the time in whole milliseconds and the
/// members' ids, hashed.
pub fn negotiation_seed(seed: u64, time_s: f64, ids: &[String]) -> u64 {
    let start = seed ^ 0x9E37_79B9_7F4A_7C15 ^ ((time_s * 1000.0).round() as i64 as u64);
    ids.iter().fold(start, |h, id| fnv1a_from(h, id.as_bytes()))
}

/// A deterministic draw in [0, 1) from a seed and a name: FNV-1a over the name's bytes from the
/// seed, with a shift-xor after each byte, then a multiply-xorshift finaliser.
pub fn unit(seed: u64, name: &str) -> f64 {
    let mut h = seed ^ 0xA076_1D64_78BD_642F;
    for b in name.bytes() {
        h = fnv1a_from(h, &[b]);
        h ^= h >> 29;
    }
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^= h >> 32;
    (h >> 11) as f64 / (1u64 << 53) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The hashes as they were written before there was one (lmin.rs `mix`, embedded.rs
    /// `unit`, the fake server's `fnv1a`), to show the bits did not change.
    mod before {
        pub fn mix(seed: u64, t: f64, ids: &[String]) -> u64 {
            let mut h = seed ^ 0x9E37_79B9_7F4A_7C15 ^ ((t * 1000.0).round() as i64 as u64);
            for id in ids {
                for b in id.bytes() {
                    h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
                }
            }
            h
        }
        pub fn unit(seed: u64, name: &str) -> f64 {
            let mut h = seed ^ 0xA076_1D64_78BD_642F;
            for b in name.bytes() {
                h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
                h ^= h >> 29;
            }
            h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
            h ^= h >> 32;
            (h >> 11) as f64 / (1u64 << 53) as f64
        }
        pub fn fnv1a(bytes: &[u8]) -> u64 {
            let mut h: u64 = 0xcbf2_9ce4_8422_2325;
            for b in bytes {
                h = (h ^ u64::from(*b)).wrapping_mul(0x0100_0000_01b3);
            }
            h
        }
    }

    #[test]
    fn the_one_hash_gives_the_bits_of_the_three_it_replaces() {
        let names: Vec<String> = ["", "cav1", "cav12", "obstacle#3", "ünïcode"].iter().map(|s| s.to_string()).collect();
        for seed in [0u64, 1, 7, 0xdead_beef, u64::MAX] {
            for t in [0.0, 0.05, 3.0, 17.35, 1e6] {
                for n in 0..=names.len() {
                    assert_eq!(negotiation_seed(seed, t, &names[..n]), before::mix(seed, t, &names[..n]));
                }
            }
            for name in &names {
                assert_eq!(unit(seed, name).to_bits(), before::unit(seed, name).to_bits());
            }
        }
        for body in ["", "{}", "{\"model\": \"fake-model\", \"messages\": []}"] {
            assert_eq!(fnv1a(body.as_bytes()), before::fnv1a(body.as_bytes()));
        }
        // The published FNV-1a test vectors.
        assert_eq!(fnv1a(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(b"a"), 0xaf63_dc4c_8601_ec8c);
    }

    #[test]
    fn draws_are_deterministic_and_spread() {
        assert_eq!(unit(7, "cav1"), unit(7, "cav1"));
        let n = (0..1000).filter(|s| unit(*s, "cav2") < 0.3).count();
        assert!((250..350).contains(&n), "{n}");
    }
}
