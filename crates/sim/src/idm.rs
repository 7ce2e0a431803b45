//! The Intelligent Driver Model for background vehicles and cyclists, with highway-env's
//! parameters (REFERENCE section 5).

use serde::{Deserialize, Serialize};

/// IDM parameters; defaults from highway-env (REFERENCE section 5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Idm {
    /// Maximum acceleration, m/s^2 (highway-env: 6.0).
    pub a_max: f64,
    /// Comfortable acceleration, m/s^2 (highway-env: 3.0).
    pub comfort_accel: f64,
    /// Comfortable deceleration, m/s^2, negative (highway-env: -5.0).
    pub comfort_decel: f64,
    /// Jam distance, metres (highway-env: 10.0; this is the distance kept at standstill).
    pub jam_distance: f64,
    /// Desired time gap, seconds (highway-env: 1.5).
    pub time_gap: f64,
    /// Acceleration exponent (highway-env: 4).
    pub delta: f64,
    /// Hardest braking the model may command, m/s^2 (physical limit, positive).
    pub max_brake: f64,
}

impl Default for Idm {
    fn default() -> Self {
        Self {
            a_max: 6.0,
            comfort_accel: 3.0,
            comfort_decel: -5.0,
            jam_distance: 10.0,
            time_gap: 1.5,
            delta: 4.0,
            max_brake: 9.0,
        }
    }
}

impl Idm {
    /// Acceleration for speed `v` towards `v0`, with an optional leader at bumper-to-bumper gap
    /// `gap` (metres) moving at `v_lead`.
    pub fn accel(&self, v: f64, v0: f64, leader: Option<(f64, f64)>) -> f64 {
        let v0 = v0.max(0.1);
        let r = v.max(0.0) / v0;
        let free = 1.0 - if self.delta == 4.0 { (r * r) * (r * r) } else { r.powf(self.delta) };
        let mut a = self.comfort_accel * free;
        if let Some((gap, v_lead)) = leader {
            let dv = v - v_lead;
            let ab = (self.comfort_accel * -self.comfort_decel).sqrt();
            let s_star = self.jam_distance + (v * self.time_gap + v * dv / (2.0 * ab)).max(0.0);
            let g = gap.max(0.1);
            a -= self.comfort_accel * (s_star / g).powi(2);
        }
        a.clamp(-self.max_brake, self.a_max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn free_road_accelerates_and_stops_at_desired_speed() {
        let idm = Idm::default();
        assert!((idm.accel(0.0, 10.0, None) - 3.0).abs() < 1e-9);
        assert!(idm.accel(10.0, 10.0, None).abs() < 1e-9);
        assert!(idm.accel(12.0, 10.0, None) < 0.0);
    }

    #[test]
    fn close_leader_brakes_hard_and_far_leader_barely_matters() {
        let idm = Idm::default();
        assert!(idm.accel(8.0, 10.0, Some((3.0, 0.0))) <= -8.9);
        let far = idm.accel(8.0, 10.0, Some((200.0, 8.0)));
        assert!(far > 0.0 && far < idm.accel(8.0, 10.0, None) + 1e-9);
    }
}
