//! The benchmark summary in the paper's layout: one row per method, Total, IC, LM and LC, each
//! with DS, RC, IS and SR (category figures are means over routes, REFERENCE section 3), one table
//! per traffic setting, and a second table of what happened (collisions, timeouts, blocked,
//! negotiations).

use crate::episode::EpisodeResult;
use colmin_sim::metrics::{category_figures, CategoryFigures, RouteStatus};
use colmin_sim::scenario::Category;
use colmin_sim::Traffic;
use std::fmt::Write;

/// The figures of one method under one traffic setting.
#[derive(Debug, Clone, PartialEq)]
pub struct MethodRow {
    pub method: String,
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

/// Figures for each method (in `methods` order) under `traffic`.
pub fn rows(results: &[EpisodeResult], traffic: Traffic, methods: &[String]) -> Vec<MethodRow> {
    methods
        .iter()
        .filter_map(|m| {
            let rs: Vec<&EpisodeResult> = results.iter().filter(|r| r.traffic == traffic && &r.method == m).collect();
            if rs.is_empty() {
                return None;
            }
            let fig = |c: Option<Category>| {
                let scores: Vec<_> = rs.iter().filter(|r| c.is_none_or(|c| r.category == c)).map(|r| r.score).collect();
                category_figures(&scores)
            };
            let cav_status = |s: RouteStatus| rs.iter().flat_map(|r| &r.cavs).filter(|c| c.outcome.status == s).count();
            Some(MethodRow {
                method: m.clone(),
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
        let _ = writeln!(out);
    }
    out
}
