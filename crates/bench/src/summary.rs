//! The benchmark summary in the paper's layout: one row per method, Total, IC, LM and LC, each
//! with DS, RC, IS and SR (category figures are means over routes, REFERENCE section 3), one table
//! per traffic setting, a second table of what happened (collisions, timeouts, blocked,
//! negotiations) and a third of the delay (time loss against the free-flow drive, mean speed,
//! stops, as SUMO's tripinfo reports them). Every figure comes with its 95 % interval over the
//! episodes (routes × seeds), clustered by route ([`by_route`]: a route's seeds are not
//! independent samples; without participants they often repeat one outcome), written by
//! [`fmt_estimate`]: `97.30 ± 1.20` (Student's t), `0.80 [0.62, 0.91]` (Wilson's, for a share),
//! `100.00 (n = 1)` where a cell has one episode.

use crate::episode::EpisodeResult;
use colmin_negotiate::LatencyMode;
use colmin_sim::metrics::{category_figures_by_route, CategoryFigures, Estimate, RouteStatus};
use colmin_sim::scenario::Category;
use colmin_sim::Traffic;
use std::fmt::Write;

/// The figures of one method under one traffic setting.
#[derive(Debug, Clone, PartialEq)]
pub struct MethodRow {
    /// The run's label ([`crate::results::run_label`]): the method, with `@MODE` under latency.
    pub method: String,
    /// The method's name, the model of the model axis it ran under (`None`: the
    /// configuration's), and the latency mode it ran under.
    pub base: String,
    pub model: Option<String>,
    pub latency: LatencyMode,
    pub total: CategoryFigures,
    pub ic: CategoryFigures,
    pub lm: CategoryFigures,
    pub lc: CategoryFigures,
    pub collisions: usize,
    /// Counted collisions per route, with its interval.
    pub collisions_per_route: Estimate,
    pub routes_with_collision: usize,
    pub timeouts: usize,
    pub blocked: usize,
    pub negotiations: usize,
    /// Counted collisions of CAVs while a negotiation they were members of was pending.
    pub pending_collisions: usize,
    /// Negotiations whose final plan arrived too late to apply.
    pub late_plans: usize,
    /// Negotiations whose final plan the arrival check refused.
    pub refused_plans: usize,
    /// The delay figures, Total, IC, LM and LC (the order of the category figures).
    pub delay: [DelayFigures; 4],
}

/// The delay figures of a set of routes: each route's figure is the mean over its CAVs, and the
/// estimates are over routes (episodes).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DelayFigures {
    /// Time loss per CAV, seconds: time on the route minus the free-flow time to where it got.
    /// Routes without free-flow drives are left out.
    pub time_loss_s: Estimate,
    /// Mean speed on the route, m/s.
    pub mean_speed_mps: Estimate,
    /// Halts per CAV (speed below 0.1 m/s after moving).
    pub stops: Estimate,
}

/// A route's delay: the mean over its CAVs of time loss (`None` where no CAV has one), mean
/// speed and stops.
pub fn route_delay(r: &EpisodeResult) -> (Option<f64>, f64, f64) {
    let n = r.cavs.len().max(1) as f64;
    let losses: Vec<f64> = r.cavs.iter().filter_map(|c| c.time_loss_s).collect();
    let loss = (!losses.is_empty()).then(|| losses.iter().sum::<f64>() / losses.len() as f64);
    let speed = r.cavs.iter().map(|c| c.outcome.mean_speed_mps).sum::<f64>() / n;
    let stops = r.cavs.iter().map(|c| c.outcome.stops as f64).sum::<f64>() / n;
    (loss, speed, stops)
}

/// The episodes of `rs` grouped by route (scenario and traffic; one episode per seed in each),
/// the clusters of every interval: seeds that repeat a route's outcome add no confidence.
pub fn by_route<'a>(rs: &[&'a EpisodeResult]) -> Vec<Vec<&'a EpisodeResult>> {
    let mut groups: std::collections::BTreeMap<(&str, Traffic), Vec<&EpisodeResult>> = Default::default();
    for r in rs {
        groups.entry((r.scenario.as_str(), r.traffic)).or_default().push(*r);
    }
    groups.into_values().collect()
}

/// A figure of every episode, clustered by route ([`Estimate::mean_clustered`]); episodes for
/// which `f` has none are left out.
pub fn clustered(groups: &[Vec<&EpisodeResult>], f: impl Fn(&EpisodeResult) -> Option<f64>) -> Estimate {
    Estimate::mean_clustered(&groups.iter().map(|g| g.iter().filter_map(|r| f(r)).collect()).collect::<Vec<Vec<f64>>>())
}

/// The delay figures of `routes`, clustered by route.
pub fn delay_figures(routes: &[&EpisodeResult]) -> DelayFigures {
    let groups = by_route(routes);
    DelayFigures {
        time_loss_s: clustered(&groups, |r| route_delay(r).0),
        mean_speed_mps: clustered(&groups, |r| Some(route_delay(r).1)),
        stops: clustered(&groups, |r| Some(route_delay(r).2)),
    }
}

/// A figure with its interval, `decimals` after the point: `97.30 ± 1.20` for a symmetric
/// interval, `0.80 [0.62, 0.91]` for an asymmetric one (Wilson's), `100.00 (n = 1)` for a single
/// sample, `–` for none.
pub fn fmt_estimate(e: &Estimate, decimals: usize) -> String {
    match e.n {
        0 => "–".to_string(),
        1 => format!("{:.*} (n = 1)", decimals, e.mean),
        _ if e.symmetric() => format!("{:.*} ± {:.*}", decimals, e.mean, decimals, e.half_width()),
        _ => format!("{:.*} [{:.*}, {:.*}]", decimals, e.mean, decimals, e.ci.lo, decimals, e.ci.hi),
    }
}

/// What the intervals of every table are, for a line under a heading.
pub const INTERVALS_NOTE: &str = "Each figure: its mean over episodes (routes × seeds) ± the half-width of its 95 % interval (Student's t), clustered by route (a route's seeds count as one sample where they repeat its outcome); SR (a share of routes) with Wilson's interval [low, high]; per-negotiation figures (convergence included) as ratios over the routes; `n = 1` where a cell has one episode.";

/// Figures for each run (labels as [`crate::results::run_label`] makes them, in `methods`
/// order) under `traffic`.
pub fn rows(results: &[EpisodeResult], traffic: Traffic, methods: &[String]) -> Vec<MethodRow> {
    methods
        .iter()
        .filter_map(|m| {
            let rs: Vec<&EpisodeResult> = results.iter().filter(|r| r.traffic == traffic && r.label() == *m).collect();
            let first = rs.first()?;
            let of = |c: Option<Category>| rs.iter().copied().filter(move |r| c.is_none_or(|c| r.category == c));
            let fig = |c: Option<Category>| {
                let groups = by_route(&of(c).collect::<Vec<_>>());
                category_figures_by_route(
                    &groups.iter().map(|g| g.iter().map(|r| r.score).collect()).collect::<Vec<_>>(),
                )
            };
            let delay = |c: Option<Category>| delay_figures(&of(c).collect::<Vec<_>>());
            let cats = [None, Some(Category::IC), Some(Category::LM), Some(Category::LC)];
            let cav_status = |s: RouteStatus| rs.iter().flat_map(|r| &r.cavs).filter(|c| c.outcome.status == s).count();
            Some(MethodRow {
                method: m.clone(),
                base: first.method.clone(),
                model: first.model.clone(),
                latency: first.latency,
                total: fig(None),
                ic: fig(Some(Category::IC)),
                lm: fig(Some(Category::LM)),
                lc: fig(Some(Category::LC)),
                collisions: rs.iter().map(|r| r.collisions).sum(),
                collisions_per_route: clustered(&by_route(&rs), |r| Some(r.collisions as f64)),
                routes_with_collision: rs.iter().filter(|r| r.collisions > 0).count(),
                timeouts: cav_status(RouteStatus::Timeout),
                blocked: cav_status(RouteStatus::Blocked),
                negotiations: rs.iter().map(|r| r.negotiations).sum(),
                pending_collisions: rs.iter().map(|r| r.pending_collisions).sum(),
                late_plans: rs.iter().map(|r| r.late_plans).sum(),
                refused_plans: rs.iter().map(|r| r.refused_plans).sum(),
                delay: cats.map(delay),
            })
        })
        .collect()
}

/// DS, RC, IS and SR with their intervals, each as a Markdown cell.
fn cells(f: &CategoryFigures) -> String {
    if f.n == 0 {
        return " – | – | – | – |".to_string();
    }
    let [ds, rc, is, sr] = f.estimates();
    format!(
        " {} | {} | {} | {} |",
        fmt_estimate(&ds, 2),
        fmt_estimate(&rc, 2),
        fmt_estimate(&is, 3),
        fmt_estimate(&sr, 2)
    )
}

/// The summary as Markdown.
pub fn markdown(results: &[EpisodeResult], methods: &[String], header: &str) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "# colmin benchmark summary\n");
    if !header.is_empty() {
        let _ = writeln!(out, "{header}\n");
    }
    for traffic in [Traffic::None, Traffic::Participants] {
        let rs = rows(results, traffic, methods);
        if rs.is_empty() {
            continue;
        }
        let n = results
            .iter()
            .filter(|r| r.traffic == traffic)
            .map(|r| (&r.scenario, r.seed))
            .collect::<std::collections::BTreeSet<_>>()
            .len();
        let title = match traffic {
            Traffic::None => "Without traffic participants",
            Traffic::Participants => "With traffic participants",
        };
        let _ = writeln!(out, "## {title} ({n} routes per method)\n");
        let _ = writeln!(
            out,
            "DS and RC in %, IS in (0, 1], SR as a share of routes; category figures are means over routes.\n{INTERVALS_NOTE}\n"
        );
        score_table(&mut out, &rs);
        events_table(&mut out, &rs);
        delay_table(&mut out, &rs);
        process_table(&mut out, results, traffic, methods);
        ablation_table(&mut out, &rs);
        candidate_table(&mut out, &rs, results, traffic);
        latency_table(&mut out, &rs);
        model_table(&mut out, &rs);
        paired_model_table(&mut out, &rs, results, traffic);
        let _ = writeln!(out);
    }
    out
}

/// The paper's table: DS, RC, IS and SR, Total, IC, LM and LC.
fn score_table(out: &mut String, rs: &[MethodRow]) {
    let _ = writeln!(
        out,
        "| Method | Total DS | RC | IS | SR | IC DS | RC | IS | SR | LM DS | RC | IS | SR | LC DS | RC | IS | SR |"
    );
    let _ = writeln!(out, "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for r in rs {
        let _ = writeln!(out, "| {} |{}{}{}{}", r.method, cells(&r.total), cells(&r.ic), cells(&r.lm), cells(&r.lc));
    }
}

/// What happened: collisions, timeouts, blocked CAVs, negotiations, and of those the
/// collisions while a negotiation was pending and the plans not executed (too late to apply,
/// refused by the arrival check).
fn events_table(out: &mut String, rs: &[MethodRow]) {
    let _ = writeln!(
        out,
        "\n| Method | collisions | collisions per route | routes with a collision | CAVs timed out | CAVs blocked | negotiations | collisions while pending | plans too late / refused |"
    );
    let _ = writeln!(out, "|---|---:|---:|---:|---:|---:|---:|---:|---:|");
    for r in rs {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} / {} | {} | {} | {} | {} | {} / {} |",
            r.method,
            r.collisions,
            fmt_estimate(&r.collisions_per_route, 2),
            r.routes_with_collision,
            r.total.n,
            r.timeouts,
            r.blocked,
            r.negotiations,
            r.pending_collisions,
            r.late_plans,
            r.refused_plans
        );
    }
}

/// The delay: time loss per CAV (Total, IC, LM, LC), mean speed and stops per CAV.
fn delay_table(out: &mut String, rs: &[MethodRow]) {
    let _ = writeln!(
        out,
        "\nDelay, per CAV (means over each route's CAVs, then over routes): time loss = time on the route − its free-flow time (driven alone) to where it got, s; mean speed = route progress / time on the route, m/s; stops = halts below 0.1 m/s after moving.\n"
    );
    let _ = writeln!(out, "| Method | Total time loss, s | IC | LM | LC | mean speed, m/s | stops |");
    let _ = writeln!(out, "|---|---:|---:|---:|---:|---:|---:|");
    for r in rs {
        let [t, ic, lm, lc] = r.delay.map(|d| fmt_estimate(&d.time_loss_s, 2));
        let d = &r.delay[0];
        let _ = writeln!(
            out,
            "| {} | {t} | {ic} | {lm} | {lc} | {} | {} |",
            r.method,
            fmt_estimate(&d.mean_speed_mps, 2),
            fmt_estimate(&d.stops, 2)
        );
    }
}

/// Process-level figures of the model-driven methods, per negotiation: each a ratio over the
/// episodes, clustered by route ([`Estimate::ratio`]), convergence a share of the negotiations.
fn process_table(out: &mut String, results: &[EpisodeResult], traffic: Traffic, methods: &[String]) {
    let mut rows = Vec::new();
    for m in methods {
        let rs: Vec<&EpisodeResult> = results.iter().filter(|r| r.traffic == traffic && r.label() == *m).collect();
        let mut st = colmin_negotiate::NegotiationStats::default();
        let per_episode = process_of(&rs);
        for (p, _, _) in &per_episode {
            st.add(p);
        }
        if !per_episode.is_empty() && st.negotiations > 0 {
            rows.push((m.clone(), st, per_episode));
        }
    }
    if rows.is_empty() {
        return;
    }
    let _ = writeln!(out, "\nProcess level, per negotiation (token counts: {}):\n", {
        let mut all: std::collections::BTreeMap<String, u64> = Default::default();
        for (_, st, _) in &rows {
            for (k, v) in &st.usage_sources {
                *all.entry(k.clone()).or_default() += v;
            }
        }
        all.iter().map(|(k, v)| format!("{k} in {v} negotiations")).collect::<Vec<_>>().join(", ")
    });
    let _ = writeln!(out, "| Method | negotiations | rounds | convergence | overconfident vehicles | tokens | model calls | sequential calls | wall ms | fallbacks | repairs | evaluator safety: predicted / realised | evaluator safety, mean abs. gap |");
    let _ = writeln!(out, "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|---:|");
    let mut reasons = Vec::new();
    let mut out_of_time = Vec::new();
    for (m, st, eps) in rows {
        let ratio = |y: &dyn Fn(&Stats, f64) -> f64| per_negotiation(&eps, y);
        let share = ratio(&|p, _| p.converged as f64);
        let convergence = Estimate { mean: 100.0 * share.mean, ci: scale(share.ci, 100.0), ..share };
        let (scores, gap) = evaluator_cells(results, traffic, &m);
        let fb = if st.fallbacks.is_empty() {
            "0".to_string()
        } else {
            st.fallbacks.iter().map(|(k, v)| format!("{k} {v}")).collect::<Vec<_>>().join(", ")
        };
        let _ = writeln!(
            out,
            "| {m} | {} | {} | {} % | {} | {} | {} | {} | {} | {fb} | {} | {scores} | {gap} |",
            st.negotiations,
            fmt_estimate(&ratio(&|p, _| p.rounds as f64), 2),
            fmt_estimate(&convergence, 1),
            fmt_estimate(&ratio(&|p, _| p.overconfident as f64), 2),
            fmt_estimate(&ratio(&|p, _| (p.prompt_tokens + p.completion_tokens) as f64), 0),
            fmt_estimate(&ratio(&|p, _| p.calls as f64), 1),
            fmt_estimate(&ratio(&|p, _| p.critical_calls as f64), 1),
            fmt_estimate(&ratio(&|_, w| 1000.0 * w), 2),
            st.repairs
        );
        let report = FallbackReport::of(results.iter().filter(|r| r.traffic == traffic && r.label() == m));
        if st.out_of_time > 0 {
            out_of_time.push(format!("{m} {} of {}", st.out_of_time, st.negotiations));
        }
        reasons.push((m, report));
    }
    if !out_of_time.is_empty() {
        let _ = writeln!(
            out,
            "\nEnded out of time (short of tau, and another round could not have ended before the conflict's closest approach, `negotiation.late_rounds`): {}.",
            out_of_time.join(", ")
        );
    }
    for (m, report) in reasons {
        for (i, line) in report.lines().iter().enumerate() {
            let _ = writeln!(out, "{}{line}", if i == 0 { format!("\nFallbacks of {m}: ") } else { String::new() });
        }
    }
}

type Stats = colmin_negotiate::NegotiationStats;

/// The evaluator check of a method's negotiations (`crate::episode::EvaluatorCheck`): its
/// predicted and realised safety of the executed plans, and their mean absolute gap with its
/// interval (the ratio estimator over routes, as the other per-negotiation figures).
fn evaluator_cells(results: &[EpisodeResult], traffic: Traffic, label: &str) -> (String, String) {
    let mut by: std::collections::BTreeMap<&str, [f64; 4]> = Default::default();
    for r in results.iter().filter(|r| r.traffic == traffic && r.label() == label) {
        let Some(c) = &r.evaluator else { continue };
        let n = c.n as f64;
        let e = by.entry(r.scenario.as_str()).or_default();
        for (acc, x) in e.iter_mut().zip([n * c.predicted_safety, n * c.realised_safety, n * c.safety_abs_gap, n]) {
            *acc += x;
        }
    }
    if by.is_empty() {
        return ("–".into(), "–".into());
    }
    let (mut pred, mut real, mut n) = (0.0, 0.0, 0.0);
    for v in by.values() {
        (pred, real, n) = (pred + v[0], real + v[1], n + v[3]);
    }
    let gap = Estimate::ratio(&by.values().map(|v| (v[2], v[3])).collect::<Vec<_>>());
    (format!("{:.3} / {:.3}", pred / n, real / n), fmt_estimate(&gap, 3))
}

/// The process figures of the episodes that have them, with their wall time coordinating and
/// their route.
fn process_of<'a>(rs: &[&'a EpisodeResult]) -> Vec<(&'a Stats, f64, &'a str)> {
    rs.iter().filter_map(|r| r.process.as_ref().map(|p| (p, r.negotiation_wall_s, r.scenario.as_str()))).collect()
}

/// A figure per negotiation, `Σ y / Σ negotiations` over the episodes, with its interval (the
/// ratio estimator, routes as clusters); `y` reads an episode's process figures and its wall
/// time.
fn per_negotiation(eps: &[(&Stats, f64, &str)], y: &dyn Fn(&Stats, f64) -> f64) -> Estimate {
    let mut by: std::collections::BTreeMap<&str, (f64, f64)> = Default::default();
    for (p, w, route) in eps {
        let e = by.entry(*route).or_default();
        e.0 += y(p, *w);
        e.1 += p.negotiations as f64;
    }
    Estimate::ratio(&by.into_values().collect::<Vec<_>>())
}

fn scale(i: colmin_sim::metrics::Interval, k: f64) -> colmin_sim::metrics::Interval {
    colmin_sim::metrics::Interval { lo: i.lo * k, hi: i.hi * k }
}

/// The candidate-count ablation: methods run as `NAME/k=K`.
fn candidate_table(out: &mut String, rows: &[MethodRow], results: &[EpisodeResult], traffic: Traffic) {
    let ks: Vec<(&MethodRow, &str, usize)> = rows
        .iter()
        .filter_map(|r| match colmin_negotiate::split_method(&r.base) {
            (base, Some(k)) => Some((r, base, k)),
            _ => None,
        })
        .collect();
    if ks.is_empty() {
        return;
    }
    let _ = writeln!(out, "\nCandidate count (Total):\n");
    let _ = writeln!(out, "| Method | K | DS | RC | IS | SR | rounds per negotiation | tokens per negotiation |");
    let _ = writeln!(out, "|---|---:|---:|---:|---:|---:|---:|---:|");
    for (r, base, k) in ks {
        let rs: Vec<&EpisodeResult> =
            results.iter().filter(|e| e.traffic == traffic && e.label() == r.method).collect();
        let eps = process_of(&rs);
        let base = crate::results::run_label(base, r.latency);
        let _ = writeln!(
            out,
            "| {base} | {k} |{} {} | {} |",
            cells(&r.total),
            fmt_estimate(&per_negotiation(&eps, &|p, _| p.rounds as f64), 2),
            fmt_estimate(&per_negotiation(&eps, &|p, _| (p.prompt_tokens + p.completion_tokens) as f64), 0)
        );
    }
}

/// A row's method with its model, without its latency mode (`colmin[random]`).
fn with_model(r: &MethodRow) -> String {
    crate::results::model_label(&r.base, r.model.as_deref(), LatencyMode::Ideal)
}

/// The same methods under several latency modes (`--latency ideal,modelled`).
fn latency_table(out: &mut String, rows: &[MethodRow]) {
    let mut bases: Vec<String> = Vec::new();
    let mut modes: Vec<LatencyMode> = Vec::new();
    for r in rows {
        if !bases.contains(&with_model(r)) {
            bases.push(with_model(r));
        }
        if !modes.contains(&r.latency) {
            modes.push(r.latency);
        }
    }
    if modes.len() < 2 {
        return;
    }
    let _ = writeln!(out, "\nNegotiation latency in simulated time (Total DS / collisions):\n");
    let _ = writeln!(out, "| Method | {} |", modes.iter().map(|m| m.as_str()).collect::<Vec<_>>().join(" | "));
    let _ = writeln!(out, "|---|{}", "---:|".repeat(modes.len()));
    for b in bases {
        let cells: Vec<String> = modes
            .iter()
            .map(|m| {
                rows.iter().find(|r| with_model(r) == b && r.latency == *m).map_or("–".to_string(), |r| {
                    format!("{} / {}", fmt_estimate(&r.total.estimates()[0], 2), r.collisions)
                })
            })
            .collect();
        let _ = writeln!(out, "| {b} | {} |", cells.join(" | "));
    }
}

/// The model-driven methods under several models (`--llm builtin:embedded,builtin:random`):
/// one row per method and latency mode, one column per model (`embedded` is the
/// configuration's models), Total DS / collisions.
fn model_table(out: &mut String, rows: &[MethodRow]) {
    let driven: Vec<&MethodRow> = rows.iter().filter(|r| crate::results::uses_model(&r.base)).collect();
    let mut models: Vec<Option<&str>> = Vec::new();
    let mut runs: Vec<String> = Vec::new();
    for r in &driven {
        if !models.contains(&r.model.as_deref()) {
            models.push(r.model.as_deref());
        }
        let run = crate::results::run_label(&r.base, r.latency);
        if !runs.contains(&run) {
            runs.push(run);
        }
    }
    if models.len() < 2 {
        return;
    }
    let name = |m: &Option<&str>| m.map_or("embedded", |m| m.strip_prefix("builtin:").unwrap_or(m)).to_string();
    let _ = writeln!(out, "\nModels in every role (Total DS / time loss per CAV / collisions):\n");
    let _ = writeln!(out, "| Method | {} |", models.iter().map(name).collect::<Vec<_>>().join(" | "));
    let _ = writeln!(out, "|---|{}", "---:|".repeat(models.len()));
    for run in runs {
        let cells: Vec<String> = models
            .iter()
            .map(|m| {
                driven
                    .iter()
                    .find(|r| crate::results::run_label(&r.base, r.latency) == run && r.model.as_deref() == *m)
                    .map_or("–".to_string(), |r| {
                        format!(
                            "{} / {} s / {}",
                            fmt_estimate(&r.total.estimates()[0], 2),
                            fmt_estimate(&r.delay[0].time_loss_s, 2),
                            r.collisions
                        )
                    })
            })
            .collect();
        let _ = writeln!(out, "| {run} | {} |", cells.join(" | "));
    }
}

/// Each model against the first one listed (`--llm builtin:embedded,builtin:random`: random
/// against embedded), paired by route: both ran the same routes and seeds, so each route's
/// difference of its means over the seeds is one sample, and the interval is the t-interval of
/// those differences over the routes. Sharper than comparing the two models' own intervals,
/// which also hold how much the routes differ from each other.
fn paired_model_table(out: &mut String, rows: &[MethodRow], results: &[EpisodeResult], traffic: Traffic) {
    let driven: Vec<&MethodRow> = rows.iter().filter(|r| crate::results::uses_model(&r.base)).collect();
    let Some(first) = driven.first().map(|r| r.model.clone()) else { return };
    let others: Vec<&MethodRow> = driven.iter().copied().filter(|r| r.model != first).collect();
    if others.is_empty() {
        return;
    }
    // A run's routes: (scenario) -> (mean DS, mean time loss) over its seeds.
    let per_route = |label: &str| {
        let mut by: std::collections::BTreeMap<&str, Vec<(f64, Option<f64>)>> = Default::default();
        for r in results.iter().filter(|r| r.traffic == traffic && r.label() == label) {
            by.entry(r.scenario.as_str()).or_default().push((r.score.ds, route_delay(r).0));
        }
        by.into_iter()
            .map(|(k, v)| {
                let ds = v.iter().map(|x| x.0).sum::<f64>() / v.len() as f64;
                let tl: Vec<f64> = v.iter().filter_map(|x| x.1).collect();
                (k, (ds, (!tl.is_empty()).then(|| tl.iter().sum::<f64>() / tl.len() as f64)))
            })
            .collect::<std::collections::BTreeMap<&str, (f64, Option<f64>)>>()
    };
    let name =
        |m: &Option<String>| m.as_deref().map_or("embedded", |m| m.strip_prefix("builtin:").unwrap_or(m)).to_string();
    let _ = writeln!(
        out,
        "\nEach model against {} (paired by route: the difference of each route's means over the seeds, t-interval over the routes; an interval that excludes 0 separates them):\n",
        name(&first)
    );
    let _ = writeln!(out, "| Method | model | Δ DS | Δ time loss per CAV, s | routes |");
    let _ = writeln!(out, "|---|---|---:|---:|---:|");
    for r in others {
        let Some(reference) = driven.iter().find(|x| x.base == r.base && x.latency == r.latency && x.model == first)
        else {
            continue;
        };
        let (a, b) = (per_route(&r.method), per_route(&reference.method));
        let mut d_ds = Vec::new();
        let mut d_tl = Vec::new();
        for (route, (ds, tl)) in &a {
            let Some((ds0, tl0)) = b.get(route) else { continue };
            d_ds.push(ds - ds0);
            if let (Some(x), Some(y)) = (tl, tl0) {
                d_tl.push(x - y);
            }
        }
        let run = crate::results::run_label(&r.base, r.latency);
        let _ = writeln!(
            out,
            "| {run} | {} | {} | {} | {} |",
            name(&r.model),
            fmt_estimate(&Estimate::mean_of(&d_ds), 2),
            fmt_estimate(&Estimate::mean_of(&d_tl), 2),
            d_ds.len()
        );
    }
}

/// The paper's ablation layout, when its methods were run.
fn ablation_table(out: &mut String, rows: &[MethodRow]) {
    let steps = [
        ("none", "no negotiation"),
        ("single", "single-intent negotiation"),
        ("lmin", "+ multi-intent (LMin)"),
        ("lmin+esrm", "+ ESRM"),
        ("colmin", "+ LDRM (CoLMIN)"),
    ];
    // One latency mode: the first run's.
    let latency = rows.first().map(|r| r.latency);
    let present: Vec<(&str, &MethodRow)> = steps
        .iter()
        .filter_map(|(m, label)| rows.iter().find(|r| r.base == *m && Some(r.latency) == latency).map(|r| (*label, r)))
        .collect();
    if present.len() < 3 {
        return;
    }
    let _ = writeln!(out, "\nAblation (Total):\n");
    let _ = writeln!(out, "| Configuration | DS | RC | IS | SR |");
    let _ = writeln!(out, "|---|---:|---:|---:|---:|");
    for (label, r) in present {
        let _ = writeln!(out, "| {label} |{}", cells(&r.total));
    }
}

/// The model calls that fell back over a set of episodes, and why: what `colmin run` and
/// `colmin bench` print on stderr and the summary lists under the process table.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FallbackReport {
    pub calls: u64,
    pub fallbacks: u64,
    pub negotiations: u64,
    /// Negotiations whose every call fell back.
    pub all_failed: u64,
    /// Fallbacks by role and reason ([`colmin_negotiate::reason_class`]).
    pub reasons: std::collections::BTreeMap<String, u64>,
}

impl FallbackReport {
    /// Sums the episodes' process figures.
    pub fn of<'a>(results: impl IntoIterator<Item = &'a EpisodeResult>) -> FallbackReport {
        let mut st = colmin_negotiate::NegotiationStats::default();
        for r in results {
            if let Some(p) = &r.process {
                st.add(p);
            }
        }
        FallbackReport {
            calls: st.calls,
            fallbacks: st.fallbacks.values().sum(),
            negotiations: st.negotiations,
            all_failed: st.all_failed,
            reasons: st.fallback_reasons,
        }
    }

    /// Whether every model call fell back (and there was at least one).
    pub fn all_failed(&self) -> bool {
        self.calls > 0 && self.fallbacks >= self.calls
    }

    /// The report as lines: a headline, then one line per reason, most frequent first; none
    /// when no call fell back.
    pub fn lines(&self) -> Vec<String> {
        if self.fallbacks == 0 {
            return Vec::new();
        }
        let head = if self.all_failed() {
            format!(
                "every model call fell back ({} of {} calls, {} negotiations): no plan was negotiated; the groups kept their interim plans",
                self.fallbacks, self.calls, self.negotiations
            )
        } else {
            format!(
                "{} of {} model calls fell back; in {} of {} negotiations every call did (those kept their interim plans)",
                self.fallbacks, self.calls, self.all_failed, self.negotiations
            )
        };
        let mut reasons: Vec<(&String, &u64)> = self.reasons.iter().collect();
        reasons.sort_by(|a, b| b.1.cmp(a.1).then(a.0.cmp(b.0)));
        std::iter::once(head).chain(reasons.into_iter().map(|(k, v)| format!("  {v} x {k}"))).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn estimates_print_with_their_interval_or_n_1() {
        assert_eq!(fmt_estimate(&Estimate::mean_of(&[2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0]), 2), "5.00 ± 1.79");
        assert_eq!(fmt_estimate(&Estimate::mean_of(&[97.25]), 1), "97.2 (n = 1)");
        assert_eq!(fmt_estimate(&Estimate::proportion(8, 10), 2), "0.80 [0.49, 0.94]");
        assert_eq!(fmt_estimate(&Estimate::default(), 2), "–");
    }
}
