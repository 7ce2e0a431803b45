//! The benchmark summary in the paper's layout: one row per method, Total, IC, LM and LC, each
//! with DS, RC, IS and SR (category figures are means over routes, REFERENCE section 3), one table
//! per traffic setting, and a second table of what happened (collisions, timeouts, blocked,
//! negotiations).

use crate::episode::EpisodeResult;
use colmin_negotiate::LatencyMode;
use colmin_sim::metrics::{category_figures, CategoryFigures, RouteStatus};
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
    pub routes_with_collision: usize,
    pub timeouts: usize,
    pub blocked: usize,
    pub negotiations: usize,
}

/// Figures for each run (labels as [`crate::results::run_label`] makes them, in `methods`
/// order) under `traffic`.
pub fn rows(results: &[EpisodeResult], traffic: Traffic, methods: &[String]) -> Vec<MethodRow> {
    methods
        .iter()
        .filter_map(|m| {
            let rs: Vec<&EpisodeResult> = results.iter().filter(|r| r.traffic == traffic && r.label() == *m).collect();
            let first = rs.first()?;
            let fig = |c: Option<Category>| {
                let scores: Vec<_> = rs.iter().filter(|r| c.is_none_or(|c| r.category == c)).map(|r| r.score).collect();
                category_figures(&scores)
            };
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
                routes_with_collision: rs.iter().filter(|r| r.collisions > 0).count(),
                timeouts: cav_status(RouteStatus::Timeout),
                blocked: cav_status(RouteStatus::Blocked),
                negotiations: rs.iter().map(|r| r.negotiations).sum(),
            })
        })
        .collect()
}

fn cells(f: &CategoryFigures) -> String {
    if f.n == 0 {
        return " – | – | – | – |".to_string();
    }
    format!(" {:.2} | {:.2} | {:.3} | {:.2} |", f.ds, f.rc, f.is, f.sr)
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
            "DS and RC in %, IS in (0, 1], SR as a share of routes; category figures are means over routes.\n"
        );
        let _ = writeln!(
            out,
            "| Method | Total DS | RC | IS | SR | IC DS | RC | IS | SR | LM DS | RC | IS | SR | LC DS | RC | IS | SR |"
        );
        let _ = writeln!(out, "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
        for r in &rs {
            let _ =
                writeln!(out, "| {} |{}{}{}{}", r.method, cells(&r.total), cells(&r.ic), cells(&r.lm), cells(&r.lc));
        }
        let _ = writeln!(
            out,
            "\n| Method | collisions | routes with a collision | CAVs timed out | CAVs blocked | negotiations |"
        );
        let _ = writeln!(out, "|---|---:|---:|---:|---:|---:|");
        for r in &rs {
            let _ = writeln!(
                out,
                "| {} | {} | {} / {} | {} | {} | {} |",
                r.method, r.collisions, r.routes_with_collision, r.total.n, r.timeouts, r.blocked, r.negotiations
            );
        }
        process_table(&mut out, results, traffic, methods);
        ablation_table(&mut out, &rs);
        candidate_table(&mut out, &rs, results, traffic);
        latency_table(&mut out, &rs);
        model_table(&mut out, &rs);
        let _ = writeln!(out);
    }
    out
}

/// Process-level figures of the model-driven methods, per negotiation.
fn process_table(out: &mut String, results: &[EpisodeResult], traffic: Traffic, methods: &[String]) {
    let mut rows = Vec::new();
    for m in methods {
        let rs: Vec<&EpisodeResult> = results.iter().filter(|r| r.traffic == traffic && r.label() == *m).collect();
        let mut st = colmin_negotiate::NegotiationStats::default();
        let mut any = false;
        let mut wall = 0.0;
        for r in &rs {
            if let Some(p) = &r.process {
                st.add(p);
                any = true;
            }
            wall += r.negotiation_wall_s;
        }
        if any && st.negotiations > 0 {
            rows.push((m.clone(), st, wall));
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
    let _ = writeln!(out, "| Method | negotiations | rounds | convergence | overconfident vehicles | tokens | model calls | wall ms | fallbacks | repairs | evaluator safety: predicted / realised (mean abs. gap) |");
    let _ = writeln!(out, "|---|---:|---:|---:|---:|---:|---:|---:|---|---:|---|");
    for (m, st, wall) in rows {
        let check = crate::episode::EvaluatorCheck::merge(
            results.iter().filter(|r| r.traffic == traffic && r.label() == m).filter_map(|r| r.evaluator.as_ref()),
        );
        let gap = check.map_or("-".to_string(), |c| {
            format!("{:.3} / {:.3} ({:.3})", c.predicted_safety, c.realised_safety, c.safety_abs_gap)
        });
        let n = st.negotiations as f64;
        let fb = if st.fallbacks.is_empty() {
            "0".to_string()
        } else {
            st.fallbacks.iter().map(|(k, v)| format!("{k} {v}")).collect::<Vec<_>>().join(", ")
        };
        let _ = writeln!(
            out,
            "| {m} | {} | {:.2} | {:.1} % | {:.2} | {:.0} | {:.1} | {:.2} | {fb} | {} | {gap} |",
            st.negotiations,
            st.rounds as f64 / n,
            100.0 * st.converged as f64 / n,
            st.overconfident as f64 / n,
            (st.prompt_tokens + st.completion_tokens) as f64 / n,
            st.calls as f64 / n,
            1000.0 * wall / n,
            st.repairs
        );
    }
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
        let mut st = colmin_negotiate::NegotiationStats::default();
        for e in results.iter().filter(|e| e.traffic == traffic && e.label() == r.method) {
            if let Some(p) = &e.process {
                st.add(p);
            }
        }
        let n = st.negotiations.max(1) as f64;
        let base = crate::results::run_label(base, r.latency);
        let _ = writeln!(
            out,
            "| {base} | {k} |{} {:.2} | {:.0} |",
            cells(&r.total),
            st.rounds as f64 / n,
            (st.prompt_tokens + st.completion_tokens) as f64 / n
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
                rows.iter()
                    .find(|r| with_model(r) == b && r.latency == *m)
                    .map_or("–".to_string(), |r| format!("{:.2} / {}", r.total.ds, r.collisions))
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
    let _ = writeln!(out, "\nModels in every role (Total DS / collisions):\n");
    let _ = writeln!(out, "| Method | {} |", models.iter().map(name).collect::<Vec<_>>().join(" | "));
    let _ = writeln!(out, "|---|{}", "---:|".repeat(models.len()));
    for run in runs {
        let cells: Vec<String> = models
            .iter()
            .map(|m| {
                driven
                    .iter()
                    .find(|r| crate::results::run_label(&r.base, r.latency) == run && r.model.as_deref() == *m)
                    .map_or("–".to_string(), |r| format!("{:.2} / {}", r.total.ds, r.collisions))
            })
            .collect();
        let _ = writeln!(out, "| {run} | {} |", cells.join(" | "));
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
