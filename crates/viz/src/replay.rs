//! An episode replay: the compact data a replay embeds ([`ReplayData`], built from the scenario,
//! the episode's result and its trace), and the self-contained HTML page that plays it
//! ([`html`]): a canvas of the map and vehicles, play/pause, speed, a timeline with the
//! negotiations and collisions marked, and the negotiation transcript beside it, synced with
//! time. No network access: the script, the styles and the data are all in the one file.
//!
//! The data is integers where it is bulk: positions in centimetres, headings in milliradians,
//! speeds in cm/s, times in milliseconds, plans in decimetres. The same data feeds the SVG
//! pictures ([`crate::scene`]), which decode and interpolate it as the page's script does.

use colmin_bench::episode::{EpisodeResult, NegotiationRecord};
use colmin_bench::results::TestKey;
use colmin_bench::trace::Trace;
use colmin_drive::SpeedIntent;
use colmin_sim::metrics::{CollisionTarget, Infraction, RouteStatus};
use colmin_sim::scenario::{Category, ScenarioKind};
use colmin_sim::{ActorKind, Scenario, Traffic, Vec2};
use serde::{Deserialize, Serialize};

/// Format version of [`ReplayData`].
pub const VERSION: u32 = 1;

/// Spacing of the CAVs' route polylines in the data, metres.
const ROUTE_STEP_M: f64 = 1.0;

/// One CAV's outcome, for the header.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CavMeta {
    pub name: String,
    pub status: RouteStatus,
    pub route_completion: f64,
    pub penalty: f64,
    pub end_time_s: Option<f64>,
}

/// What the episode was and how it ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Meta {
    pub scenario: String,
    pub kind: ScenarioKind,
    pub category: Category,
    pub traffic: Traffic,
    pub method: String,
    pub seed: u64,
    pub ds: f64,
    pub rc: f64,
    #[serde(rename = "is")]
    pub is_: f64,
    pub success: bool,
    pub collisions: usize,
    pub sim_time_s: f64,
    pub timeout_s: f64,
    pub cavs: Vec<CavMeta>,
}

/// One lane: width and centre line (cm, flat x, y pairs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LaneData {
    pub w: i32,
    /// A junction connector (drawn under the others, without lane lines).
    pub j: bool,
    pub p: Vec<i32>,
}

/// The map as drawn: lanes, crosswalks, cycle paths, junction boxes, and the CAVs' routes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MapData {
    /// Extent of everything, cm: min x, min y, max x, max y.
    pub bounds: [i32; 4],
    /// The area around the CAVs' routes the view opens on, cm.
    pub focus: [i32; 4],
    pub lanes: Vec<LaneData>,
    pub crosswalks: Vec<Vec<i32>>,
    pub cycle_paths: Vec<Vec<i32>>,
    /// Junction boxes, cm: min x, min y, max x, max y.
    pub junctions: Vec<[i32; 4]>,
    /// Each CAV's route, decimetres, flat pairs.
    pub routes: Vec<Vec<i32>>,
}

/// An actor: kind, CAV name (empty for others), footprint in cm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActorData {
    pub id: u32,
    pub kind: ActorKind,
    pub name: String,
    pub l: i32,
    pub w: i32,
}

/// One frame, compact: `a` holds five integers per active actor (id, x cm, y cm, heading mrad,
/// speed cm/s); `c` four per driving CAV (CAV index, executed intent, own intent, flags: 1 when a
/// negotiated plan holds it, plus 2 when the emergency-braking layer braked it; intents 0 STOP,
/// 1 SLOWER, 2 KEEP, 3 FASTER); `p` each of those
/// CAVs' planned waypoints (dm, flat pairs, every other waypoint and the last); `l` three per
/// conflict link (CAV a, CAV b, pair safety in thousandths).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameData {
    pub t: i64,
    pub a: Vec<i32>,
    pub c: Vec<i32>,
    pub p: Vec<Vec<i32>>,
    pub l: Vec<i32>,
}

/// A collision, from the CAV's infractions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CollisionData {
    pub t: f64,
    pub cav: String,
    pub other: u32,
    pub target: CollisionTarget,
    pub x: f64,
    pub y: f64,
}

/// Everything a replay page holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReplayData {
    pub version: u32,
    pub meta: Meta,
    pub map: MapData,
    pub actors: Vec<ActorData>,
    /// Seconds between frames.
    pub dt: f64,
    pub frames: Vec<FrameData>,
    pub negotiations: Vec<NegotiationRecord>,
    pub collisions: Vec<CollisionData>,
    /// Anything the viewer must know about where this replay came from (shown in its header).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

fn cm(v: f64) -> i32 {
    let v = (v * 100.0).round();
    if v.is_finite() {
        v.clamp(i32::MIN as f64, i32::MAX as f64) as i32
    } else {
        0
    }
}

fn dm(v: f64) -> i32 {
    cm(v / 10.0)
}

fn flat_cm(points: &[Vec2]) -> Vec<i32> {
    points.iter().flat_map(|p| [cm(p.x), cm(p.y)]).collect()
}

/// Intent code of the data (0 STOP .. 3 FASTER).
pub fn intent_code(i: SpeedIntent) -> i32 {
    match i {
        SpeedIntent::Stop => 0,
        SpeedIntent::Slower => 1,
        SpeedIntent::Keep => 2,
        SpeedIntent::Faster => 3,
    }
}

/// The intent of a code (anything out of range reads as STOP, the careful one).
pub fn intent_of(code: i32) -> SpeedIntent {
    match code {
        1 => SpeedIntent::Slower,
        2 => SpeedIntent::Keep,
        3 => SpeedIntent::Faster,
        _ => SpeedIntent::Stop,
    }
}

fn bbox(points: impl Iterator<Item = Vec2>, pad: f64) -> [i32; 4] {
    let mut b = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
    for p in points {
        b = [b[0].min(p.x), b[1].min(p.y), b[2].max(p.x), b[3].max(p.y)];
    }
    if !b[0].is_finite() {
        b = [-50.0, -50.0, 50.0, 50.0];
    }
    [cm(b[0] - pad), cm(b[1] - pad), cm(b[2] + pad), cm(b[3] + pad)]
}

impl MapData {
    /// The map of `scenario` as drawn, with its CAVs' routes.
    fn of(scenario: &Scenario) -> MapData {
        let map = &scenario.map;
        let lanes: Vec<LaneData> = map
            .lanes()
            .iter()
            .map(|l| LaneData { w: cm(l.width), j: l.connector.is_some(), p: flat_cm(l.center.points()) })
            .collect();
        let walk = |w: &[colmin_sim::map::WalkPath]| w.iter().map(|c| flat_cm(c.path.points())).collect();
        let routes: Vec<Vec<i32>> = scenario
            .routes
            .iter()
            .map(|r| {
                let n = (r.length() / ROUTE_STEP_M).ceil().max(1.0) as usize;
                (0..=n)
                    .flat_map(|k| {
                        let p = r.path.point_at(r.length() * k as f64 / n as f64);
                        [dm(p.x), dm(p.y)]
                    })
                    .collect()
            })
            .collect();
        let all_points = map.lanes().iter().flat_map(|l| l.center.points().iter().copied());
        let route_points = scenario.routes.iter().flat_map(|r| r.path.points().iter().copied());
        MapData {
            bounds: bbox(all_points, 5.0),
            focus: bbox(route_points, 15.0),
            lanes,
            crosswalks: walk(&map.crosswalks),
            cycle_paths: walk(&map.cycle_paths),
            junctions: map.junctions.iter().map(|(a, b)| [cm(a.x), cm(a.y), cm(b.x), cm(b.y)]).collect(),
            routes,
        }
    }
}

impl FrameData {
    /// One trace frame, compact.
    fn of(f: &colmin_bench::trace::Frame) -> FrameData {
        FrameData {
            t: (f.t * 1000.0).round() as i64,
            a: f.actors
                .iter()
                .flat_map(|a| [a.id as i32, cm(a.x), cm(a.y), (a.heading * 1000.0).round() as i32, cm(a.speed)])
                .collect(),
            c: f.cavs
                .iter()
                .flat_map(|c| {
                    let flags = c.negotiated as i32 | (c.aeb as i32) << 1;
                    [c.cav as i32, intent_code(c.intent), intent_code(c.own), flags]
                })
                .collect(),
            p: f.cavs
                .iter()
                .map(|c| {
                    let n = c.plan.len();
                    c.plan
                        .iter()
                        .enumerate()
                        .filter(|(k, _)| k % 2 == 1 || *k + 1 == n)
                        .flat_map(|(_, p)| [dm(p.x), dm(p.y)])
                        .collect()
                })
                .collect(),
            l: f.links.iter().flat_map(|l| [l.a as i32, l.b as i32, (l.safety * 1000.0).round() as i32]).collect(),
        }
    }
}

impl Meta {
    /// What `result` says of the episode.
    fn of(result: &EpisodeResult) -> Meta {
        Meta {
            scenario: result.scenario.clone(),
            kind: result.kind,
            category: result.category,
            traffic: result.traffic,
            method: result.method.clone(),
            seed: result.seed,
            ds: result.score.ds,
            rc: result.score.rc,
            is_: result.score.is,
            success: result.score.success,
            collisions: result.collisions,
            sim_time_s: result.sim_time_s,
            timeout_s: result.timeout_s,
            cavs: result
                .cavs
                .iter()
                .map(|c| CavMeta {
                    name: c.name.clone(),
                    status: c.outcome.status,
                    route_completion: c.outcome.route_completion,
                    penalty: c.penalty,
                    end_time_s: c.outcome.end_time_s,
                })
                .collect(),
        }
    }
}

/// Every collision among the CAVs' infractions, CAV by CAV.
fn collisions_of(result: &EpisodeResult) -> Vec<CollisionData> {
    result
        .cavs
        .iter()
        .flat_map(|c| {
            c.outcome.infractions.iter().filter_map(move |i| match i {
                Infraction::Collision { time_s, other_id, target, x, y } => Some(CollisionData {
                    t: *time_s,
                    cav: c.name.clone(),
                    other: *other_id,
                    target: *target,
                    x: *x,
                    y: *y,
                }),
                _ => None,
            })
        })
        .collect()
}

impl ReplayData {
    /// The replay of an episode: `result` and `trace` from the same run of `scenario`.
    pub fn new(scenario: &Scenario, result: &EpisodeResult, trace: &Trace) -> ReplayData {
        let actors = trace
            .actors
            .iter()
            .map(|a| ActorData { id: a.id, kind: a.kind, name: a.name.clone(), l: cm(a.length), w: cm(a.width) })
            .collect();
        ReplayData {
            version: VERSION,
            meta: Meta::of(result),
            map: MapData::of(scenario),
            actors,
            dt: trace.dt,
            frames: trace.frames.iter().map(FrameData::of).collect(),
            negotiations: result.records.clone(),
            collisions: collisions_of(result),
            note: None,
        }
    }

    /// The episode's duration, seconds (its last frame).
    pub fn duration(&self) -> f64 {
        self.frames.last().map_or(0.0, |f| f.t as f64 / 1000.0)
    }

    /// A one-line title: scenario, traffic, method, seed.
    pub fn title(&self) -> String {
        let m = &self.meta;
        format!("{} [{}] {} seed {}", m.scenario, m.traffic.as_str(), m.method, m.seed)
    }
}

/// The file name of a test's replay (`replays/` of a benchmark directory holds them): the key
/// with every character other than letters, digits, `-` and `.` made `_`.
pub fn file_name(key: &TestKey) -> String {
    let clean = |s: &str| -> String {
        s.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '.' { c } else { '_' }).collect()
    };
    format!("{}__{}__{}__s{}.html", clean(&key.scenario), key.traffic.as_str(), clean(&key.label()), key.seed)
}

/// JSON safe to put inside a `<script>` element: every `<` (which can only be inside a string)
/// written as `\u003c`, so no text of a transcript can close the element.
pub fn script_json<T: Serialize>(v: &T) -> String {
    serde_json::to_string(v).unwrap_or_else(|_| "null".into()).replace('<', "\\u003c")
}

/// Text safe inside HTML.
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            _ => out.push(c),
        }
    }
    out
}

const PAGE: &str = include_str!("../assets/replay.html");
const SCRIPT: &str = include_str!("../assets/replay.js");
const STYLE: &str = include_str!("../assets/replay.css");

/// The replay page: one HTML file with its script, styles and data inline.
pub fn html(data: &ReplayData) -> String {
    let palette = script_json(&crate::palette::Palette::default());
    PAGE.replace("{{TITLE}}", &escape(&data.title()))
        .replace("{{STYLE}}", STYLE)
        .replace("{{SCRIPT}}", &SCRIPT.replace("</", "<\\/"))
        .replace("{{PALETTE}}", &palette)
        .replace("{{DATA}}", &script_json(data))
}

/// Reads the data back out of a replay page (for tests and tools).
pub fn data_of_html(page: &str) -> Option<ReplayData> {
    let start = page.find(r#"<script id="replay-data" type="application/json">"#)?;
    let rest = &page[start..];
    let body = &rest[rest.find('>')? + 1..];
    let end = body.find("</script>")?;
    serde_json::from_str(&body[..end]).ok()
}

/// Whether a route failed: a collision, or a CAV that did not complete its route.
pub fn failed(r: &EpisodeResult) -> bool {
    r.collisions > 0 || r.cavs.iter().any(|c| c.outcome.status != RouteStatus::Completed)
}

/// Copies the replay pages of `from` (benchmark directories, e.g. shards) into `to`'s; a page
/// already there is kept. Returns how many were copied.
pub fn copy_replays(from: &[std::path::PathBuf], to: &std::path::Path) -> std::io::Result<usize> {
    let target = replays_dir(to);
    let mut copied = 0;
    for d in from {
        let Ok(entries) = std::fs::read_dir(replays_dir(d)) else { continue };
        std::fs::create_dir_all(&target)?;
        for e in entries {
            let e = e?;
            let dest = target.join(e.file_name());
            if e.file_name().to_string_lossy().ends_with(".html") && e.file_type()?.is_file() && !dest.exists() {
                std::fs::copy(e.path(), &dest)?;
                copied += 1;
            }
        }
    }
    Ok(copied)
}

/// The directory of a benchmark directory's replays.
pub fn replays_dir(bench_dir: &std::path::Path) -> std::path::PathBuf {
    bench_dir.join("replays")
}

/// Writes the replay of a test into `replays/` of a benchmark directory; returns its path. The
/// page is written beside and renamed into place, so a killed run leaves no half-written page
/// (it is not synced to disk: a replay can always be made again with `colmin render`, and
/// syncing hundreds of them would slow a benchmark down).
pub fn write_replay(
    bench_dir: &std::path::Path,
    key: &TestKey,
    scenario: &Scenario,
    result: &EpisodeResult,
    trace: &Trace,
) -> Result<std::path::PathBuf, colmin_bench::results::ResultsError> {
    let dir = replays_dir(bench_dir);
    std::fs::create_dir_all(&dir)
        .map_err(|source| colmin_bench::results::ResultsError::Io { path: dir.display().to_string(), source })?;
    let path = dir.join(file_name(key));
    let page = html(&ReplayData::new(scenario, result, trace));
    let tmp = path.with_extension("html.tmp");
    let io = |p: &std::path::Path| {
        let path = p.display().to_string();
        move |source| colmin_bench::results::ResultsError::Io { path, source }
    };
    std::fs::write(&tmp, page.as_bytes()).map_err(io(&tmp))?;
    std::fs::rename(&tmp, &path).map_err(io(&path))?;
    Ok(path)
}
