//! The `colmin` command: list scenarios, run one episode, run the benchmark, merge shards,
//! measure the simulator.

mod ascii;
mod fake_server;
mod render;
mod robustness;
mod serve;
mod transcript;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use colmin_bench::config::Config;
use colmin_bench::episode::{run_episode, EpisodeResult};
use colmin_bench::results::{self, ResultLine, TranscriptLine};
use colmin_bench::runner::{self, BenchSpec};
use colmin_bench::suite;
use colmin_negotiate::prompts::plan_text;
use colmin_sim::metrics::Infraction;
use colmin_sim::{Scenario, Traffic};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Parser)]
#[command(
    name = "colmin",
    version,
    about = "CoLMIN cooperative driving: closed-loop simulator and InterDrive-style benchmark"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum ReplaysArg {
    /// Routes with a collision, or a CAV that did not complete (timeout, blocked, off route).
    Failed,
    All,
    None,
}

/// The protocol `perf --negotiation` times.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum ProtocolArg {
    /// In turn, candidates by the model: every role called, the figures' history.
    Paper,
    /// At once, candidates by rules: the default protocol.
    Shorter,
}

impl ProtocolArg {
    /// Its parameters (speaking order and candidate step) and its name in the report.
    fn params(self) -> (colmin_negotiate::NegotiationParams, &'static str) {
        match self {
            ProtocolArg::Paper => (colmin_negotiate::NegotiationParams::paper(), "the paper's protocol"),
            ProtocolArg::Shorter => (colmin_negotiate::NegotiationParams::default(), "the shorter protocol"),
        }
    }
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum TrafficArg {
    None,
    Participants,
    Both,
}

impl TrafficArg {
    fn settings(self) -> Vec<Traffic> {
        match self {
            TrafficArg::None => vec![Traffic::None],
            TrafficArg::Participants => vec![Traffic::Participants],
            TrafficArg::Both => vec![Traffic::None, Traffic::Participants],
        }
    }
}

/// Negotiation settings that override the configuration file.
#[derive(clap::Args, Clone, Default)]
struct NegotiationArgs {
    /// Consensus threshold tau (default 0.85).
    #[arg(long)]
    tau: Option<f64>,
    /// Maximum rounds R_max (default 3).
    #[arg(long)]
    rounds: Option<usize>,
    /// Deep reflection once a negotiation goes beyond this many rounds, k (default 2).
    #[arg(long)]
    deep_after: Option<usize>,
    /// Shallow-reflection feedback written by the rules (default) or by the model.
    #[arg(long, value_parser = ["rules", "model"])]
    feedback: Option<String>,
    /// Embedded model: probability that a vehicle without priority claims it (default 0.3).
    #[arg(long)]
    bias: Option<f64>,
    /// Simulated negotiation time: modelled (the default: the [latency] profile), ideal (none:
    /// the paper's) or realtime (bench: a comma list runs each method under each mode; results
    /// keep the mode in their `latency` field).
    #[arg(long, value_delimiter = ',')]
    latency: Vec<String>,
    /// Any configuration value, as SECTION.KEY=VALUE (e.g. negotiation.w_safety=0.6,
    /// drive.planner.speed_cap=10, negotiation.feedback="model"); repeatable, applied last.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
}

/// Applies `a.b.c=value` settings to a configuration (values are TOML literals; anything that
/// does not parse as one is taken as a string).
fn apply_sets(config: &Config, sets: &[String]) -> Result<Config> {
    if sets.is_empty() {
        return Ok(config.clone());
    }
    let mut root = toml::Value::try_from(config).context("configuration to TOML")?;
    // Keys a section leaves out of its TOML at their default (`drive.conflict.lookahead_s`)
    // are inserted, then checked for in the result: a key no section knows is not there.
    let mut inserted: Vec<(&str, Vec<&str>)> = Vec::new();
    for s in sets {
        let (path, raw) = s.split_once('=').with_context(|| format!("--set {s}: expected KEY=VALUE"))?;
        let value: toml::Value = toml::from_str::<toml::Table>(&format!("v = {raw}"))
            .ok()
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| toml::Value::String(raw.to_string()));
        let keys: Vec<&str> = path.trim().split('.').collect();
        let (last, sections) = keys.split_last().with_context(|| format!("--set {s}: empty key"))?;
        let mut node: &mut toml::Value = &mut root;
        for (i, k) in sections.iter().enumerate() {
            let next = if let toml::Value::Table(t) = node { t.get_mut(*k) } else { None };
            node = next.with_context(|| format!("--set {s}: unknown section `{}`", keys[..=i].join(".")))?;
        }
        match node {
            toml::Value::Table(t) if t.contains_key(*last) => {
                t.insert(last.to_string(), value);
            }
            toml::Value::Table(t) => {
                t.insert(last.to_string(), value);
                inserted.push((s.as_str(), keys.clone()));
            }
            _ => bail!("--set {s}: unknown key `{path}`"),
        }
    }
    let c: Config = match root.try_into() {
        Ok(c) => c,
        Err(e) => match inserted.first() {
            Some((s, keys)) => bail!("--set {s}: unknown key `{}` ({e})", keys.join(".")),
            None => bail!("--set: {e}"),
        },
    };
    c.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
    let back = toml::Value::try_from(&c).context("configuration to TOML")?;
    for (s, keys) in inserted {
        let found = keys.iter().try_fold(&back, |node, k| node.get(*k)).is_some();
        if !found {
            bail!(
                "--set {s}: unknown key `{}` (or a value the configuration leaves out as its default)",
                keys.join(".")
            );
        }
    }
    Ok(c)
}

impl NegotiationArgs {
    /// `--latency` with one mode.
    fn one_latency(&self) -> Option<colmin_negotiate::LatencyMode> {
        match self.latency.as_slice() {
            [one] => colmin_negotiate::LatencyMode::parse(one),
            _ => None,
        }
    }

    /// `--latency` with several modes: bench runs each method under each (one mode is the
    /// configuration's `latency.mode`, set by [`apply`](Self::apply); none: the configuration's).
    fn latency_modes(&self) -> Vec<colmin_negotiate::LatencyMode> {
        if self.latency.len() < 2 {
            return Vec::new();
        }
        let mut modes = Vec::new();
        for m in self.latency.iter().filter_map(|l| colmin_negotiate::LatencyMode::parse(l)) {
            if !modes.contains(&m) {
                modes.push(m);
            }
        }
        modes
    }

    fn apply(&self, c: &mut Config) -> Result<()> {
        let n = &mut c.negotiation;
        if let Some(v) = self.tau {
            n.tau = v;
        }
        if let Some(v) = self.rounds {
            n.max_rounds = v;
        }
        if let Some(v) = self.deep_after {
            n.deep_after = v;
        }
        if let Some(v) = &self.feedback {
            n.feedback = if v == "model" {
                colmin_negotiate::params::FeedbackMode::Model
            } else {
                colmin_negotiate::params::FeedbackMode::Rules
            };
        }
        if let Some(v) = self.bias {
            c.embedded.self_priority_bias = v;
        }
        for l in &self.latency {
            if colmin_negotiate::LatencyMode::parse(l).is_none() {
                bail!("--latency {l}: expected ideal, realtime or modelled");
            }
        }
        if let [one] = self.latency.as_slice() {
            c.latency.mode = colmin_negotiate::LatencyMode::parse(one).unwrap_or_default();
        }
        *c = apply_sets(c, &self.sets)?;
        c.validate().map_err(|e| anyhow::anyhow!("{e}"))
    }
}

/// Which language models answer, and whether their answers are recorded or replayed.
#[derive(clap::Args, Clone, Default)]
struct ModelArgs {
    /// The model of every role: an OpenAI-compatible server's base URL, e.g.
    /// http://127.0.0.1:8000/v1 (vLLM, SGLang, llama.cpp's server, Ollama, a hosted API), with
    /// --model; local:PATH.gguf, a GGUF model run in this process on the CPU, every answer
    /// decoded under its JSON schema; or a built-in model: builtin:embedded (the default),
    /// builtin:random, builtin:aggressive, builtin:timid (reference negotiators). bench takes a
    /// comma list of built-in models and runs every model-driven method under each
    /// (tables label the runs colmin[random], ...). Per role: [models] in --config.
    #[arg(long)]
    llm: Option<String>,
    /// The model id on that server, e.g. Qwen/Qwen2.5-3B-Instruct.
    #[arg(long)]
    model: Option<String>,
    /// Name of the environment variable that holds the API key (default OPENAI_API_KEY).
    #[arg(long)]
    api_key_env: Option<String>,
    /// Record every model request and answer into this directory (and answer from it when present).
    #[arg(long, conflicts_with = "replay")]
    cache: Option<PathBuf>,
    /// Answer model requests only from this recorded directory; a miss is an error.
    #[arg(long)]
    replay: Option<PathBuf>,
    /// With --llm: per-request timeout, seconds (default 60).
    #[arg(long)]
    llm_timeout: Option<f64>,
    /// With --llm: retries on 429, 5xx and connection errors (default 4).
    #[arg(long)]
    llm_retries: Option<u32>,
}

/// The settings of `--llm local:PATH.gguf` (`spec` starts with `local:`).
fn local_arg(spec: &str) -> Result<colmin_local::LocalConfig> {
    match spec.strip_prefix("local:") {
        Some(path) if !path.is_empty() => Ok(colmin_local::LocalConfig::new(path)),
        _ => bail!("--llm local: needs a path, e.g. --llm local:SmolLM2-135M-Instruct.Q4_1.gguf"),
    }
}

/// The built-in model `--llm` names (`builtin:NAME`, or `embedded`), as written in a
/// configuration; `None` when it names no built-in model, an error for an unknown `builtin:`.
fn builtin_arg(spec: &str) -> Result<Option<String>> {
    match colmin_models::config::builtin(spec) {
        Some(b) => Ok(Some(format!("builtin:{b}"))),
        None if spec.starts_with("builtin:") => bail!(
            "--llm {spec}: unknown built-in model (known: {})",
            colmin_models::config::BUILTIN.map(|b| format!("builtin:{b}")).join(", ")
        ),
        None => Ok(None),
    }
}

impl ModelArgs {
    /// The model axis of `bench --llm builtin:A,builtin:B` (also of one built-in model): the
    /// built-in models, in order; empty when --llm names no built-in model.
    fn axis(&self) -> Result<Vec<String>> {
        let Some(llm) = &self.llm else { return Ok(Vec::new()) };
        let mut out = Vec::new();
        for part in llm.split(',').map(str::trim) {
            match builtin_arg(part)? {
                Some(b) => out.push(b),
                None if llm.contains(',') => {
                    bail!(
                        "--llm {llm}: a list of models takes built-in models only (builtin:NAME); `{part}` is not one"
                    )
                }
                None => return Ok(Vec::new()),
            }
        }
        if self.model.is_some() {
            bail!("--model is for servers; a built-in model is named by --llm builtin:NAME alone")
        }
        Ok(out)
    }

    /// Applies --llm/--model (every role on that server) to the configuration.
    fn apply(&self, c: &mut Config) -> Result<()> {
        if let Some(spec) = &self.llm {
            if spec.contains(',') {
                bail!("--llm {spec}: a list of models is for `colmin bench`; name one model here")
            }
            if let Some(b) = builtin_arg(spec)? {
                if self.model.is_some() {
                    bail!("--model is for servers; a built-in model is named by --llm builtin:NAME alone")
                }
                c.models = colmin_models::ModelsConfig::all(colmin_models::ModelSpec::Named(b));
                return Ok(());
            }
        }
        match (&self.llm, &self.model) {
            (Some(spec), model) if spec.starts_with("local:") => {
                if model.is_some() {
                    bail!("--model is for servers; a local GGUF model is named by its path (--llm local:PATH.gguf)")
                }
                c.models = colmin_models::ModelsConfig::all(colmin_models::ModelSpec::Local(local_arg(spec)?));
            }
            (Some(url), Some(model)) => {
                let mut sc = colmin_openai::ServerConfig::new(url, model);
                if let Some(k) = &self.api_key_env {
                    sc.api_key_env = k.clone();
                }
                if let Some(t) = self.llm_timeout {
                    sc.timeout_s = t;
                }
                if let Some(r) = self.llm_retries {
                    sc.max_retries = r;
                    sc.backoff_initial_s = sc.backoff_initial_s.min(0.2);
                }
                c.models = colmin_models::ModelsConfig::all(colmin_models::ModelSpec::Server(sc));
            }
            (Some(_), None) => {
                bail!("--llm URL needs --model NAME (see `colmin doctor --llm URL` for the server's models), or use --llm local:PATH.gguf")
            }
            (None, Some(_)) => bail!("--model needs --llm URL"),
            (None, None) => {}
        }
        Ok(())
    }

    /// Builds the run's models from the configuration, recording or replaying as asked.
    fn backends(&self, c: &mut Config) -> Result<colmin_negotiate::Backends> {
        c.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
        let recording = match (&self.cache, &self.replay) {
            (Some(d), _) => colmin_models::Recording::Record(d.clone()),
            (_, Some(d)) => colmin_models::Recording::Replay(d.clone()),
            _ => colmin_models::Recording::None,
        };
        c.models.build(&c.embedded, &recording).map_err(|e| anyhow::anyhow!("{e}"))
    }
}

#[derive(Subcommand)]
enum Command {
    /// List the scenarios.
    List {
        /// Directory of scenario files (default: the built-in InterDrive suite).
        #[arg(long)]
        scenarios: Option<PathBuf>,
    },
    /// Run one episode and print what happened.
    Run(RunArgs),
    /// Run the benchmark: every route of the suite, per method, traffic setting and seed.
    Bench(BenchArgs),
    /// The benchmark under an uncooperative or lying CAV and under V2X loss, with emergency
    /// braking off and on: one run per condition and a table of DS and collisions per method.
    Robustness(robustness::RobustnessArgs),
    /// Write report.html (tables, plots, links to the replays of failed routes) for a benchmark
    /// directory; `colmin bench` and `colmin merge` write it themselves.
    Report { dir: PathBuf },
    /// Check an OpenAI-compatible server: its models, a probe per role, JSON-mode support,
    /// latency and tokens, and one line saying what is wrong when something is.
    Doctor(DoctorArgs),
    /// Write an episode's replay (one HTML file for the browser), pictures (SVG, PNG at a time)
    /// and animation (GIF). The episode is run again with its trace recorded: by scenario,
    /// method and seed, or from a results line (--results DIR, with that line's configuration;
    /// SCENARIO, --traffic, --method and --seed then select the line).
    Render(RenderCmdArgs),
    /// Merge shard directories into one results file and summary.
    Merge {
        dirs: Vec<PathBuf>,
        #[arg(long)]
        out: PathBuf,
    },
    /// Measure the simulator alone (no driving stack) on one thread, or with --negotiation the
    /// negotiation's own overhead (embedded model, a group of four, K candidates).
    Perf(PerfArgs),
    /// Serve the chat-completions protocol on loopback with competent answers for every role,
    /// failing a fraction of the calls in every way the client handles (reproducibly): for
    /// reliability runs without a model. Prints its base URL; stops when stdin closes.
    FakeServer(fake_server::FakeServerArgs),
    /// Serve the negotiation over HTTP/1.1 (JSON in, JSON out): POST /v1/negotiate takes a
    /// conflict group as a simulator sees it, GET /health, GET /openapi.json (docs/serve.md).
    Serve(serve::ServeArgs),
    /// Negotiate one request file (the body `colmin serve` takes) in this process and print
    /// the answer the service would give.
    Negotiate(serve::NegotiateArgs),
}
/// The arguments of `colmin run`.
#[derive(clap::Args)]
struct RunArgs {
    /// Scenario name (see `colmin list`) or path to a .toml file.
    scenario: String,
    #[arg(long, value_enum, default_value = "none")]
    traffic: TrafficArg,
    /// Coordination method: none, rule, single, lmin, lmin+esrm, colmin, search.
    #[arg(long, default_value = "rule")]
    method: String,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Write the results line and the negotiation transcript into this directory.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Configuration file (TOML).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Directory of scenario files (default: the built-in InterDrive suite).
    #[arg(long)]
    scenarios: Option<PathBuf>,
    /// Do not draw the scenario.
    #[arg(long)]
    no_map: bool,
    /// Print every negotiation's transcript, round by round.
    #[arg(long)]
    transcript: bool,
    /// Fail (exit status 1, results still written) when any model call fell back.
    #[arg(long)]
    strict: bool,
    /// Candidate strategies per vehicle and joint plans per round, K (default 4).
    #[arg(long)]
    candidates: Option<usize>,
    #[command(flatten)]
    negotiation: NegotiationArgs,
    #[command(flatten)]
    models: ModelArgs,
}

/// The arguments of `colmin bench`.
#[derive(clap::Args)]
struct BenchArgs {
    /// Coordination methods to compare (repeatable; default: all of them).
    #[arg(long = "method")]
    methods: Vec<String>,
    #[arg(long, value_enum, default_value = "both")]
    traffic: TrafficArg,
    /// Seeds per test (seeds 0..N).
    #[arg(long, default_value_t = 1)]
    seeds: u64,
    /// Worker threads (default: all cores).
    #[arg(long, default_value_t = 0)]
    jobs: usize,
    /// Results directory (default: results/bench-<UTC time>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Complete an interrupted run in --out, skipping finished episodes.
    #[arg(long)]
    resume: bool,
    /// Run only every N-th test, starting at I (I/N, 0-based), for array jobs.
    #[arg(long)]
    shard: Option<String>,
    /// Only scenarios whose name contains this.
    #[arg(long)]
    filter: Option<String>,
    /// Configuration file (TOML); configs/paper.toml is the paper's setting.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Directory of scenario files (default: the built-in InterDrive suite).
    #[arg(long)]
    scenarios: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
    /// Candidate-count ablation: run each model-driven method (colmin if none is given) with
    /// each of these K, e.g. 1,2,3,4.
    #[arg(long, value_delimiter = ',')]
    candidates: Vec<usize>,
    /// Which episodes get a replay page in OUT/replays/ (linked from report.html).
    #[arg(long, value_enum, default_value = "failed")]
    replays: ReplaysArg,
    /// Fail (exit status 1, results still written) when any model call fell back.
    #[arg(long)]
    strict: bool,
    #[command(flatten)]
    negotiation: NegotiationArgs,
    #[command(flatten)]
    models: ModelArgs,
}

/// The arguments of `colmin doctor`.
#[derive(clap::Args)]
struct DoctorArgs {
    /// The server's base URL, e.g. http://127.0.0.1:8000/v1 (every role's model; overrides
    /// --config's [models]).
    #[arg(long)]
    llm: Option<String>,
    /// The model id to probe (default: the first the server lists).
    #[arg(long)]
    model: Option<String>,
    /// Name of the environment variable that holds the API key (default OPENAI_API_KEY).
    #[arg(long)]
    api_key_env: Option<String>,
    /// Per-request timeout, seconds (default 20 with --llm; with --config, the configured one).
    #[arg(long)]
    timeout: Option<f64>,
    /// The configuration a run will use: each role's model in its [models] section is checked
    /// as the run will use it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Structured output for every server: auto, off, required, json_schema, json_object,
    /// guided_json (overrides the configured json_mode).
    #[arg(long)]
    json_mode: Option<String>,
    /// Measure the latency profile of the negotiator's server (time to first token, prefill
    /// and decode rates, cached-prefix prefill where the server reports cached tokens) and
    /// write it to this file as a TOML [latency] section.
    #[arg(long)]
    write_latency: Option<PathBuf>,
    /// After the probes, negotiate once (two CAVs at a crossing, all three rounds, deep
    /// reflection included) through every role's model with the run's prompts, schemas and
    /// [negotiation] settings; a call that falls back is a problem. The probes ask for a
    /// one-field answer; this is what a run sends.
    #[arg(long)]
    negotiate: bool,
}

/// The arguments of `colmin render`.
#[derive(clap::Args)]
struct RenderCmdArgs {
    #[command(flatten)]
    args: render::RenderArgs,
    /// Configuration file (TOML; not with --results, which uses its line's own).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Directory of scenario files (default: the built-in InterDrive suite).
    #[arg(long)]
    scenarios: Option<PathBuf>,
    /// Candidate strategies per vehicle and joint plans per round, K (default 4).
    #[arg(long)]
    candidates: Option<usize>,
    #[command(flatten)]
    negotiation: NegotiationArgs,
    #[command(flatten)]
    models: ModelArgs,
}

/// The arguments of `colmin perf`.
#[derive(clap::Args)]
struct PerfArgs {
    /// Simulation steps to time.
    #[arg(long, default_value_t = 400_000)]
    steps: u64,
    /// Time negotiations instead of the simulator.
    #[arg(long)]
    negotiation: bool,
    /// Negotiations to time (with --negotiation).
    #[arg(long, default_value_t = 2000)]
    iterations: u64,
    /// Candidates per round (with --negotiation).
    #[arg(long, default_value_t = 4)]
    candidates: usize,
    /// CAVs in the group, 2 to 4 (with --negotiation).
    #[arg(long, default_value_t = 4)]
    vehicles: usize,
    /// With --negotiation: a GGUF model in every role instead of the embedded rule-based
    /// one (local:PATH.gguf); reports its prompt and answer speeds too.
    #[arg(long)]
    llm: Option<String>,
    /// With --negotiation: the protocol timed.
    #[arg(long, value_enum, default_value_t = ProtocolArg::Paper)]
    protocol: ProtocolArg,
}

/// The benchmark suite of `--scenarios DIR` (default: the built-in InterDrive suite), narrowed
/// to the names containing `--filter`: none left is an error.
fn load_suite(scenarios: Option<PathBuf>, filter: Option<&str>) -> Result<Vec<Scenario>> {
    let source = suite::Source::from_option(scenarios);
    let mut all = source.load()?;
    if let Some(f) = filter {
        all.retain(|s| s.name().contains(f));
        if all.is_empty() {
            bail!("--filter {f}: no scenario name in {source} contains it");
        }
    }
    Ok(all)
}

/// Writes `dir/report.html` and its plots, and says where.
fn write_report(dir: &Path) -> Result<()> {
    let r = colmin_viz::report::write(dir)?;
    eprintln!(
        "report: {} ({} figures, {} failed routes of {}, {} with a replay)",
        r.html.display(),
        r.figures.len(),
        r.failures,
        r.results,
        r.failures_with_replay
    );
    Ok(())
}

/// Writes the replays `which` asks for into `dir/replays/` as episodes finish.
fn replay_hook(which: ReplaysArg, dir: &Path) -> Option<runner::TraceHook> {
    if which == ReplaysArg::None {
        return None;
    }
    let dir = dir.to_path_buf();
    Some(runner::TraceHook(std::sync::Arc::new(move |key, scenario, result, trace| {
        if which == ReplaysArg::All || colmin_viz::replay::failed(result) {
            colmin_viz::replay::write_replay(&dir, key, scenario, result, trace).map_err(|e| e.to_string())?;
        }
        Ok(())
    })))
}

/// A run's configuration (`config`, then --candidates, the model flags and the negotiation
/// flags, in that order) and the models it names, built once.
fn configure(
    mut config: Config,
    candidates: Option<usize>,
    negotiation: &NegotiationArgs,
    models: &ModelArgs,
) -> Result<(Config, colmin_negotiate::Backends)> {
    if let Some(k) = candidates {
        config.negotiation.candidates = k;
    }
    models.apply(&mut config)?;
    negotiation.apply(&mut config)?;
    let backends = models.backends(&mut config)?;
    Ok((config, backends))
}

fn load_config(path: Option<&Path>) -> Result<Config> {
    match path {
        Some(p) => Ok(Config::load(p)?),
        None => Ok(Config::default()),
    }
}

fn parse_shard(s: &str) -> Result<(usize, usize)> {
    let (i, n) = s.split_once('/').with_context(|| format!("--shard {s}: expected I/N, e.g. 0/4"))?;
    let i: usize = i.trim().parse().with_context(|| format!("--shard {s}: I is not a number"))?;
    let n: usize = n.trim().parse().with_context(|| format!("--shard {s}: N is not a number"))?;
    if n == 0 || i >= n {
        bail!("--shard {s}: need 0 <= I < N");
    }
    Ok((i, n))
}

/// What marks a call the replay cache could not answer (colmin_llm's cache error).
const REPLAY_MISS: &str = "replay: no recorded answer";

/// Fails a replayed run that needed answers its cache does not have (after its results are
/// written, so nothing is lost).
fn check_replay(replaying: bool, transcripts: &str) -> Result<()> {
    if !replaying {
        return Ok(());
    }
    let misses = transcripts.matches(REPLAY_MISS).count();
    if misses > 0 {
        bail!("{misses} model call(s) were not in the replay cache (their fallbacks are in the transcripts): the replay is not faithful; record them with --cache");
    }
    Ok(())
}

fn utc_stamp() -> String {
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
    let (days, rem) = (secs / 86_400, secs % 86_400);
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}{m:02}{d:02}-{:02}{:02}{:02}", rem / 3600, rem % 3600 / 60, rem % 60)
}

fn describe(s: &Scenario) -> String {
    let mut out = format!(
        "scenario {} ({}, {:?}): {}\nmap: {}, {} lanes, {} conflict zones; timeout {:.1} s\n",
        s.name(),
        s.kind().as_str(),
        s.kind().category(),
        s.file.description,
        s.map.builder,
        s.map.lanes().len(),
        s.map.conflict_zones().len(),
        s.timeout_s()
    );
    for (i, (c, r)) in s.file.cav.iter().zip(&s.routes).enumerate() {
        let lanes: Vec<&str> = r.lanes.iter().map(|&id| s.map.lane(id).name.as_str()).collect();
        let moves: Vec<String> = r.maneuvers.iter().map(|m| format!("{:?}@{:.0}m", m.kind, m.s0)).collect();
        out.push_str(&format!(
            "cav{}: {} at {:.1} m, {:.1} m/s; route {:.1} m: {}{}\n",
            i + 1,
            c.lane,
            c.offset,
            c.speed,
            r.length(),
            lanes.join(" > "),
            if moves.is_empty() { String::new() } else { format!(" [{}]", moves.join(", ")) }
        ));
    }
    out
}

fn infraction_text(i: &Infraction) -> String {
    match i {
        Infraction::Collision { time_s, other_id, target, x, y } => {
            format!("collision with {target:?} #{other_id} at {time_s:.2} s ({x:.1}, {y:.1})").to_lowercase()
        }
        Infraction::RedLight { time_s } => format!("red light at {time_s:.2} s"),
        Infraction::StopSign { time_s } => format!("stop sign at {time_s:.2} s"),
        Infraction::OutsideRouteLanes { pct } => format!("outside route lanes {pct:.1} %"),
        Infraction::RouteTimeout { time_s } => format!("route timeout at {time_s:.2} s"),
        Infraction::AgentBlocked { time_s } => format!("blocked at {time_s:.2} s"),
        Infraction::RouteDeviation { time_s } => format!("off route at {time_s:.2} s"),
    }
}

fn print_result(r: &EpisodeResult) {
    for c in &r.cavs {
        let inf: Vec<String> = c.outcome.infractions.iter().map(infraction_text).collect();
        let loss = c.time_loss_s.map_or("–".to_string(), |l| format!("{l:.2} s"));
        println!(
            "{}: {:<9} RC {:6.2}  penalty {:.3}  time loss {loss}  {:.1} m/s  {} stops  {}",
            c.name,
            format!("{:?}", c.outcome.status).to_lowercase(),
            c.outcome.route_completion,
            c.penalty,
            c.outcome.mean_speed_mps,
            c.outcome.stops,
            if inf.is_empty() { "no infractions".to_string() } else { inf.join("; ") }
        );
    }
    for n in r.records.iter().take(12) {
        let not = n
            .not_executed
            .as_deref()
            .map(|w| format!(" (not executed: {w}{})", transcript::round_plans_applied(n)))
            .unwrap_or_default();
        println!(
            "negotiation at {:.1} s [{}], min safety {:.2}: {} -> {}{not}",
            n.time_s,
            n.members.join(", "),
            n.min_safety,
            plan_text(&n.initial),
            plan_text(&n.plan)
        );
    }
    if r.records.len() > 12 {
        println!("... {} negotiations in all", r.records.len());
    }
    let out_of_time = r.process.as_ref().map_or(0, |p| p.out_of_time);
    if out_of_time > 0 {
        println!(
            "{out_of_time} of {} negotiations ended out of time: another round could not have ended before their conflict's closest approach",
            r.negotiations
        );
    }
    if r.pending_collisions + r.late_plans + r.refused_plans > 0 {
        println!(
            "{} collisions while a negotiation was pending; {} plans too late to apply, {} refused at arrival",
            r.pending_collisions, r.late_plans, r.refused_plans
        );
    }
    println!(
        "route: DS {:.2}  RC {:.2}  IS {:.3}  success {}  ({} collisions, {} negotiations, {:.1} s simulated of {:.1} s timeout)",
        r.score.ds,
        r.score.rc,
        r.score.is,
        if r.score.success { "yes" } else { "no" },
        r.collisions,
        r.negotiations,
        r.sim_time_s,
        r.timeout_s
    );
}

fn main() {
    // Like other command-line tools, end quietly when the reader of our output goes away
    // (`colmin run ... | head`) instead of panicking on the broken pipe.
    #[cfg(unix)]
    // SAFETY: restoring the default disposition of SIGPIPE at start-up, before any thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    if let Err(e) = real_main() {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn real_main() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::List { scenarios } => {
            let source = suite::Source::from_option(scenarios);
            let all = source.load()?;
            println!("{:<34} {:<22} {:<3} {:>4} {:>8}  description", "name", "kind", "cat", "CAVs", "route_m");
            for s in &all {
                println!(
                    "{:<34} {:<22} {:<3} {:>4} {:>8.1}  {}",
                    s.name(),
                    s.kind().as_str(),
                    format!("{:?}", s.kind().category()),
                    s.routes.len(),
                    s.routes[0].length(),
                    s.file.description
                );
            }
            println!("{} scenarios in {source}", all.len());
        }
        Command::Run(a) => cmd_run(a)?,
        Command::Bench(a) => cmd_bench(a)?,
        Command::Robustness(args) => robustness::run(args)?,
        Command::Doctor(a) => cmd_doctor(a)?,
        Command::Render(a) => cmd_render(a)?,
        Command::Report { dir } => {
            write_report(&dir)?;
        }
        Command::Merge { dirs, out } => {
            let (results, summary) = runner::merge(&dirs, &out)?;
            println!("{summary}");
            eprintln!("merged {} results from {} directories into {}", results.len(), dirs.len(), out.display());
            let copied = colmin_viz::replay::copy_replays(&dirs, &out)
                .with_context(|| format!("copying the shards' replays into {}", out.display()))?;
            if copied > 0 {
                eprintln!("copied {copied} replays into {}", colmin_viz::replay::replays_dir(&out).display());
            }
            write_report(&out)?;
        }
        Command::Perf(a) if a.negotiation => perf_negotiation(a)?,
        Command::Perf(a) => perf_sim(a.steps),
        Command::FakeServer(args) => fake_server::run(args)?,
        Command::Serve(args) => serve::serve(args)?,
        Command::Negotiate(args) => serve::negotiate(args)?,
    }
    Ok(())
}

/// `colmin run`.
fn cmd_run(a: RunArgs) -> Result<()> {
    let RunArgs {
        scenario,
        traffic,
        method,
        seed,
        out,
        config,
        scenarios,
        no_map,
        transcript,
        strict,
        candidates,
        negotiation,
        models,
    } = a;
    let (config, backends) = configure(load_config(config.as_deref())?, candidates, &negotiation, &models)?;
    let traffic = match traffic {
        TrafficArg::None => Traffic::None,
        TrafficArg::Participants => Traffic::Participants,
        TrafficArg::Both => bail!("`colmin run` runs one episode: --traffic none or participants"),
    };
    let mut coord = colmin_negotiate::coordinator_with(&method, &config.methods(), seed, &backends)?;
    let s = suite::Source::from_option(scenarios).find(&scenario)?;
    if let Some(dir) = &out {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create output directory {}", dir.display()))?;
        let probe = dir.join(".colmin-write-probe");
        std::fs::write(&probe, b"").with_context(|| format!("cannot write to output directory {}", dir.display()))?;
        let _ = std::fs::remove_file(probe);
    }
    print!("{}", describe(&s));
    if !no_map {
        print!("{}", ascii::draw(&s, 78, 30));
    }
    println!("running: method {method}, traffic {}, seed {seed}", traffic.as_str());
    let t0 = Instant::now();
    let mut r = run_episode(&s, traffic, coord.as_mut(), seed, &config)?;
    let wall = t0.elapsed().as_secs_f64();
    colmin_bench::free_flow::score_time_loss(&mut r, &colmin_bench::free_flow::free_flow(&s, &config)?);
    print_result(&r);
    if transcript {
        for n in &r.records {
            print!("{}", transcript::render(n));
        }
    }
    println!("wall time {:.3} s ({:.3} s negotiating)", wall, r.negotiation_wall_s);
    let all_transcripts: String = r.records.iter().map(|n| n.transcript.to_string()).collect();
    let fallbacks = colmin_bench::summary::FallbackReport::of([&r]);
    if let Some(dir) = out {
        let key = r.key();
        let tl = TranscriptLine { key, negotiations: r.records.clone() };
        let line = ResultLine { result: r, config };
        results::write_atomic(&dir.join("results.jsonl"), &results::to_jsonl(&[line]))?;
        results::write_atomic(&dir.join("transcripts.jsonl"), &results::to_jsonl(&[tl]))?;
        println!("wrote {} and {}", dir.join("results.jsonl").display(), dir.join("transcripts.jsonl").display());
    }
    check_replay(models.replay.is_some(), &all_transcripts)?;
    report_fallbacks(&fallbacks, strict)
}

/// Says on stderr how many model calls fell back and why; with `--strict`, any fallback is an
/// error (the results are written before).
fn report_fallbacks(report: &colmin_bench::summary::FallbackReport, strict: bool) -> Result<()> {
    for line in report.lines() {
        eprintln!("{line}");
    }
    if strict && report.fallbacks > 0 {
        bail!("--strict: {} of {} model calls fell back", report.fallbacks, report.calls);
    }
    Ok(())
}

/// The methods `bench` runs: those named (default: every method, or colmin for the candidate
/// ablation), each model-driven one once per K of `--candidates` (`colmin/k=2`).
fn bench_methods(methods: Vec<String>, candidates: &[usize]) -> Vec<String> {
    let mut methods = if methods.is_empty() {
        if candidates.is_empty() {
            colmin_negotiate::METHODS.iter().map(|m| m.to_string()).collect()
        } else {
            vec!["colmin".to_string()]
        }
    } else {
        methods
    };
    if !candidates.is_empty() {
        let model_driven = |m: &str| matches!(m, "single" | "lmin" | "lmin+esrm" | "colmin");
        if !methods.iter().any(|m| model_driven(m)) {
            methods.push("colmin".into());
        }
        methods = methods
            .into_iter()
            .flat_map(|m| {
                if model_driven(&m) {
                    candidates.iter().map(|k| format!("{m}/k={k}")).collect::<Vec<_>>()
                } else {
                    vec![m]
                }
            })
            .collect();
    }
    methods
}

/// `colmin bench`.
fn cmd_bench(a: BenchArgs) -> Result<()> {
    let BenchArgs {
        methods,
        traffic,
        seeds,
        jobs,
        out,
        resume,
        shard,
        filter,
        config,
        scenarios,
        quiet,
        candidates,
        replays,
        strict,
        negotiation,
        models,
    } = a;
    // A list of built-in models (`--llm builtin:embedded,builtin:random`) is the model axis:
    // the configuration keeps the embedded model (the axis's `embedded` runs), every
    // model-driven method runs under each.
    let axis = models.axis()?;
    let mut base = load_config(config.as_deref())?;
    let models = if axis.is_empty() {
        models
    } else {
        base.models = colmin_models::ModelsConfig::default();
        ModelArgs { llm: None, ..models }
    };
    let (config, backends) = configure(base, None, &negotiation, &models)?;
    let methods = bench_methods(methods, &candidates);
    for m in &methods {
        if m.contains('[') {
            bail!("--method {m}: that is how tables label a method run under a model; choose the model with --llm (e.g. --llm builtin:random --method colmin)")
        }
        colmin_negotiate::coordinator(m)?;
    }
    if seeds == 0 {
        bail!("--seeds must be at least 1");
    }
    let shard = shard.as_deref().map(parse_shard).transpose()?;
    let all = load_suite(scenarios, filter.as_deref())?;
    let out = out.unwrap_or_else(|| PathBuf::from("results").join(format!("bench-{}", utc_stamp())));
    let spec = BenchSpec {
        scenarios: all,
        methods: methods.clone(),
        models: axis,
        latency: negotiation.latency_modes(),
        traffic: traffic.settings(),
        seeds: (0..seeds).collect(),
        config,
        jobs,
        shard,
        out: out.clone(),
        resume,
        backends,
        on_trace: replay_hook(replays, &out),
    };
    let total = runner::shard_tests(&spec).len();
    let runs: usize = methods.iter().map(|m| results::method_models(m, &spec.models).len()).sum();
    eprintln!(
        "colmin bench: {} scenarios x {} traffic x {} methods x {} seeds = {} episodes{} -> {}",
        spec.scenarios.len(),
        spec.traffic.len(),
        runs * spec.latency_modes().len(),
        seeds,
        runner::all_tests(&spec).len(),
        shard.map(|(i, n)| format!(" (shard {i}/{n}: {total})")).unwrap_or_default(),
        out.display()
    );
    let bar = if quiet { ProgressBar::hidden() } else { ProgressBar::new(total as u64) };
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} episodes  {elapsed_precise} (eta {eta})  {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let t0 = Instant::now();
    let outcome = runner::run_bench(&spec, &|done, _total, r: &EpisodeResult| {
        bar.set_position(done as u64);
        bar.set_message(format!("{} {} DS {:.0}", r.scenario, r.label(), r.score.ds));
    })?;
    bar.finish_and_clear();
    println!("{}", outcome.summary);
    eprintln!(
        "{} episodes run, {} already done{}; {:.1} s wall; results in {}",
        outcome.ran,
        outcome.skipped,
        if outcome.repaired_torn_line { ", a torn last line was repaired" } else { "" },
        t0.elapsed().as_secs_f64(),
        out.display()
    );
    write_report(&out)?;
    let transcripts = std::fs::read_to_string(runner::paths(&out).1).unwrap_or_default();
    check_replay(models.replay.is_some(), &transcripts)?;
    report_fallbacks(&colmin_bench::summary::FallbackReport::of(&outcome.results), strict)
}

/// `colmin doctor`: every role's model as the run would use it, one line per role; the
/// first problem is the command's error (printed once).
fn cmd_doctor(a: DoctorArgs) -> Result<()> {
    // The configuration a run will use: its [models] (unless --llm) and its [negotiation].
    let config = load_config(a.config.as_deref())?;
    let models = doctor_models(&a, &config)?;
    let mut servers: Vec<(colmin_openai::ServerConfig, Vec<colmin_llm::Role>)> = Vec::new();
    let mut lines = Vec::new();
    for (role, (name, spec)) in colmin_llm::Role::ALL.into_iter().zip(models.roles()) {
        match spec {
            colmin_models::ModelSpec::Server(c) => match servers.iter_mut().find(|(k, _)| k == c) {
                Some((_, roles)) => roles.push(role),
                None => servers.push((c.clone(), vec![role])),
            },
            other => lines.push(format!("ok      {name:<18} {} (in process: nothing to reach)", other.describe())),
        }
    }
    let mut problems = Vec::new();
    for (config, roles) in &servers {
        // Each of a role's base URLs on its own: failover would hide a dead one.
        for report in colmin_openai::doctor::doctor_each_endpoint(config, roles) {
            print!("{report}");
            let url = &report.base_url;
            let form = report.form().map_or("not known", colmin_openai::OutputForm::as_str);
            match report.problem() {
                None => lines.extend(roles.iter().map(|r| {
                    format!("ok      {:<18} {} at {url} (structured output {form})", r.as_str(), config.model)
                })),
                Some(p) => {
                    let names = roles.iter().map(|r| r.as_str()).collect::<Vec<_>>().join(", ");
                    let at = if p.contains(url.as_str()) { String::new() } else { format!(" at {url}") };
                    problems.push(format!("{names}{at}: {p}"))
                }
            }
        }
    }
    for line in &lines {
        println!("{line}");
    }
    if let Some(first) = problems.first() {
        let more = if problems.len() > 1 {
            format!(" (and {} more servers failed)", problems.len() - 1)
        } else {
            String::new()
        };
        bail!("{first}{more}");
    }
    if a.negotiate {
        trial_negotiation(&config, &models)?;
    }
    if let Some(path) = &a.write_latency {
        let Some((config, _)) = servers.first() else { bail!("--write-latency: no role's model is a server") };
        let profile =
            colmin_openai::profile(config).map_err(|e| anyhow::anyhow!("measuring the latency profile: {e}"))?;
        std::fs::write(path, profile.to_toml(&format!("{} at {}", config.model, config.base())))
            .with_context(|| format!("writing {}", path.display()))?;
        println!(
            "latency {:.0} prefill tokens/s, {:.1} decode tokens/s, {:.3} s per call, first token {:.3} s, cached prefill {}: written to {}",
            profile.prefill_tokens_per_s,
            profile.decode_tokens_per_s,
            profile.per_call_s,
            profile.first_token_s,
            profile.cached_prefill_tokens_per_s.map_or("not reported".into(), |c| format!("{c:.0} tokens/s")),
            path.display()
        );
    }
    Ok(())
}

/// `colmin doctor --negotiate`: one negotiation through the run's models (see
/// [`colmin_negotiate::perf::trial`]), a line per role with its calls, fallbacks and repairs;
/// any fallback is the command's error, with the first one's reason.
fn trial_negotiation(config: &Config, models: &colmin_models::ModelsConfig) -> Result<()> {
    let backends = models
        .build(&config.embedded, &colmin_models::Recording::None)
        .map_err(|e| anyhow::anyhow!("--negotiate: {e}"))?;
    let start = std::time::Instant::now();
    let t = colmin_negotiate::perf::trial(backends.models, &config.negotiation);
    let wall = start.elapsed().as_secs_f64();
    for role in colmin_llm::Role::ALL {
        let name = role.as_str();
        let calls = t.accounting.calls.get(name).copied().unwrap_or(0);
        let fallbacks = t.accounting.fallbacks.get(name).copied().unwrap_or(0);
        let repairs = t.repairs.iter().filter(|r| r.role == name && !r.fallback).count();
        let verdict = match (calls, fallbacks) {
            (0, _) => "unused ",
            (_, 0) => "ok     ",
            _ => "FAILED ",
        };
        println!("trial   {verdict} {name:<18} {calls} calls, {fallbacks} fell back, {repairs} repaired");
    }
    println!(
        "trial   {} rounds in {wall:.1} s, {} + {} tokens ({}): {}",
        t.rounds.len(),
        t.accounting.prompt_tokens,
        t.accounting.completion_tokens,
        t.accounting.usage_source,
        t.chosen.iter().map(|(v, i)| format!("{v} {}", i.as_str())).collect::<Vec<_>>().join(", ")
    );
    let fell: Vec<_> = t.repairs.iter().filter(|r| r.fallback).collect();
    if let Some(first) = fell.first() {
        bail!(
            "the trial negotiation fell back on {} of its {} calls; the first, {} in round {}: {}",
            fell.len(),
            t.accounting.calls.values().sum::<u64>(),
            first.role,
            first.round + 1,
            first.reason
        );
    }
    Ok(())
}

/// The models `colmin doctor` checks: --config's [models], every role replaced by --llm's
/// server when given, with --timeout, --api-key-env and --json-mode applied to every server.
fn doctor_models(a: &DoctorArgs, config: &Config) -> Result<colmin_models::ModelsConfig> {
    let mut models = match (&a.config, &a.llm) {
        (_, Some(llm)) => {
            let mut sc = colmin_openai::ServerConfig::new(llm, a.model.as_deref().unwrap_or(""));
            sc.timeout_s = 20.0;
            if a.model.is_none() {
                sc.model = first_listed_model(&sc);
            }
            colmin_models::ModelsConfig::all(colmin_models::ModelSpec::Server(sc))
        }
        (Some(_), None) => config.models.clone(),
        (None, None) => bail!("name a server (--llm URL) or the configuration a run will use (--config FILE)"),
    };
    let json_mode = match a.json_mode.as_deref() {
        Some(m) => Some(colmin_openai::JsonMode::parse(m).with_context(|| {
            format!("--json-mode {m}: expected auto, off, required, json_schema, json_object or guided_json")
        })?),
        None => None,
    };
    for spec in models.roles_mut() {
        if let colmin_models::ModelSpec::Server(c) = spec {
            if let Some(k) = &a.api_key_env {
                c.api_key_env = k.clone();
            }
            if let Some(t) = a.timeout {
                c.timeout_s = t;
            }
            if let Some(m) = json_mode {
                c.json_mode = m;
            }
        }
    }
    Ok(models)
}

/// The first model the server at `sc` lists (`unknown` when it lists none or cannot be asked).
fn first_listed_model(sc: &colmin_openai::ServerConfig) -> String {
    let probe = colmin_openai::ServerConfig { model: "probe".into(), ..sc.clone() };
    colmin_openai::ServerModel::new(probe)
        .ok()
        .and_then(|m| m.list_models().ok())
        .and_then(|list| list.into_iter().next())
        .unwrap_or_else(|| "unknown".into())
}

/// `colmin render`.
fn cmd_render(a: RenderCmdArgs) -> Result<()> {
    let RenderCmdArgs { args, config, scenarios, candidates, negotiation, models } = a;
    let source = suite::Source::from_option(scenarios);
    let data = if let Some(path) = &args.results {
        if config.is_some() || candidates.is_some() {
            bail!("--results takes the configuration of its line; --config and --candidates do not apply")
        }
        let model = models.llm.as_deref().map(builtin_arg).transpose()?.flatten();
        let model = model.map(|m| results::axis_models(&[m]).remove(0));
        let picked = render::select_line(path, &args, negotiation.one_latency(), model.as_ref())?;
        let (config, backends) = configure(picked.config.clone(), None, &negotiation, &models)?;
        let s = source.find(&picked.result.scenario)?;
        let r = &picked.result;
        eprintln!("rendering {} from {}", picked.key(), path.display());
        render::rerun(&s, r.traffic, &r.method, r.seed, &config, &backends, Some(r))?
    } else {
        let name = args.scenario.clone().context("name a scenario (see `colmin list`), or --results DIR")?;
        let (config, backends) = configure(load_config(config.as_deref())?, candidates, &negotiation, &models)?;
        let s = source.find(&name)?;
        let method = args.method.clone().unwrap_or_else(|| "colmin".into());
        let t = args.traffic().unwrap_or(Traffic::None);
        render::rerun(&s, t, &method, args.seed.unwrap_or(0), &config, &backends, None)?
    };
    if let Some(n) = &data.note {
        eprintln!("warning: {n}");
    }
    for p in render::write_outputs(&data, &args)? {
        println!("wrote {}", p.display());
    }
    Ok(())
}

/// `colmin perf --negotiation`: the negotiation's own overhead.
fn perf_negotiation(a: PerfArgs) -> Result<()> {
    let PerfArgs { iterations, candidates, vehicles, llm, protocol, .. } = a;
    if !(1..=8).contains(&candidates) {
        bail!("--candidates must be 1 to 8");
    }
    if !(2..=4).contains(&vehicles) {
        bail!("--vehicles must be 2 to 4");
    }
    let local = match llm.as_deref() {
        None => None,
        Some(spec) => {
            if !spec.starts_with("local:") {
                bail!("perf --llm takes local:PATH.gguf (time a server with `colmin bench --latency realtime`)")
            }
            let config = local_arg(spec)?;
            let t = std::time::Instant::now();
            let m = colmin_local::LocalModel::load(&config)?;
            println!("loaded {} ({:?}) in {:.2} s", config.gguf.display(), m, t.elapsed().as_secs_f64());
            Some(std::sync::Arc::new(m))
        }
    };
    let model: std::sync::Arc<dyn colmin_llm::ChatModel> = match &local {
        Some(m) => m.clone(),
        None => std::sync::Arc::new(colmin_negotiate::EmbeddedModel::default()),
    };
    let (protocol_params, protocol_name) = protocol.params();
    let r = colmin_negotiate::perf::measure_protocol(model, iterations.max(1), candidates, vehicles, &protocol_params);
    println!(
        "workload: colmin (LMin + ESRM + LDRM), {protocol_name}, with {}, {} CAVs, K = {}, {} rounds per negotiation (tau out of reach)",
        local
            .as_ref()
            .map(|m| colmin_llm::ChatModel::name(m.as_ref()).to_string())
            .unwrap_or_else(|| "the embedded rule-based model, one thread".into()),
        r.vehicles,
        r.candidates,
        r.rounds / r.negotiations.max(1)
    );
    println!("negotiations={} rounds={} seconds={:.3}", r.negotiations, r.rounds, r.seconds);
    println!("negotiation_round_us={:.1}", r.us_per_round());
    println!(
        "model_round_us={:.1} outside_model_round_us={:.1}",
        r.model_us_per_round(),
        r.outside_model_us_per_round()
    );
    if let Some(m) = &local {
        let st = m.stats();
        println!("negotiation_s={:.2}", r.seconds / r.negotiations.max(1) as f64);
        println!(
            "calls={} prompt_tokens={} reused_tokens={} prefill_tokens={} prefill_s={:.2} answer_tokens={} forced_tokens={} decode_s={:.2} grammar_s={:.2} truncated={}",
            st.calls, st.prompt_tokens, st.reused_tokens, st.prefill_tokens, st.prefill_secs, st.decode_tokens, st.forced_tokens, st.decode_secs, st.grammar_secs, st.truncated
        );
        println!("prefill_tokens_per_s={:.1}", st.prefill_rate());
        println!("decode_tokens_per_s={:.1}", st.decode_rate());
    }
    Ok(())
}

/// `colmin perf`: the simulator alone.
fn perf_sim(steps: u64) {
    let r = colmin_sim::perf::measure(steps, 600);
    println!("workload: four-way junction, {:.1} moving actors on average, 20 Hz, one thread", r.mean_moving_actors);
    println!("steps={} vehicle_steps={} seconds={:.3}", r.steps, r.vehicle_steps, r.seconds);
    println!("vehicle_steps_per_s={:.0}", r.vehicle_steps_per_s());
}
