//! Road maps built from lanes: centre-line polylines with a width, successors and predecessors,
//! lane-change neighbours, junction connector lanes, and the conflict zones where connector lanes
//! cross or merge. A uniform grid over lane segments answers "which lanes are at this point"
//! without scanning the map.

use crate::geometry::{Polyline, Projection, Vec2};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// Index of a lane in its [`Map`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct LaneId(pub u32);

/// The manoeuvre a junction connector lane performs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Turn {
    Straight,
    Left,
    Right,
    /// A ramp or lane joining another lane.
    Merge,
}

impl Turn {
    /// The name used in scenario files.
    pub fn as_str(self) -> &'static str {
        match self {
            Turn::Straight => "straight",
            Turn::Left => "left",
            Turn::Right => "right",
            Turn::Merge => "merge",
        }
    }
}

/// One lane: a directed centre line with a width and its topology.
#[derive(Debug, Clone, PartialEq)]
pub struct Lane {
    pub id: LaneId,
    /// The name scenario files use, e.g. `s_in_0` or `s_in_0>n_out_0`.
    pub name: String,
    pub center: Polyline,
    pub width: f64,
    pub successors: Vec<LaneId>,
    pub predecessors: Vec<LaneId>,
    /// The neighbour a lane change to the left reaches (same direction, parallel, same arc length).
    pub left: Option<LaneId>,
    pub right: Option<LaneId>,
    /// `Some` for a junction connector lane (or a ramp's merging section).
    pub connector: Option<Turn>,
    /// The centre line is one straight line (lets the simulator skip path look-ups).
    pub straight: bool,
}

impl Lane {
    pub fn length(&self) -> f64 {
        self.center.length()
    }
}

/// Where two connector lanes cross or merge: the arc-length interval each one spends in it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConflictZone {
    pub a: LaneId,
    pub a_s: (f64, f64),
    pub b: LaneId,
    pub b_s: (f64, f64),
    /// True where the two lanes share a successor (merge), false where they cross.
    pub merge: bool,
    /// Middle of the zone on each lane.
    pub a_center: Vec2,
    pub b_center: Vec2,
}

/// A path for pedestrians or cyclists (a crosswalk, a kerb-side cycle track).
#[derive(Debug, Clone, PartialEq)]
pub struct WalkPath {
    pub path: Polyline,
    /// Whether the path crosses a carriageway (pedestrians wait at its start unless reckless).
    pub crossing: bool,
}

/// A road map: lanes, their conflict zones, walk and cycle paths, and a spatial index.
#[derive(Debug, Clone)]
pub struct Map {
    /// The builder that made it, for display.
    pub builder: String,
    lanes: Vec<Lane>,
    by_name: HashMap<String, LaneId>,
    zones: Vec<ConflictZone>,
    /// Zones by lane, for cheap look-up from a lane.
    zones_of: Vec<Vec<usize>>,
    pub crosswalks: Vec<WalkPath>,
    pub cycle_paths: Vec<WalkPath>,
    /// Where reckless pedestrians may cross anywhere: carriageway segments (start, end) across the road.
    pub reckless_crossings: Vec<(Vec2, Vec2)>,
    /// Junction areas as axis-aligned boxes (min, max): where connector lanes run. As in CARLA's
    /// leaderboard, driving outside the route's lanes is not checked inside a junction.
    pub junctions: Vec<(Vec2, Vec2)>,
    index: LaneIndex,
}

/// Distance between centre lines under which two connector lanes are in conflict: two 2.1 m
/// wide cars side by side touch below 2.1 m; a margin for heading makes it 2.6 m.
const CONFLICT_CENTER_DIST: f64 = 2.6;
/// Padding of a conflict zone along each lane: half a car length.
const CONFLICT_PAD: f64 = 2.5;

/// The widest margin [`Map::lanes_within`] answers for (the index's padding).
pub const MAX_LANE_MARGIN: f64 = 1.5;

/// A lane under construction, before ids are resolved.
#[derive(Debug, Clone)]
pub struct LaneSpec {
    pub name: String,
    pub points: Vec<Vec2>,
    pub width: f64,
    pub successors: Vec<String>,
    pub left: Option<String>,
    pub right: Option<String>,
    pub connector: Option<Turn>,
}

/// Errors building a map from lane specs.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MapError {
    #[error("lane `{0}` has fewer than two distinct points")]
    DegenerateLane(String),
    #[error("lane `{0}` is defined twice")]
    DuplicateLane(String),
    #[error("lane `{lane}` refers to unknown lane `{other}`")]
    UnknownLane { lane: String, other: String },
    #[error("map parameter `{0}`: {1}")]
    BadParameter(&'static str, String),
}

impl Map {
    /// Builds a map from lane specs: resolves names, links predecessors, finds conflict zones and
    /// builds the lane index.
    pub fn from_specs(
        builder: &str,
        specs: Vec<LaneSpec>,
        crosswalks: Vec<WalkPath>,
        cycle_paths: Vec<WalkPath>,
        reckless_crossings: Vec<(Vec2, Vec2)>,
    ) -> Result<Map, MapError> {
        let mut by_name = HashMap::new();
        for (i, s) in specs.iter().enumerate() {
            if by_name.insert(s.name.clone(), LaneId(i as u32)).is_some() {
                return Err(MapError::DuplicateLane(s.name.clone()));
            }
        }
        let resolve = |lane: &str, other: &str| {
            by_name
                .get(other)
                .copied()
                .ok_or_else(|| MapError::UnknownLane { lane: lane.to_string(), other: other.to_string() })
        };
        let mut lanes = Vec::with_capacity(specs.len());
        for (i, s) in specs.iter().enumerate() {
            let center = Polyline::new(s.points.clone()).ok_or_else(|| MapError::DegenerateLane(s.name.clone()))?;
            let d0 = center.direction_at(0.0);
            let straight = center.points().windows(2).all(|w| (w[1] - w[0]).normalized().cross(d0).abs() < 1e-9);
            let successors = s.successors.iter().map(|o| resolve(&s.name, o)).collect::<Result<Vec<_>, _>>()?;
            let left = s.left.as_deref().map(|o| resolve(&s.name, o)).transpose()?;
            let right = s.right.as_deref().map(|o| resolve(&s.name, o)).transpose()?;
            lanes.push(Lane {
                id: LaneId(i as u32),
                name: s.name.clone(),
                center,
                width: s.width,
                successors,
                predecessors: Vec::new(),
                left,
                right,
                connector: s.connector,
                straight,
            });
        }
        for i in 0..lanes.len() {
            for k in 0..lanes[i].successors.len() {
                let succ = lanes[i].successors[k];
                lanes[succ.0 as usize].predecessors.push(LaneId(i as u32));
            }
        }
        let zones = find_conflict_zones(&lanes);
        let mut zones_of = vec![Vec::new(); lanes.len()];
        for (zi, z) in zones.iter().enumerate() {
            zones_of[z.a.0 as usize].push(zi);
            zones_of[z.b.0 as usize].push(zi);
        }
        let index = LaneIndex::build(&lanes);
        Ok(Map {
            builder: builder.to_string(),
            lanes,
            by_name,
            zones,
            zones_of,
            crosswalks,
            cycle_paths,
            reckless_crossings,
            junctions: Vec::new(),
            index,
        })
    }

    pub fn lanes(&self) -> &[Lane] {
        &self.lanes
    }
    pub fn lane(&self, id: LaneId) -> &Lane {
        &self.lanes[id.0 as usize]
    }
    /// The lane with this name, if any.
    pub fn lane_by_name(&self, name: &str) -> Option<&Lane> {
        self.by_name.get(name).map(|id| self.lane(*id))
    }
    pub fn conflict_zones(&self) -> &[ConflictZone] {
        &self.zones
    }
    /// The conflict zones a lane takes part in.
    pub fn zones_of(&self, lane: LaneId) -> impl Iterator<Item = &ConflictZone> {
        self.zones_of[lane.0 as usize].iter().map(move |&i| &self.zones[i])
    }
    /// The lanes whose area (within half the width of the centre line) contains `p`, with the
    /// projection of `p` on each.
    pub fn lanes_at(&self, p: Vec2) -> impl Iterator<Item = (LaneId, Projection)> + '_ {
        self.lanes_within(p, 0.0)
    }
    /// As [`lanes_at`](Self::lanes_at), with each lane's area grown by `margin` metres on both
    /// sides (at most [`MAX_LANE_MARGIN`]).
    pub fn lanes_within(&self, p: Vec2, margin: f64) -> impl Iterator<Item = (LaneId, Projection)> + '_ {
        let margin = margin.clamp(0.0, MAX_LANE_MARGIN);
        self.index.candidates(p).filter_map(move |(lane, from, to)| {
            let l = &self.lanes[lane as usize];
            let pr = l.center.project_window(p, from, to);
            let foot = l.center.point_at(pr.s);
            // Inside: within half the width (plus margin) of the foot point, not past the ends.
            (foot.dist(p) <= l.width / 2.0 + margin + 1e-9).then_some((LaneId(lane), pr))
        })
    }
    /// The lane nearest to `p` among those within `radius` of it, preferring one whose direction
    /// matches `heading` (within 60 degrees) when one is given.
    pub fn nearest_lane(&self, p: Vec2, heading: Option<f64>) -> Option<(LaneId, Projection)> {
        let mut best: Option<(f64, LaneId, Projection)> = None;
        for (lane, from, to) in self.index.candidates(p) {
            let l = &self.lanes[lane as usize];
            let pr = l.center.project_window(p, from, to);
            let mut cost = l.center.point_at(pr.s).dist(p);
            if let Some(h) = heading {
                let dh = crate::geometry::wrap_angle(l.center.heading_at(pr.s) - h).abs();
                if dh > std::f64::consts::FRAC_PI_3 {
                    cost += 100.0;
                }
            }
            if best.as_ref().is_none_or(|b| cost < b.0) {
                best = Some((cost, LaneId(lane), pr));
            }
        }
        best.map(|(_, id, pr)| (id, pr))
    }
    /// Whether `p` lies inside a junction area.
    pub fn in_junction(&self, p: Vec2) -> bool {
        self.junctions.iter().any(|(a, b)| p.x >= a.x && p.x <= b.x && p.y >= a.y && p.y <= b.y)
    }
    /// Axis-aligned bounds of all lanes: (min, max).
    pub fn bounds(&self) -> (Vec2, Vec2) {
        (self.index.min, self.index.max)
    }
}

fn find_conflict_zones(lanes: &[Lane]) -> Vec<ConflictZone> {
    let step = 0.5;
    let samples: Vec<Vec<(f64, Vec2)>> = lanes
        .iter()
        .map(|l| {
            if l.connector.is_none()
                && !lanes
                    .iter()
                    .any(|o| o.connector == Some(Turn::Merge) && o.successors.iter().any(|s| l.successors.contains(s)))
            {
                return Vec::new();
            }
            let n = (l.length() / step).ceil().max(1.0) as usize;
            (0..=n)
                .map(|k| {
                    let s = l.length() * k as f64 / n as f64;
                    (s, l.center.point_at(s))
                })
                .collect()
        })
        .collect();
    let mut zones = Vec::new();
    for i in 0..lanes.len() {
        for j in i + 1..lanes.len() {
            let (a, b) = (&lanes[i], &lanes[j]);
            if samples[i].is_empty() || samples[j].is_empty() {
                continue;
            }
            if a.connector.is_none() && b.connector.is_none() {
                continue;
            }
            // Lanes that follow one another, or fan out from one lane, are not in conflict: their
            // vehicles queue behind each other.
            if a.successors.contains(&b.id) || b.successors.contains(&a.id) {
                continue;
            }
            if a.predecessors.iter().any(|p| b.predecessors.contains(p)) {
                continue;
            }
            let mut ra = (f64::INFINITY, f64::NEG_INFINITY);
            let mut rb = (f64::INFINITY, f64::NEG_INFINITY);
            let lim = CONFLICT_CENTER_DIST * CONFLICT_CENTER_DIST;
            for &(sa, pa) in &samples[i] {
                for &(sb, pb) in &samples[j] {
                    if pa.dist_sq(pb) < lim {
                        ra = (ra.0.min(sa), ra.1.max(sa));
                        rb = (rb.0.min(sb), rb.1.max(sb));
                    }
                }
            }
            if ra.0.is_finite() {
                let merge = a.successors.iter().any(|s| b.successors.contains(s));
                let a_s = ((ra.0 - CONFLICT_PAD).max(0.0), (ra.1 + CONFLICT_PAD).min(a.length()));
                let b_s = ((rb.0 - CONFLICT_PAD).max(0.0), (rb.1 + CONFLICT_PAD).min(b.length()));
                zones.push(ConflictZone {
                    a: a.id,
                    a_s,
                    b: b.id,
                    b_s,
                    merge,
                    a_center: a.center.point_at(0.5 * (a_s.0 + a_s.1)),
                    b_center: b.center.point_at(0.5 * (b_s.0 + b_s.1)),
                });
            }
        }
    }
    zones
}

/// A uniform grid over lane segments (each segment's box grown by half the lane width).
#[derive(Debug, Clone)]
struct LaneIndex {
    min: Vec2,
    max: Vec2,
    cell: f64,
    nx: usize,
    ny: usize,
    /// Cell -> (lane, segment) entries, flattened with offsets.
    offsets: Vec<u32>,
    entries: Vec<(u32, usize, usize)>,
}

impl LaneIndex {
    const CELL: f64 = 8.0;

    fn build(lanes: &[Lane]) -> LaneIndex {
        let mut min = Vec2::new(f64::INFINITY, f64::INFINITY);
        let mut max = Vec2::new(f64::NEG_INFINITY, f64::NEG_INFINITY);
        for l in lanes {
            for p in l.center.points() {
                let r = l.width + MAX_LANE_MARGIN;
                min = Vec2::new(min.x.min(p.x - r), min.y.min(p.y - r));
                max = Vec2::new(max.x.max(p.x + r), max.y.max(p.y + r));
            }
        }
        if !min.is_finite() {
            min = Vec2::default();
            max = Vec2::new(1.0, 1.0);
        }
        let cell = Self::CELL;
        let nx = (((max.x - min.x) / cell).ceil() as usize).max(1);
        let ny = (((max.y - min.y) / cell).ceil() as usize).max(1);
        // Per cell, per lane: the range of that lane's segments touching the cell.
        let mut buckets: Vec<Vec<(u32, usize, usize)>> = vec![Vec::new(); nx * ny];
        for (li, l) in lanes.iter().enumerate() {
            let pts = l.center.points();
            let r = l.width / 2.0 + MAX_LANE_MARGIN;
            for (si, w) in pts.windows(2).enumerate() {
                let x0 = ((w[0].x.min(w[1].x) - r - min.x) / cell).floor().max(0.0) as usize;
                let x1 = (((w[0].x.max(w[1].x) + r - min.x) / cell).floor() as usize).min(nx - 1);
                let y0 = ((w[0].y.min(w[1].y) - r - min.y) / cell).floor().max(0.0) as usize;
                let y1 = (((w[0].y.max(w[1].y) + r - min.y) / cell).floor() as usize).min(ny - 1);
                for cy in y0..=y1 {
                    for cx in x0..=x1 {
                        let b = &mut buckets[cy * nx + cx];
                        match b.iter_mut().find(|e| e.0 == li as u32) {
                            Some(e) => {
                                e.1 = e.1.min(si);
                                e.2 = e.2.max(si + 1);
                            }
                            None => b.push((li as u32, si, si + 1)),
                        }
                    }
                }
            }
        }
        let mut offsets = Vec::with_capacity(nx * ny + 1);
        let mut entries = Vec::new();
        offsets.push(0);
        for b in buckets {
            entries.extend(b);
            offsets.push(entries.len() as u32);
        }
        LaneIndex { min, max, cell, nx, ny, offsets, entries }
    }

    /// (lane, first segment, end segment) of the lanes near `p`.
    fn candidates(&self, p: Vec2) -> impl Iterator<Item = (u32, usize, usize)> + '_ {
        let cx = ((p.x - self.min.x) / self.cell).floor();
        let cy = ((p.y - self.min.y) / self.cell).floor();
        let range = if cx < 0.0 || cy < 0.0 || cx >= self.nx as f64 || cy >= self.ny as f64 {
            0..0
        } else {
            let c = cy as usize * self.nx + cx as usize;
            self.offsets[c] as usize..self.offsets[c + 1] as usize
        };
        self.entries[range].iter().copied()
    }
}
