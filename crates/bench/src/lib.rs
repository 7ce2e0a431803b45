//! # colmin-bench
//!
//! colmin's closed loop and benchmark: [`episode::run_episode`] runs one scenario with one
//! coordination method and seed through the world and the driving stack and scores it by the
//! leaderboard rules; [`runner::run_bench`] runs a whole suite in parallel into a results
//! directory (JSON lines, resumable, shardable, mergeable) and [`summary`] writes the paper's
//! table.
//!
//! ```no_run
//! use colmin_bench::{config::Config, episode::run_episode};
//! let scenario = colmin_sim::Scenario::load("scenarios/interdrive/ic_straight_straight_01.toml".as_ref()).unwrap();
//! let mut rule = colmin_negotiate::coordinator("rule").unwrap();
//! let r = run_episode(&scenario, colmin_sim::Traffic::None, rule.as_mut(), 0, &Config::default()).unwrap();
//! println!("DS {:.1} RC {:.1} IS {:.2}", r.score.ds, r.score.rc, r.score.is);
//! ```

pub mod config;
pub mod episode;
pub mod free_flow;
#[doc(hidden)]
pub mod fuzzing;
pub mod results;
pub mod runner;
/// Finding and loading scenario files (in `colmin_sim`, so that its and the other crates' tests load
/// the suite as the benchmark does).
pub use colmin_sim::suite;
pub mod summary;
pub mod trace;
