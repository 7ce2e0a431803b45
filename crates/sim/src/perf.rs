//! A fixed workload for measuring the simulator alone (no driving stack): a four-way junction
//! with two CAVs on a constant control and background vehicles, cyclists and pedestrians, about
//! ten moving actors, stepped on one thread. `colmin perf` and the criterion benches use it.

use crate::actor::{Behavior, Control};
use crate::scenario::{Scenario, Traffic};
use crate::world::World;
use std::time::Instant;

/// The workload's scenario (two CAVs crossing, 6 vehicles, 2 cyclists, 2 pedestrians).
pub const PERF_SCENARIO: &str = r#"
name = "perf_four_way"
kind = "straight_straight"
description = "simulator throughput workload: about ten moving actors at a four-way junction"
[map]
builder = "four_way"
[[cav]]
lane = "s_in_0"
offset = 20.0
speed = 6.0
route = [{ turn = "straight" }]
[[cav]]
lane = "e_in_0"
offset = 20.0
speed = 6.0
route = [{ turn = "straight" }]
[participants]
vehicles = 6
pedestrians = 2
cyclists = 2
reckless_share = 0.3
"#;

/// The workload's initial world, with the CAVs on a gentle constant throttle.
pub fn perf_world(seed: u64) -> World {
    let s = Scenario::from_toml_str(PERF_SCENARIO, "perf").expect("the built-in perf scenario is valid");
    let mut e = s.instantiate(Traffic::Participants, seed).expect("the built-in perf scenario instantiates");
    for c in &e.cavs {
        e.world.set_control(c.actor, Control { throttle: 0.2, brake: 0.0, steer: 0.0 });
    }
    e.world
}

/// Number of actors that move (everything active but parked obstacles).
pub fn moving_actors(w: &World) -> usize {
    w.actors().iter().filter(|a| a.active && !matches!(a.behavior, Behavior::Parked)).count()
}

/// What a measurement found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PerfReport {
    pub steps: u64,
    pub vehicle_steps: u64,
    pub seconds: f64,
    pub mean_moving_actors: f64,
}

impl PerfReport {
    pub fn vehicle_steps_per_s(&self) -> f64 {
        self.vehicle_steps as f64 / self.seconds.max(1e-12)
    }
}

/// Steps the workload `steps` times, restarting from the initial world every `episode_steps`
/// steps (restarts are not timed), and counts actor-steps of moving actors.
pub fn measure(steps: u64, episode_steps: u64) -> PerfReport {
    let initial = perf_world(1);
    let mut world = initial.clone();
    let mut vehicle_steps = 0u64;
    let mut elapsed = 0.0;
    let mut done = 0u64;
    while done < steps {
        let n = episode_steps.min(steps - done);
        let t0 = Instant::now();
        for _ in 0..n {
            world.step();
            vehicle_steps += moving_actors(&world) as u64;
        }
        elapsed += t0.elapsed().as_secs_f64();
        done += n;
        world = initial.clone();
    }
    PerfReport {
        steps,
        vehicle_steps,
        seconds: elapsed,
        mean_moving_actors: vehicle_steps as f64 / steps.max(1) as f64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_workload_has_about_ten_moving_actors_and_is_deterministic() {
        let w = perf_world(1);
        let n = moving_actors(&w);
        assert!((10..=14).contains(&n), "{n}");
        let (mut a, mut b) = (perf_world(1), perf_world(1));
        for _ in 0..200 {
            a.step();
            b.step();
        }
        let pa: Vec<_> = a.actors().iter().map(|x| (x.pos.x.to_bits(), x.pos.y.to_bits())).collect();
        let pb: Vec<_> = b.actors().iter().map(|x| (x.pos.x.to_bits(), x.pos.y.to_bits())).collect();
        assert_eq!(pa, pb);
        let r = measure(400, 200);
        assert_eq!(r.steps, 400);
        assert!(r.mean_moving_actors > 8.0);
    }
}
