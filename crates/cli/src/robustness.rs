//! `colmin robustness`: the benchmark under imperfect conditions, one full run per condition,
//! and a table of DS and collisions per method and condition.
//!
//! Conditions: the clean benchmark; one CAV per episode that ignores the negotiated plan, that
//! always claims priority, or that reports a false intent (see
//! [`AdversaryMode`](colmin_bench::config::AdversaryMode)); and V2X loss of 10 % and 30 % of
//! messages (shared observations and negotiation messages alike). Each is run with the
//! emergency-braking layer off and on. Every condition's run is an ordinary benchmark directory
//! (results, transcripts, summary.md), so it can be resumed and inspected like any other.

use crate::{configure, load_config, load_suite, ModelArgs, NegotiationArgs, TrafficArg};
use anyhow::{bail, Result};
use colmin_bench::config::{AdversaryMode, Config};
use colmin_bench::episode::EpisodeResult;
use colmin_bench::runner::{self, BenchSpec};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

/// Which settings of the emergency-braking layer to run.
#[derive(Clone, Copy, PartialEq, Eq, Debug, clap::ValueEnum)]
pub enum AebArg {
    Off,
    On,
    Both,
}

#[derive(clap::Args)]
pub struct RobustnessArgs {
    /// Coordination methods (repeatable; default: none, rule, single, colmin).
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
    /// Output directory: one benchmark directory per condition, and robustness.md.
    #[arg(long, default_value = "results/robustness")]
    out: PathBuf,
    /// Complete an interrupted study, skipping finished episodes.
    #[arg(long)]
    resume: bool,
    /// Only scenarios whose name contains this.
    #[arg(long)]
    filter: Option<String>,
    /// Emergency braking off, on, or both (each condition run twice).
    #[arg(long, value_enum, default_value = "both")]
    aeb: AebArg,
    /// V2X loss rates to run (besides the clean 0), e.g. 0.1,0.3.
    #[arg(long, value_delimiter = ',', default_value = "0.1,0.3")]
    loss: Vec<f64>,
    /// Index of the misbehaving CAV in each scenario's list of CAVs.
    #[arg(long, default_value_t = 0)]
    adversary_cav: usize,
    /// Configuration file (TOML); configs/paper.toml is the paper's setting.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Directory of scenario files (default: the built-in InterDrive suite).
    #[arg(long)]
    scenarios: Option<PathBuf>,
    #[command(flatten)]
    negotiation: NegotiationArgs,
    #[command(flatten)]
    models: ModelArgs,
}

/// One condition: its directory name, its row label, and how it changes the configuration.
pub struct Condition {
    pub name: String,
    pub label: String,
    pub adversary: AdversaryMode,
    pub loss: f64,
    pub aeb: bool,
}

impl Condition {
    fn apply(&self, c: &mut Config, adversary_cav: usize) {
        c.adversary.mode = self.adversary;
        c.adversary.cav = adversary_cav;
        c.v2x.observation_loss = self.loss;
        c.v2x.negotiation_loss = self.loss;
        c.drive.aeb.enabled = self.aeb;
    }
}

/// The study's conditions, in table order.
pub fn conditions(loss: &[f64], aeb: AebArg) -> Vec<Condition> {
    let settings: &[bool] = match aeb {
        AebArg::Off => &[false],
        AebArg::On => &[true],
        AebArg::Both => &[false, true],
    };
    let mut out = Vec::new();
    for &on in settings {
        let suffix = if on { "+aeb" } else { "" };
        let with = if on { ", AEB on" } else { "" };
        for mode in AdversaryMode::ALL {
            let (name, label) = match mode {
                AdversaryMode::None => ("clean".to_string(), "clean".to_string()),
                m => (m.as_str().to_string(), format!("adversary: {}", m.as_str().replace('_', " "))),
            };
            out.push(Condition {
                name: format!("{name}{suffix}"),
                label: format!("{label}{with}"),
                adversary: mode,
                loss: 0.0,
                aeb: on,
            });
        }
        for &p in loss {
            let pct = (p * 100.0).round();
            out.push(Condition {
                name: format!("loss{pct}{suffix}"),
                label: format!("V2X loss {pct} %{with}"),
                adversary: AdversaryMode::None,
                loss: p,
                aeb: on,
            });
        }
    }
    out
}

/// Per method, over a condition's results.
#[derive(Default, Clone, Copy)]
pub struct Cell {
    pub routes: usize,
    /// DS, its mean over the episodes with its 95 % interval clustered by route (as the
    /// summary's).
    pub ds: colmin_sim::metrics::Estimate,
    pub collisions: usize,
    pub routes_with_collision: usize,
    pub emergency_brakes: usize,
    pub dropouts: usize,
}

pub fn cells(results: &[EpisodeResult]) -> BTreeMap<String, Cell> {
    let mut m: BTreeMap<String, Cell> = BTreeMap::new();
    let mut by_method: BTreeMap<&str, Vec<&EpisodeResult>> = BTreeMap::new();
    for r in results {
        by_method.entry(r.method.as_str()).or_default().push(r);
        let c = m.entry(r.method.clone()).or_default();
        c.routes += 1;
        c.collisions += r.collisions;
        c.routes_with_collision += usize::from(r.collisions > 0);
        c.emergency_brakes += r.emergency_brakes;
        c.dropouts += r.v2x_dropouts;
    }
    for (method, rs) in by_method {
        if let Some(c) = m.get_mut(method) {
            let groups = colmin_bench::summary::by_route(&rs);
            c.ds = colmin_bench::summary::clustered(&groups, |r| Some(r.score.ds));
        }
    }
    m
}

/// The study's tables, in markdown.
pub fn table(rows: &[(String, BTreeMap<String, Cell>)], methods: &[String], header: &str) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# colmin robustness study\n\n{header}\n");
    let section = |s: &mut String, title: &str, cell: &dyn Fn(&Cell) -> String| {
        let _ = writeln!(s, "## {title}\n");
        let _ = writeln!(s, "| Condition | {} |", methods.join(" | "));
        let _ = writeln!(s, "|---|{}", "---:|".repeat(methods.len()));
        for (label, cells) in rows {
            let v: Vec<String> = methods.iter().map(|m| cells.get(m).map_or("-".into(), cell)).collect();
            let _ = writeln!(s, "| {label} | {} |", v.join(" | "));
        }
    };
    section(&mut s, "Driving score (DS, mean over routes ± its 95 % interval, clustered by route)", &|c| {
        colmin_bench::summary::fmt_estimate(&c.ds, 2)
    });
    s.push('\n');
    section(&mut s, "Collisions (counted per CAV; routes with one in brackets)", &|c| {
        format!("{} ({}/{})", c.collisions, c.routes_with_collision, c.routes)
    });
    s.push('\n');
    section(&mut s, "Emergency-braking steps / negotiation drop-outs (V2X)", &|c| {
        format!("{} / {}", c.emergency_brakes, c.dropouts)
    });
    s
}

pub fn run(a: RobustnessArgs) -> Result<()> {
    let (base, backends) = configure(load_config(a.config.as_deref())?, None, &a.negotiation, &a.models)?;
    let methods: Vec<String> = if a.methods.is_empty() {
        ["none", "rule", "single", "colmin"].iter().map(|m| m.to_string()).collect()
    } else {
        a.methods.clone()
    };
    for m in &methods {
        colmin_negotiate::coordinator(m)?;
    }
    if a.seeds == 0 {
        bail!("--seeds must be at least 1");
    }
    if let Some(p) = a.loss.iter().find(|p| !(0.0..=1.0).contains(*p)) {
        bail!("--loss {p}: a loss rate is in [0, 1]");
    }
    let all = load_suite(a.scenarios.clone(), a.filter.as_deref())?;
    let conds = conditions(&a.loss, a.aeb);
    eprintln!(
        "colmin robustness: {} conditions x {} scenarios x {} traffic x {} methods x {} seeds -> {}",
        conds.len(),
        all.len(),
        a.traffic.settings().len(),
        methods.len(),
        a.seeds,
        a.out.display()
    );
    let t0 = Instant::now();
    let mut rows = Vec::new();
    for cond in &conds {
        let mut config = base.clone();
        cond.apply(&mut config, a.adversary_cav);
        config.validate().map_err(|e| anyhow::anyhow!("condition {}: {e}", cond.name))?;
        let out = a.out.join(&cond.name);
        let spec = BenchSpec {
            scenarios: all.clone(),
            methods: methods.clone(),
            models: Vec::new(),
            latency: Vec::new(),
            traffic: a.traffic.settings(),
            seeds: (0..a.seeds).collect(),
            config,
            jobs: a.jobs,
            shard: None,
            out: out.clone(),
            resume: a.resume,
            backends: backends.clone(),
            on_trace: None,
        };
        let t = Instant::now();
        let outcome = runner::run_bench(&spec, &|_, _, _: &EpisodeResult| {})?;
        eprintln!(
            "  {:<22} {} episodes run, {} already done, {:.1} s -> {}",
            cond.name,
            outcome.ran,
            outcome.skipped,
            t.elapsed().as_secs_f64(),
            out.display()
        );
        rows.push((cond.label.clone(), cells(&outcome.results)));
    }
    let traffic = match a.traffic {
        TrafficArg::None => "without traffic participants",
        TrafficArg::Participants => "with traffic participants",
        TrafficArg::Both => "with and without traffic participants",
    };
    let header = format!(
        "colmin {} · {} routes per method and condition ({} scenarios {traffic}, {} seed(s)) · the adversary is CAV #{} of each scenario · each condition's run is in its own directory",
        env!("CARGO_PKG_VERSION"),
        all.len() * a.traffic.settings().len() * a.seeds as usize,
        all.len(),
        a.seeds,
        a.adversary_cav,
    );
    let md = table(&rows, &methods, &header);
    std::fs::create_dir_all(&a.out)?;
    let path = a.out.join("robustness.md");
    colmin_bench::results::write_atomic(&path, md.as_bytes())?;
    println!("{md}");
    eprintln!("{} conditions in {:.1} s; table in {}", conds.len(), t0.elapsed().as_secs_f64(), path.display());
    Ok(())
}
