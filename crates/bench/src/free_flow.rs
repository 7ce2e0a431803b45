//! Free-flow drives, the reference of the delay figures: each CAV of a scenario driven ALONE (no
//! other CAV, no traffic participants; the scenario's static obstacles stay) through the same
//! closed loop as [`run_episode`], with method `none`, ideal latency and a perfect V2X link, and
//! its route progress over time recorded. A CAV's time loss in an episode is its time on the
//! route minus the free-flow time to where it got ([`FreeFlow::time_loss`], SUMO's `timeLoss`).
//! It is the judge's reference, like the score stage: no CAV ever sees it. The runner computes
//! it once per scenario (it depends on neither the method nor the seed).

use crate::config::{AdversaryMode, Config};
use crate::episode::{run_episode, EpisodeResult};
use colmin_negotiate::{LatencyMode, NoCoordination};
use colmin_sim::metrics::{CavOutcome, RouteStatus};
use colmin_sim::observation::V2xParams;
use colmin_sim::scenario::ScenarioError;
use colmin_sim::{Scenario, Traffic};

/// The seed of every free-flow drive: the reference must not depend on an episode's seed.
const FREE_FLOW_SEED: u64 = 0;

/// One CAV's free-flow drive.
#[derive(Debug, Clone, PartialEq)]
pub struct FreeFlow {
    /// The scenario's CAV name (`cav1`, ...).
    pub cav: String,
    /// When the solo drive completed its route, seconds; `None` if it did not.
    pub completion_s: Option<f64>,
    /// `(t s, arc length on its route m)`: its route progress over time, from `(0, 0)`,
    /// non-decreasing in both.
    pub profile: Vec<(f64, f64)>,
}

impl FreeFlow {
    /// Time the solo drive first reached arc length `s` (interpolated); None if never.
    pub fn time_at(&self, s: f64) -> Option<f64> {
        if !s.is_finite() {
            return None;
        }
        let k = self.profile.iter().position(|&(_, p)| p >= s)?;
        let (t1, s1) = self.profile[k];
        let Some(&(t0, s0)) = k.checked_sub(1).and_then(|j| self.profile.get(j)) else { return Some(t1) };
        if s1 <= s0 {
            return Some(t1);
        }
        Some(t0 + (t1 - t0) * (s - s0) / (s1 - s0))
    }

    /// The CAV's time loss in an episode, seconds: a completed route's time minus the free-flow
    /// completion time; for a route that did not complete (timeout, blocked, off route), its
    /// time on the route minus the free-flow time to reach the arc length it reached. `None`
    /// where the free-flow drive never got as far (its own route did not complete), or the
    /// route has no end time.
    pub fn time_loss(&self, o: &CavOutcome) -> Option<f64> {
        let elapsed = o.end_time_s?;
        let reference = match (o.status, self.completion_s) {
            (RouteStatus::Completed, Some(c)) => c,
            (RouteStatus::Completed, None) => return None,
            _ => self.time_at(o.progress_m)?,
        };
        Some(round3(elapsed - reference))
    }
}

/// Drives each CAV of `scenario` ALONE (no other CAV, no traffic participants) in the closed loop
/// (the same driving stack as run_episode, method none, ideal latency, no noise draws that matter)
pub fn free_flow(scenario: &Scenario, config: &Config) -> Result<Vec<FreeFlow>, ScenarioError> {
    let mut config = config.clone();
    config.latency.mode = LatencyMode::Ideal;
    config.v2x = V2xParams::default();
    config.adversary.mode = AdversaryMode::None;
    let mut out = Vec::with_capacity(scenario.routes.len());
    for (i, (spec, route)) in scenario.file.cav.iter().zip(&scenario.routes).enumerate() {
        let mut solo = scenario.clone();
        solo.file.cav = vec![spec.clone()];
        solo.routes = vec![route.clone()];
        let mut none = NoCoordination::default();
        let r = run_episode(&solo, Traffic::None, &mut none, FREE_FLOW_SEED, &config)?;
        let Some(c) = r.cavs.into_iter().next() else { continue };
        let mut profile = c.profile;
        if profile.first().is_none_or(|&(t, _)| t > 0.0) {
            profile.insert(0, (0.0, 0.0));
        }
        let completion_s = (c.outcome.status == RouteStatus::Completed).then_some(c.outcome.end_time_s).flatten();
        out.push(FreeFlow { cav: format!("cav{}", i + 1), completion_s, profile });
    }
    Ok(out)
}

/// Fills in every CAV's time loss from its scenario's free-flow drives (matched by CAV name).
pub fn score_time_loss(result: &mut EpisodeResult, free: &[FreeFlow]) {
    for c in &mut result.cavs {
        c.time_loss_s = free.iter().find(|f| f.cav == c.name).and_then(|f| f.time_loss(&c.outcome));
    }
}

fn round3(x: f64) -> f64 {
    (x * 1000.0).round() / 1000.0
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ff(profile: Vec<(f64, f64)>, completion_s: Option<f64>) -> FreeFlow {
        FreeFlow { cav: "cav1".into(), completion_s, profile }
    }

    #[test]
    fn time_at_interpolates_the_first_time_an_arc_length_was_reached() {
        // 0 to 10 m in 2 s, then standing until 5 s, then 10 to 20 m in 1 s.
        let f = ff(vec![(0.0, 0.0), (2.0, 10.0), (5.0, 10.1), (6.0, 20.0)], Some(6.0));
        assert_eq!(f.time_at(0.0), Some(0.0));
        assert_eq!(f.time_at(5.0), Some(1.0));
        assert_eq!(f.time_at(10.0), Some(2.0));
        assert!((f.time_at(15.05).unwrap() - 5.5).abs() < 1e-9);
        assert_eq!(f.time_at(20.5), None);
        assert_eq!(f.time_at(f64::NAN), None);
    }
}
