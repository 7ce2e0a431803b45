//! colmin's pictures, from recorded data only (the scenario's map, an episode's result and its
//! [`Trace`](colmin_bench::trace::Trace), a benchmark directory's files):
//!
//! - [`replay`]: one self-contained HTML file per episode, to watch in a browser: the map, the
//!   vehicles coloured by speed intent, planned waypoints, conflict links, collisions, and the
//!   negotiation transcripts synced with time;
//! - [`scene`]: the same frame as SVG, PNG, or an animated GIF;
//! - [`bench_data`]: a benchmark directory's files as read, what the figures and the report are
//!   made from;
//! - [`plots`]: benchmark figures (SVG and PNG);
//! - [`report`]: `report.html` for a benchmark directory.
//!
//! ```no_run
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! use colmin_bench::{config::Config, episode::run_episode_traced, trace::Trace};
//! let scenario = colmin_bench::suite::builtin()?.remove(0);
//! let mut coord = colmin_negotiate::coordinator("colmin")?;
//! let mut trace = Trace::default();
//! let config = Config::default();
//! let result = run_episode_traced(&scenario, colmin_sim::Traffic::None, coord.as_mut(), 0, &config, Some(&mut trace))?;
//! let data = colmin_viz::replay::ReplayData::new(&scenario, &result, &trace);
//! std::fs::write("replay.html", colmin_viz::replay::html(&data))?;
//! std::fs::write("t10.svg", colmin_viz::scene::svg(&data, 10.0, &Default::default()))?;
//! # Ok(()) }
//! ```

pub mod bench_data;
pub mod palette;
pub mod plots;
pub mod raster;
pub mod replay;
pub mod report;
pub mod scene;
