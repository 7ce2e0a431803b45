//! `report.html` for a benchmark directory: one self-contained page (inline styles, the figures
//! inline as SVG, no network) with the run's header, the tables of `summary.md` (built from the
//! same [`summary::rows`], with the same rounding and 95 % intervals: scores, events, delay), the
//! figures of every route (DS and time loss per method, over its seeds), every figure of [`crate::plots`] (also written
//! to `plots/NAME.svg` and `plots/NAME.png`), what to run for the figures that are absent, and
//! every failed route (a collision, or a CAV that did not complete its route) with a link into
//! its replay when `replays/` holds one, or the command that makes it.
//!
//! Stable hooks for browser tests: `<section id="tables">`, `<section id="plots">` with each
//! figure in `<figure class="plot" id="plot-NAME">`, `<section id="failures">` with links
//! `<a class="replay-link" href="replays/FILE#t=SECONDS">`.

use crate::bench_data::{categories, BenchData, LoadError, CATEGORIES, TRAFFIC};
use crate::plots::{self, Figure};
use crate::replay::escape;
use colmin_bench::episode::EpisodeResult;
use colmin_bench::results::{self, ResultsError, TestKey};
use colmin_bench::summary::{self, MethodRow};
use colmin_sim::metrics::{CategoryFigures, CollisionTarget, Infraction, RouteStatus};
use colmin_sim::Traffic;
use std::fmt::Write;
use std::path::{Path, PathBuf};

/// A report problem: the directory does not load, or a figure or file cannot be written.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error(transparent)]
    Load(#[from] LoadError),
    #[error(transparent)]
    Results(#[from] ResultsError),
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("figure {name}: {source}")]
    Raster { name: String, source: crate::raster::RasterError },
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> ReportError + '_ {
    move |source| ReportError::Io { path: path.display().to_string(), source }
}

/// What [`write()`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportSummary {
    /// `DIR/report.html`.
    pub html: PathBuf,
    /// `DIR/plots/NAME.svg` and `.png` of every figure, in figure order.
    pub files: Vec<PathBuf>,
    /// The figures' names, in order.
    pub figures: Vec<String>,
    /// A note for each figure that is absent, naming what makes it.
    pub absent: Vec<String>,
    pub results: usize,
    /// Failed routes (a collision, or a CAV that did not complete).
    pub failures: usize,
    /// Of those, how many have a replay in `DIR/replays/`.
    pub failures_with_replay: usize,
    /// Files whose torn last line was skipped.
    pub torn: Vec<PathBuf>,
}

/// One failed route.
#[derive(Debug, Clone, PartialEq)]
pub struct Failure {
    pub key: TestKey,
    pub ds: f64,
    /// What happened, one phrase per event, in time order: `cav2 collided with a vehicle at
    /// 12.4 s`, `cav1 timeout at 41.2 s (RC 63.2 %)`.
    pub events: Vec<String>,
    /// Where to start watching: a little before the first failure (its collision − 2 s, or its
    /// route's end − 5 s), never below 0.
    pub at_s: f64,
}

fn target(t: CollisionTarget) -> &'static str {
    match t {
        CollisionTarget::Vehicle => "a vehicle",
        CollisionTarget::Pedestrian => "a pedestrian",
        CollisionTarget::Static => "a static object",
    }
}

/// Seconds before a collision a replay link starts.
pub const BEFORE_COLLISION_S: f64 = 2.0;
/// Seconds before a route's end (timeout, blocked, off route) a replay link starts.
pub const BEFORE_END_S: f64 = 5.0;

/// The failure of one result, if it failed: any collision, or a CAV whose route ended other than
/// completed (timeout, blocked, off route) or that was still running when the episode stopped.
pub fn failure_of(r: &EpisodeResult) -> Option<Failure> {
    if !crate::replay::failed(r) {
        return None;
    }
    // (when, what), told in time order.
    let mut events: Vec<(f64, String)> = Vec::new();
    let mut first = f64::INFINITY;
    let mut collided = false;
    for c in &r.cavs {
        let mut hits: Vec<(f64, CollisionTarget)> = c
            .outcome
            .infractions
            .iter()
            .filter_map(|i| match i {
                Infraction::Collision { time_s, target, .. } => Some((*time_s, *target)),
                _ => None,
            })
            .collect();
        hits.sort_by(|a, b| a.0.total_cmp(&b.0));
        if let Some(&(t, what)) = hits.first() {
            collided = true;
            let more = if hits.len() > 1 { format!(" ({} collisions)", hits.len()) } else { String::new() };
            events.push((t, format!("{} collided with {} at {t:.1} s{more}", c.name, target(what))));
            first = first.min(t - BEFORE_COLLISION_S);
        }
        let end = c.outcome.end_time_s.unwrap_or(r.sim_time_s);
        let rc = c.outcome.route_completion;
        let what = match c.outcome.status {
            RouteStatus::Completed => continue,
            RouteStatus::Timeout => format!("{} timeout at {end:.1} s (RC {rc:.1} %)", c.name),
            RouteStatus::Blocked => format!("{} blocked at {end:.1} s (RC {rc:.1} %)", c.name),
            RouteStatus::OffRoute => format!("{} off route at {end:.1} s (RC {rc:.1} %)", c.name),
            RouteStatus::Running => format!("{} still driving when the episode stopped (RC {rc:.1} %)", c.name),
        };
        events.push((end, what));
        first = first.min(end - BEFORE_END_S);
    }
    if r.collisions > 0 && !collided {
        events.push((0.0, format!("{} collisions", r.collisions)));
        first = first.min(0.0);
    }
    events.sort_by(|a, b| a.0.total_cmp(&b.0));
    let events = events.into_iter().map(|(_, e)| e).collect();
    Some(Failure { key: r.key(), ds: r.score.ds, events, at_s: if first.is_finite() { first.max(0.0) } else { 0.0 } })
}

/// Every failed route, grouped by method (in `methods` order, then any other), each group in
/// (traffic, scenario, seed) order.
pub fn failures(results: &[EpisodeResult], methods: &[String]) -> Vec<Failure> {
    let mut all: Vec<Failure> = results.iter().filter_map(failure_of).collect();
    let rank = |m: &str| methods.iter().position(|x| x == m).unwrap_or(methods.len());
    let order = |f: &Failure| {
        let label = f.key.label();
        (rank(&label), label, f.key.traffic.as_str(), f.key.scenario.clone(), f.key.seed)
    };
    all.sort_by_cached_key(order);
    all
}

/// `s` as one shell word.
fn shell_word(s: &str) -> String {
    if !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || "_-./=@+:,%".contains(c)) {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', r"'\''"))
    }
}

/// The command that renders a test's replay (`colmin render SCENARIO --results DIR --traffic T
/// --method M --latency L --seed N --out replay.html`: the scenario is `render`'s positional
/// argument; the latency mode always, since a directory may hold a method under several).
pub fn render_command(dir: &Path, key: &TestKey) -> String {
    format!(
        "colmin render {} --results {} --traffic {} --method {}{} --latency {} --seed {} --out replay.html",
        shell_word(&key.scenario),
        shell_word(&dir.display().to_string()),
        key.traffic.as_str(),
        shell_word(&key.method),
        key.model.as_ref().map_or(String::new(), |m| format!(" --llm {}", shell_word(m))),
        key.latency.as_str(),
        key.seed
    )
}

/// The link into a replay file (relative to the report): `replays/FILE#t=SECONDS`.
pub fn replay_href(key: &TestKey, at_s: f64) -> String {
    format!("replays/{}#t={:.1}", crate::replay::file_name(key), at_s.max(0.0))
}

/// Most failures listed; the rest are counted.
pub const MAX_FAILURES: usize = 200;

// ---------------------------------------------------------------------------------------------
// The page
// ---------------------------------------------------------------------------------------------

const STYLE: &str = r#"
body { font-family: "DejaVu Sans", Verdana, sans-serif; color: #222; margin: 0 auto; padding: 0 24px 48px;
  max-width: 1200px; line-height: 1.4; }
header { border-bottom: 2px solid #4c72b0; margin-bottom: 12px; }
h1 { font-size: 1.6em; margin: 18px 0 6px; }
h2 { font-size: 1.3em; margin-top: 32px; border-bottom: 1px solid #ddd; }
h3 { font-size: 1.05em; margin: 20px 0 6px; }
nav a { margin-right: 14px; }
.meta { color: #444; margin: 4px 0; }
table { border-collapse: collapse; margin: 6px 0 14px; font-size: 0.86em; }
th, td { border: 1px solid #d4d4d4; padding: 3px 7px; }
th { background: #f0f2f6; }
td.n { text-align: right; font-variant-numeric: tabular-nums; }
table.metrics th.cat { border-left: 2px solid #999; }
table.metrics td.first { border-left: 2px solid #999; }
tbody tr:nth-child(even) { background: #fafafa; }
figure.plot { margin: 18px 0 30px; }
figure.plot svg { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { font-size: 0.9em; color: #333; max-width: 1000px; }
.files a { margin-right: 8px; }
.absent, .empty, .note { background: #fff8e1; border-left: 4px solid #e0b000; padding: 6px 10px; }
code { font-family: "DejaVu Sans Mono", monospace; font-size: 0.92em; background: #f3f3f3; padding: 1px 3px; }
td code { white-space: nowrap; }
a.replay-link { white-space: nowrap; }
"#;

fn cells(f: &CategoryFigures) -> [String; 4] {
    // The rounding and intervals of summary.md.
    if f.n == 0 {
        return ["–", "–", "–", "–"].map(String::from);
    }
    let [ds, rc, is, sr] = f.estimates();
    [fmt(&ds, 2), fmt(&rc, 2), fmt(&is, 3), fmt(&sr, 2)]
}

fn fmt(e: &colmin_sim::metrics::Estimate, decimals: usize) -> String {
    summary::fmt_estimate(e, decimals)
}

fn routes_per_method(results: &[EpisodeResult], traffic: Traffic) -> usize {
    results
        .iter()
        .filter(|r| r.traffic == traffic)
        .map(|r| (&r.scenario, r.seed))
        .collect::<std::collections::BTreeSet<_>>()
        .len()
}

fn traffic_heading(t: Traffic) -> &'static str {
    match t {
        Traffic::None => "Without traffic participants",
        Traffic::Participants => "With traffic participants",
    }
}

fn tables(out: &mut String, results: &[EpisodeResult], traffic: Traffic, rows: &[MethodRow]) {
    let t = traffic.as_str();
    let _ = writeln!(
        out,
        "<h3 id=\"tables-{t}\">{} ({} routes per method)</h3>",
        traffic_heading(traffic),
        routes_per_method(results, traffic)
    );
    let _ = writeln!(
        out,
        "<p class=\"meta\">DS and RC in %, IS in (0, 1], SR as a share of routes; category figures are means over \
         routes.</p>"
    );
    let _ = writeln!(out, "<table class=\"metrics\" data-traffic=\"{t}\">\n<thead><tr><th rowspan=\"2\">Method</th>");
    for c in CATEGORIES {
        let _ = write!(out, "<th class=\"cat\" colspan=\"4\">{c}</th>");
    }
    let _ = writeln!(out, "</tr>\n<tr>{}</tr></thead>\n<tbody>", {
        let one = "<th class=\"cat\">DS</th><th>RC</th><th>IS</th><th>SR</th>";
        one.repeat(4)
    });
    for r in rows {
        let _ = write!(out, "<tr><td>{}</td>", escape(&r.method));
        for f in categories(r) {
            for (i, c) in cells(f).iter().enumerate() {
                let class = if i == 0 { "n first" } else { "n" };
                let _ = write!(out, "<td class=\"{class}\">{c}</td>");
            }
        }
        let _ = writeln!(out, "</tr>");
    }
    let _ = writeln!(out, "</tbody></table>");
    let _ = writeln!(
        out,
        "<table class=\"events\" data-traffic=\"{t}\">\n<thead><tr><th>Method</th><th>collisions</th>\
         <th>collisions per route</th><th>routes with a collision</th><th>CAVs timed out</th><th>CAVs blocked</th>\
         <th>negotiations</th><th>collisions while pending</th><th>plans too late / refused</th></tr></thead>\n<tbody>"
    );
    for r in rows {
        let _ = writeln!(
            out,
            "<tr><td>{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{} / {}</td>\
             <td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td>\
             <td class=\"n\">{} / {}</td></tr>",
            escape(&r.method),
            r.collisions,
            fmt(&r.collisions_per_route, 2),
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
    let _ = writeln!(out, "</tbody></table>");
    delay_table(out, traffic, rows);
    route_table(out, results, traffic, rows);
}

/// The delay per CAV, as summary.md's third table.
fn delay_table(out: &mut String, traffic: Traffic, rows: &[MethodRow]) {
    let _ = writeln!(
        out,
        "<p class=\"meta\">Delay, per CAV (means over each route's CAVs, then over routes): time loss = time on the \
         route − its free-flow time (driven alone) to where it got, s; mean speed = route progress / time on the \
         route, m/s; stops = halts below 0.1 m/s after moving.</p>\n\
         <table class=\"delay\" data-traffic=\"{}\">\n<thead><tr><th>Method</th><th>Total time loss, s</th><th>IC</th>\
         <th>LM</th><th>LC</th><th>mean speed, m/s</th><th>stops</th></tr></thead>\n<tbody>",
        traffic.as_str()
    );
    for r in rows {
        let _ = write!(out, "<tr><td>{}</td>", escape(&r.method));
        let d = &r.delay[0];
        let figures =
            r.delay.iter().map(|d| fmt(&d.time_loss_s, 2)).chain([fmt(&d.mean_speed_mps, 2), fmt(&d.stops, 2)]);
        for c in figures {
            let _ = write!(out, "<td class=\"n\">{c}</td>");
        }
        let _ = writeln!(out, "</tr>");
    }
    let _ = writeln!(out, "</tbody></table>");
}

/// Every route's DS and time loss per method, over its seeds (folded away: one row a route).
fn route_table(out: &mut String, results: &[EpisodeResult], traffic: Traffic, rows: &[MethodRow]) {
    let mut scenarios: Vec<&str> =
        results.iter().filter(|r| r.traffic == traffic).map(|r| r.scenario.as_str()).collect();
    scenarios.sort_unstable();
    scenarios.dedup();
    let seeds =
        results.iter().filter(|r| r.traffic == traffic).map(|r| r.seed).collect::<std::collections::BTreeSet<_>>();
    let _ = writeln!(
        out,
        "<details class=\"routes\"><summary>Per route: DS and time loss per CAV (s) of each method, over {} seed{} \
         (mean ± half-width of the 95 % interval; n = 1: one episode)</summary>\n\
         <table class=\"routes\" data-traffic=\"{}\">\n<thead><tr><th rowspan=\"2\">Route</th>",
        seeds.len(),
        if seeds.len() == 1 { "" } else { "s" },
        traffic.as_str()
    );
    for r in rows {
        let _ = write!(out, "<th class=\"cat\" colspan=\"2\">{}</th>", escape(&r.method));
    }
    let _ = writeln!(
        out,
        "</tr>\n<tr>{}</tr></thead>\n<tbody>",
        "<th class=\"cat\">DS</th><th>time loss</th>".repeat(rows.len())
    );
    for sc in scenarios {
        let _ = write!(out, "<tr><td>{}</td>", escape(sc));
        for r in rows {
            let eps: Vec<&EpisodeResult> =
                results.iter().filter(|e| e.traffic == traffic && e.scenario == sc && e.label() == r.method).collect();
            let ds = colmin_sim::metrics::Estimate::mean_of(&eps.iter().map(|e| e.score.ds).collect::<Vec<_>>());
            let loss = summary::delay_figures(&eps).time_loss_s;
            let _ = write!(out, "<td class=\"n first\">{}</td><td class=\"n\">{}</td>", fmt(&ds, 2), fmt(&loss, 2));
        }
        let _ = writeln!(out, "</tr>");
    }
    let _ = writeln!(out, "</tbody></table></details>");
}

fn seeds_text(seeds: &[u64]) -> String {
    let n = seeds.len();
    let list = if n <= 12 {
        seeds.iter().map(u64::to_string).collect::<Vec<_>>().join(", ")
    } else if seeds.windows(2).all(|w| w[1] == w[0] + 1) {
        format!("{}–{}", seeds[0], seeds[n - 1])
    } else {
        format!("{}, …", seeds[..10].iter().map(u64::to_string).collect::<Vec<_>>().join(", "))
    };
    if n == 0 {
        "0".into()
    } else {
        format!("{n} ({list})")
    }
}

fn header(out: &mut String, d: &BenchData) {
    let _ = writeln!(out, "<header>\n<h1>colmin benchmark report</h1>");
    let mut seeds: Vec<u64> = d.manifest.as_ref().map(|m| m.seeds.clone()).unwrap_or_else(|| {
        let mut s: Vec<u64> = d.results.iter().map(|r| r.seed).collect();
        s.sort_unstable();
        s.dedup();
        s
    });
    if d.manifest.is_none() {
        seeds.sort_unstable();
    }
    let version = d.manifest.as_ref().map_or("unknown (no run.json)".to_string(), |m| m.colmin_version.clone());
    let mut meta = vec![
        format!("colmin {}", escape(&version)),
        format!("methods: {}", escape(&d.methods.join(", "))),
        format!("seeds: {}", seeds_text(&seeds)),
        format!("{} results", d.results.len()),
    ];
    if let Some(m) = &d.manifest {
        meta.push(format!("{} scenarios", m.scenarios.len()));
        meta.push(format!("traffic: {}", m.traffic.iter().map(|t| t.as_str()).collect::<Vec<_>>().join(", ")));
        if let Some(s) = &m.shard {
            meta.push(format!("shard {}", escape(s)));
        }
        meta.push(escape(&m.config.setting(&m.latency)));
    }
    let _ = writeln!(out, "<p class=\"meta\">{}</p>", meta.join(" · "));
    let link = |name: &str, what: &str| {
        if d.dir.join(name).is_file() {
            format!("<a href=\"{name}\">{name}</a> ({what})")
        } else {
            format!("{name} (missing)")
        }
    };
    let _ = writeln!(
        out,
        "<p class=\"meta files\">{} · {} · {} · {}</p>",
        link("run.json", "configuration"),
        link("summary.md", "the summary with all its tables"),
        link("results.jsonl", "one line per episode"),
        link("transcripts.jsonl", "negotiation transcripts")
    );
    let _ = writeln!(out, "<p class=\"meta\">Directory: <code>{}</code></p>", escape(&d.dir.display().to_string()));
    for t in &d.torn {
        let _ = writeln!(
            out,
            "<p class=\"note\">{}: its unterminated last line (a run still writing, or one that was stopped) is \
             left out.</p>",
            escape(&t.display().to_string())
        );
    }
    let _ = writeln!(
        out,
        "<nav><a href=\"#tables\">Tables</a><a href=\"#plots\">Figures</a><a href=\"#failures\">Failed routes</a></nav>\n</header>"
    );
}

fn figure_html(out: &mut String, f: &Figure) {
    let name = escape(&f.name);
    let _ = writeln!(
        out,
        "<figure class=\"plot\" id=\"plot-{name}\">\n{}<figcaption><strong>{}</strong>. {} <span class=\"files\">\
         <a href=\"plots/{name}.svg\">SVG</a> <a href=\"plots/{name}.png\">PNG</a></span></figcaption>\n</figure>",
        f.svg,
        escape(&f.title),
        escape(&f.caption)
    );
}

/// Notes for the kinds of figure that are absent, naming the command that makes each.
pub fn absent_notes(figures: &[Figure], has_results: bool) -> Vec<String> {
    if !has_results {
        return vec!["There are no results, so there are no figures: run `colmin bench --out DIR`.".into()];
    }
    let has = |p: &str| figures.iter().any(|f| f.name.starts_with(p));
    let mut out = Vec::new();
    if !has("rounds_") {
        out.push(
            "The round-score distribution needs a model-driven method (single, lmin, lmin+esrm, colmin) and its \
             transcripts.jsonl: `colmin bench --method single --method colmin`."
                .into(),
        );
    }
    if !has("candidates_") {
        out.push(
            "The candidate-count curve needs a method run with several candidate counts: \
             `colmin bench --candidates 1,2,3,4`."
                .into(),
        );
    }
    if !has("latency_") {
        out.push(
            "The latency comparison needs each method run ideal and with latency: \
             `colmin bench --latency ideal,modelled`."
                .into(),
        );
    }
    if !has("delay_") {
        out.push(
            "The time-loss figure needs results with each CAV's time loss, which `colmin bench` records against \
             the free-flow drives (results made before them have none): run the benchmark again."
                .into(),
        );
    }
    out
}

/// Text with `backquoted` spans as `<code>`.
fn with_code(s: &str) -> String {
    let mut out = String::new();
    for (i, part) in s.split('`').enumerate() {
        if i % 2 == 1 {
            let _ = write!(out, "<code>{}</code>", escape(part));
        } else {
            out.push_str(&escape(part));
        }
    }
    out
}

fn failures_html(out: &mut String, d: &BenchData, fails: &[Failure], with_replay: &[bool]) {
    let _ = writeln!(out, "<section id=\"failures\">\n<h2>Failed routes</h2>");
    if fails.is_empty() {
        let _ = writeln!(out, "<p>No failed routes: no collision, and every CAV completed its route.</p>\n</section>");
        return;
    }
    let _ = writeln!(
        out,
        "<p>{} of {} routes failed: a collision, or a CAV that did not complete its route (timeout, blocked, off \
         route). {} have a replay in <code>replays/</code>; a link starts {BEFORE_COLLISION_S} s before the first \
         collision or {BEFORE_END_S} s before a route's end. For the others the command makes the replay; one saved in \
         <code>replays/</code> under the test's file name (shown on hovering over the command) is linked here the \
         next time the report is written.</p>",
        fails.len(),
        d.results.len(),
        with_replay.iter().filter(|&&b| b).count()
    );
    let shown = fails.len().min(MAX_FAILURES);
    let mut i = 0;
    while i < shown {
        let label = fails[i].key.label();
        let method = &label;
        let end = (i..shown).find(|&j| fails[j].key.label() != *method).unwrap_or(shown);
        let total = fails.iter().filter(|f| f.key.label() == *method).count();
        let runs = d.results.iter().filter(|r| r.label() == *method).count();
        let listed = if end - i < total { format!("; the first {} listed", end - i) } else { String::new() };
        let _ = writeln!(out, "<h3>{} ({total} of {runs} routes failed{listed})</h3>", escape(method));
        let _ = writeln!(
            out,
            "<table class=\"failures\" data-method=\"{}\">\n<thead><tr><th>Scenario</th><th>Traffic</th><th>Method</th>\
             <th>Seed</th><th>DS</th><th>What happened</th><th>Replay</th></tr></thead>\n<tbody>",
            escape(method)
        );
        for (f, has) in fails[i..end].iter().zip(&with_replay[i..end]) {
            let replay = if *has {
                format!(
                    "<a class=\"replay-link\" href=\"{}\">replay from {:.1} s</a>",
                    escape(&replay_href(&f.key, f.at_s)),
                    f.at_s
                )
            } else {
                format!(
                    "<code class=\"render-command\" title=\"{}\">{}</code>",
                    escape(&crate::replay::file_name(&f.key)),
                    escape(&render_command(&d.dir, &f.key))
                )
            };
            let _ = writeln!(
                out,
                "<tr><td>{}</td><td>{}</td><td>{}</td><td class=\"n\">{}</td><td class=\"n\">{:.2}</td><td>{}</td>\
                 <td>{replay}</td></tr>",
                escape(&f.key.scenario),
                f.key.traffic.as_str(),
                escape(&f.key.label()),
                f.key.seed,
                f.ds,
                escape(&f.events.join("; "))
            );
        }
        let _ = writeln!(out, "</tbody></table>");
        i = end;
    }
    if fails.len() > shown {
        let mut rest: Vec<(String, usize)> = Vec::new();
        for f in &fails[shown..] {
            match rest.last_mut() {
                Some((m, n)) if *m == f.key.label() => *n += 1,
                _ => rest.push((f.key.label(), 1)),
            }
        }
        let rest: Vec<String> = rest.iter().map(|(m, n)| format!("{} {n}", escape(m))).collect();
        let _ = writeln!(
            out,
            "<p class=\"note\">The first {shown} failed routes are listed; {} more are not ({}; every route is in \
             results.jsonl).</p>",
            fails.len() - shown,
            rest.join(", ")
        );
    }
    let _ = writeln!(out, "</section>");
}

/// The page for `d` with these figures and failures (`with_replay[i]`: failure i has a replay).
pub fn html(d: &BenchData, figures: &[Figure], fails: &[Failure], with_replay: &[bool]) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n\
         <title>colmin benchmark report</title>\n<style>{STYLE}</style>\n</head>\n<body>"
    );
    header(&mut out, d);
    let _ = writeln!(out, "<section id=\"tables\">\n<h2>Summary</h2>");
    if d.results.is_empty() {
        let _ = writeln!(out, "<p class=\"empty\">There are no results in results.jsonl (yet).</p>");
    }
    for t in TRAFFIC {
        let rows = summary::rows(&d.results, t, &d.methods);
        if !rows.is_empty() {
            tables(&mut out, &d.results, t, &rows);
        }
    }
    let _ = writeln!(out, "</section>\n<section id=\"plots\">\n<h2>Figures</h2>");
    for f in figures {
        figure_html(&mut out, f);
    }
    for note in absent_notes(figures, !d.results.is_empty()) {
        let _ = writeln!(out, "<p class=\"absent\">{}</p>", with_code(&note));
    }
    let _ = writeln!(out, "</section>");
    failures_html(&mut out, d, fails, with_replay);
    let _ = writeln!(
        out,
        "<footer><p class=\"meta\">Written by colmin-viz {}.</p></footer>\n</body>\n</html>",
        env!("CARGO_PKG_VERSION")
    );
    out
}

/// Writes `dir/plots/NAME.svg` and `NAME.png` (scale 2) for every figure and `dir/report.html`.
pub fn write(dir: &Path) -> Result<ReportSummary, ReportError> {
    let d = BenchData::load(dir)?;
    let figures = plots::figures(&d.results, &d.rounds, &d.methods);
    let mut files = Vec::new();
    if !figures.is_empty() {
        let plots_dir = dir.join("plots");
        std::fs::create_dir_all(&plots_dir).map_err(io(&plots_dir))?;
        for f in &figures {
            let png = crate::raster::svg_to_png(&f.svg, 2.0)
                .map_err(|source| ReportError::Raster { name: f.name.clone(), source })?;
            let svg_path = plots_dir.join(format!("{}.svg", f.name));
            std::fs::write(&svg_path, &f.svg).map_err(io(&svg_path))?;
            let png_path = plots_dir.join(format!("{}.png", f.name));
            std::fs::write(&png_path, png).map_err(io(&png_path))?;
            files.push(svg_path);
            files.push(png_path);
        }
    }
    let fails = failures(&d.results, &d.methods);
    let replays = crate::replay::replays_dir(dir);
    let with_replay: Vec<bool> =
        fails.iter().map(|f| replays.join(crate::replay::file_name(&f.key)).is_file()).collect();
    let page = html(&d, &figures, &fails, &with_replay);
    let html_path = dir.join("report.html");
    results::write_atomic(&html_path, page.as_bytes())?;
    Ok(ReportSummary {
        html: html_path,
        files,
        figures: figures.iter().map(|f| f.name.clone()).collect(),
        absent: absent_notes(&figures, !d.results.is_empty()),
        results: d.results.len(),
        failures: fails.len(),
        failures_with_replay: with_replay.iter().filter(|&&b| b).count(),
        torn: d.torn,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result(cavs: serde_json::Value, collisions: usize) -> EpisodeResult {
        serde_json::from_value(serde_json::json!({
            "scenario": "ic_chaos_01", "kind": "chaos", "category": "IC", "traffic": "participants",
            "method": "colmin", "seed": 3, "rc": 90.0, "is": 0.6, "ds": 54.0, "success": false,
            "cavs": cavs, "collisions": collisions, "conflict_steps": 1, "negotiations": 1,
            "sim_time_s": 41.2, "timeout_s": 41.196,
        }))
        .unwrap()
    }

    fn cav(name: &str, status: &str, end: Option<f64>, infractions: serde_json::Value) -> serde_json::Value {
        serde_json::json!({
            "name": name, "route_length_m": 40.0, "route_completion": 63.24, "status": status,
            "end_time_s": end, "infractions": infractions, "penalty": 1.0,
        })
    }

    #[test]
    fn a_failure_says_what_happened_and_where_to_start_watching() {
        let col = |t: f64, target: &str| serde_json::json!({"kind": "collision", "time_s": t, "other_id": 3, "target": target, "x": 0.0, "y": 0.0});
        let r = result(
            serde_json::json!([
                cav("cav1", "completed", Some(20.0), serde_json::json!([col(30.0, "static")])),
                cav(
                    "cav2",
                    "completed",
                    Some(22.0),
                    serde_json::json!([col(14.0, "pedestrian"), col(12.43, "vehicle")])
                ),
                cav("cav3", "timeout", Some(41.2), serde_json::json!([{"kind": "route_timeout", "time_s": 41.2}])),
            ]),
            2,
        );
        let f = failure_of(&r).unwrap();
        assert_eq!(
            f.events,
            [
                "cav2 collided with a vehicle at 12.4 s (2 collisions)",
                "cav1 collided with a static object at 30.0 s",
                "cav3 timeout at 41.2 s (RC 63.2 %)"
            ]
        );
        assert!((f.at_s - 10.43).abs() < 1e-9, "{}", f.at_s);
        assert_eq!(replay_href(&f.key, f.at_s), "replays/ic_chaos_01__participants__colmin__s3.html#t=10.4");
        // A timeout alone: its end − 5 s; an early collision: never below 0.
        let r = result(serde_json::json!([cav("cav1", "blocked", Some(37.65), serde_json::json!([]))]), 0);
        let f = failure_of(&r).unwrap();
        assert_eq!(f.events, ["cav1 blocked at 37.6 s (RC 63.2 %)"]);
        assert!((f.at_s - 32.65).abs() < 1e-9);
        let r = result(
            serde_json::json!([cav("cav1", "completed", Some(9.0), serde_json::json!([col(0.5, "static")]))]),
            1,
        );
        let f = failure_of(&r).unwrap();
        assert_eq!((f.events[0].as_str(), f.at_s), ("cav1 collided with a static object at 0.5 s", 0.0));
        let r = result(serde_json::json!([cav("cav1", "running", None, serde_json::json!([]))]), 0);
        assert_eq!(failure_of(&r).unwrap().at_s, 36.2);
        let ok = result(serde_json::json!([cav("cav1", "completed", Some(9.0), serde_json::json!([]))]), 0);
        assert!(failure_of(&ok).is_none());
    }

    #[test]
    fn failures_are_grouped_by_method_in_the_runs_order() {
        let bad = |m: &str, s: &str| {
            let mut r = result(serde_json::json!([cav("cav1", "timeout", Some(41.2), serde_json::json!([]))]), 0);
            r.method = m.into();
            r.scenario = s.into();
            r
        };
        let rs = [bad("colmin", "b"), bad("none", "b"), bad("colmin", "a"), bad("zz", "a"), bad("none", "a")];
        let methods: Vec<String> = ["none", "colmin"].map(String::from).to_vec();
        let order: Vec<(String, String)> =
            failures(&rs, &methods).into_iter().map(|f| (f.key.method, f.key.scenario)).collect();
        let want = [("none", "a"), ("none", "b"), ("colmin", "a"), ("colmin", "b"), ("zz", "a")];
        assert_eq!(order, want.map(|(a, b)| (a.to_string(), b.to_string())));
    }

    #[test]
    fn past_200_failures_the_rest_are_counted_by_method() {
        let bad = |m: &str, seed: u64| {
            let mut r = result(serde_json::json!([cav("cav1", "timeout", Some(41.2), serde_json::json!([]))]), 0);
            r.method = m.into();
            r.seed = seed;
            r
        };
        let results: Vec<EpisodeResult> =
            (0..150).map(|s| bad("none", s)).chain((0..60).map(|s| bad("rule", s))).collect();
        let methods: Vec<String> = ["none", "rule"].map(String::from).to_vec();
        let d = BenchData {
            dir: PathBuf::from("d"),
            manifest: None,
            results,
            rounds: Default::default(),
            methods: methods.clone(),
            torn: Vec::new(),
        };
        let fails = failures(&d.results, &methods);
        assert_eq!(fails.len(), 210);
        let page = html(&d, &[], &fails, &vec![false; fails.len()]);
        assert_eq!(page.matches("class=\"render-command\"").count(), MAX_FAILURES);
        assert!(page.contains("<h3>none (150 of 150 routes failed)</h3>"));
        assert!(page.contains("<h3>rule (60 of 60 routes failed; the first 50 listed)</h3>"));
        assert!(page.contains("The first 200 failed routes are listed; 10 more are not (rule 10;"), "{page}");
    }

    #[test]
    fn render_commands_quote_what_the_shell_would_split() {
        let key = TestKey {
            scenario: "lm_x_01".into(),
            traffic: Traffic::None,
            method: "lmin+esrm".into(),
            model: None,
            latency: Default::default(),
            seed: 2,
        };
        assert_eq!(
            render_command(Path::new("results/bench-a"), &key),
            "colmin render lm_x_01 --results results/bench-a --traffic none --method lmin+esrm --latency ideal --seed 2 --out replay.html"
        );
        assert!(render_command(Path::new("/tmp/it's here"), &key).contains(r"'/tmp/it'\''s here'"));
        let random = TestKey { model: Some("builtin:random".into()), ..key.clone() };
        assert!(render_command(Path::new("d"), &random)
            .contains("--method lmin+esrm --llm builtin:random --latency ideal --seed 2"));
        assert_eq!(seeds_text(&[0, 1, 2]), "3 (0, 1, 2)");
        assert_eq!(seeds_text(&(0..20).collect::<Vec<_>>()), "20 (0–19)");
    }

    #[test]
    fn a_missing_results_file_is_a_clear_error_and_an_empty_one_a_report() {
        let dir = tempfile::tempdir().unwrap();
        let e = write(dir.path()).unwrap_err().to_string();
        assert!(e.contains("results.jsonl") && e.contains("does not exist"), "{e}");
        std::fs::write(dir.path().join("results.jsonl"), "").unwrap();
        let s = write(dir.path()).unwrap();
        assert_eq!((s.results, s.failures, s.figures.len()), (0, 0, 0));
        let page = std::fs::read_to_string(&s.html).unwrap();
        assert!(page.contains("There are no results"));
        assert!(page.contains("<section id=\"tables\">") && page.contains("<section id=\"failures\">"));
        // A run still writing: its torn last line is left out, and left in the file.
        std::fs::write(dir.path().join("results.jsonl"), "{\"scenario\": ").unwrap();
        let s = write(dir.path()).unwrap();
        assert_eq!((s.results, s.torn.len()), (0, 1));
        assert!(std::fs::read_to_string(&s.html).unwrap().contains("unterminated last line"));
        assert_eq!(std::fs::read_to_string(dir.path().join("results.jsonl")).unwrap(), "{\"scenario\": ");
        std::fs::write(dir.path().join("results.jsonl"), "{\"not\": 1}\n").unwrap();
        let e = write(dir.path()).unwrap_err().to_string();
        assert!(e.contains("results.jsonl: line 1 is not a result"), "{e}");
        std::fs::write(dir.path().join("results.jsonl"), "").unwrap();
        std::fs::write(dir.path().join("run.json"), "{").unwrap();
        let e = write(dir.path()).unwrap_err().to_string();
        assert!(e.contains("run.json: not a benchmark manifest"), "{e}");
    }
}
