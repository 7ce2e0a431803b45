//! Benchmark figures: the data of each figure as a plain struct computed by a pure function from
//! a results directory's contents ([`crate::bench_data`]), and each drawn as a standalone SVG document (hand-written:
//! white background, axes with ticks and labels, a legend, a title; text in DejaVu Sans, which
//! [`crate::raster`] has built in, so the PNG is the same on every machine).
//!
//! - [`metric_bars`]: per traffic setting, DS, RC, IS and SR of every method in every category
//!   (Total, IC, LM, LC), the numbers of `summary.md` ([`colmin_bench::summary::rows`]);
//! - [`round_scores`]: the paper's convergence figure: per method and round, the distribution of
//!   the round's best candidate score over the negotiations that reached that round;
//! - [`candidate_curves`]: DS (Total) against the candidate count K, for methods run as
//!   `NAME/k=K` with two K or more;
//! - [`latency_groups`]: DS (Total) of each method without and with negotiation latency
//!   (`NAME` or `NAME@ideal` beside `NAME@modelled` / `NAME@realtime`);
//! - [`delay_chart`]: the time loss per CAV of every method in every category.
//!
//! Bars of means carry whiskers: their 95 % intervals over the routes (as in `summary.md`),
//! where a bar has two routes or more.
//!
//! [`figures`] makes every figure a directory supports; the same data gives the same bytes.

use crate::bench_data::{categories, BenchData, LoadError, RoundData, CATEGORIES, TRAFFIC};
use crate::replay::escape as esc;
use colmin_bench::episode::EpisodeResult;
use colmin_bench::summary::{self, MethodRow};
use colmin_negotiate::LatencyMode;
use colmin_sim::metrics::Estimate;
use colmin_sim::Traffic;
use std::fmt::Write;
use std::path::Path;

/// One finished figure.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    /// File stem, e.g. `metrics_none` (`plots/metrics_none.svg`).
    pub name: String,
    pub title: String,
    /// What the figure shows, a sentence or two (plain text).
    pub caption: String,
    /// A standalone SVG document (no XML declaration, so it can also be put inline in HTML).
    pub svg: String,
}

/// How the summary names a traffic setting.
pub fn traffic_title(t: Traffic) -> &'static str {
    match t {
        Traffic::None => "without traffic participants",
        Traffic::Participants => "with traffic participants",
    }
}

// ---------------------------------------------------------------------------------------------
// Data
// ---------------------------------------------------------------------------------------------

/// A grouped bar chart: `values[group][series]`, `None` where there is nothing to show.
#[derive(Debug, Clone, PartialEq)]
pub struct BarChart {
    pub title: String,
    pub y_label: String,
    /// The axis runs from 0 to this.
    pub y_max: f64,
    pub groups: Vec<String>,
    pub series: Vec<String>,
    pub values: Vec<Vec<Option<f64>>>,
    /// `errors[group][series]`: the 95 % interval of the value, drawn as a whisker; empty (or
    /// `None`) where there is none.
    pub errors: Vec<Vec<Option<(f64, f64)>>>,
}

/// The interval of an estimate, where it has one, multiplied by `k`.
fn whisker(e: &Estimate, k: f64) -> Option<(f64, f64)> {
    e.has_interval().then_some((k * e.ci.lo, k * e.ci.hi))
}

/// The category bars of one traffic setting: four panels, DS, RC, IS × 100, SR × 100, each with
/// the groups Total, IC, LM, LC and one bar per method.
#[derive(Debug, Clone, PartialEq)]
pub struct MetricBars {
    pub traffic: Traffic,
    pub methods: Vec<String>,
    /// Routes per method (Total), the largest over methods.
    pub routes: usize,
    pub panels: Vec<BarChart>,
}

/// The metric bars of `rows` (one traffic setting's [`summary::rows`]). IS and SR are shown × 100
/// so every panel reads 0–100; a category without routes has no bar.
pub fn metric_bars(rows: &[MethodRow], traffic: Traffic) -> MetricBars {
    let methods: Vec<String> = rows.iter().map(|r| r.method.clone()).collect();
    let metrics: [(&str, &str, usize, f64); 4] = [
        ("Driving score DS", "DS (%)", 0, 1.0),
        ("Route completion RC", "RC (%)", 1, 1.0),
        ("Infraction score IS × 100", "IS × 100", 2, 100.0),
        ("Success rate SR × 100", "SR (% of routes)", 3, 100.0),
    ];
    let pick = |c: usize, m: usize| -> Vec<Option<Estimate>> {
        rows.iter().map(|r| Some(categories(r)[c]).filter(|f| f.n > 0).map(|f| f.estimates()[m])).collect()
    };
    let panels = metrics
        .iter()
        .map(|&(title, y_label, m, k)| BarChart {
            title: title.to_string(),
            y_label: y_label.to_string(),
            y_max: 100.0,
            groups: CATEGORIES.iter().map(|c| c.to_string()).collect(),
            series: methods.clone(),
            values: (0..4).map(|c| pick(c, m).iter().map(|e| e.map(|e| k * e.mean)).collect()).collect(),
            errors: (0..4).map(|c| pick(c, m).iter().map(|e| e.and_then(|e| whisker(&e, k))).collect()).collect(),
        })
        .collect();
    MetricBars { traffic, methods, routes: rows.iter().map(|r| r.total.n).max().unwrap_or(0), panels }
}

/// Five-number summary and mean of some values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxStats {
    pub n: usize,
    pub min: f64,
    pub q1: f64,
    pub median: f64,
    pub q3: f64,
    pub max: f64,
    pub mean: f64,
}

/// The quantile `p` of sorted values, interpolating linearly between the closest ranks (position
/// `p × (n − 1)`, numpy's default and Excel's QUARTILE.INC).
fn quantile(sorted: &[f64], p: f64) -> f64 {
    let pos = p * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// The box of `values` (non-finite values ignored); `None` when nothing is left.
pub fn box_stats(values: &[f64]) -> Option<BoxStats> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(BoxStats {
        n: v.len(),
        min: v[0],
        q1: quantile(&v, 0.25),
        median: quantile(&v, 0.5),
        q3: quantile(&v, 0.75),
        max: v[v.len() - 1],
        mean: v.iter().sum::<f64>() / v.len() as f64,
    })
}

/// One method's score distribution per round.
#[derive(Debug, Clone, PartialEq)]
pub struct MethodRounds {
    pub method: String,
    /// Negotiations with a transcript of the protocol.
    pub negotiations: usize,
    /// `rounds[r]`: round r + 1, over the negotiations that reached it (`None`: no score).
    pub rounds: Vec<Option<BoxStats>>,
}

/// The round scores of every method (in `methods` order) whose negotiations under `traffic`
/// have transcripts of the protocol ([`colmin_negotiate::protocol::Transcript`]); other methods
/// (none, rule, search) are left out.
pub fn round_scores(data: &RoundData, traffic: Traffic, methods: &[String]) -> Vec<MethodRounds> {
    methods
        .iter()
        .filter_map(|m| {
            let (negotiations, per_round) = data.scores(traffic, m)?;
            (negotiations > 0).then(|| MethodRounds {
                method: m.clone(),
                negotiations,
                rounds: per_round.iter().map(|v| box_stats(v)).collect(),
            })
        })
        .collect()
}

/// One line of the candidate-count figure.
#[derive(Debug, Clone, PartialEq)]
pub struct CandidateSeries {
    /// The method without its `/k=K`, labelled with its latency mode (`colmin@modelled`).
    pub method: String,
    /// `(K, DS Total)`, by K.
    pub points: Vec<(usize, f64)>,
}

/// DS (Total) against K for every method run as `NAME/k=K` with at least two distinct K (in the
/// order the methods first appear in `rows`).
pub fn candidate_curves(rows: &[MethodRow]) -> Vec<CandidateSeries> {
    let mut out: Vec<CandidateSeries> = Vec::new();
    for r in rows.iter().filter(|r| r.total.n > 0) {
        let (base, Some(k)) = colmin_negotiate::split_method(&r.base) else { continue };
        let name = colmin_bench::results::model_label(base, r.model.as_deref(), r.latency);
        let i = match out.iter().position(|s| s.method == name) {
            Some(i) => i,
            None => {
                out.push(CandidateSeries { method: name, points: Vec::new() });
                out.len() - 1
            }
        };
        if !out[i].points.iter().any(|&(kk, _)| kk == k) {
            out[i].points.push((k, r.total.ds));
        }
    }
    for s in &mut out {
        s.points.sort_by_key(|&(k, _)| k);
    }
    out.retain(|s| s.points.len() >= 2);
    out
}

/// One bar of the latency figure.
#[derive(Debug, Clone, PartialEq)]
pub struct LatencyBar {
    pub mode: LatencyMode,
    /// The run's label (`colmin`, `colmin@modelled`).
    pub method: String,
    pub ds: f64,
    pub collisions: usize,
}

/// A method without and with latency: the ideal bar first, then modelled, then realtime.
#[derive(Debug, Clone, PartialEq)]
pub struct LatencyGroup {
    /// The method without its `@MODE`.
    pub method: String,
    pub bars: Vec<LatencyBar>,
}

fn mode_rank(m: LatencyMode) -> usize {
    match m {
        LatencyMode::Ideal => 0,
        LatencyMode::Modelled => 1,
        LatencyMode::Realtime => 2,
    }
}

/// Pairs every method run ideal with its runs under latency (each row's `latency`, the mode
/// its results were run under). Methods without both are left out.
pub fn latency_groups(rows: &[MethodRow]) -> Vec<LatencyGroup> {
    let mut out: Vec<LatencyGroup> = Vec::new();
    for r in rows.iter().filter(|r| r.total.n > 0) {
        let method = colmin_bench::results::model_label(&r.base, r.model.as_deref(), LatencyMode::Ideal);
        let i = match out.iter().position(|g| g.method == method) {
            Some(i) => i,
            None => {
                out.push(LatencyGroup { method, bars: Vec::new() });
                out.len() - 1
            }
        };
        let g = &mut out[i];
        if !g.bars.iter().any(|b| b.mode == r.latency) {
            let bar =
                LatencyBar { mode: r.latency, method: r.method.clone(), ds: r.total.ds, collisions: r.collisions };
            g.bars.push(bar);
        }
    }
    out.into_iter()
        .map(|mut g| {
            g.bars.sort_by_key(|b| mode_rank(b.mode));
            g
        })
        .filter(|g| g.bars.len() >= 2 && g.bars[0].mode == LatencyMode::Ideal)
        .collect()
}

/// The latency groups as a bar chart: one group per method, one series per mode present.
pub fn latency_chart(groups: &[LatencyGroup], traffic: Traffic) -> BarChart {
    let mut modes: Vec<LatencyMode> = groups.iter().flat_map(|g| g.bars.iter().map(|b| b.mode)).collect();
    modes.sort_by_key(|&m| mode_rank(m));
    modes.dedup();
    BarChart {
        title: format!("Negotiation latency: DS (Total), {}", traffic_title(traffic)),
        y_label: "DS (%)".into(),
        y_max: 100.0,
        groups: groups.iter().map(|g| g.method.clone()).collect(),
        series: modes.iter().map(|m| mode_label(*m).to_string()).collect(),
        values: groups
            .iter()
            .map(|g| modes.iter().map(|m| g.bars.iter().find(|b| b.mode == *m).map(|b| b.ds)).collect())
            .collect(),
        errors: Vec::new(),
    }
}

/// The time loss per CAV (Total, IC, LM, LC) of every method of `rows`, with its intervals; the
/// axis runs to the largest upper end, rounded up to a multiple of 5 s. `None` when no route has
/// a time loss (results made before free-flow drives, or episodes run outside the runner).
pub fn delay_chart(rows: &[MethodRow], traffic: Traffic) -> Option<BarChart> {
    let est = |c: usize| -> Vec<Option<Estimate>> {
        rows.iter().map(|r| Some(r.delay[c].time_loss_s).filter(|e| e.n > 0)).collect()
    };
    let values: Vec<Vec<Option<f64>>> = (0..4).map(|c| est(c).iter().map(|e| e.map(|e| e.mean)).collect()).collect();
    let errors: Vec<Vec<Option<(f64, f64)>>> =
        (0..4).map(|c| est(c).iter().map(|e| e.and_then(|e| whisker(&e, 1.0))).collect()).collect();
    let top = values
        .iter()
        .flatten()
        .flatten()
        .chain(errors.iter().flatten().flatten().map(|(_, hi)| hi))
        .fold(f64::NEG_INFINITY, |a, &b| a.max(b));
    if !top.is_finite() {
        return None;
    }
    Some(BarChart {
        title: format!("Time loss per CAV by category, {}", traffic_title(traffic)),
        y_label: "time loss (s)".into(),
        y_max: (top.max(0.0) / 5.0).ceil().max(1.0) * 5.0,
        groups: CATEGORIES.iter().map(|c| c.to_string()).collect(),
        series: rows.iter().map(|r| r.method.clone()).collect(),
        values,
        errors,
    })
}

fn mode_label(m: LatencyMode) -> &'static str {
    match m {
        LatencyMode::Ideal => "ideal (no latency)",
        LatencyMode::Modelled => "modelled latency",
        LatencyMode::Realtime => "real-time latency",
    }
}

// ---------------------------------------------------------------------------------------------
// Drawing
// ---------------------------------------------------------------------------------------------

const FONT: &str = "DejaVu Sans, sans-serif";
const AXIS: &str = "#444444";
const GRID: &str = "#e3e3e3";
const MUTED: &str = "#666666";

/// A number for SVG: at most two decimals, no trailing zeros, never `-0`.
fn num(x: f64) -> String {
    let x = if x.is_finite() { x } else { 0.0 };
    let s = format!("{x:.2}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" || s.is_empty() {
        "0".into()
    } else {
        s.to_string()
    }
}

/// Roughly how wide DejaVu Sans sets `s` at `size` (it is a wide face).
fn text_width(s: &str, size: f64) -> f64 {
    s.chars().count() as f64 * size * 0.6
}

/// The width a figure needs for its title (16 px, bold).
fn title_width(title: &str) -> f64 {
    text_width(title, 16.0) * 1.08 + 40.0
}

/// The SVG body being drawn; [`Canvas::finish`] wraps it in the document once its size is known.
#[derive(Default)]
struct Canvas {
    body: String,
}

impl Canvas {
    fn rect(&mut self, x: f64, y: f64, w: f64, h: f64, style: &str) {
        let _ = writeln!(
            self.body,
            r#"<rect x="{}" y="{}" width="{}" height="{}" {style}/>"#,
            num(x),
            num(y),
            num(w.max(0.0)),
            num(h.max(0.0))
        );
    }

    fn line(&mut self, x1: f64, y1: f64, x2: f64, y2: f64, stroke: &str, width: f64) {
        let _ = writeln!(
            self.body,
            r#"<line x1="{}" y1="{}" x2="{}" y2="{}" stroke="{stroke}" stroke-width="{}"/>"#,
            num(x1),
            num(y1),
            num(x2),
            num(y2),
            num(width)
        );
    }

    /// Text at (x, y) (the baseline); `anchor` start, middle or end.
    fn text(&mut self, x: f64, y: f64, size: f64, anchor: &str, style: &str, s: &str) {
        let _ = writeln!(
            self.body,
            r#"<text x="{}" y="{}" font-size="{}" text-anchor="{anchor}"{}{}>{}</text>"#,
            num(x),
            num(y),
            num(size),
            // The style's own fill, or the text colour.
            if style.contains("fill=\"") { String::new() } else { format!(r#" fill="{}""#, crate::palette::TEXT) },
            if style.is_empty() { String::new() } else { format!(" {style}") },
            esc(s)
        );
    }

    /// Text turned a quarter to the left, centred on (x, y).
    fn vtext(&mut self, x: f64, y: f64, size: f64, s: &str) {
        let _ = writeln!(
            self.body,
            r#"<text x="{x}" y="{y}" font-size="{}" text-anchor="middle" fill="{}" transform="rotate(-90 {x} {y})">{}</text>"#,
            num(size),
            crate::palette::TEXT,
            esc(s),
            x = num(x),
            y = num(y)
        );
    }

    fn title(&mut self, width: f64, title: &str, subtitle: &str) {
        self.text(width / 2.0, 26.0, 16.0, "middle", r#"font-weight="bold""#, title);
        if !subtitle.is_empty() {
            self.text(width / 2.0, 45.0, 11.0, "middle", r#"fill-opacity="0.8""#, subtitle);
        }
    }

    /// A legend of coloured swatches, flowing over rows from (x, y) within `max_w`; returns its
    /// height.
    fn legend(&mut self, x: f64, y: f64, max_w: f64, items: &[(String, &str)]) -> f64 {
        let (size, row_h) = (11.0, 18.0);
        let (mut cx, mut cy) = (x, y);
        for (label, colour) in items {
            let w = 14.0 + 6.0 + text_width(label, size) + 18.0;
            if cx > x && cx + w > x + max_w {
                cx = x;
                cy += row_h;
            }
            self.rect(cx, cy, 14.0, 11.0, &format!(r#"fill="{colour}""#));
            self.text(cx + 20.0, cy + 10.0, size, "start", "", label);
            cx += w;
        }
        if items.is_empty() {
            0.0
        } else {
            cy - y + row_h
        }
    }

    fn finish(self, width: f64, height: f64) -> String {
        let (w, h) = (num(width.ceil()), num(height.ceil()));
        format!(
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\" \
             font-family=\"{FONT}\">\n<rect x=\"0\" y=\"0\" width=\"{w}\" height=\"{h}\" fill=\"#ffffff\"/>\n{}</svg>\n",
            self.body
        )
    }
}

/// The colour of series `i`.
fn colour(i: usize) -> &'static str {
    crate::palette::SERIES[i % crate::palette::SERIES.len()]
}

/// A plot area: the rectangle inside the axes.
#[derive(Clone, Copy)]
struct Area {
    left: f64,
    top: f64,
    right: f64,
    bottom: f64,
}

impl Area {
    fn w(&self) -> f64 {
        self.right - self.left
    }
    fn h(&self) -> f64 {
        self.bottom - self.top
    }
    /// y of value `v` on a 0..=`max` axis (clamped to it).
    fn y(&self, v: f64, max: f64) -> f64 {
        let f = if max > 0.0 && v.is_finite() { (v / max).clamp(0.0, 1.0) } else { 0.0 };
        self.bottom - f * self.h()
    }
}

/// Horizontal grid, y ticks with labels (`ticks` steps from 0 to `max`), the axis label and the
/// two axis lines.
fn y_axis(c: &mut Canvas, a: Area, max: f64, ticks: usize, decimals: usize, label: &str, label_x: f64) {
    for i in 0..=ticks {
        let v = max * i as f64 / ticks as f64;
        let y = a.y(v, max);
        if i > 0 {
            c.line(a.left, y, a.right, y, GRID, 1.0);
        }
        c.line(a.left - 4.0, y, a.left, y, AXIS, 1.0);
        c.text(a.left - 7.0, y + 4.0, 10.0, "end", "", &format!("{v:.decimals$}"));
    }
    c.vtext(label_x, (a.top + a.bottom) / 2.0, 11.0, label);
    c.line(a.left, a.top, a.left, a.bottom, AXIS, 1.0);
    c.line(a.left, a.bottom, a.right, a.bottom, AXIS, 1.0);
}

/// Draws a grouped bar chart into `a`; `colours[s]` per series; value labels above the bars when
/// asked.
fn bar_panel(c: &mut Canvas, a: Area, chart: &BarChart, colours: &[&str], value_labels: bool, label_x: f64) {
    y_axis(c, a, chart.y_max, 5, 0, &chart.y_label, label_x);
    let groups = chart.groups.len().max(1) as f64;
    let gw = a.w() / groups;
    let ns = chart.series.len().max(1) as f64;
    // Bars no wider than 70 px, centred in their group.
    let bw = (gw * 0.8 / ns).min(70.0);
    let inset = (gw - bw * ns) / 2.0;
    for (g, label) in chart.groups.iter().enumerate() {
        let gx = a.left + g as f64 * gw;
        let row = chart.values.get(g).map(Vec::as_slice).unwrap_or(&[]);
        for (s, v) in row.iter().enumerate() {
            let Some(v) = v else { continue };
            let x = gx + inset + s as f64 * bw;
            // A zero still shows, as a sliver on the axis.
            let y = a.y(*v, chart.y_max).min(a.bottom - 1.5);
            let fill = colours.get(s).copied().unwrap_or(AXIS);
            c.rect(x + bw * 0.06, y, bw * 0.88, a.bottom - y, &format!(r#"fill="{fill}""#));
            let err = chart.errors.get(g).and_then(|e| e.get(s)).copied().flatten();
            if let Some((lo, hi)) = err {
                let (xm, cap) = (x + bw / 2.0, (bw * 0.2).min(6.0));
                let (ylo, yhi) = (a.y(lo, chart.y_max), a.y(hi, chart.y_max));
                c.line(xm, ylo, xm, yhi, AXIS, 1.2);
                c.line(xm - cap, yhi, xm + cap, yhi, AXIS, 1.2);
                c.line(xm - cap, ylo, xm + cap, ylo, AXIS, 1.2);
            }
            if value_labels {
                let top = err.map_or(y, |(_, hi)| y.min(a.y(hi, chart.y_max)));
                c.text(x + bw / 2.0, top - 4.0, 10.0, "middle", "", &format!("{v:.1}"));
            }
        }
        if row.iter().all(Option::is_none) {
            c.text(gx + gw / 2.0, a.bottom - 8.0, 10.0, "middle", &format!(r#"fill="{MUTED}""#), "no routes");
        }
        c.text(gx + gw / 2.0, a.bottom + 16.0, 11.0, "middle", "", label);
    }
}

/// The metric bars as SVG: four panels in a 2 × 2 grid, one legend.
pub fn metric_bars_svg(m: &MetricBars, colours: &[&str]) -> String {
    let (pw, ph, gap) = (500.0, 270.0, 20.0);
    let width = 2.0 * pw + 3.0 * gap;
    let mut c = Canvas::default();
    c.title(
        width,
        &format!("DS, RC, IS and SR by category, {}", traffic_title(m.traffic)),
        &format!(
            "{} routes per method; means over routes with their 95 % intervals; IS and SR × 100, so every panel reads 0–100",
            m.routes
        ),
    );
    for (i, p) in m.panels.iter().enumerate() {
        let (x0, y0) = (gap + (i % 2) as f64 * (pw + gap), 58.0 + (i / 2) as f64 * (ph + 10.0));
        c.text(x0 + pw / 2.0, y0 + 16.0, 12.0, "middle", r#"font-weight="bold""#, &p.title);
        let a = Area { left: x0 + 52.0, top: y0 + 28.0, right: x0 + pw - 8.0, bottom: y0 + ph - 28.0 };
        bar_panel(&mut c, a, p, colours, false, x0 + 14.0);
    }
    let ly = 58.0 + 2.0 * (ph + 10.0) + 4.0;
    let items: Vec<(String, &str)> =
        m.methods.iter().enumerate().map(|(i, n)| (n.clone(), colours.get(i).copied().unwrap_or(AXIS))).collect();
    let lh = c.legend(gap + 52.0, ly, width - 2.0 * gap - 52.0, &items);
    c.finish(width, ly + lh + 12.0)
}

/// A single bar chart with a legend of its series and value labels on the bars.
pub fn bar_chart_svg(chart: &BarChart, subtitle: &str) -> String {
    let per_group = 40.0 + 46.0 * chart.series.len().max(1) as f64;
    let width = (90.0 + per_group * chart.groups.len().max(1) as f64).max(560.0).max(title_width(&chart.title));
    let mut c = Canvas::default();
    c.title(width, &chart.title, subtitle);
    let a = Area { left: 70.0, top: 70.0, right: width - 20.0, bottom: 350.0 };
    let colours: Vec<&str> = (0..chart.series.len()).map(colour).collect();
    bar_panel(&mut c, a, chart, &colours, true, 24.0);
    let items: Vec<(String, &str)> = chart.series.iter().cloned().zip(colours.iter().copied()).collect();
    let lh = c.legend(a.left, a.bottom + 32.0, a.w(), &items);
    c.finish(width, a.bottom + 32.0 + lh + 12.0)
}

/// The candidate-count curves as a line chart with markers (DS 0–100 against K).
pub fn candidate_svg(series: &[CandidateSeries], traffic: Traffic, colours: &[&str]) -> String {
    let title = format!("DS (Total) against the candidate count K, {}", traffic_title(traffic));
    let width = title_width(&title).max(640.0);
    let mut c = Canvas::default();
    c.title(width, &title, "one line per method run with several K (method/k=K)");
    let a = Area { left: 70.0, top: 64.0, right: width - 30.0, bottom: 354.0 };
    y_axis(&mut c, a, 100.0, 5, 0, "DS (%)", 24.0);
    let ks: Vec<usize> = series.iter().flat_map(|s| s.points.iter().map(|p| p.0)).collect();
    let (kmin, kmax) = (ks.iter().copied().min().unwrap_or(1), ks.iter().copied().max().unwrap_or(1));
    let span = (kmax - kmin).max(1) as f64;
    let pad = 30.0;
    let x = |k: usize| a.left + pad + (k - kmin) as f64 / span * (a.w() - 2.0 * pad);
    for k in kmin..=kmax {
        c.line(x(k), a.bottom, x(k), a.bottom + 4.0, AXIS, 1.0);
        c.text(x(k), a.bottom + 16.0, 10.0, "middle", "", &k.to_string());
    }
    c.text((a.left + a.right) / 2.0, a.bottom + 32.0, 11.0, "middle", "", "candidates per round K");
    for (i, s) in series.iter().enumerate() {
        let col = colours.get(i).copied().unwrap_or(AXIS);
        let pts: Vec<String> =
            s.points.iter().map(|&(k, ds)| format!("{},{}", num(x(k)), num(a.y(ds, 100.0)))).collect();
        let _ =
            writeln!(c.body, r#"<polyline points="{}" fill="none" stroke="{col}" stroke-width="2"/>"#, pts.join(" "));
        for &(k, ds) in &s.points {
            let _ = writeln!(
                c.body,
                r##"<circle cx="{}" cy="{}" r="4" fill="{col}" stroke="#ffffff" stroke-width="1"/>"##,
                num(x(k)),
                num(a.y(ds, 100.0))
            );
        }
    }
    let items: Vec<(String, &str)> =
        series.iter().enumerate().map(|(i, s)| (s.method.clone(), colours.get(i).copied().unwrap_or(AXIS))).collect();
    let lh = c.legend(a.left, a.bottom + 46.0, a.w(), &items);
    c.finish(width, a.bottom + 46.0 + lh + 12.0)
}

/// The round scores as box plots: one group per method, one box per round, n under each.
pub fn round_scores_svg(methods: &[MethodRounds], traffic: Traffic, colours: &[&str]) -> String {
    let boxes: usize = methods.iter().map(|m| m.rounds.len().max(1)).sum();
    // Wide enough to read, narrow enough that the PNG stays a sensible size.
    let bw = (2400.0 / boxes.max(1) as f64).clamp(12.0, 30.0);
    let step = bw + 14.0;
    let group_gap = 36.0;
    let plot_w: f64 = methods.iter().map(|m| m.rounds.len().max(1) as f64 * step + group_gap).sum();
    let width = (80.0 + plot_w + 20.0).max(560.0);
    let mut c = Canvas::default();
    c.title(
        width,
        &format!("Negotiation score by round, {}", traffic_title(traffic)),
        "best candidate's total score of each round; a round's box holds the negotiations that reached it",
    );
    let a = Area { left: 70.0, top: 64.0, right: width - 20.0, bottom: 344.0 };
    y_axis(&mut c, a, 1.0, 5, 1, "best candidate score (0–1)", 24.0);
    let mut gx = a.left + group_gap / 2.0 + (a.w() - plot_w) / 2.0;
    let dark = "#222222";
    for (i, m) in methods.iter().enumerate() {
        let col = colours.get(i).copied().unwrap_or(AXIS);
        let gw = m.rounds.len().max(1) as f64 * step;
        for (r, b) in m.rounds.iter().enumerate() {
            let cx = gx + r as f64 * step + step / 2.0;
            c.text(cx, a.bottom + 14.0, 10.0, "middle", "", &format!("R{}", r + 1));
            let n = b.map_or(0, |b| b.n);
            c.text(cx, a.bottom + 26.0, 9.0, "middle", &format!(r#"fill="{MUTED}""#), &format!("n={n}"));
            let Some(b) = b else { continue };
            let y = |v: f64| a.y(v, 1.0);
            c.line(cx, y(b.max), cx, y(b.q3), dark, 1.0);
            c.line(cx, y(b.q1), cx, y(b.min), dark, 1.0);
            c.line(cx - bw / 4.0, y(b.max), cx + bw / 4.0, y(b.max), dark, 1.0);
            c.line(cx - bw / 4.0, y(b.min), cx + bw / 4.0, y(b.min), dark, 1.0);
            let (top, bottom) = (y(b.q3), y(b.q1));
            c.rect(
                cx - bw / 2.0,
                top,
                bw,
                (bottom - top).max(1.0),
                &format!(r#"fill="{col}" fill-opacity="0.55" stroke="{col}" stroke-width="1.2""#),
            );
            c.line(cx - bw / 2.0, y(b.median), cx + bw / 2.0, y(b.median), dark, 2.0);
            let (mx, my, d) = (cx, y(b.mean), 4.0);
            let _ = writeln!(
                c.body,
                r##"<polygon points="{},{} {},{} {},{} {},{}" fill="#ffffff" stroke="{dark}" stroke-width="1.2"/>"##,
                num(mx),
                num(my - d),
                num(mx + d),
                num(my),
                num(mx),
                num(my + d),
                num(mx - d),
                num(my)
            );
        }
        c.text(gx + gw / 2.0, a.bottom + 44.0, 11.0, "middle", r#"font-weight="bold""#, &m.method);
        c.text(
            gx + gw / 2.0,
            a.bottom + 58.0,
            9.0,
            "middle",
            &format!(r#"fill="{MUTED}""#),
            &format!("{} negotiations", m.negotiations),
        );
        gx += gw + group_gap;
    }
    // The key to the boxes.
    let ky = a.bottom + 80.0;
    let kx = a.left;
    c.rect(kx, ky - 9.0, 14.0, 11.0, &format!(r#"fill="{}" fill-opacity="0.55""#, colour(0)));
    c.text(kx + 20.0, ky, 10.0, "start", "", "box: quartiles (q1–q3)");
    c.line(kx + 160.0, ky - 4.0, kx + 176.0, ky - 4.0, dark, 2.0);
    c.text(kx + 182.0, ky, 10.0, "start", "", "median");
    let _ = writeln!(
        c.body,
        r##"<polygon points="{a},{b} {c},{d} {a},{e} {f},{d}" fill="#ffffff" stroke="{dark}" stroke-width="1.2"/>"##,
        a = num(kx + 240.0),
        b = num(ky - 8.0),
        c = num(kx + 244.0),
        d = num(ky - 4.0),
        e = num(ky),
        f = num(kx + 236.0)
    );
    c.text(kx + 250.0, ky, 10.0, "start", "", "mean");
    c.line(kx + 300.0, ky - 9.0, kx + 300.0, ky + 1.0, dark, 1.0);
    c.text(kx + 306.0, ky, 10.0, "start", "", "whiskers: min to max");
    c.finish(width, ky + 14.0)
}

// ---------------------------------------------------------------------------------------------
// All figures
// ---------------------------------------------------------------------------------------------

/// The colour of every method: its place in `methods`.
fn method_colours<'a>(methods: &[String], names: impl Iterator<Item = &'a str>) -> Vec<&'static str> {
    names.enumerate().map(|(i, n)| colour(methods.iter().position(|m| m == n).unwrap_or(i))).collect()
}

/// Every figure the data supports, in a fixed order: the metric bars of each traffic setting,
/// then the round scores, the candidate curves and the latency bars where there are any.
/// `methods` are the runs' labels ([`colmin_bench::results::run_label`]).
pub fn figures(results: &[EpisodeResult], rounds: &RoundData, methods: &[String]) -> Vec<Figure> {
    let rows: Vec<(Traffic, Vec<MethodRow>)> =
        TRAFFIC.iter().map(|&t| (t, summary::rows(results, t, methods))).filter(|(_, r)| !r.is_empty()).collect();
    let mut out = Vec::new();
    for (t, rs) in &rows {
        out.push(metrics_figure(*t, rs, methods));
    }
    out.extend(rows.iter().filter_map(|(t, _)| rounds_figure(*t, rounds, methods)));
    out.extend(rows.iter().filter_map(|(t, rs)| candidates_figure(*t, rs, methods)));
    out.extend(rows.iter().filter_map(|(t, rs)| latency_figure(*t, rs)));
    out.extend(rows.iter().filter_map(|(t, rs)| delay_figure(*t, rs)));
    out
}

/// The time-loss bars of one traffic setting, when its routes have time losses.
fn delay_figure(t: Traffic, rs: &[MethodRow]) -> Option<Figure> {
    let chart = delay_chart(rs, t)?;
    let desc: Vec<String> =
        rs.iter().map(|r| format!("{} {}", r.method, summary::fmt_estimate(&r.delay[0].time_loss_s, 2))).collect();
    Some(Figure {
        name: format!("delay_{}", t.as_str()),
        title: chart.title.clone(),
        caption: format!(
            "Time loss per CAV: its time on the route minus the time the same CAV takes to get as far driven              alone (its free-flow drive), as SUMO reports it; means over each route's CAVs, then over routes,              with their 95 % intervals. Total: {}.",
            desc.join("; ")
        ),
        svg: bar_chart_svg(&chart, "seconds lost against driving alone; whiskers: 95 % intervals over routes"),
    })
}

/// The metric bars of one traffic setting's summary rows.
fn metrics_figure(t: Traffic, rs: &[MethodRow], methods: &[String]) -> Figure {
    let m = metric_bars(rs, t);
    let colours = method_colours(methods, m.methods.iter().map(String::as_str));
    Figure {
        name: format!("metrics_{}", t.as_str()),
        title: format!("DS, RC, IS and SR by category, {}", traffic_title(t)),
        caption: format!(
            "The figures of summary.md as bars: driving score, route completion, infraction score and \
             success rate of each method, for all routes (Total) and per category (IC, LM, LC); means over \
             routes, {} routes per method, whiskers their 95 % intervals (Wilson's for SR). IS and SR are \
             multiplied by 100 so that every panel reads 0–100.",
            m.routes
        ),
        svg: metric_bars_svg(&m, &colours),
    }
}

/// The round scores of one traffic setting, when a method has protocol transcripts.
fn rounds_figure(t: Traffic, rounds: &RoundData, methods: &[String]) -> Option<Figure> {
    let rs = round_scores(rounds, t, methods);
    if rs.is_empty() {
        return None;
    }
    let colours = method_colours(methods, rs.iter().map(|m| m.method.as_str()));
    let counts: Vec<String> = rs
        .iter()
        .map(|m| {
            let ns: Vec<String> = m.rounds.iter().map(|b| b.map_or(0, |b| b.n).to_string()).collect();
            format!("{} {}", m.method, ns.join("/"))
        })
        .collect();
    Some(Figure {
        name: format!("rounds_{}", t.as_str()),
        title: format!("Negotiation score by round, {}", traffic_title(t)),
        caption: format!(
            "For every negotiation of a model-driven method, the total score (0–1) of each round's best \
             candidate. The box of round r holds only the negotiations that reached round r: a negotiation that \
             converged (reached tau) earlier has no later rounds, so n falls from round to round (n per round: \
             {}). Box: quartiles; line: median; diamond: mean; whiskers: min to max.",
            counts.join("; ")
        ),
        svg: round_scores_svg(&rs, t, &colours),
    })
}

/// The candidate curves of one traffic setting, when a method ran with several K.
fn candidates_figure(t: Traffic, rs: &[MethodRow], methods: &[String]) -> Option<Figure> {
    let cs = candidate_curves(rs);
    if cs.is_empty() {
        return None;
    }
    let colours = method_colours(methods, cs.iter().map(|s| s.method.as_str()));
    let desc: Vec<String> = cs
        .iter()
        .map(|s| {
            let pts: Vec<String> = s.points.iter().map(|(k, ds)| format!("K={k} {ds:.2}")).collect();
            format!("{}: {}", s.method, pts.join(", "))
        })
        .collect();
    Some(Figure {
        name: format!("candidates_{}", t.as_str()),
        title: format!("DS (Total) against the candidate count K, {}", traffic_title(t)),
        caption: format!(
            "Driving score over all routes of each method run with several candidate counts (method/k=K): {}.",
            desc.join("; ")
        ),
        svg: candidate_svg(&cs, t, &colours),
    })
}

/// The latency bars of one traffic setting, when a method ran without and with latency.
fn latency_figure(t: Traffic, rs: &[MethodRow]) -> Option<Figure> {
    let gs = latency_groups(rs);
    if gs.is_empty() {
        return None;
    }
    let desc: Vec<String> = gs
        .iter()
        .map(|g| {
            let bars: Vec<String> = g
                .bars
                .iter()
                .map(|b| format!("{} {:.2} ({} collisions)", b.mode.as_str(), b.ds, b.collisions))
                .collect();
            format!("{}: {}", g.method, bars.join(", "))
        })
        .collect();
    let chart = latency_chart(&gs, t);
    Some(Figure {
        name: format!("latency_{}", t.as_str()),
        title: chart.title.clone(),
        caption: format!(
            "Driving score over all routes of each method with negotiations taking no simulated time (ideal) \
             and taking their modelled or measured time, during which the vehicles keep their own intents: {}.",
            desc.join("; ")
        ),
        svg: bar_chart_svg(&chart, "a negotiation's plan applies once it has finished in simulated time"),
    })
}

/// Every figure of a results directory ([`BenchData::load`], then [`figures`]).
pub fn figures_for_dir(dir: &Path) -> Result<Vec<Figure>, LoadError> {
    let d = BenchData::load(dir)?;
    Ok(figures(&d.results, &d.rounds, &d.methods))
}

#[cfg(test)]
mod tests {
    use super::*;
    use colmin_bench::episode::NegotiationRecord;
    use colmin_bench::results::{TestKey, TranscriptLine};
    use colmin_sim::metrics::CategoryFigures;

    fn fig(n: usize, ds: f64) -> CategoryFigures {
        CategoryFigures { n, ds, rc: ds, is: ds / 100.0, sr: if ds > 50.0 { 1.0 } else { 0.0 }, ..Default::default() }
    }

    /// A row by its label: `NAME` (ideal) or `NAME@MODE`.
    fn row(label: &str, ds: f64) -> MethodRow {
        let (base, latency) = match label.split_once('@') {
            Some((b, m)) => (b, LatencyMode::parse(m).unwrap()),
            None => (label, LatencyMode::Ideal),
        };
        MethodRow {
            method: label.into(),
            base: base.into(),
            model: None,
            latency,
            total: fig(4, ds),
            ic: fig(2, ds),
            lm: fig(2, ds),
            lc: fig(0, 0.0),
            collisions: 1,
            collisions_per_route: Estimate::mean_of(&[1.0, 0.0, 0.0, 0.0]),
            routes_with_collision: 1,
            timeouts: 0,
            blocked: 0,
            negotiations: 3,
            pending_collisions: 0,
            late_plans: 0,
            refused_plans: 0,
            delay: Default::default(),
        }
    }

    #[test]
    fn box_stats_interpolate_between_ranks() {
        let b = box_stats(&[4.0, 1.0, 3.0, 2.0]).unwrap();
        assert_eq!((b.n, b.min, b.max), (4, 1.0, 4.0));
        // Positions 0.75, 1.5 and 2.25 of 1, 2, 3, 4.
        assert_eq!((b.q1, b.median, b.q3), (1.75, 2.5, 3.25));
        assert_eq!(b.mean, 2.5);
        let b = box_stats(&[0.5, f64::NAN, 0.1, 0.9, 0.3, 0.7]).unwrap();
        assert_eq!(b.n, 5);
        assert!((b.q1 - 0.3).abs() < 1e-12 && (b.median - 0.5).abs() < 1e-12 && (b.q3 - 0.7).abs() < 1e-12);
        let b = box_stats(&[0.8]).unwrap();
        assert_eq!((b.min, b.q1, b.median, b.q3, b.max, b.mean), (0.8, 0.8, 0.8, 0.8, 0.8, 0.8));
        assert!(box_stats(&[]).is_none());
        assert!(box_stats(&[f64::INFINITY]).is_none());
    }

    #[test]
    fn metric_bars_scale_is_and_sr_and_leave_empty_categories_out() {
        let m = metric_bars(&[row("none", 40.0), row("colmin", 90.0)], Traffic::None);
        assert_eq!(m.routes, 4);
        assert_eq!(m.panels.len(), 4);
        let ds = &m.panels[0];
        assert_eq!(ds.groups, ["Total", "IC", "LM", "LC"]);
        assert_eq!(ds.values[0], vec![Some(40.0), Some(90.0)]);
        assert_eq!(ds.values[3], vec![None, None], "LC has no routes");
        assert_eq!(m.panels[2].values[0], vec![Some(40.0), Some(90.0)], "IS × 100");
        assert_eq!(m.panels[3].values[1], vec![Some(0.0), Some(100.0)], "SR × 100");
    }

    #[test]
    fn candidate_curves_need_two_k_and_sort_by_k() {
        let rows = [
            row("colmin/k=4", 90.0),
            row("colmin/k=1", 70.0),
            row("none", 30.0),
            row("colmin", 95.0),
            row("colmin/k=2", 80.0),
            row("lmin/k=2", 60.0),
            row("single/k=2@modelled", 50.0),
            row("single/k=3@modelled", 55.0),
            row("single/k=3", 65.0),
        ];
        let cs = candidate_curves(&rows);
        assert_eq!(
            cs,
            vec![
                CandidateSeries { method: "colmin".into(), points: vec![(1, 70.0), (2, 80.0), (4, 90.0)] },
                CandidateSeries { method: "single@modelled".into(), points: vec![(2, 50.0), (3, 55.0)] },
            ]
        );
        assert!(candidate_curves(&[row("colmin/k=2", 1.0), row("colmin", 2.0)]).is_empty());
    }

    #[test]
    fn latency_pairs_ideal_with_modelled_and_realtime() {
        let rows = [
            row("colmin", 100.0),
            row("colmin@modelled", 31.4),
            row("rule", 90.0),
            row("single", 79.0),
            row("single@realtime", 60.0),
            row("single@modelled", 70.0),
            row("lmin@modelled", 50.0),
            row("colmin/k=2@modelled", 40.0),
            row("colmin/k=2", 99.0),
        ];
        let gs = latency_groups(&rows);
        let summary: Vec<(String, Vec<(LatencyMode, String)>)> = gs
            .iter()
            .map(|g| (g.method.clone(), g.bars.iter().map(|b| (b.mode, b.method.clone())).collect()))
            .collect();
        assert_eq!(
            summary,
            vec![
                (
                    "colmin".into(),
                    vec![(LatencyMode::Ideal, "colmin".into()), (LatencyMode::Modelled, "colmin@modelled".into())]
                ),
                (
                    "single".into(),
                    vec![
                        (LatencyMode::Ideal, "single".into()),
                        (LatencyMode::Modelled, "single@modelled".into()),
                        (LatencyMode::Realtime, "single@realtime".into()),
                    ]
                ),
                (
                    "colmin/k=2".into(),
                    vec![
                        (LatencyMode::Ideal, "colmin/k=2".into()),
                        (LatencyMode::Modelled, "colmin/k=2@modelled".into())
                    ]
                ),
            ]
        );
        assert_eq!(gs[0].bars[1].ds, 31.4);
        // A method run under latency only (lmin), or ideal only (rule), has nothing to compare.
        assert!(gs.iter().all(|g| g.method != "lmin" && g.method != "rule"));
        let chart = latency_chart(&latency_groups(&rows), Traffic::None);
        assert_eq!(chart.series.len(), 3);
        assert_eq!(chart.values[0], vec![Some(100.0), Some(31.4), None]);
    }

    /// A transcript of the protocol with these rounds: (best, candidate totals).
    fn transcript(rounds: &[(usize, &[f64])]) -> serde_json::Value {
        let scores =
            |t: f64| serde_json::json!({"safety": t, "efficiency": t, "consensus": t, "total": t, "pairwise": []});
        let rounds: Vec<serde_json::Value> = rounds
            .iter()
            .enumerate()
            .map(|(i, (best, totals))| {
                serde_json::json!({
                    "index": i, "order": [], "proposals": [], "best": best, "feedback": [], "guidance": null,
                    "candidates": totals.iter().map(|&t| serde_json::json!({"plan": {}, "scores": scores(t)})).collect::<Vec<_>>(),
                })
            })
            .collect();
        serde_json::json!({
            "method": "colmin", "members": ["cav1", "cav2"], "rounds": rounds, "chosen": {},
            "chosen_scores": scores(0.5), "converged": false, "overconfident": [], "repairs": [],
            "accounting": {"calls": {}, "prompt_tokens": 0, "completion_tokens": 0, "fallbacks": {}, "usage_source": "estimated"},
        })
    }

    fn line(method: &str, traffic: Traffic, transcripts: Vec<serde_json::Value>) -> TranscriptLine {
        TranscriptLine {
            key: TestKey {
                scenario: "s".into(),
                traffic,
                method: method.into(),
                model: None,
                latency: Default::default(),
                seed: 0,
            },
            negotiations: transcripts
                .into_iter()
                .map(|t| NegotiationRecord {
                    time_s: 0.0,
                    members: vec![],
                    initial: Default::default(),
                    plan: Default::default(),
                    min_safety: 1.0,
                    latency_s: 0.0,
                    ahead_s: 0.0,
                    silent: vec![],
                    interim: Default::default(),
                    arrivals: vec![],
                    not_executed: None,
                    predicted: None,
                    realised: None,
                    transcript: t,
                })
                .collect(),
        }
    }

    #[test]
    fn round_scores_take_each_rounds_best_over_the_negotiations_that_reached_it() {
        let lines = vec![
            line(
                "colmin",
                Traffic::None,
                vec![
                    transcript(&[(1, &[0.1, 0.4]), (0, &[0.6])]),
                    transcript(&[(0, &[0.9, 0.2])]),
                    // An index past the candidates gives no score for that round.
                    transcript(&[(0, &[0.2]), (5, &[0.3]), (0, &[0.8])]),
                ],
            ),
            line("colmin", Traffic::Participants, vec![transcript(&[(0, &[0.0])])]),
            line("rule", Traffic::None, vec![serde_json::json!({"method": "rule", "first": "cav1"})]),
        ];
        let methods: Vec<String> = ["none", "rule", "colmin"].map(String::from).to_vec();
        let rs = round_scores(&RoundData::from_lines(&lines), Traffic::None, &methods);
        assert_eq!(rs.len(), 1, "only methods with transcripts of the protocol");
        assert_eq!((rs[0].method.as_str(), rs[0].negotiations, rs[0].rounds.len()), ("colmin", 3, 3));
        let r1 = rs[0].rounds[0].unwrap();
        assert_eq!((r1.n, r1.min, r1.median, r1.max), (3, 0.2, 0.4, 0.9));
        let r2 = rs[0].rounds[1].unwrap();
        assert_eq!((r2.n, r2.min, r2.max), (1, 0.6, 0.6));
        let r3 = rs[0].rounds[2].unwrap();
        assert_eq!((r3.n, r3.median), (1, 0.8));
    }

    fn assert_draws(svg: &str) {
        let p = crate::raster::svg_to_pixmap(svg, 1.0).unwrap_or_else(|e| panic!("{e}\n{svg}"));
        let px = p.data();
        let white = px.chunks_exact(4).filter(|c| c[0] == 255 && c[1] == 255 && c[2] == 255).count();
        let dark = px.chunks_exact(4).filter(|c| c[0] < 80 && c[1] < 80 && c[2] < 80).count();
        let total = px.len() / 4;
        assert!(white > total / 3, "a white background");
        assert!(white < total - total / 50, "something is drawn");
        assert!(dark > 200, "text and axes are drawn ({dark} dark pixels)");
        assert!(svg.starts_with("<svg xmlns=\"http://www.w3.org/2000/svg\" width=\""));
    }

    #[test]
    fn every_figure_draws_and_is_deterministic() {
        let rows = vec![row("none", 40.0), row("colmin/k=1", 90.0), row("colmin/k=2", 95.0), row("x<&>", 10.0)];
        let m = metric_bars(&rows, Traffic::None);
        let svg = metric_bars_svg(&m, &crate::palette::SERIES);
        assert_draws(&svg);
        assert!(svg.contains("x&lt;&amp;&gt;") && !svg.contains("x<&>"), "names are escaped");
        assert_eq!(svg, metric_bars_svg(&metric_bars(&rows, Traffic::None), &crate::palette::SERIES));
        assert_draws(&candidate_svg(&candidate_curves(&rows), Traffic::Participants, &crate::palette::SERIES));
        let lrows = [row("colmin", 100.0), row("colmin@modelled", 31.4)];
        let chart = latency_chart(&latency_groups(&lrows), Traffic::None);
        assert_draws(&bar_chart_svg(&chart, "sub"));
        let lines = vec![line(
            "colmin",
            Traffic::None,
            vec![transcript(&[(1, &[0.1, 0.4]), (0, &[0.6])]), transcript(&[(0, &[0.9, 0.2])])],
        )];
        let rs = round_scores(&RoundData::from_lines(&lines), Traffic::None, &["single".into(), "colmin".into()]);
        assert_draws(&round_scores_svg(&rs, Traffic::None, &crate::palette::SERIES));
    }

    #[test]
    fn numbers_are_short_and_never_negative_zero() {
        assert_eq!(num(1.0), "1");
        assert_eq!(num(1.256), "1.26");
        assert_eq!(num(-0.001), "0");
        assert_eq!(num(f64::NAN), "0");
        assert_eq!(num(120.5), "120.5");
    }
}
