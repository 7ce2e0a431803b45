//! # colmin-sim
//!
//! The world of colmin's closed loop: road maps made of lanes (with junction connectors and
//! the conflict zones where they cross or merge), actors (CAVs, background vehicles, pedestrians,
//! cyclists, static obstacles), 20 Hz kinematics, oriented-box collisions, background traffic,
//! noisy observations shared over V2X, scenario files, routes and the leaderboard metrics
//! (DS, RC, IS, SR). It knows nothing of intents, negotiation or models: the world takes
//! controls and gives observations.
//!
//! ```
//! use colmin_sim::{scenario::Scenario, Traffic};
//! let text = r#"
//! name = "doc_example"
//! kind = "straight_straight"
//! [map]
//! builder = "four_way"
//! [[cav]]
//! lane = "s_in_0"
//! offset = 40.0
//! speed = 6.0
//! route = [{ turn = "straight" }]
//! "#;
//! let scenario = Scenario::from_toml_str(text, "doc_example.toml").unwrap();
//! let mut episode = scenario.instantiate(Traffic::None, 7).unwrap();
//! for _ in 0..20 {
//!     episode.world.step();
//! }
//! assert!((episode.world.time() - 1.0).abs() < 1e-9);
//! ```

pub mod actor;
pub mod builders;
pub mod design;
pub mod geometry;
pub mod idm;
pub mod map;
pub mod metrics;
pub mod observation;
pub mod perf;
pub mod rng;
pub mod route;
pub mod scenario;
pub mod suite;
pub mod world;

pub use actor::{Actor, ActorId, ActorKind, Behavior, Control};

/// Checks that a configuration value `name` is a finite number in `[lo, hi]` (`(lo, hi]` when
/// `lo_open`): the one check every parameter block's `validate` uses, so each error names the
/// field and its range alike (`sim.drag = -0.1: must be in [0, 1]`).
pub fn check_range(name: &str, v: f64, lo: f64, hi: f64, lo_open: bool) -> Result<(), String> {
    let above = if lo_open { v > lo } else { v >= lo };
    if v.is_finite() && above && v <= hi {
        Ok(())
    } else {
        Err(format!("{name} = {v}: must be in {}{lo}, {hi}]", if lo_open { "(" } else { "[" }))
    }
}
pub use geometry::{Obb, Polyline, Vec2};
pub use map::{LaneId, Map};
pub use rng::Rng;
pub use route::Route;
pub use scenario::{Scenario, Traffic};
pub use world::{SimParams, World};
