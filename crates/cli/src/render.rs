//! `colmin render`: an episode's replay page, pictures and animation. The episode is run again
//! with its trace recorded, by scenario, method and seed, or from a line of a results file (with
//! that line's configuration, and checked against it: a re-run that differs is said, on the
//! terminal and in the replay).

use anyhow::{bail, Context, Result};
use colmin_bench::config::Config;
use colmin_bench::episode::{run_episode_traced, EpisodeResult};
use colmin_bench::results::{self, ResultLine};
use colmin_bench::trace::Trace;
use colmin_negotiate::LatencyMode;
use colmin_sim::{Scenario, Traffic};
use colmin_viz::replay::{self, ReplayData};
use colmin_viz::scene::{self, GifOptions, SceneOptions};
use std::path::{Path, PathBuf};

/// Which episode, and what to write (`colmin render`'s arguments).
#[derive(clap::Args)]
pub struct RenderArgs {
    /// Scenario name (see `colmin list`) or path to a .toml file; with --results, a filter.
    pub scenario: Option<String>,
    /// none or participants (default none; with --results, a filter).
    #[arg(long, value_enum)]
    pub traffic: Option<OneTraffic>,
    /// Coordination method (default colmin; with --results, a filter).
    #[arg(long)]
    pub method: Option<String>,
    /// Seed (default 0; with --results, a filter).
    #[arg(long)]
    pub seed: Option<u64>,
    /// A benchmark directory or results.jsonl to take the episode from.
    #[arg(long)]
    pub results: Option<PathBuf>,
    /// With --results: the N-th result line (from 1).
    #[arg(long)]
    pub line: Option<usize>,
    /// The replay page (default replay.html when no picture is asked for).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// An SVG picture of the moment --at.
    #[arg(long)]
    pub svg: Option<PathBuf>,
    /// A PNG picture of the moment --at.
    #[arg(long)]
    pub png: Option<PathBuf>,
    /// The moment of --svg and --png, seconds (default: the first negotiation, else the middle).
    #[arg(long)]
    pub at: Option<f64>,
    /// An animated GIF of the episode.
    #[arg(long)]
    pub gif: Option<PathBuf>,
    /// Width of the pictures, pixels.
    #[arg(long, default_value_t = 900)]
    pub width: u32,
    /// GIF frames per second.
    #[arg(long, default_value_t = 10.0)]
    pub fps: f64,
    /// Simulated seconds per second of the GIF.
    #[arg(long, default_value_t = 2.0)]
    pub gif_speed: f64,
    /// GIF from this time, seconds.
    #[arg(long)]
    pub from: Option<f64>,
    /// GIF up to this time, seconds.
    #[arg(long)]
    pub to: Option<f64>,
}

/// A traffic setting: render shows one episode.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum OneTraffic {
    None,
    Participants,
}

impl RenderArgs {
    pub fn traffic(&self) -> Option<Traffic> {
        self.traffic.map(|t| match t {
            OneTraffic::None => Traffic::None,
            OneTraffic::Participants => Traffic::Participants,
        })
    }
}

/// The results line `args` select from a results file (or a directory holding results.jsonl);
/// `latency` (`--latency MODE`) also filters, by the mode a line ran under, and `model`
/// (`--llm builtin:NAME`), by the model of the benchmark's model axis it ran under (`None`
/// inside: the configuration's models, as `builtin:embedded` selects).
pub fn select_line(
    path: &Path,
    args: &RenderArgs,
    latency: Option<LatencyMode>,
    model: Option<&Option<String>>,
) -> Result<ResultLine> {
    let file = if path.is_dir() { path.join("results.jsonl") } else { path.to_path_buf() };
    let read = results::read_jsonl::<ResultLine>(&file, false)?;
    if let Some(n) = args.line {
        if n == 0 || n > read.lines.len() {
            bail!("--line {n}: {} has {} results (lines are numbered from 1)", file.display(), read.lines.len());
        }
        return Ok(read.lines[n - 1].clone());
    }
    let matching: Vec<&ResultLine> = read
        .lines
        .iter()
        .filter(|l| args.scenario.as_ref().is_none_or(|s| &l.result.scenario == s))
        .filter(|l| args.traffic().is_none_or(|t| l.result.traffic == t))
        .filter(|l| args.method.as_ref().is_none_or(|m| &l.result.method == m))
        .filter(|l| latency.is_none_or(|m| l.result.latency == m))
        .filter(|l| model.is_none_or(|m| l.result.model == *m))
        .filter(|l| args.seed.is_none_or(|s| l.result.seed == s))
        .collect();
    match matching.as_slice() {
        [one] => Ok((*one).clone()),
        [] => bail!(
            "no result in {} matches{} (see its lines, or pick one with --line N)",
            file.display(),
            describe_filter(args)
        ),
        many => {
            let shown: Vec<String> = many.iter().take(5).map(|l| format!("  {}", l.key())).collect();
            bail!(
                "{} results in {} match{}; narrow it with SCENARIO, --traffic, --method, --llm, --latency, --seed or --line N:\n{}{}",
                many.len(),
                file.display(),
                describe_filter(args),
                shown.join("\n"),
                if many.len() > 5 { "\n  ..." } else { "" }
            )
        }
    }
}

fn describe_filter(args: &RenderArgs) -> String {
    let mut parts = Vec::new();
    if let Some(s) = &args.scenario {
        parts.push(format!("scenario {s}"));
    }
    if let Some(t) = args.traffic() {
        parts.push(format!("traffic {}", t.as_str()));
    }
    if let Some(m) = &args.method {
        parts.push(format!("method {m}"));
    }
    if let Some(s) = args.seed {
        parts.push(format!("seed {s}"));
    }
    if parts.is_empty() {
        String::new()
    } else {
        format!(" {}", parts.join(", "))
    }
}

/// Runs the episode again with its trace; where it differs from `recorded`, the replay's note
/// says so.
pub fn rerun(
    scenario: &Scenario,
    traffic: Traffic,
    method: &str,
    seed: u64,
    config: &Config,
    backends: &colmin_negotiate::Backends,
    recorded: Option<&EpisodeResult>,
) -> Result<ReplayData> {
    let mut coord = colmin_negotiate::coordinator_with(method, &config.methods(), seed, backends)?;
    let mut trace = Trace::default();
    let mut r = run_episode_traced(scenario, traffic, coord.as_mut(), seed, config, Some(&mut trace))?;
    // The delay figures, as the benchmark scores them: against each CAV driven alone.
    colmin_bench::free_flow::score_time_loss(&mut r, &colmin_bench::free_flow::free_flow(scenario, config)?);
    // The model axis's label is the benchmark's, not the episode's: the line's configuration
    // already has its model in every role.
    r.model = recorded.and_then(|rec| rec.model.clone());
    let note = recorded.and_then(|rec| {
        // Floats are read back exactly (serde_json's float_roundtrip), so a line and a re-run
        // that reproduces it serialise alike.
        let same = serde_json::to_value(&r).ok() == serde_json::to_value(rec).ok();
        (!same).then(|| {
            format!(
                "This re-run differs from the results line (DS {:.2} recorded, {:.2} now): the models answered \
                 differently (a live server, sampling, or a changed model). The replay shows the re-run.",
                rec.score.ds, r.score.ds
            )
        })
    });
    let mut data = ReplayData::new(scenario, &r, &trace);
    data.note = note;
    Ok(data)
}

/// Writes what `args` ask for (nothing when an argument is out of range); returns the paths
/// written.
pub fn write_outputs(data: &ReplayData, args: &RenderArgs) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    let write = |path: &Path, bytes: &[u8], written: &mut Vec<PathBuf>| -> Result<()> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        }
        results::write_atomic(path, bytes)?;
        written.push(path.to_path_buf());
        Ok(())
    };
    let at = match args.at {
        Some(t) if !(t.is_finite() && t >= 0.0) => bail!("--at {t}: expected a time in seconds, 0 or more"),
        Some(t) => t.min(data.duration()),
        // The first negotiation is what people want to see; else the middle of the episode.
        None => data.negotiations.first().map_or(data.duration() / 2.0, |n| n.time_s),
    };
    if args.gif.is_some() {
        if !(args.fps.is_finite() && args.fps > 0.0 && args.fps <= 50.0) {
            bail!("--fps {}: expected 0 < fps <= 50", args.fps);
        }
        if !(args.gif_speed.is_finite() && args.gif_speed > 0.0) {
            bail!("--gif-speed {}: expected a positive factor", args.gif_speed);
        }
    }
    let opts = SceneOptions { width: args.width, ..SceneOptions::default() };
    let none_asked = args.svg.is_none() && args.png.is_none() && args.gif.is_none();
    let out = args.out.clone().or_else(|| none_asked.then(|| PathBuf::from("replay.html")));
    if let Some(p) = &out {
        write(p, replay::html(data).as_bytes(), &mut written)?;
    }
    if let Some(p) = &args.svg {
        write(p, scene::svg(data, at, &opts).as_bytes(), &mut written)?;
    }
    if let Some(p) = &args.png {
        write(p, &scene::png(data, at, &opts)?, &mut written)?;
    }
    if let Some(p) = &args.gif {
        let o = GifOptions {
            scene: SceneOptions { width: args.width.min(1200), ..SceneOptions::default() },
            fps: args.fps,
            speed: args.gif_speed,
            from: args.from,
            to: args.to,
            ..GifOptions::default()
        };
        write(p, &scene::gif(data, &o)?, &mut written)?;
    }
    Ok(written)
}
