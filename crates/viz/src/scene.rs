//! Still and moving pictures of an episode, for papers and slides: the frame at a time as an SVG
//! document ([`svg`]), as PNG ([`png`]), and the episode as an animated GIF ([`gif()`]). They draw
//! from the replay's own data ([`ReplayData`]) and interpolate it as the replay page does
//! ([`state_at`]), with the same colours ([`crate::palette`]).

use crate::palette;
use crate::raster::{self, GifWriter, RasterError};
use crate::replay::{intent_of, ActorData, ReplayData};
use colmin_sim::ActorKind;
use resvg::tiny_skia::Pixmap;
use std::fmt::Write;

/// An actor's interpolated pose, metres and radians.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub id: u32,
    pub x: f64,
    pub y: f64,
    pub heading: f64,
    pub speed: f64,
}

/// A CAV's decision as recorded at the last control step.
#[derive(Debug, Clone, PartialEq)]
pub struct CavView {
    pub cav: usize,
    pub intent: colmin_drive::SpeedIntent,
    pub own: colmin_drive::SpeedIntent,
    pub negotiated: bool,
    /// The emergency-braking layer braked it at that control step.
    pub aeb: bool,
    /// Planned waypoints, metres.
    pub plan: Vec<(f64, f64)>,
}

/// The scene at a time.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SceneState {
    /// Index of the recorded frame at or before the time (None: no frames).
    pub frame: Option<usize>,
    pub actors: Vec<Pose>,
    pub cavs: Vec<CavView>,
    /// Conflict links: CAV indices and pair safety.
    pub links: Vec<(usize, usize, f64)>,
}

fn wrap(mut a: f64) -> f64 {
    while a > std::f64::consts::PI {
        a -= 2.0 * std::f64::consts::PI;
    }
    while a < -std::f64::consts::PI {
        a += 2.0 * std::f64::consts::PI;
    }
    a
}

/// The scene at `t` seconds: actors interpolated between the recorded frames around `t`, the
/// CAVs' decisions and conflict links as recorded at the earlier one (the replay page's rule).
pub fn state_at(data: &ReplayData, t: f64) -> SceneState {
    let frames = &data.frames;
    if frames.is_empty() {
        return SceneState::default();
    }
    let ms = t * 1000.0;
    let i = frames.partition_point(|f| (f.t as f64) <= ms + 1e-6).saturating_sub(1);
    let (f0, f1) = (&frames[i], &frames[(i + 1).min(frames.len() - 1)]);
    let u = if f1.t > f0.t { ((ms - f0.t as f64) / (f1.t - f0.t) as f64).clamp(0.0, 1.0) } else { 0.0 };
    let decode = |a: &[i32]| Pose {
        id: a[0] as u32,
        x: a[1] as f64 / 100.0,
        y: a[2] as f64 / 100.0,
        heading: a[3] as f64 / 1000.0,
        speed: a[4] as f64 / 100.0,
    };
    let next: Vec<Pose> = f1.a.chunks_exact(5).map(decode).collect();
    let actors =
        f0.a.chunks_exact(5)
            .map(|c| {
                let p = decode(c);
                match next.iter().find(|n| n.id == p.id) {
                    Some(n) if u > 0.0 => Pose {
                        id: p.id,
                        x: p.x + (n.x - p.x) * u,
                        y: p.y + (n.y - p.y) * u,
                        heading: p.heading + wrap(n.heading - p.heading) * u,
                        speed: p.speed + (n.speed - p.speed) * u,
                    },
                    _ => p,
                }
            })
            .collect();
    let cavs =
        f0.c.chunks_exact(4)
            .enumerate()
            .map(|(j, c)| CavView {
                cav: c[0].max(0) as usize,
                intent: intent_of(c[1]),
                own: intent_of(c[2]),
                negotiated: c[3] & 1 == 1,
                aeb: c[3] & 2 == 2,
                plan: f0
                    .p
                    .get(j)
                    .map(|p| p.chunks_exact(2).map(|q| (q[0] as f64 / 10.0, q[1] as f64 / 10.0)).collect())
                    .unwrap_or_default(),
            })
            .collect();
    let links =
        f0.l.chunks_exact(3).map(|l| (l[0].max(0) as usize, l[1].max(0) as usize, l[2] as f64 / 1000.0)).collect();
    SceneState { frame: Some(i), actors, cavs, links }
}

/// What a picture shows.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneOptions {
    /// Width of the picture, pixels (its height follows the view's shape).
    pub width: u32,
    /// The world area shown, metres (min x, min y, max x, max y); None: around the CAVs' routes.
    pub view: Option<[f64; 4]>,
    /// A title line (episode, time) above the map.
    pub title: bool,
    /// A legend of the colours below it.
    pub legend: bool,
}

impl Default for SceneOptions {
    fn default() -> Self {
        SceneOptions { width: 900, view: None, title: true, legend: true }
    }
}

const TITLE_H: f64 = 28.0;
const LEGEND_H: f64 = 24.0;

/// The legend's items (x, colour, label) in rows that fit `width` pixels.
fn legend_layout(width: u32) -> Vec<Vec<(f64, &'static str, &'static str)>> {
    let items = colmin_drive::SpeedIntent::ALL.map(|i| (palette::intent(i), i.as_str())).into_iter().chain([
        (palette::VEHICLE, "vehicle"),
        (palette::PEDESTRIAN, "pedestrian"),
        (palette::CYCLIST, "cyclist"),
        (palette::CONFLICT, "conflict"),
        (palette::COLLISION, "collision"),
    ]);
    let mut rows: Vec<Vec<(f64, &str, &str)>> = vec![Vec::new()];
    let mut x = 8.0;
    for (colour, label) in items {
        // DejaVu Sans at 11 px: about 7.5 px a character for these words.
        let item_w = 26.0 + 7.5 * label.len() as f64;
        if x + item_w > width as f64 && x > 8.0 {
            rows.push(Vec::new());
            x = 8.0;
        }
        if let Some(row) = rows.last_mut() {
            row.push((x, colour, label));
        }
        x += item_w;
    }
    rows
}

struct Frame {
    x0: f64,
    y1: f64,
    scale: f64,
    top: f64,
}

impl Frame {
    fn x(&self, x: f64) -> f64 {
        (x - self.x0) * self.scale
    }
    fn y(&self, y: f64) -> f64 {
        self.top + (self.y1 - y) * self.scale
    }
}

fn points(out: &mut String, f: &Frame, flat: &[i32], div: f64) {
    for (k, q) in flat.chunks_exact(2).enumerate() {
        let _ =
            write!(out, "{}{:.1},{:.1}", if k == 0 { "" } else { " " }, f.x(q[0] as f64 / div), f.y(q[1] as f64 / div));
    }
}

/// Where a picture's parts go.
struct Layout {
    w: u32,
    h: u32,
    /// The world area shown, metres.
    view: [f64; 4],
    /// Top of the map area and its height, pixels.
    top: f64,
    map_h: f64,
    legend: Vec<Vec<(f64, &'static str, &'static str)>>,
}

fn layout(data: &ReplayData, opts: &SceneOptions) -> Layout {
    let view = opts.view.unwrap_or_else(|| data.map.focus.map(|c| c as f64 / 100.0));
    let (bw, bh) = ((view[2] - view[0]).max(1.0), (view[3] - view[1]).max(1.0));
    let w = opts.width.clamp(64, raster::MAX_SIDE);
    let map_h = (w as f64 * bh / bw).round().clamp(64.0, raster::MAX_SIDE as f64 - 60.0);
    let legend = if opts.legend { legend_layout(w) } else { Vec::new() };
    let top = if opts.title { TITLE_H } else { 0.0 };
    let h = (top + map_h + LEGEND_H * legend.len() as f64) as u32;
    Layout { w, h, view, top, map_h, legend }
}

/// Pixel size of a picture with these options, and the world area it shows (metres).
pub fn size(data: &ReplayData, opts: &SceneOptions) -> (u32, u32, [f64; 4]) {
    let l = layout(data, opts);
    (l.w, l.h, l.view)
}

/// Where the parts of a picture go, in pixels.
struct Geometry {
    w: u32,
    h: u32,
    top: f64,
    map_h: f64,
    scale: f64,
    f: Frame,
    legend: Vec<Vec<(f64, &'static str, &'static str)>>,
}

fn geometry(data: &ReplayData, opts: &SceneOptions) -> Geometry {
    let Layout { w, h, view: v, top, map_h, legend } = layout(data, opts);
    let scale = (w as f64 / (v[2] - v[0]).max(1.0)).min(map_h / (v[3] - v[1]).max(1.0));
    // Centre the view in the map area.
    let cx = (v[0] + v[2]) / 2.0;
    let cy = (v[1] + v[3]) / 2.0;
    let f = Frame { x0: cx - w as f64 / 2.0 / scale, y1: cy + map_h / 2.0 / scale, scale, top };
    Geometry { w, h, top, map_h, scale, f, legend }
}

/// The document's start: its size, a white page (unless `page` is false: an overlay) and the map
/// area's clip, then the clipped group opened.
fn open_svg(s: &mut String, g: &Geometry, page: bool) {
    let (w, h, top, map_h) = (g.w, g.h, g.top, g.map_h);
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="DejaVu Sans, sans-serif">"#
    );
    if page {
        let _ = write!(s, r##"<rect width="{w}" height="{h}" fill="#ffffff"/>"##);
    }
    let _ = write!(
        s,
        r#"<defs><clipPath id="map"><rect x="0" y="{top}" width="{w}" height="{map_h:.1}"/></clipPath></defs>"#
    );
    s.push_str(r#"<g clip-path="url(#map)">"#);
}

/// What does not change over an episode, inside the map's clip: the background, junctions,
/// lanes, cycle paths, crosswalks, lane lines and the CAVs' routes.
fn map_layer(s: &mut String, data: &ReplayData, g: &Geometry) {
    let (f, scale) = (&g.f, g.scale);
    let _ = write!(
        s,
        r#"<rect x="0" y="{}" width="{}" height="{:.1}" fill="{}"/>"#,
        g.top,
        g.w,
        g.map_h,
        palette::BACKGROUND
    );
    for j in &data.map.junctions {
        let (x0, y0, x1, y1) =
            (f.x(j[0] as f64 / 100.0), f.y(j[3] as f64 / 100.0), f.x(j[2] as f64 / 100.0), f.y(j[1] as f64 / 100.0));
        let _ = write!(
            s,
            r#"<rect x="{x0:.1}" y="{y0:.1}" width="{:.1}" height="{:.1}" fill="{}"/>"#,
            x1 - x0,
            y1 - y0,
            palette::JUNCTION
        );
    }
    for l in &data.map.lanes {
        let _ = write!(
            s,
            r#"<polyline fill="none" stroke="{}" stroke-width="{:.1}" stroke-linejoin="round" points=""#,
            palette::ROAD,
            (l.w as f64 / 100.0 * scale).max(1.0)
        );
        points(s, f, &l.p, 100.0);
        s.push_str(r#""/>"#);
    }
    for p in &data.map.cycle_paths {
        let _ = write!(
            s,
            r#"<polyline fill="none" stroke="{}" stroke-width="{:.1}" points=""#,
            palette::CYCLE_PATH,
            (1.5 * scale).max(1.0)
        );
        points(s, f, p, 100.0);
        s.push_str(r#""/>"#);
    }
    for p in &data.map.crosswalks {
        let d = 0.5 * scale;
        let _ = write!(
            s,
            r#"<polyline fill="none" stroke="{}" stroke-width="{:.1}" stroke-dasharray="{d:.1} {d:.1}" points=""#,
            palette::CROSSWALK,
            (3.0 * scale).max(1.0)
        );
        points(s, f, p, 100.0);
        s.push_str(r#""/>"#);
    }
    for l in &data.map.lanes {
        let dash = if l.j { r#" stroke-dasharray="4 4""# } else { "" };
        let _ = write!(s, r#"<polyline fill="none" stroke="{}" stroke-width="1"{dash} points=""#, palette::LANE_LINE);
        points(s, f, &l.p, 100.0);
        s.push_str(r#""/>"#);
    }
    for r in &data.map.routes {
        s.push_str(r##"<polyline fill="none" stroke="#000000" stroke-opacity="0.35" stroke-width="1.5" stroke-dasharray="2 4" points=""##);
        points(s, f, r, 10.0);
        s.push_str(r#""/>"#);
    }
}

/// What moves, inside the map's clip: the plans, conflict links, actors and collisions at `t`.
fn overlay_layer(s: &mut String, data: &ReplayData, g: &Geometry, t: f64) {
    let st = state_at(data, t);
    plans(s, &g.f, &st);
    conflict_links(s, data, &g.f, &st);
    for p in &st.actors {
        let Some(a) = data.actors.iter().find(|a| a.id == p.id) else { continue };
        actor(s, data, g, &st, a, p);
    }
    collisions(s, data, g, t);
}

/// Each driving CAV's planned waypoints, in the colour of its intent.
fn plans(s: &mut String, f: &Frame, st: &SceneState) {
    for c in &st.cavs {
        let col = palette::intent(c.intent);
        let _ = write!(s, r#"<polyline fill="none" stroke="{col}" stroke-width="2" points=""#);
        for (k, (x, y)) in c.plan.iter().enumerate() {
            let _ = write!(s, "{}{:.1},{:.1}", if k == 0 { "" } else { " " }, f.x(*x), f.y(*y));
        }
        s.push_str(r#""/>"#);
        for (x, y) in &c.plan {
            let _ = write!(s, r#"<circle cx="{:.1}" cy="{:.1}" r="2.5" fill="{col}"/>"#, f.x(*x), f.y(*y));
        }
    }
}

/// A dashed line between the CAVs of each conflict link, labelled with the pair's safety.
fn conflict_links(s: &mut String, data: &ReplayData, f: &Frame, st: &SceneState) {
    let cav_pose = |k: usize| -> Option<&Pose> {
        let name = data.meta.cavs.get(k)?.name.as_str();
        let a = data.actors.iter().find(|a| a.kind == ActorKind::Cav && a.name == name)?;
        st.actors.iter().find(|p| p.id == a.id)
    };
    for &(a, b, safety) in &st.links {
        if let (Some(pa), Some(pb)) = (cav_pose(a), cav_pose(b)) {
            let _ = write!(
                s,
                r#"<line x1="{:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="{c}" stroke-width="2" stroke-dasharray="6 4"/><text x="{:.1}" y="{:.1}" font-size="11" fill="{c}">S {safety:.2}</text>"#,
                f.x(pa.x),
                f.y(pa.y),
                f.x(pb.x),
                f.y(pb.y),
                (f.x(pa.x) + f.x(pb.x)) / 2.0 + 4.0,
                (f.y(pa.y) + f.y(pb.y)) / 2.0 - 4.0,
                c = palette::CONFLICT
            );
        }
    }
}

/// One actor at pose `p`: a pedestrian as a dot; a vehicle as its footprint with a line across
/// its front, a CAV in the colour of its intent and labelled with its name (and ⇄ while a
/// negotiated plan holds it, AEB while emergency braking does).
fn actor(s: &mut String, data: &ReplayData, g: &Geometry, st: &SceneState, a: &ActorData, p: &Pose) {
    let (f, scale) = (&g.f, g.scale);
    let (x, y) = (f.x(p.x), f.y(p.y));
    if a.kind == ActorKind::Pedestrian {
        let _ = write!(
            s,
            r#"<circle cx="{x:.1}" cy="{y:.1}" r="{:.1}" fill="{}"/>"#,
            (0.4 * scale).max(3.0),
            palette::PEDESTRIAN
        );
        return;
    }
    let cav = (a.kind == ActorKind::Cav)
        .then(|| data.meta.cavs.iter().position(|c| c.name == a.name))
        .flatten()
        .and_then(|k| st.cavs.iter().find(|c| c.cav == k));
    let fill = match a.kind {
        ActorKind::Cav => palette::intent(cav.map_or(colmin_drive::SpeedIntent::Stop, |c| c.intent)),
        ActorKind::Cyclist => palette::CYCLIST,
        ActorKind::Static => palette::STATIC,
        _ => palette::VEHICLE,
    };
    let (l, wd) = ((a.l as f64 / 100.0 * scale).max(3.0), (a.w as f64 / 100.0 * scale).max(2.0));
    let front = l / 2.0 - (l / 4.0).min(4.0);
    let _ = write!(
        s,
        r##"<g transform="translate({x:.1} {y:.1}) rotate({:.1})"><rect x="{:.1}" y="{:.1}" width="{l:.1}" height="{wd:.1}" fill="{fill}" stroke="#111111" stroke-width="1"/><line x1="{front:.1}" y1="{:.1}" x2="{front:.1}" y2="{:.1}" stroke="#111111" stroke-width="1"/></g>"##,
        -p.heading.to_degrees(),
        -l / 2.0,
        -wd / 2.0,
        -wd / 2.0,
        wd / 2.0
    );
    if a.kind == ActorKind::Cav {
        let mut mark = if cav.is_some_and(|c| c.negotiated) { " \u{21c4}" } else { "" }.to_string();
        if cav.is_some_and(|c| c.aeb) {
            mark.push_str(" AEB");
        }
        let _ = write!(
            s,
            r#"<text x="{:.1}" y="{:.1}" font-size="12" font-weight="bold" fill="{}">{}{mark}</text>"#,
            x + 8.0,
            y - 8.0,
            palette::TEXT,
            crate::replay::escape(&a.name)
        );
    }
}

/// A crossed circle at every collision up to `t`, larger in the second after it.
fn collisions(s: &mut String, data: &ReplayData, g: &Geometry, t: f64) {
    let (f, scale) = (&g.f, g.scale);
    for c in data.collisions.iter().filter(|c| c.t <= t + 1e-9) {
        let (x, y) = (f.x(c.x), f.y(c.y));
        let r = (1.5 * scale).max(7.0) * if t - c.t < 1.0 { 1.6 } else { 1.0 };
        let q = r * 0.5;
        let _ = write!(
            s,
            r##"<circle cx="{x:.1}" cy="{y:.1}" r="{r:.1}" fill="{}" stroke="#000000" stroke-width="2"/><path d="M{:.1} {:.1}L{:.1} {:.1}M{:.1} {:.1}L{:.1} {:.1}" stroke="#000000" stroke-width="2"/>"##,
            palette::COLLISION,
            x - q,
            y - q,
            x + q,
            y + q,
            x + q,
            y - q,
            x - q,
            y + q
        );
    }
}

/// The title line at `t`, above the map.
fn title(s: &mut String, data: &ReplayData, g: &Geometry, t: f64) {
    let w = g.w;
    {
        let m = &data.meta;
        let rest = format!(" · t = {t:.1} s · DS {:.1} · {} collision(s)", m.ds, m.collisions);
        // Smaller type where the line would not fit (about 0.62 em a character).
        let chars = (data.title().chars().count() + rest.chars().count()) as f64;
        let size = (w as f64 - 16.0) / (0.62 * chars.max(1.0));
        let _ = write!(
            s,
            r#"<text x="8" y="19" font-size="{:.1}" fill="{}"><tspan font-weight="bold">{}</tspan>{}</text>"#,
            size.clamp(8.0, 14.0),
            palette::TEXT,
            crate::replay::escape(&data.title()),
            crate::replay::escape(&rest)
        );
    }
}

/// The legend, below the map.
fn legend(s: &mut String, g: &Geometry) {
    let (h, legend) = (g.h, &g.legend);
    if !legend.is_empty() {
        let y0 = h as f64 - LEGEND_H * legend.len() as f64 + 7.0;
        for (r, row) in legend.iter().enumerate() {
            let y = y0 + r as f64 * LEGEND_H;
            for &(x, colour, label) in row {
                let _ = write!(
                    s,
                    r##"<rect x="{x:.1}" y="{y:.1}" width="11" height="11" fill="{colour}" stroke="#333333"/><text x="{:.1}" y="{:.1}" font-size="11" fill="{}">{label}</text>"##,
                    x + 15.0,
                    y + 10.0,
                    palette::TEXT
                );
            }
        }
    }
}

/// The frame at `t` seconds as an SVG document.
pub fn svg(data: &ReplayData, t: f64, opts: &SceneOptions) -> String {
    let g = geometry(data, opts);
    let mut s = String::with_capacity(64 * 1024);
    open_svg(&mut s, &g, true);
    map_layer(&mut s, data, &g);
    overlay_layer(&mut s, data, &g, t);
    s.push_str("</g>");
    if opts.title {
        title(&mut s, data, &g, t);
    }
    legend(&mut s, &g);
    s.push_str("</svg>");
    s
}

/// The parts of [`svg`] that do not change over the episode (page, map, legend), as a document.
fn static_svg(data: &ReplayData, g: &Geometry) -> String {
    let mut s = String::with_capacity(64 * 1024);
    open_svg(&mut s, g, true);
    map_layer(&mut s, data, g);
    s.push_str("</g>");
    legend(&mut s, g);
    s.push_str("</svg>");
    s
}

/// The parts of [`svg`] at `t` that change (plans, links, actors, collisions, title), as a
/// transparent document to draw over [`static_svg`].
fn overlay_svg(data: &ReplayData, g: &Geometry, t: f64, opts: &SceneOptions) -> String {
    let mut s = String::with_capacity(16 * 1024);
    open_svg(&mut s, g, false);
    overlay_layer(&mut s, data, g, t);
    s.push_str("</g>");
    if opts.title {
        title(&mut s, data, g, t);
    }
    s.push_str("</svg>");
    s
}

/// The frame at `t` drawn as [`gif()`] draws it: the overlay at `t` over the map drawn once.
/// Within a few units per channel of [`png`]'s pixels, on antialiased edges (they composite in
/// another order; tested).
pub fn layered_pixmap(data: &ReplayData, t: f64, opts: &SceneOptions) -> Result<Pixmap, RasterError> {
    let g = geometry(data, opts);
    let mut p = raster::svg_to_pixmap(&static_svg(data, &g), 1.0)?;
    raster::svg_onto(&overlay_svg(data, &g, t, opts), &mut p)?;
    Ok(p)
}

/// The frame at `t` as PNG bytes.
pub fn png(data: &ReplayData, t: f64, opts: &SceneOptions) -> Result<Vec<u8>, RasterError> {
    raster::svg_to_png(&svg(data, t, opts), 1.0)
}

/// What an animation shows.
#[derive(Debug, Clone, PartialEq)]
pub struct GifOptions {
    pub scene: SceneOptions,
    /// Frames per second of the file.
    pub fps: f64,
    /// Simulated seconds per second of the file.
    pub speed: f64,
    /// The part of the episode, seconds (None: all of it).
    pub from: Option<f64>,
    pub to: Option<f64>,
    /// At most this many frames: a longer animation is sampled more sparsely.
    pub max_frames: usize,
}

impl Default for GifOptions {
    fn default() -> Self {
        GifOptions {
            scene: SceneOptions { width: 640, ..SceneOptions::default() },
            fps: 10.0,
            speed: 2.0,
            from: None,
            to: None,
            max_frames: 600,
        }
    }
}

/// The times a GIF's frames show.
pub fn gif_times(data: &ReplayData, o: &GifOptions) -> Vec<f64> {
    let (a, b) = (o.from.unwrap_or(0.0).max(0.0), o.to.unwrap_or(f64::INFINITY).min(data.duration()));
    if b < a || b.is_nan() || !o.fps.is_finite() || o.fps <= 0.0 || !o.speed.is_finite() || o.speed <= 0.0 {
        return vec![a.min(data.duration())];
    }
    let mut step = o.speed / o.fps;
    let n = ((b - a) / step).floor() as usize + 1;
    if n > o.max_frames.max(1) {
        step = (b - a) / (o.max_frames.max(2) - 1) as f64;
    }
    let n = (((b - a) / step).floor() as usize + 1).min(o.max_frames.max(1));
    (0..n).map(|k| a + k as f64 * step).collect()
}

/// The episode as an animated GIF.
pub fn gif(data: &ReplayData, o: &GifOptions) -> Result<Vec<u8>, RasterError> {
    let times = gif_times(data, o);
    let (w, h, _) = size(data, &o.scene);
    let delay =
        if times.len() > 1 { ((times[1] - times[0]) / o.speed * 100.0).round().clamp(2.0, 65535.0) } else { 100.0 };
    let mut out = GifWriter::new(w, h, delay as u16)?;
    // The map is drawn once; each frame draws what moves over a copy of it.
    let g = geometry(data, &o.scene);
    let base = raster::svg_to_pixmap(&static_svg(data, &g), 1.0)?;
    for t in times {
        let mut frame = base.clone();
        raster::svg_onto(&overlay_svg(data, &g, t, &o.scene), &mut frame)?;
        out.push(&frame)?;
    }
    out.finish()
}
