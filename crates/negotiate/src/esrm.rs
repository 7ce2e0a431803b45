//! ESRM's rules (REFERENCE section 1), once: which pairs of a plan may conflict (pairwise
//! safety below the pair threshold; a member and a perceived obstacle is its own finding) and
//! whether the plan is too slow (efficiency below its threshold). The negotiation's rule-based
//! feedback ([`rule_feedback`]), the embedded model's shallow reflection and the fake server
//! write their feedback from these findings, each in its own words.

use crate::params::NegotiationParams;
use crate::protocol::{PairSafety, Scores};

/// What ESRM's rules find in a plan's scores.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Finding<'a> {
    /// A member's plan passes a perceived obstacle too closely.
    Obstacle { vehicle: &'a str, obstacle: &'a str },
    /// Two members may conflict: one should yield, the other pass faster.
    Conflict { a: &'a str, b: &'a str },
    /// Some vehicles can go faster.
    TooSlow,
}

/// Whether a pairwise entry's second name is a perceived obstacle (`obstacle#N`), not a member.
pub fn is_obstacle(name: &str) -> bool {
    name.starts_with("obstacle")
}

/// The lowest safety of `pairwise` among members, obstacles left out (1 when no pair of
/// members is listed).
pub fn members_safety(pairwise: &[PairSafety]) -> f64 {
    pairwise.iter().filter(|p| !is_obstacle(&p.b)).map(|p| p.safety).fold(1.0, f64::min)
}

/// The findings of ESRM's rules, in the order of `pairwise`, then [`Finding::TooSlow`].
pub fn findings(
    pairwise: &[PairSafety],
    efficiency: f64,
    pair_threshold: f64,
    efficiency_threshold: f64,
) -> Vec<Finding<'_>> {
    let mut out: Vec<Finding> = pairwise
        .iter()
        .filter(|p| p.safety < pair_threshold)
        .map(|p| {
            if is_obstacle(&p.b) {
                Finding::Obstacle { vehicle: &p.a, obstacle: &p.b }
            } else {
                Finding::Conflict { a: &p.a, b: &p.b }
            }
        })
        .collect();
    if efficiency < efficiency_threshold {
        out.push(Finding::TooSlow);
    }
    out
}

/// ESRM's rule-based feedback: for each pair below the pair threshold, "vehicles i and j may
/// conflict: one should yield, the other pass faster" (or that a vehicle may hit an obstacle);
/// if efficiency is below its threshold, "some vehicles can go faster".
pub fn rule_feedback(scores: &Scores, params: &NegotiationParams) -> Vec<String> {
    findings(&scores.pairwise, scores.efficiency, params.esrm_pair_threshold, params.esrm_efficiency_threshold)
        .into_iter()
        .map(|f| match f {
            Finding::Obstacle { vehicle, obstacle } => {
                format!("vehicle {vehicle} may hit an obstacle ({obstacle}): it should slow down or stop")
            }
            Finding::Conflict { a, b } => {
                format!("vehicles {a} and {b} may conflict: one should yield, the other pass faster")
            }
            Finding::TooSlow => "some vehicles can go faster".into(),
        })
        .collect()
}

/// Whether a feedback line names vehicle `id` (as a whole word).
pub fn names(feedback: &[String], id: &str) -> bool {
    feedback.iter().any(|f| f.split(|c: char| !c.is_alphanumeric()).any(|w| w == id))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pair(a: &str, b: &str, safety: f64) -> PairSafety {
        PairSafety { a: a.into(), b: b.into(), safety }
    }

    #[test]
    fn pairs_below_the_threshold_and_slow_plans_are_found_in_order() {
        let pairwise = [pair("cav1", "cav2", 0.69), pair("cav1", "cav3", 0.7), pair("cav2", "obstacle#0", 0.2)];
        assert_eq!(
            findings(&pairwise, 0.39, 0.7, 0.4),
            [
                Finding::Conflict { a: "cav1", b: "cav2" },
                Finding::Obstacle { vehicle: "cav2", obstacle: "obstacle#0" },
                Finding::TooSlow
            ]
        );
        assert!(findings(&pairwise, 0.4, 0.1, 0.4).is_empty());
        let scores = Scores { safety: 0.2, efficiency: 0.9, consensus: 1.0, total: 0.5, pairwise: pairwise.to_vec() };
        assert_eq!(
            rule_feedback(&scores, &NegotiationParams::default()),
            [
                "vehicles cav1 and cav2 may conflict: one should yield, the other pass faster",
                "vehicle cav2 may hit an obstacle (obstacle#0): it should slow down or stop"
            ]
        );
    }

    #[test]
    fn a_vehicle_is_named_as_a_whole_word() {
        let f = vec!["vehicles cav1 and cav12 may conflict".to_string()];
        assert!(names(&f, "cav1") && names(&f, "cav12"));
        assert!(!names(&f, "cav2") && !names(&[], "cav1"));
    }
}
