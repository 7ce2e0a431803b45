//! Scenario files: a TOML description of one benchmark route (its map, its CAVs with spawn and
//! route, optional static obstacles, how many traffic participants the "with participants" setting
//! adds, and the timeout rule), validated at load time, and turned into a [`World`] for an episode.
//!
//! ```toml
//! name = "ic_straight_straight_01"        # unique name, used on the command line
//! kind = "straight_straight"              # one of the ten InterDrive types (ScenarioKind)
//! description = "two CAVs cross on perpendicular straight paths"
//!
//! [map]
//! builder = "four_way"                    # four_way | t_junction | highway | highway_on_ramp
//! lanes = 2                               # builder parameters, all optional (see builders)
//!
//! [[cav]]
//! lane = "s_in_0"                         # spawn lane
//! offset = 40.0                           # metres along the spawn lane
//! speed = 6.0                             # initial speed, m/s
//! route = [{ turn = "straight" }]         # turn / change / lanes commands, in order
//! length = 60.0                           # optional: cut the route after this many metres
//!
//! [[static]]                              # optional obstacles
//! lane = "n_out_0"
//! offset = 70.0
//!
//! [participants]                          # what `--traffic participants` adds (defaults shown)
//! vehicles = 8
//! pedestrians = 6
//! cyclists = 6
//! reckless_share = 0.3
//!
//! [timeout]                               # optional; the leaderboard rule by default
//! seconds_per_metre = 0.8
//! extra_s = 8.0
//! ```

use crate::actor::{ActorId, ActorKind, Behavior, Control, LaneFollower, Walker};
use crate::actor::{CYCLIST_SIZE, PEDESTRIAN_SIZE, VEHICLE_LENGTH, VEHICLE_WIDTH};
use crate::builders::{self, HighwayParams, JunctionParams, OnRampParams};
use crate::geometry::Vec2;
use crate::map::{LaneId, Map};
use crate::rng::Rng;
use crate::route::{Route, RouteCommand};
use crate::world::{SimParams, World};
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::Arc;

/// The ten InterDrive scenario types (REFERENCE section 3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScenarioKind {
    StraightStraight,
    StraightLeft,
    OppositeLane,
    Chaos,
    NeighbourLane,
    StraightRight,
    LeftRight,
    HighwayMerge,
    ChangeRightStraight,
    HighwayLaneChange,
}

/// The benchmark's three categories.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Category {
    /// Intersection crossing.
    IC,
    /// Lane merging.
    LM,
    /// Lane changing.
    LC,
}

impl ScenarioKind {
    /// All ten types, in the benchmark's order.
    pub const ALL: [ScenarioKind; 10] = [
        ScenarioKind::StraightStraight,
        ScenarioKind::StraightLeft,
        ScenarioKind::OppositeLane,
        ScenarioKind::Chaos,
        ScenarioKind::NeighbourLane,
        ScenarioKind::StraightRight,
        ScenarioKind::LeftRight,
        ScenarioKind::HighwayMerge,
        ScenarioKind::ChangeRightStraight,
        ScenarioKind::HighwayLaneChange,
    ];
    pub fn category(self) -> Category {
        use ScenarioKind::*;
        match self {
            StraightStraight | StraightLeft | OppositeLane | Chaos => Category::IC,
            NeighbourLane | StraightRight | LeftRight | HighwayMerge => Category::LM,
            ChangeRightStraight | HighwayLaneChange => Category::LC,
        }
    }
    /// The name used in scenario files.
    pub fn as_str(self) -> &'static str {
        use ScenarioKind::*;
        match self {
            StraightStraight => "straight_straight",
            StraightLeft => "straight_left",
            OppositeLane => "opposite_lane",
            Chaos => "chaos",
            NeighbourLane => "neighbour_lane",
            StraightRight => "straight_right",
            LeftRight => "left_right",
            HighwayMerge => "highway_merge",
            ChangeRightStraight => "change_right_straight",
            HighwayLaneChange => "highway_lane_change",
        }
    }
}

/// A map builder with its parameters.
#[derive(Debug, Clone, PartialEq)]
pub enum MapSpec {
    FourWay(JunctionParams),
    TJunction(JunctionParams),
    Highway(HighwayParams),
    HighwayOnRamp(OnRampParams),
}

impl MapSpec {
    /// Builds the map.
    pub fn build(&self) -> Result<Map, crate::map::MapError> {
        match self {
            MapSpec::FourWay(p) => builders::four_way(p),
            MapSpec::TJunction(p) => builders::t_junction(p),
            MapSpec::Highway(p) => builders::highway(p),
            MapSpec::HighwayOnRamp(p) => builders::highway_on_ramp(p),
        }
    }
}

/// One CAV: spawn and route.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CavSpec {
    pub lane: String,
    pub offset: f64,
    #[serde(default)]
    pub speed: f64,
    #[serde(default)]
    pub route: Vec<RouteCommand>,
    /// Cut the route after this many metres.
    #[serde(default)]
    pub length: Option<f64>,
}

/// A static obstacle on a lane.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StaticSpec {
    pub lane: String,
    pub offset: f64,
    #[serde(default)]
    pub lateral: f64,
    #[serde(default = "default_len")]
    pub length: f64,
    #[serde(default = "default_width")]
    pub width: f64,
}

fn default_len() -> f64 {
    VEHICLE_LENGTH
}
fn default_width() -> f64 {
    VEHICLE_WIDTH
}

/// What the "with traffic participants" setting adds (placed at random from the episode's seed).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ParticipantsSpec {
    pub vehicles: usize,
    pub pedestrians: usize,
    pub cyclists: usize,
    /// Share of pedestrians and cyclists that are reckless (cross anywhere, ignore vehicles).
    pub reckless_share: f64,
}

impl Default for ParticipantsSpec {
    fn default() -> Self {
        Self { vehicles: 8, pedestrians: 6, cyclists: 6, reckless_share: 0.3 }
    }
}

/// The timeout rule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TimeoutSpec {
    /// 0.8 s per metre of the first CAV's route (REFERENCE section 3).
    pub seconds_per_metre: f64,
    /// Plus 8 s (REFERENCE section 3).
    pub extra_s: f64,
}

impl Default for TimeoutSpec {
    fn default() -> Self {
        Self { seconds_per_metre: 0.8, extra_s: 8.0 }
    }
}

/// Which map builder a scenario uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Builder {
    FourWay,
    TJunction,
    Highway,
    HighwayOnRamp,
}

/// The `[map]` table as written: the builder and any of its parameters (a flat table, so that
/// a wrong value is reported at its own line).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapSection {
    pub builder: Option<Builder>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lanes: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lane_width: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub arm_length: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub corner_margin: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub length: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub merge_x: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub merge_length: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ramp_offset: Option<f64>,
}

impl MapSection {
    /// The builder and its parameters; a parameter the builder does not take is an error.
    pub fn spec(&self) -> Result<MapSpec, String> {
        let builder = self.builder.ok_or("missing `builder` (four_way, t_junction, highway or highway_on_ramp)")?;
        let given: Vec<(&str, bool)> = vec![
            ("lanes", self.lanes.is_some()),
            ("lane_width", self.lane_width.is_some()),
            ("arm_length", self.arm_length.is_some()),
            ("corner_margin", self.corner_margin.is_some()),
            ("length", self.length.is_some()),
            ("merge_x", self.merge_x.is_some()),
            ("merge_length", self.merge_length.is_some()),
            ("ramp_offset", self.ramp_offset.is_some()),
        ];
        let allowed: &[&str] = match builder {
            Builder::FourWay | Builder::TJunction => &["lanes", "lane_width", "arm_length", "corner_margin"],
            Builder::Highway => &["lanes", "lane_width", "length"],
            Builder::HighwayOnRamp => &["lanes", "lane_width", "length", "merge_x", "merge_length", "ramp_offset"],
        };
        if let Some((bad, _)) = given.iter().find(|(k, set)| *set && !allowed.contains(k)) {
            return Err(format!("`{bad}` is not a parameter of this builder (it takes: {})", allowed.join(", ")));
        }
        Ok(match builder {
            Builder::FourWay | Builder::TJunction => {
                let d = JunctionParams::default();
                let p = JunctionParams {
                    lanes: self.lanes.unwrap_or(d.lanes),
                    lane_width: self.lane_width.unwrap_or(d.lane_width),
                    arm_length: self.arm_length.unwrap_or(d.arm_length),
                    corner_margin: self.corner_margin.unwrap_or(d.corner_margin),
                };
                if builder == Builder::FourWay {
                    MapSpec::FourWay(p)
                } else {
                    MapSpec::TJunction(p)
                }
            }
            Builder::Highway => {
                let d = HighwayParams::default();
                MapSpec::Highway(HighwayParams {
                    lanes: self.lanes.unwrap_or(d.lanes),
                    lane_width: self.lane_width.unwrap_or(d.lane_width),
                    length: self.length.unwrap_or(d.length),
                })
            }
            Builder::HighwayOnRamp => {
                let d = OnRampParams::default();
                MapSpec::HighwayOnRamp(OnRampParams {
                    lanes: self.lanes.unwrap_or(d.lanes),
                    lane_width: self.lane_width.unwrap_or(d.lane_width),
                    length: self.length.unwrap_or(d.length),
                    merge_x: self.merge_x.unwrap_or(d.merge_x),
                    merge_length: self.merge_length.unwrap_or(d.merge_length),
                    ramp_offset: self.ramp_offset.unwrap_or(d.ramp_offset),
                })
            }
        })
    }
}

/// A scenario file, as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioFile {
    pub name: String,
    pub kind: ScenarioKind,
    #[serde(default)]
    pub description: String,
    pub map: MapSection,
    pub cav: Vec<CavSpec>,
    #[serde(default, rename = "static")]
    pub statics: Vec<StaticSpec>,
    #[serde(default)]
    pub participants: ParticipantsSpec,
    #[serde(default)]
    pub timeout: TimeoutSpec,
}

/// Traffic setting of a benchmark test.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Traffic {
    /// CAVs (and the file's static obstacles) only.
    None,
    /// Plus background vehicles, pedestrians and cyclists.
    Participants,
}

impl Traffic {
    pub fn as_str(self) -> &'static str {
        match self {
            Traffic::None => "none",
            Traffic::Participants => "participants",
        }
    }
}

/// A scenario error: which file, which field, what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("scenario {origin}: {field}: {message}")]
pub struct ScenarioError {
    pub origin: String,
    pub field: String,
    pub message: String,
}

/// A loaded, validated scenario: the file plus its built map and routes.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub file: ScenarioFile,
    /// Where it was loaded from (a path, or a label for text).
    pub origin: String,
    pub map: Arc<Map>,
    pub routes: Vec<Route>,
}

/// Largest scenario file accepted, bytes: anything bigger is not a hand-written scenario.
pub const MAX_SCENARIO_BYTES: u64 = 1 << 20;

impl Scenario {
    /// Loads and validates a scenario file.
    pub fn load(path: &Path) -> Result<Scenario, ScenarioError> {
        let origin = path.display().to_string();
        let err = |m: String| ScenarioError { origin: origin.clone(), field: "file".into(), message: m };
        let meta = std::fs::metadata(path).map_err(|e| err(format!("cannot read: {e}")))?;
        if meta.len() > MAX_SCENARIO_BYTES {
            return Err(err(format!("{} bytes is larger than the {} byte limit", meta.len(), MAX_SCENARIO_BYTES)));
        }
        let text = std::fs::read_to_string(path).map_err(|e| err(format!("cannot read: {e}")))?;
        Scenario::from_toml_str(&text, &origin)
    }

    /// Parses and validates scenario text; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Scenario, ScenarioError> {
        let e = |field: &str, message: String| ScenarioError {
            origin: origin.to_string(),
            field: field.to_string(),
            message,
        };
        let file: ScenarioFile = toml::from_str(text).map_err(|t| {
            let msg = t.message().trim().to_string();
            match t.span() {
                Some(sp) => {
                    let start = sp.start.min(text.len());
                    let line = text[..start].matches('\n').count() + 1;
                    let src = text.lines().nth(line - 1).unwrap_or("").trim();
                    e(&format!("line {line}"), format!("{msg} (at `{src}`)"))
                }
                None => e("toml", msg),
            }
        })?;
        if file.name.trim().is_empty() {
            return Err(e("name", "must not be empty".into()));
        }
        if file.cav.is_empty() {
            return Err(e("cav", "a scenario needs at least one [[cav]]".into()));
        }
        if file.cav.len() > 16 {
            return Err(e("cav", format!("{} CAVs: at most 16 are supported", file.cav.len())));
        }
        let map = file.map.spec().map_err(|m| e("map", m))?.build().map_err(|m| e("map", m.to_string()))?;
        let mut routes = Vec::with_capacity(file.cav.len());
        for (i, c) in file.cav.iter().enumerate() {
            if !(c.speed.is_finite() && (0.0..=20.0).contains(&c.speed)) {
                return Err(e(&format!("cav[{i}].speed"), format!("{} m/s: must be between 0 and 20", c.speed)));
            }
            let r = Route::build(&map, &c.lane, c.offset, &c.route, c.length)
                .map_err(|r| e(&format!("cav[{i}].route"), r.to_string()))?;
            if r.length() < 5.0 {
                return Err(e(
                    &format!("cav[{i}].route"),
                    format!("only {:.1} m long: a route needs at least 5 m", r.length()),
                ));
            }
            routes.push(r);
        }
        for (i, a) in routes.iter().enumerate() {
            for (j, b) in routes.iter().enumerate().skip(i + 1) {
                if a.path.start().dist(b.path.start()) < VEHICLE_LENGTH {
                    return Err(e(&format!("cav[{j}]"), format!("spawns within {VEHICLE_LENGTH} m of cav[{i}]")));
                }
            }
        }
        for (i, s) in file.statics.iter().enumerate() {
            let l = map
                .lane_by_name(&s.lane)
                .ok_or_else(|| e(&format!("static[{i}].lane"), format!("unknown lane `{}`", s.lane)))?;
            if !(s.offset.is_finite() && (0.0..=l.length()).contains(&s.offset)) {
                return Err(e(
                    &format!("static[{i}].offset"),
                    format!("{} is outside lane `{}` (0 to {:.1} m)", s.offset, s.lane, l.length()),
                ));
            }
            if !(s.length > 0.0 && s.width > 0.0 && s.length < 50.0 && s.width < 20.0 && s.lateral.is_finite()) {
                return Err(e(&format!("static[{i}]"), "length and width must be positive and sensible".into()));
            }
        }
        let p = &file.participants;
        if p.vehicles > 64 || p.pedestrians > 64 || p.cyclists > 64 {
            return Err(e("participants", "at most 64 of each kind".into()));
        }
        if !(0.0..=1.0).contains(&p.reckless_share) {
            return Err(e("participants.reckless_share", format!("{}: must be between 0 and 1", p.reckless_share)));
        }
        let t = &file.timeout;
        if !(t.seconds_per_metre.is_finite() && t.seconds_per_metre > 0.0 && t.extra_s.is_finite() && t.extra_s >= 0.0)
        {
            return Err(e("timeout", "seconds_per_metre must be positive and extra_s non-negative".into()));
        }
        Ok(Scenario { file, origin: origin.to_string(), map: Arc::new(map), routes })
    }

    pub fn name(&self) -> &str {
        &self.file.name
    }
    pub fn kind(&self) -> ScenarioKind {
        self.file.kind
    }
    /// Route timeout: seconds per metre of the first CAV's route, plus the extra.
    pub fn timeout_s(&self) -> f64 {
        self.file.timeout.seconds_per_metre * self.routes[0].length() + self.file.timeout.extra_s
    }

    /// Builds the world for one episode: CAVs at their spawns, static obstacles and, with
    /// participants, background traffic placed from `seed`.
    pub fn instantiate(&self, traffic: Traffic, seed: u64) -> Result<Episode, ScenarioError> {
        self.instantiate_with(traffic, seed, SimParams::default())
    }

    /// As [`instantiate`](Self::instantiate), with explicit simulation parameters.
    pub fn instantiate_with(&self, traffic: Traffic, seed: u64, params: SimParams) -> Result<Episode, ScenarioError> {
        let rng = Rng::derived(seed, &self.file.name);
        let mut world = World::new(self.map.clone(), params, rng);
        let mut cavs = Vec::with_capacity(self.routes.len());
        for (i, (spec, route)) in self.file.cav.iter().zip(&self.routes).enumerate() {
            let pos = route.path.start();
            let heading = route.path.heading_at(0.0);
            let id = world.spawn(
                ActorKind::Cav,
                pos,
                heading,
                spec.speed,
                (VEHICLE_LENGTH, VEHICLE_WIDTH),
                Behavior::Controlled(Control::default()),
            );
            cavs.push(CavSlot { actor: id, name: format!("cav{}", i + 1), route: route.clone() });
        }
        for s in &self.file.statics {
            if let Some(l) = self.map.lane_by_name(&s.lane) {
                let (pos, h) = l.center.pose_at(s.offset, s.lateral);
                world.spawn(ActorKind::Static, pos, h, 0.0, (s.length, s.width), Behavior::Parked);
            }
        }
        if traffic == Traffic::Participants {
            place_participants(&mut world, &self.file.participants, &cavs);
        }
        Ok(Episode { world, cavs, timeout_s: self.timeout_s() })
    }
}

/// A CAV of an episode.
#[derive(Debug, Clone)]
pub struct CavSlot {
    pub actor: ActorId,
    /// `cav1`, `cav2`, ... in file order.
    pub name: String,
    pub route: Route,
}

/// An instantiated scenario, ready to step.
#[derive(Debug, Clone)]
pub struct Episode {
    pub world: World,
    pub cavs: Vec<CavSlot>,
    pub timeout_s: f64,
}

fn random_lane_sequence(map: &Map, first: LaneId, rng: &mut Rng) -> Vec<LaneId> {
    let mut lanes = vec![first];
    while lanes.len() < 8 {
        let l = map.lane(*lanes.last().unwrap_or(&first));
        if l.successors.is_empty() {
            break;
        }
        lanes.push(l.successors[rng.below(l.successors.len())]);
    }
    lanes
}

fn free_spot(world: &World, p: Vec2, clearance: f64) -> bool {
    world.actors().iter().all(|a| a.pos.dist(p) >= clearance)
}

fn place_participants(world: &mut World, spec: &ParticipantsSpec, cavs: &[CavSlot]) {
    let map = world.map.clone();
    // Lanes vehicles enter on: road lanes (not connectors); where a map has lanes leading into a
    // junction, only those, so the traffic really crosses the CAVs' paths.
    let mut entry: Vec<LaneId> =
        map.lanes().iter().filter(|l| l.connector.is_none() && !l.successors.is_empty()).map(|l| l.id).collect();
    if entry.is_empty() {
        entry = map.lanes().iter().filter(|l| l.connector.is_none()).map(|l| l.id).collect();
    }
    // On long highways keep the traffic around the CAVs' stretch.
    let cav_x: Vec<f64> = cavs.iter().map(|c| c.route.path.start().x).collect();
    let (xmin, xmax) = cav_x.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
    for _ in 0..spec.vehicles {
        for _attempt in 0..30 {
            let lane = entry[world.rng().below(entry.len())];
            let l = map.lane(lane);
            let len = l.length();
            let s = world.rng().range(2.0, (len - 2.0).max(2.5));
            let (pos, h) = l.center.pose_at(s, 0.0);
            if map.builder.starts_with("highway") && (pos.x < xmin - 60.0 || pos.x > xmax + 60.0) {
                continue;
            }
            if !free_spot(world, pos, 12.0) {
                continue;
            }
            let lanes = random_lane_sequence(&map, lane, world.rng());
            let desired = world.rng().range(5.0, 9.0);
            let f =
                LaneFollower { lanes, index: 0, s, progress: s, lateral: 0.0, desired_speed: desired, reckless: false };
            world.spawn(ActorKind::Vehicle, pos, h, 0.8 * desired, (VEHICLE_LENGTH, VEHICLE_WIDTH), Behavior::Lane(f));
            break;
        }
    }
    let kerb: Vec<LaneId> = entry.iter().copied().filter(|&id| map.lane(id).right.is_none()).collect();
    for _ in 0..spec.cyclists {
        if kerb.is_empty() {
            break;
        }
        for _attempt in 0..30 {
            let lane = kerb[world.rng().below(kerb.len())];
            let l = map.lane(lane);
            let s = world.rng().range(2.0, (l.length() - 2.0).max(2.5));
            let lateral = -(l.width / 2.0 - 0.6);
            let (pos, h) = l.center.pose_at(s, lateral);
            if map.builder.starts_with("highway") && (pos.x < xmin - 60.0 || pos.x > xmax + 60.0) {
                continue;
            }
            if !free_spot(world, pos, 6.0) {
                continue;
            }
            let reckless = world.rng().chance(spec.reckless_share);
            let lanes = random_lane_sequence(&map, lane, world.rng());
            let desired = world.rng().range(3.5, 5.5);
            let f = LaneFollower { lanes, index: 0, s, progress: s, lateral, desired_speed: desired, reckless };
            world.spawn(ActorKind::Cyclist, pos, h, desired, CYCLIST_SIZE, Behavior::Lane(f));
            break;
        }
    }
    let crosswalks = map.crosswalks.len();
    let total_paths = world.walk_paths().len();
    for _ in 0..spec.pedestrians {
        if total_paths == 0 {
            break;
        }
        let reckless = world.rng().chance(spec.reckless_share);
        // Careful pedestrians use crosswalks where there are any; reckless ones cross anywhere.
        let path = if (reckless || crosswalks == 0) && total_paths > crosswalks {
            crosswalks + world.rng().below(total_paths - crosswalks)
        } else {
            world.rng().below(crosswalks.max(1))
        };
        let forward = world.rng().chance(0.5);
        let len = world.walk_paths()[path].path.length();
        let s = if forward { 0.0 } else { len };
        let speed = world.rng().range(1.2, 1.6);
        let wait = world.rng().range(0.0, 8.0);
        let p = &world.walk_paths()[path].path;
        let pos = p.point_at(s);
        let h = p.heading_at(s);
        let w = Walker { path, s, forward, speed, wait, reckless };
        world.spawn(ActorKind::Pedestrian, pos, h, 0.0, PEDESTRIAN_SIZE, Behavior::Walk(w));
    }
}

#[doc(hidden)]
pub mod fuzzing;

#[cfg(test)]
mod tests {
    use super::*;

    const OK: &str = r#"
name = "t"
kind = "straight_straight"
[map]
builder = "four_way"
[[cav]]
lane = "s_in_0"
offset = 40.0
speed = 6.0
route = [{ turn = "straight" }]
[[cav]]
lane = "e_in_0"
offset = 40.0
speed = 6.0
route = [{ turn = "straight" }]
"#;

    #[test]
    fn a_valid_file_loads_and_instantiates_with_and_without_participants() {
        let s = Scenario::from_toml_str(OK, "ok.toml").unwrap();
        assert_eq!(s.routes.len(), 2);
        assert!((s.timeout_s() - (0.8 * 140.0 + 8.0)).abs() < 1e-6);
        let e = s.instantiate(Traffic::None, 1).unwrap();
        assert_eq!(e.world.actors().len(), 2);
        let e = s.instantiate(Traffic::Participants, 1).unwrap();
        let count = |k| e.world.actors().iter().filter(|a| a.kind == k).count();
        assert_eq!(count(ActorKind::Pedestrian), 6);
        assert!(count(ActorKind::Vehicle) >= 6, "{}", count(ActorKind::Vehicle));
        assert!(count(ActorKind::Cyclist) >= 4);
    }

    #[test]
    fn errors_name_the_file_the_field_and_the_problem() {
        let bad_field = OK.replace(
            "offset = 40.0\nspeed = 6.0\nroute = [{ turn = \"straight\" }]\n[[cav]]",
            "ofset = 40.0\nspeed = 6.0\n[[cav]]",
        );
        let e = Scenario::from_toml_str(&bad_field, "a.toml").unwrap_err().to_string();
        assert!(e.starts_with("scenario a.toml: line "), "{e}");
        assert!(e.contains("ofset"), "{e}");
        let bad_lane = OK.replace("lane = \"e_in_0\"", "lane = \"q_in_0\"");
        let e = Scenario::from_toml_str(&bad_lane, "b.toml").unwrap_err().to_string();
        assert_eq!(e, "scenario b.toml: cav[1].route: unknown lane `q_in_0`");
        let bad_turn = OK.replace(
            "lane = \"e_in_0\"\noffset = 40.0\nspeed = 6.0\nroute = [{ turn = \"straight\" }]",
            "lane = \"e_in_0\"\noffset = 40.0\nspeed = 6.0\nroute = [{ turn = \"left\" }]",
        );
        let e = Scenario::from_toml_str(&bad_turn, "c.toml").unwrap_err().to_string();
        assert!(e.contains("cav[1].route: lane `e_in_0` has no left turn"), "{e}");
        let bad_kind = OK.replace("straight_straight", "zigzag");
        let e = Scenario::from_toml_str(&bad_kind, "d.toml").unwrap_err().to_string();
        assert!(e.contains("zigzag"), "{e}");
        let e = Scenario::from_toml_str("name = ", "e.toml").unwrap_err().to_string();
        assert!(e.starts_with("scenario e.toml: line 1"), "{e}");
    }

    #[test]
    fn same_seed_same_participants_other_seed_other_placement() {
        let s = Scenario::from_toml_str(OK, "ok.toml").unwrap();
        let pos = |seed| {
            s.instantiate(Traffic::Participants, seed)
                .unwrap()
                .world
                .actors()
                .iter()
                .map(|a| (a.pos.x, a.pos.y))
                .collect::<Vec<_>>()
        };
        assert_eq!(pos(3), pos(3));
        assert_ne!(pos(3), pos(4));
    }
}
