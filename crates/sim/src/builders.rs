//! Map builders: a four-way junction, a T-junction, a highway with an on-ramp and a multi-lane
//! highway. Each takes a small parameter struct (all fields have defaults, so a scenario file
//! names only what it changes) and returns a [`Map`]. Right-hand traffic; x east, y north.
//!
//! Lane names, used by scenario files:
//! - junctions: arms `e`, `n`, `w`, `s`; inbound lanes `s_in_0` (0 = the kerb-side, rightmost
//!   lane, 1 = the next to its left), outbound lanes `n_out_0`, connectors `s_in_0>n_out_0`;
//! - highway: `h_0` (rightmost) to `h_{n-1}`;
//! - on-ramp: main lanes `m_0_pre`/`m_0_post` (split at the merge point), `ramp`, `ramp_merge`.

use crate::geometry::{cubic_bezier, Vec2};
use crate::map::{LaneSpec, Map, MapError, Turn, WalkPath};
use serde::{Deserialize, Serialize};

/// Parameters of the junction builders (four-way and T).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct JunctionParams {
    /// Lanes per direction on every arm (1 or 2; 2 allows lane changes near the junction).
    pub lanes: usize,
    /// Lane width in metres.
    pub lane_width: f64,
    /// Length of each arm from the junction's edge, metres.
    pub arm_length: f64,
    /// Extra clearance between the carriageway edge and the junction box edge, metres.
    pub corner_margin: f64,
}

impl Default for JunctionParams {
    fn default() -> Self {
        Self { lanes: 2, lane_width: 3.5, arm_length: 80.0, corner_margin: 3.0 }
    }
}

/// Parameters of the straight multi-lane highway.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HighwayParams {
    pub lanes: usize,
    /// 3.8 m, the lane spacing of the benchmark's highway (REFERENCE section 3).
    pub lane_width: f64,
    pub length: f64,
}

impl Default for HighwayParams {
    fn default() -> Self {
        Self { lanes: 4, lane_width: 3.8, length: 520.0 }
    }
}

/// Parameters of the highway with an on-ramp joining its rightmost lane.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OnRampParams {
    pub lanes: usize,
    pub lane_width: f64,
    /// Main road length, metres.
    pub length: f64,
    /// Where the ramp meets the rightmost lane (x of the merge point).
    pub merge_x: f64,
    /// Length of the ramp's curved merging section, metres (along x).
    pub merge_length: f64,
    /// How far right of the rightmost lane the ramp runs before it curves in, metres.
    pub ramp_offset: f64,
}

impl Default for OnRampParams {
    fn default() -> Self {
        Self { lanes: 2, lane_width: 3.8, length: 220.0, merge_x: 110.0, merge_length: 45.0, ramp_offset: 10.0 }
    }
}

/// An arm of a junction, by its outward direction.
#[derive(Debug, Clone, Copy)]
struct Arm {
    name: &'static str,
    angle_deg: f64,
}

const ARM_E: Arm = Arm { name: "e", angle_deg: 0.0 };
const ARM_N: Arm = Arm { name: "n", angle_deg: 90.0 };
const ARM_W: Arm = Arm { name: "w", angle_deg: 180.0 };
const ARM_S: Arm = Arm { name: "s", angle_deg: 270.0 };

fn check_lanes(n: usize, max: usize) -> Result<(), MapError> {
    if n == 0 || n > max {
        return Err(MapError::BadParameter("lanes", format!("must be 1 to {max}, got {n}")));
    }
    Ok(())
}

/// The largest lane width, metres: the benchmark's lanes are 3.5 and 3.8 m.
pub const MAX_LANE_WIDTH: f64 = 10.0;
/// The longest junction arm, metres (the benchmark's are 80 m).
pub const MAX_ARM_LENGTH: f64 = 2_000.0;
/// The widest corner margin of a junction, metres (the benchmark's is 3 m).
pub const MAX_CORNER_MARGIN: f64 = 100.0;
/// The longest highway, metres (the benchmark's are 520 and 220 m).
pub const MAX_ROAD_LENGTH: f64 = 10_000.0;

/// `v` is a positive number of metres up to `max`. Lanes are sampled every metre or two, so an
/// unbounded size would build a map of unbounded memory (a scenario's `length = 1e12`).
fn check_positive(name: &'static str, v: f64, max: f64) -> Result<(), MapError> {
    if !(v.is_finite() && v > 0.0 && v <= max) {
        return Err(MapError::BadParameter(name, format!("must be a positive number up to {max} m, got {v}")));
    }
    Ok(())
}

/// A four-way junction with arms east, north, west and south.
pub fn four_way(p: &JunctionParams) -> Result<Map, MapError> {
    junction("four_way", p, &[ARM_E, ARM_N, ARM_W, ARM_S])
}

/// A T-junction: a main road east-west and a side road from the south.
pub fn t_junction(p: &JunctionParams) -> Result<Map, MapError> {
    junction("t_junction", p, &[ARM_E, ARM_W, ARM_S])
}

fn junction(builder: &str, p: &JunctionParams, arms: &[Arm]) -> Result<Map, MapError> {
    check_junction(p)?;
    let g = JunctionGeometry { n: p.lanes, w: p.lane_width, h: p.lanes as f64 * p.lane_width + p.corner_margin };
    let mut specs = Vec::new();
    let mut paths = ArmPaths::default();
    for a in arms {
        arm_lanes(&g, p.arm_length, a, &mut specs);
        paths.add(&g, p.arm_length, a);
    }
    // Connectors between every pair of arms.
    for a in arms {
        for b in arms {
            if a.name != b.name {
                connectors(&g, a, b, &mut specs);
            }
        }
    }
    let mut map = Map::from_specs(builder, specs, paths.crosswalks, paths.cycles, paths.reckless)?;
    map.junctions.push((Vec2::new(-g.h, -g.h), Vec2::new(g.h, g.h)));
    Ok(map)
}

fn check_junction(p: &JunctionParams) -> Result<(), MapError> {
    check_lanes(p.lanes, 3)?;
    check_positive("lane_width", p.lane_width, MAX_LANE_WIDTH)?;
    check_positive("arm_length", p.arm_length, MAX_ARM_LENGTH)?;
    if !(p.corner_margin.is_finite() && (0.0..=MAX_CORNER_MARGIN).contains(&p.corner_margin)) {
        return Err(MapError::BadParameter("corner_margin", format!("must be 0 to {MAX_CORNER_MARGIN} m")));
    }
    Ok(())
}

/// The cross-section of a junction: `n` lanes of width `w` per direction, and `h` the half size
/// of the junction box.
struct JunctionGeometry {
    n: usize,
    w: f64,
    h: f64,
}

impl JunctionGeometry {
    /// How far right of the centre line lane `i` of a direction runs (0 = the kerb-side lane).
    fn lane_offset(&self, i: usize) -> f64 {
        (self.n as f64 - 0.5 - i as f64) * self.w
    }
}

/// The inbound and outbound lanes of arm `a`, sampled every 2 m over `arm_length`.
fn arm_lanes(g: &JunctionGeometry, arm_length: f64, a: &Arm, specs: &mut Vec<LaneSpec>) {
    let (n, w, h) = (g.n, g.w, g.h);
    let step = 2.0;
    let u = Vec2::from_angle(a.angle_deg.to_radians());
    let r = u.perp(); // right of inbound travel (inbound travels along -u)
    let samples = (arm_length / step).ceil() as usize;
    for i in 0..n {
        let off = r * g.lane_offset(i);
        let inbound: Vec<Vec2> =
            (0..=samples).map(|k| u * (h + arm_length * (1.0 - k as f64 / samples as f64)) + off).collect();
        let outbound: Vec<Vec2> =
            (0..=samples).map(|k| u * (h + arm_length * k as f64 / samples as f64) - off).collect();
        let side = |j: Option<usize>, dir: &str| j.map(|j| format!("{}_{dir}_{j}", a.name));
        // Lane i's left neighbour is i + 1 (towards the centre line), its right i - 1.
        specs.push(LaneSpec {
            name: format!("{}_in_{i}", a.name),
            points: inbound,
            width: w,
            successors: Vec::new(),
            left: side((i + 1 < n).then_some(i + 1), "in"),
            right: side(i.checked_sub(1), "in"),
            connector: None,
        });
        specs.push(LaneSpec {
            name: format!("{}_out_{i}", a.name),
            points: outbound,
            width: w,
            successors: Vec::new(),
            left: side((i + 1 < n).then_some(i + 1), "out"),
            right: side(i.checked_sub(1), "out"),
            connector: None,
        });
    }
}

/// The walkers' and cyclists' paths of a junction, arm by arm.
#[derive(Default)]
struct ArmPaths {
    crosswalks: Vec<WalkPath>,
    cycles: Vec<WalkPath>,
    reckless: Vec<(Vec2, Vec2)>,
}

impl ArmPaths {
    /// Arm `a`'s: a crosswalk across the arm just outside the box, reckless crossings further
    /// out, and a kerb-side cycle track along the inbound lanes into the junction.
    fn add(&mut self, g: &JunctionGeometry, arm_length: f64, a: &Arm) {
        let (n, w, h) = (g.n, g.w, g.h);
        let u = Vec2::from_angle(a.angle_deg.to_radians());
        let r = u.perp();
        let across = |d: f64| (u * d + r * (n as f64 * w + 2.5), u * d - r * (n as f64 * w + 2.5));
        let (c0, c1) = across(h + 2.0);
        self.crosswalks.push(WalkPath { path: poly(vec![c0, c1]), crossing: true });
        for k in 1..=3 {
            let (q0, q1) = across(h + 6.0 + 10.0 * k as f64);
            self.reckless.push((q0, q1));
        }
        let kerb = r * (n as f64 * w - 0.6);
        self.cycles.push(WalkPath { path: poly(vec![u * (h + arm_length) + kerb, u * h + kerb]), crossing: false });
    }
}

/// The turn from arm `a` into arm `b`.
fn turn_between(a: &Arm, b: &Arm) -> Turn {
    let rel = (b.angle_deg - a.angle_deg).rem_euclid(360.0);
    if (rel - 180.0).abs() < 1.0 {
        Turn::Straight
    } else if (rel - 90.0).abs() < 1.0 {
        Turn::Right
    } else {
        Turn::Left
    }
}

/// The connectors from arm `a`'s inbound lanes into arm `b`'s outbound lanes: straight on lane
/// to lane, a right turn from the kerb-side lane, a left turn from the innermost lane; each is a
/// successor of its inbound lane.
fn connectors(g: &JunctionGeometry, a: &Arm, b: &Arm, specs: &mut Vec<LaneSpec>) {
    let (n, w, h) = (g.n, g.w, g.h);
    let turn = turn_between(a, b);
    let pairs: Vec<(usize, usize)> = match turn {
        Turn::Straight => (0..n).map(|i| (i, i)).collect(),
        Turn::Right => vec![(0, 0)],
        _ => vec![(n - 1, n - 1)],
    };
    let (ua, ub) = (Vec2::from_angle(a.angle_deg.to_radians()), Vec2::from_angle(b.angle_deg.to_radians()));
    for (i, j) in pairs {
        let p0 = ua * h + ua.perp() * g.lane_offset(i);
        let p3 = ub * h - ub.perp() * g.lane_offset(j);
        let (d0, d1) = (-ua, ub);
        let pts = if turn == Turn::Straight {
            let len = p0.dist(p3);
            let m = (len / 1.0).ceil() as usize;
            (0..=m).map(|k| p0.lerp(p3, k as f64 / m as f64)).collect()
        } else {
            // A quarter-circle-like Bezier tangent to both lanes.
            let k = 0.5523 * (p3 - p0).norm() / std::f64::consts::SQRT_2;
            cubic_bezier(p0, p0 + d0 * k, p3 - d1 * k, p3, 40)
        };
        let name = format!("{}_in_{i}>{}_out_{j}", a.name, b.name);
        let inbound = format!("{}_in_{i}", a.name);
        let outbound = format!("{}_out_{j}", b.name);
        if let Some(s) = specs.iter_mut().find(|s| s.name == inbound) {
            s.successors.push(name.clone());
        }
        specs.push(LaneSpec {
            name,
            points: pts,
            width: w,
            successors: vec![outbound],
            left: None,
            right: None,
            connector: Some(turn),
        });
    }
}

fn poly(pts: Vec<Vec2>) -> crate::geometry::Polyline {
    crate::geometry::Polyline::new(pts).unwrap_or_else(|| {
        // Only reached with degenerate builder parameters already rejected above.
        crate::geometry::Polyline::new(vec![Vec2::new(0.0, 0.0), Vec2::new(1.0, 0.0)]).expect("two distinct points")
    })
}

fn straight_lane(x0: f64, x1: f64, y: f64) -> Vec<Vec2> {
    let m = ((x1 - x0) / 2.0).ceil().max(1.0) as usize;
    (0..=m).map(|k| Vec2::new(x0 + (x1 - x0) * k as f64 / m as f64, y)).collect()
}

/// A straight multi-lane highway heading east, lanes `h_0` (rightmost, y = 0) to `h_{n-1}`.
pub fn highway(p: &HighwayParams) -> Result<Map, MapError> {
    check_lanes(p.lanes, 8)?;
    check_positive("lane_width", p.lane_width, MAX_LANE_WIDTH)?;
    check_positive("length", p.length, MAX_ROAD_LENGTH)?;
    let mut specs = Vec::new();
    for i in 0..p.lanes {
        specs.push(LaneSpec {
            name: format!("h_{i}"),
            points: straight_lane(0.0, p.length, i as f64 * p.lane_width),
            width: p.lane_width,
            successors: Vec::new(),
            left: (i + 1 < p.lanes).then(|| format!("h_{}", i + 1)),
            right: i.checked_sub(1).map(|j| format!("h_{j}")),
            connector: None,
        });
    }
    let cycles =
        vec![WalkPath { path: poly(straight_lane(0.0, p.length, -p.lane_width / 2.0 + 0.6)), crossing: false }];
    let top = (p.lanes as f64 - 0.5) * p.lane_width + 1.5;
    let reckless = (1..8)
        .map(|k| {
            let x = p.length * k as f64 / 8.0;
            (Vec2::new(x, -p.lane_width / 2.0 - 1.5), Vec2::new(x, top))
        })
        .collect();
    Map::from_specs("highway", specs, Vec::new(), cycles, reckless)
}

/// A highway heading east whose rightmost lane is joined by an on-ramp from the right.
pub fn highway_on_ramp(p: &OnRampParams) -> Result<Map, MapError> {
    check_lanes(p.lanes, 6)?;
    check_positive("lane_width", p.lane_width, MAX_LANE_WIDTH)?;
    check_positive("length", p.length, MAX_ROAD_LENGTH)?;
    check_positive("merge_length", p.merge_length, MAX_ROAD_LENGTH)?;
    check_positive("ramp_offset", p.ramp_offset, MAX_ROAD_LENGTH)?;
    if !(p.merge_x > p.merge_length + 10.0 && p.merge_x < p.length - 10.0) {
        return Err(MapError::BadParameter(
            "merge_x",
            format!("must lie between merge_length + 10 and length - 10, got {}", p.merge_x),
        ));
    }
    let w = p.lane_width;
    let mut specs = Vec::new();
    for i in 0..p.lanes {
        let y = i as f64 * w;
        for (part, x0, x1) in [("pre", 0.0, p.merge_x), ("post", p.merge_x, p.length)] {
            specs.push(LaneSpec {
                name: format!("m_{i}_{part}"),
                points: straight_lane(x0, x1, y),
                width: w,
                successors: if part == "pre" { vec![format!("m_{i}_post")] } else { Vec::new() },
                left: (i + 1 < p.lanes).then(|| format!("m_{}_{part}", i + 1)),
                right: i.checked_sub(1).map(|j| format!("m_{j}_{part}")),
                connector: None,
            });
        }
    }
    let x_curve = p.merge_x - p.merge_length;
    specs.push(LaneSpec {
        name: "ramp".into(),
        points: straight_lane(0.0, x_curve, -p.ramp_offset),
        width: w,
        successors: vec!["ramp_merge".into()],
        left: None,
        right: None,
        connector: None,
    });
    let (p0, p3) = (Vec2::new(x_curve, -p.ramp_offset), Vec2::new(p.merge_x, 0.0));
    let k = p.merge_length / 2.0;
    specs.push(LaneSpec {
        name: "ramp_merge".into(),
        points: cubic_bezier(p0, p0 + Vec2::new(k, 0.0), p3 - Vec2::new(k, 0.0), p3, 40),
        width: w,
        successors: vec!["m_0_post".into()],
        left: None,
        right: None,
        connector: Some(Turn::Merge),
    });
    let top = (p.lanes as f64 - 0.5) * w + 1.5;
    let reckless = (1..6)
        .map(|k| {
            let x = p.length * k as f64 / 6.0;
            (Vec2::new(x, -w / 2.0 - 1.5), Vec2::new(x, top))
        })
        .collect();
    let cycles = vec![WalkPath { path: poly(straight_lane(0.0, p.length, -w / 2.0 + 0.6)), crossing: false }];
    Map::from_specs("highway_on_ramp", specs, Vec::new(), cycles, reckless)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Vec2;

    #[test]
    fn four_way_has_all_lanes_connectors_and_crossing_zones() {
        let m = four_way(&JunctionParams::default()).unwrap();
        // 4 arms x 2 lanes x (in + out) = 16 road lanes; connectors per arm: 2 straight, 1 left, 1 right.
        let connectors = m.lanes().iter().filter(|l| l.connector.is_some()).count();
        assert_eq!(m.lanes().len() - connectors, 16);
        assert_eq!(connectors, 16);
        let s_in_1 = m.lane_by_name("s_in_1").unwrap();
        assert_eq!(m.lane(s_in_1.right.unwrap()).name, "s_in_0");
        assert!(s_in_1.left.is_none());
        // Straight south->north crosses straight east->west.
        let a = m.lane_by_name("s_in_0>n_out_0").unwrap().id;
        let b = m.lane_by_name("e_in_0>w_out_0").unwrap().id;
        assert!(m.zones_of(a).any(|z| (z.a == b || z.b == b) && !z.merge));
        // Straight south->north and right turn east->north merge into n_out_0.
        let r = m.lane_by_name("e_in_0>n_out_0").unwrap().id;
        assert!(m.zones_of(a).any(|z| (z.a == r || z.b == r) && z.merge));
        // Parallel straight lanes of one approach are not in conflict.
        let a1 = m.lane_by_name("s_in_1>n_out_1").unwrap().id;
        assert!(!m.zones_of(a).any(|z| z.a == a1 || z.b == a1));
    }

    #[test]
    fn lane_index_finds_the_lane_under_a_point() {
        let m = four_way(&JunctionParams::default()).unwrap();
        let l = m.lane_by_name("s_in_0").unwrap();
        let p = l.center.point_at(30.0);
        let names: Vec<&str> = m.lanes_at(p).map(|(id, _)| m.lane(id).name.as_str()).collect();
        assert_eq!(names, vec!["s_in_0"]);
        let (id, pr) = m.nearest_lane(p + Vec2::new(0.5, 0.0), Some(std::f64::consts::FRAC_PI_2)).unwrap();
        assert_eq!(m.lane(id).name, "s_in_0");
        assert!((pr.s - 30.0).abs() < 1e-6);
        assert!(m.lanes_at(Vec2::new(500.0, 500.0)).next().is_none());
    }

    #[test]
    fn t_junction_and_highways_build() {
        let t = t_junction(&JunctionParams { lanes: 1, ..Default::default() }).unwrap();
        assert!(t.lane_by_name("s_in_0>e_out_0").is_some());
        assert!(t.lane_by_name("n_in_0").is_none());
        let h = highway(&HighwayParams::default()).unwrap();
        assert_eq!(h.lanes().len(), 4);
        assert!((h.lane_by_name("h_3").unwrap().center.start().y - 11.4).abs() < 1e-9);
        let r = highway_on_ramp(&OnRampParams::default()).unwrap();
        let ramp = r.lane_by_name("ramp_merge").unwrap().id;
        assert!(r.zones_of(ramp).any(|z| z.merge), "the ramp merges into the main lane");
    }

    #[test]
    fn bad_parameters_are_rejected_with_the_field() {
        let e = four_way(&JunctionParams { lanes: 0, ..Default::default() }).unwrap_err();
        assert!(e.to_string().contains("lanes"));
        let e = highway(&HighwayParams { length: -1.0, ..Default::default() }).unwrap_err();
        assert!(e.to_string().contains("length"));
    }

    /// Seen while writing the `scenario` fuzz target, and confirmed with it (out of memory):
    /// `length = 1e9` in a scenario file sampled 500 million points; a huge lane width or corner
    /// margin did the same to a junction's straight connectors. Sizes are bounded, and the
    /// bounds themselves build.
    #[test]
    fn oversized_maps_are_refused_before_they_are_built() {
        let e = highway(&HighwayParams { length: 1e9, ..Default::default() }).unwrap_err().to_string();
        assert_eq!(e, "map parameter `length`: must be a positive number up to 10000 m, got 1000000000");
        let e = four_way(&JunctionParams { lane_width: 1e300, ..Default::default() }).unwrap_err().to_string();
        assert!(e.contains("`lane_width`: must be a positive number up to 10 m"), "{e}");
        let e = t_junction(&JunctionParams { arm_length: 1e7, ..Default::default() }).unwrap_err().to_string();
        assert!(e.contains("`arm_length`"), "{e}");
        let e = four_way(&JunctionParams { corner_margin: 1e12, ..Default::default() }).unwrap_err().to_string();
        assert!(e.contains("`corner_margin`: must be 0 to 100 m"), "{e}");
        let on_ramp = OnRampParams { length: 1e15, merge_x: 1e14, ..Default::default() };
        assert!(highway_on_ramp(&on_ramp).unwrap_err().to_string().contains("`length`"));
        assert!(highway(&HighwayParams { length: MAX_ROAD_LENGTH, lane_width: MAX_LANE_WIDTH, lanes: 8 }).is_ok());
        let widest = JunctionParams {
            lanes: 3,
            lane_width: MAX_LANE_WIDTH,
            arm_length: MAX_ARM_LENGTH,
            corner_margin: MAX_CORNER_MARGIN,
        };
        assert!(four_way(&widest).is_ok());
    }
}
