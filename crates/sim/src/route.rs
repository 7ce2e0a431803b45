//! Routes: the lane sequence a CAV drives, built from turn and lane-change commands, with its
//! geometry as one polyline (lane changes blended smoothly between parallel lanes) and the
//! manoeuvres along it. Route progress and the distance to the route come from projecting onto
//! that polyline, tracked in a window around the last position so it costs a few segments a step.

use crate::geometry::{Polyline, Vec2};
use crate::map::{LaneId, Map, Turn};
use serde::{Deserialize, Serialize};

/// How far beyond a lane's edge a vehicle's centre may be before it counts as outside the
/// route's lanes: 1.3 m, CARLA scenario runner's `ALLOWED_OUT_DISTANCE`.
pub const ALLOWED_OUT_DISTANCE: f64 = 1.3;

/// Side of a lane change.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    Left,
    Right,
}

/// One step of a route, as written in a scenario file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged, deny_unknown_fields)]
pub enum RouteCommand {
    /// Take the connector with this turn at the next junction (`{ turn = "left" }`).
    Turn { turn: Turn },
    /// Change lane, starting `at` metres along the route from the spawn point, over `length`
    /// metres (`{ change = "right", at = 20.0 }`).
    Change {
        change: Side,
        at: f64,
        #[serde(default = "default_change_length")]
        length: f64,
    },
    /// Continue on these lanes, each a successor of the one before (`{ lanes = ["a", "b"] }`).
    Lanes { lanes: Vec<String> },
}

fn default_change_length() -> f64 {
    25.0
}

/// A manoeuvre along a route, over an interval of route arc length.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Maneuver {
    pub s0: f64,
    pub s1: f64,
    pub kind: ManeuverKind,
}

/// What a route does over a stretch (the direction intents of REFERENCE section 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ManeuverKind {
    TurnLeft,
    TurnRight,
    GoStraight,
    Merge,
    ChangeLeft,
    ChangeRight,
}

/// A drivable route.
#[derive(Debug, Clone, PartialEq)]
pub struct Route {
    /// Every lane the route uses, in order (both lanes of a lane change).
    pub lanes: Vec<LaneId>,
    /// The route's geometry from the spawn point to its end.
    pub path: Polyline,
    pub maneuvers: Vec<Maneuver>,
}

/// Why a route cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RouteError {
    #[error("unknown lane `{0}`")]
    UnknownLane(String),
    #[error("offset {offset} m is outside lane `{lane}` (0 to {length:.1} m)")]
    OffsetOutside { lane: String, offset: f64, length: f64 },
    #[error("lane `{lane}` has no {turn} turn (it has: {available})")]
    NoSuchTurn { lane: String, turn: &'static str, available: String },
    #[error("lane `{lane}` has no neighbour on the {side} for a lane change")]
    NoNeighbour { lane: String, side: &'static str },
    #[error(
        "lane change at {at} m (+{length} m) does not fit on lane `{lane}` (from {from:.1} to {to:.1} m of the route)"
    )]
    ChangeDoesNotFit { lane: String, at: f64, length: f64, from: f64, to: f64 },
    #[error("lane `{to}` does not follow lane `{from}` (successors: {successors})")]
    Disconnected { from: String, to: String, successors: String },
    #[error("route length {0} m is not positive")]
    BadLength(f64),
}

enum Piece {
    Lane { lane: LaneId, s0: f64, s1: f64 },
    Change { from: LaneId, to: LaneId, s0: f64, s1: f64 },
}

/// The lane pieces of a route being laid out: where it has got to (`cur`, and the position `s`
/// on it where the next piece starts) and the route's arc length there (`route_s`).
struct Layout<'m> {
    map: &'m Map,
    pieces: Vec<Piece>,
    cur: LaneId,
    s: f64,
    route_s: f64,
}

impl<'m> Layout<'m> {
    fn new(map: &'m Map, start: LaneId, offset: f64) -> Layout<'m> {
        Layout { map, pieces: Vec::new(), cur: start, s: offset, route_s: 0.0 }
    }

    /// Drives the current lane to its end and continues on `next`.
    fn onto(&mut self, next: LaneId) {
        let l = self.map.lane(self.cur);
        self.pieces.push(Piece::Lane { lane: self.cur, s0: self.s, s1: l.length() });
        self.route_s += l.length() - self.s;
        self.cur = next;
        self.s = 0.0;
    }

    /// `{ turn = ... }`: the connector with that turn at the end of the current lane.
    fn turn(&mut self, turn: Turn) -> Result<(), RouteError> {
        let map = self.map;
        let l = map.lane(self.cur);
        let next = l.successors.iter().copied().find(|&n| map.lane(n).connector == Some(turn));
        let Some(next) = next else {
            let mut available: Vec<&str> =
                l.successors.iter().filter_map(|&n| map.lane(n).connector.map(|t| t.as_str())).collect();
            available.sort_unstable();
            available.dedup();
            return Err(RouteError::NoSuchTurn {
                lane: l.name.clone(),
                turn: turn.as_str(),
                available: if available.is_empty() { "none".into() } else { available.join(", ") },
            });
        };
        self.onto(next);
        Ok(())
    }

    /// `{ change = ..., at, length }`: a lane change to the neighbour on that side, which must
    /// fit on both lanes.
    fn change(&mut self, change: Side, at: f64, length: f64) -> Result<(), RouteError> {
        let map = self.map;
        let (cur, s, route_s) = (self.cur, self.s, self.route_s);
        let l = map.lane(cur);
        let to = match change {
            Side::Left => l.left,
            Side::Right => l.right,
        }
        .ok_or_else(|| RouteError::NoNeighbour {
            lane: l.name.clone(),
            side: if change == Side::Left { "left" } else { "right" },
        })?;
        let c0 = s + (at - route_s);
        let c1 = c0 + length;
        if !(at.is_finite()
            && length.is_finite()
            && length > 0.0
            && c0 >= s
            && c1 <= l.length().min(map.lane(to).length()))
        {
            return Err(RouteError::ChangeDoesNotFit {
                lane: l.name.clone(),
                at,
                length,
                from: route_s,
                to: route_s + l.length() - s,
            });
        }
        if c0 > s {
            self.pieces.push(Piece::Lane { lane: cur, s0: s, s1: c0 });
        }
        self.pieces.push(Piece::Change { from: cur, to, s0: c0, s1: c1 });
        self.route_s += c1 - s;
        self.cur = to;
        self.s = c1;
        Ok(())
    }

    /// `{ lanes = [...] }`: these lanes in order, each a successor of the one before.
    fn lanes(&mut self, lanes: &[String]) -> Result<(), RouteError> {
        let map = self.map;
        for n in lanes {
            let next = map.lane_by_name(n).ok_or_else(|| RouteError::UnknownLane(n.clone()))?;
            let l = map.lane(self.cur);
            if !l.successors.contains(&next.id) {
                return Err(RouteError::Disconnected {
                    from: l.name.clone(),
                    to: n.clone(),
                    successors: l.successors.iter().map(|&x| map.lane(x).name.clone()).collect::<Vec<_>>().join(", "),
                });
            }
            self.onto(next.id);
        }
        Ok(())
    }

    /// The pieces, after every unique successor (a connector's exit lane, a ramp's
    /// continuation).
    fn finish(mut self) -> Vec<Piece> {
        loop {
            let l = self.map.lane(self.cur);
            self.pieces.push(Piece::Lane { lane: self.cur, s0: self.s, s1: l.length() });
            if l.successors.len() == 1 && self.pieces.len() < 64 {
                self.cur = l.successors[0];
                self.s = 0.0;
            } else {
                break;
            }
        }
        self.pieces
    }
}

/// A route's points (one per metre of each piece), lanes and manoeuvres, laid out piece by piece;
/// `acc` is the route arc length where the next piece starts.
#[derive(Default)]
struct Geometry {
    pts: Vec<Vec2>,
    lanes: Vec<LaneId>,
    maneuvers: Vec<Maneuver>,
    acc: f64,
}

impl Geometry {
    fn of(map: &Map, pieces: &[Piece]) -> Geometry {
        let mut g = Geometry::default();
        for p in pieces {
            match *p {
                Piece::Lane { lane, s0, s1 } => g.lane(map, lane, s0, s1),
                Piece::Change { from, to, s0, s1 } => g.change(map, from, to, s0, s1),
            }
        }
        g
    }

    /// Along `lane` from `s0` to `s1`; a connector is a turn, straight-on or merge manoeuvre.
    fn lane(&mut self, map: &Map, lane: LaneId, s0: f64, s1: f64) {
        let l = map.lane(lane);
        if self.lanes.last() != Some(&lane) {
            self.lanes.push(lane);
        }
        let n = ((s1 - s0) / 1.0).ceil().max(1.0) as usize;
        self.pts.extend((0..=n).map(|k| l.center.point_at(s0 + (s1 - s0) * k as f64 / n as f64)));
        if let Some(t) = l.connector {
            let kind = match t {
                Turn::Left => ManeuverKind::TurnLeft,
                Turn::Right => ManeuverKind::TurnRight,
                Turn::Straight => ManeuverKind::GoStraight,
                Turn::Merge => ManeuverKind::Merge,
            };
            self.maneuvers.push(Maneuver { s0: self.acc, s1: self.acc + (s1 - s0), kind });
        }
        self.acc += s1 - s0;
    }

    /// A lane change from `from` to `to` between `s0` and `s1`, blended by a smoothstep.
    fn change(&mut self, map: &Map, from: LaneId, to: LaneId, s0: f64, s1: f64) {
        let (a, b) = (&map.lane(from).center, &map.lane(to).center);
        if self.lanes.last() != Some(&from) {
            self.lanes.push(from);
        }
        self.lanes.push(to);
        let n = ((s1 - s0) / 1.0).ceil().max(1.0) as usize;
        self.pts.extend((0..=n).map(|k| {
            let t = k as f64 / n as f64;
            let w = t * t * (3.0 - 2.0 * t);
            let s = s0 + (s1 - s0) * t;
            a.point_at(s).lerp(b.point_at(s), w)
        }));
        let side = if map.lane(from).left == Some(to) { ManeuverKind::ChangeLeft } else { ManeuverKind::ChangeRight };
        self.maneuvers.push(Maneuver { s0: self.acc, s1: self.acc + (s1 - s0), kind: side });
        self.acc += s1 - s0;
    }
}

/// `path` cut to its first `max` metres (one point per metre), keeping the manoeuvres that
/// start before the cut and the lanes the cut route still touches.
fn cut(
    map: &Map,
    path: &Polyline,
    max: f64,
    lanes: &mut Vec<LaneId>,
    maneuvers: &mut Vec<Maneuver>,
) -> Result<Polyline, RouteError> {
    let n = (max / 1.0).ceil().max(1.0) as usize;
    let cut = (0..=n).map(|k| path.point_at(max * k as f64 / n as f64)).collect();
    let path = Polyline::new(cut).ok_or(RouteError::BadLength(max))?;
    maneuvers.retain(|m| m.s0 < max);
    // Keep only the lanes the cut route still touches.
    let end = path.end();
    if let Some(pos) = lanes.iter().position(|&id| {
        let c = &map.lane(id).center;
        c.point_at(c.project(end).s).dist(end) < 0.5
    }) {
        lanes.truncate(pos + 1);
    }
    Ok(path)
}

impl Route {
    /// Builds a route starting `offset` metres along `lane`, following `commands`, then every
    /// unique successor; truncated to `max_length` metres when given.
    pub fn build(
        map: &Map,
        lane: &str,
        offset: f64,
        commands: &[RouteCommand],
        max_length: Option<f64>,
    ) -> Result<Route, RouteError> {
        let start = map.lane_by_name(lane).ok_or_else(|| RouteError::UnknownLane(lane.to_string()))?;
        if !(offset.is_finite() && offset >= 0.0 && offset < start.length()) {
            return Err(RouteError::OffsetOutside { lane: lane.to_string(), offset, length: start.length() });
        }
        if let Some(l) = max_length {
            if !(l.is_finite() && l > 0.0) {
                return Err(RouteError::BadLength(l));
            }
        }
        let mut layout = Layout::new(map, start.id, offset);
        for cmd in commands {
            match cmd {
                RouteCommand::Turn { turn } => layout.turn(*turn)?,
                RouteCommand::Change { change, at, length } => layout.change(*change, *at, *length)?,
                RouteCommand::Lanes { lanes } => layout.lanes(lanes)?,
            }
        }
        let Geometry { pts, mut lanes, mut maneuvers, .. } = Geometry::of(map, &layout.finish());
        let mut path = Polyline::new(pts).ok_or(RouteError::BadLength(0.0))?;
        if let Some(max) = max_length {
            if max < path.length() {
                path = cut(map, &path, max, &mut lanes, &mut maneuvers)?;
            }
        }
        Ok(Route { lanes, path, maneuvers })
    }

    pub fn length(&self) -> f64 {
        self.path.length()
    }
    /// The route's end point (the target).
    pub fn target(&self) -> Vec2 {
        self.path.end()
    }
    /// The manoeuvre at route arc length `s`, or the next one starting within `lookahead` metres.
    pub fn maneuver_near(&self, s: f64, lookahead: f64) -> Option<ManeuverKind> {
        self.maneuvers.iter().find(|m| m.s1 >= s && m.s0 <= s + lookahead).map(|m| m.kind)
    }
    /// Whether `p` is where the route may be driven: within one of its lanes (their half width
    /// plus [`ALLOWED_OUT_DISTANCE`]), or inside a junction, which CARLA's outside-lanes test
    /// does not check either.
    pub fn contains(&self, map: &Map, p: Vec2) -> bool {
        map.in_junction(p) || map.lanes_within(p, ALLOWED_OUT_DISTANCE).any(|(id, _)| self.lanes.contains(&id))
    }
}

/// Tracks a vehicle's progress along a route, cheaply, from step to step.
#[derive(Debug, Clone, PartialEq)]
pub struct RouteTracker {
    segment: usize,
}

impl RouteTracker {
    /// A tracker at the route's start.
    pub fn new() -> Self {
        Self { segment: 0 }
    }
    /// Projects `p` on the route, searching a window of segments around the last position (and
    /// the whole route when the window's answer is far off, e.g. after a jump).
    pub fn project(&mut self, route: &Route, p: Vec2) -> crate::geometry::Projection {
        let from = self.segment.saturating_sub(4);
        let mut pr = route.path.project_window(p, from, self.segment + 12);
        if pr.lateral.abs() > 8.0 {
            pr = route.path.project(p);
        }
        self.segment = pr.segment;
        pr
    }
}

impl Default for RouteTracker {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::builders::{four_way, highway, HighwayParams, JunctionParams};

    #[test]
    fn straight_route_through_a_four_way_junction() {
        let m = four_way(&JunctionParams::default()).unwrap();
        let r = Route::build(&m, "s_in_0", 40.0, &[RouteCommand::Turn { turn: Turn::Straight }], None).unwrap();
        let names: Vec<&str> = r.lanes.iter().map(|&id| m.lane(id).name.as_str()).collect();
        assert_eq!(names, ["s_in_0", "s_in_0>n_out_0", "n_out_0"]);
        // 40 m left on the approach, the 20 m box (2 * (2 * 3.5 + 3)), 80 m arm.
        assert!((r.length() - 140.0).abs() < 1e-6, "{}", r.length());
        assert_eq!(r.maneuver_near(30.0, 15.0), Some(ManeuverKind::GoStraight));
        assert_eq!(r.maneuver_near(0.0, 15.0), None);
    }

    #[test]
    fn lane_change_blends_between_neighbours() {
        let m = highway(&HighwayParams::default()).unwrap();
        let cmd = [RouteCommand::Change { change: Side::Left, at: 50.0, length: 30.0 }];
        let r = Route::build(&m, "h_0", 10.0, &cmd, Some(200.0)).unwrap();
        assert!((r.length() - 200.0).abs() < 0.5);
        assert!((r.path.point_at(40.0).y - 0.0).abs() < 1e-9);
        assert!((r.path.point_at(65.0).y - 1.9).abs() < 0.1);
        assert!((r.path.point_at(90.0).y - 3.8).abs() < 1e-9);
        assert_eq!(r.maneuver_near(45.0, 10.0), Some(ManeuverKind::ChangeLeft));
        assert!(r.contains(&m, Vec2::new(150.0, 3.8)));
        // h_2 is not a route lane; within 1.9 + 1.3 m of h_1's centre still counts as h_1.
        assert!(r.contains(&m, Vec2::new(150.0, 6.9)));
        assert!(!r.contains(&m, Vec2::new(150.0, 7.6)));
    }

    #[test]
    fn undrivable_routes_are_rejected_with_the_reason() {
        let m = four_way(&JunctionParams::default()).unwrap();
        let e = Route::build(&m, "s_in_0", 10.0, &[RouteCommand::Turn { turn: Turn::Left }], None).unwrap_err();
        assert_eq!(e.to_string(), "lane `s_in_0` has no left turn (it has: right, straight)");
        let e = Route::build(&m, "x_in_0", 10.0, &[], None).unwrap_err();
        assert!(e.to_string().contains("unknown lane `x_in_0`"));
        let e = Route::build(&m, "s_in_0", 10.0, &[RouteCommand::Lanes { lanes: vec!["e_out_0".into()] }], None)
            .unwrap_err();
        assert!(e.to_string().contains("does not follow"));
        let e = Route::build(
            &m,
            "s_in_0",
            10.0,
            &[RouteCommand::Change { change: Side::Right, at: 5.0, length: 20.0 }],
            None,
        )
        .unwrap_err();
        assert!(e.to_string().contains("no neighbour on the right"));
        let e = Route::build(&m, "s_in_0", 500.0, &[], None).unwrap_err();
        assert!(e.to_string().contains("outside lane"));
    }
}
