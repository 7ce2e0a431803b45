//! Generates the InterDrive benchmark suite: 46 scenario files, one per route, in
//! `scenarios/interdrive/` (REFERENCE section 3).
//!
//! ```text
//! cargo run --release -p colmin-bench --example gen_interdrive            # writes the files
//! cargo run --release -p colmin-bench --example gen_interdrive -- --check # only compares
//! cargo run --release -p colmin-bench --example gen_interdrive -- --out DIR --verbose  # elsewhere
//! ```
//!
//! Each route is designed here as a list of CAVs (spawn lane, speed, route commands) where some
//! spawn offsets (or spawn speeds) are not written by hand but solved: the CAVs of a conflicting
//! pair get the offset that makes their arrival times at the conflict point match, each CAV
//! timed by driving it ALONE through the closed loop (`colmin_bench::free_flow`, the benchmark's
//! free-flow drive: default configuration, method `none`, no other CAV and no traffic
//! participants, the reference of its time-loss figures), from the time its
//! centre first reaches the conflict point's arc length on its route. The kinematic estimate of
//! `colmin_sim::design` (3 m/s^2 to 8 m/s, 5 m/s through junction turns) is only the start: in
//! the closed loop left turners reach their conflicts 0.7 to 1.5 s before it. Without
//! coordination the CAVs of such a pair meet at the conflict point.
//!
//! The conflict point of two routes is where the first route first comes within 1.5 m of the
//! second (merging and lane changes), or, for crossings, the closest approach in the first
//! stretch where the routes are within 1.5 m of each other at headings more than 30 degrees apart.
//!
//! Junction turners spawn inside the last 15 m before their turn at about the turn speed, so
//! their timing does not hang on how the driving stack brakes for a turn. CAVs side by side in
//! neighbouring lanes must spawn 5 m apart, so a lane-change pair cannot be timed exactly: one
//! spawns just behind the other and faster, and the solver takes the speed closest to a match.
//! Every designed pair must come out within 0.3 s (checked on the file as written, after
//! rounding, in the closed loop); nothing is written unless every design passes.

use colmin_bench::config::Config;
use colmin_bench::free_flow::{free_flow, FreeFlow};
use colmin_sim::builders::{HighwayParams, JunctionParams, OnRampParams};
use colmin_sim::design::{first_conflict, Conflict, Mode, TURN_LOOKAHEAD};
use colmin_sim::map::{Map, Turn};
use colmin_sim::route::{ManeuverKind, Route, RouteCommand, Side};
use colmin_sim::scenario::{MapSpec, Scenario, ScenarioKind};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

// ---------------------------------------------------------------------------------------------
// Generator settings; the arrival estimate and the conflict search are colmin_sim::design.
/// Minimum distance between two spawn points, metres.
const MIN_SPAWN_GAP: f64 = 5.0;
/// Largest estimated arrival-time gap the generator accepts for a designed conflict, seconds.
const MAX_DESIGN_GAP: f64 = 0.3;
/// How much later the straight CAV of a straight_right route reaches the merge than the turner.
const STRAIGHT_RIGHT_LEAD: f64 = 0.15;

/// Closed-loop arrival times of two CAVs at their routes' first conflict: (conflict, t_a, t_b).
fn arrival_gap(spec: &MapSpec, map: &Map, a: &Cav, b: &Cav, mode: Mode) -> Option<(Conflict, f64, f64)> {
    let (ra, rb) = (a.route(map)?, b.route(map)?);
    let c = first_conflict(&ra.path, &rb.path, mode)?;
    Some((c, solo_drive(spec, map, a)?.time_at(c.s_a)?, solo_drive(spec, map, b)?.time_at(c.s_b)?))
}

thread_local! {
    /// Solo drives already run, by the scenario text that describes them.
    static SOLO: std::cell::RefCell<std::collections::HashMap<String, std::rc::Rc<FreeFlow>>> = Default::default();
}

/// `cav` driven alone through the closed loop: the benchmark's own free-flow drive
/// ([`colmin_bench::free_flow::free_flow`], default configuration), the same reference its
/// time-loss figures use, so the suite is timed by the drive it is scored against.
fn solo_drive(spec: &MapSpec, map: &Map, cav: &Cav) -> Option<std::rc::Rc<FreeFlow>> {
    let len = cav.length(map)?;
    let mut text = format!(
        "name = \"solo\"\nkind = \"straight_straight\"\ndescription = \"solo\"\n\n[map]\n{}\n\n[[cav]]\n",
        map_toml(spec).trim_end()
    );
    let _ = writeln!(text, "lane = \"{}\"\noffset = {}\nspeed = {}", cav.lane, fmt_f(cav.offset), fmt_f(cav.speed));
    let cmds = cav.commands();
    if !cmds.is_empty() {
        let _ = writeln!(text, "route = {}", route_toml(&cmds));
    }
    let _ = writeln!(text, "length = {}", fmt_f(len));
    if let Some(p) = SOLO.with(|c| c.borrow().get(&text).cloned()) {
        return Some(p);
    }
    let scenario = Scenario::from_toml_str(&text, "solo").ok()?;
    let drive = std::rc::Rc::new(free_flow(&scenario, &Config::default()).ok()?.into_iter().next()?);
    SOLO.with(|c| c.borrow_mut().insert(text, drive.clone()));
    Some(drive)
}

// ---------------------------------------------------------------------------------------------
// Route designs.

#[derive(Debug, Clone, Copy)]
enum Cmd {
    Turn(Turn),
    /// A lane change starting at this position along the (parallel) lanes, over 25 m.
    Change(Side, f64),
}

#[derive(Debug, Clone, Copy)]
enum End {
    /// Cut the route this many metres after its junction connector (or ramp merge) ends.
    After(f64),
    /// Cut the route where it reaches this x (highways, heading east).
    AtX(f64),
}

#[derive(Debug, Clone, Copy)]
enum Place {
    /// At this offset along the spawn lane.
    At(f64),
    /// At another CAV's offset plus `dx` (same or parallel lane).
    Rel(usize, f64),
    /// At the offset that makes this CAV reach its conflict with CAV `with` `lead` seconds after
    /// it (negative: before).
    Match { with: usize, lead: f64, mode: Mode },
}

#[derive(Debug, Clone, Copy)]
enum Speed {
    Fixed(f64),
    /// The spawn speed in `lo..=hi` that makes this CAV reach its conflict with CAV `with`
    /// `lead` seconds after it, or the nearest one to that.
    Match {
        with: usize,
        lead: f64,
        mode: Mode,
        lo: f64,
        hi: f64,
    },
}

#[derive(Debug, Clone)]
struct CavDesign {
    lane: &'static str,
    place: Place,
    speed: Speed,
    cmds: Vec<Cmd>,
    end: End,
}

fn cav(lane: &'static str, place: Place, speed: f64) -> CavDesign {
    CavDesign { lane, place, speed: Speed::Fixed(speed), cmds: Vec::new(), end: End::After(10.0) }
}

impl CavDesign {
    fn turn(mut self, t: Turn) -> Self {
        self.cmds.push(Cmd::Turn(t));
        self
    }
    fn straight(self) -> Self {
        self.turn(Turn::Straight)
    }
    fn left(self) -> Self {
        self.turn(Turn::Left)
    }
    fn right(self) -> Self {
        self.turn(Turn::Right)
    }
    fn change(mut self, side: Side, at_lane_pos: f64) -> Self {
        self.cmds.push(Cmd::Change(side, at_lane_pos));
        self
    }
    fn end(mut self, e: End) -> Self {
        self.end = e;
        self
    }
    fn speed_match(mut self, with: usize, lead: f64, mode: Mode, lo: f64, hi: f64) -> Self {
        self.speed = Speed::Match { with, lead, mode, lo, hi };
        self
    }
}

/// A CAV with its spawn resolved.
#[derive(Debug, Clone)]
struct Cav {
    lane: &'static str,
    offset: f64,
    speed: f64,
    cmds: Vec<Cmd>,
    end: End,
}

impl Cav {
    fn commands(&self) -> Vec<RouteCommand> {
        self.cmds
            .iter()
            .map(|c| match *c {
                Cmd::Turn(turn) => RouteCommand::Turn { turn },
                Cmd::Change(change, pos) => {
                    RouteCommand::Change { change, at: round1(pos - self.offset), length: 25.0 }
                }
            })
            .collect()
    }
    /// The route length the file states.
    fn length(&self, map: &Map) -> Option<f64> {
        let full = Route::build(map, self.lane, self.offset, &self.commands(), None).ok()?;
        let l = match self.end {
            End::After(margin) => {
                let m = full
                    .maneuvers
                    .iter()
                    .rfind(|m| !matches!(m.kind, ManeuverKind::ChangeLeft | ManeuverKind::ChangeRight))?;
                m.s1 + margin
            }
            End::AtX(x) => {
                let p = &full.path;
                if p.end().x <= x {
                    return None;
                }
                let (mut lo, mut hi) = (0.0, p.length());
                for _ in 0..60 {
                    let mid = 0.5 * (lo + hi);
                    if p.point_at(mid).x < x {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                hi
            }
        };
        Some(round1(l))
    }
    fn route(&self, map: &Map) -> Option<Route> {
        let len = self.length(map)?;
        Route::build(map, self.lane, self.offset, &self.commands(), Some(len)).ok()
    }
}

fn round1(x: f64) -> f64 {
    (x * 10.0).round() / 10.0
}

/// A conflict the design times: CAV `b` against CAV `a` (indices), and how.
#[derive(Debug, Clone, Copy)]
struct Pair {
    a: usize,
    b: usize,
    mode: Mode,
}

struct Design {
    kind: ScenarioKind,
    description: String,
    map: MapSpec,
    cavs: Vec<CavDesign>,
}

fn design(kind: ScenarioKind, map: MapSpec, description: &str, cavs: Vec<CavDesign>) -> Design {
    Design { kind, description: description.to_string(), map, cavs }
}

/// Bisection for `f(x) = 0` on `[lo, hi]`, scanning for a sign change first (f may be undefined
/// in places); where there is none, the defined point with the smallest |f|.
fn solve(lo: f64, hi: f64, f: impl Fn(f64) -> Option<f64>) -> Option<f64> {
    let n = 200;
    let xs: Vec<f64> = (0..=n).map(|k| lo + (hi - lo) * k as f64 / n as f64).collect();
    let vals: Vec<Option<f64>> = xs.iter().map(|&x| f(x)).collect();
    for k in 0..n {
        if let (Some(f0), Some(f1)) = (vals[k], vals[k + 1]) {
            if f0 == 0.0 {
                return Some(xs[k]);
            }
            if f0.signum() != f1.signum() {
                let (mut a, mut b, mut fa) = (xs[k], xs[k + 1], f0);
                for _ in 0..50 {
                    let m = 0.5 * (a + b);
                    let fm = f(m)?;
                    if fm.signum() == fa.signum() {
                        a = m;
                        fa = fm;
                    } else {
                        b = m;
                    }
                }
                return Some(0.5 * (a + b));
            }
        }
    }
    xs.iter().zip(&vals).filter_map(|(&x, v)| v.map(|v| (x, v.abs()))).min_by(|p, q| p.1.total_cmp(&q.1)).map(|p| p.0)
}

/// The CAVs a design's CAV is placed relative to.
fn depends_on(c: &CavDesign) -> Vec<usize> {
    let mut v = Vec::new();
    match c.place {
        Place::At(_) => {}
        Place::Rel(of, _) => v.push(of),
        Place::Match { with, .. } => v.push(with),
    }
    if let Speed::Match { with, .. } = c.speed {
        v.push(with);
    }
    v
}

/// Resolves the spawns of a design, each CAV once those it depends on are resolved.
fn resolve(d: &Design, map: &Map) -> (Vec<Cav>, Vec<Pair>) {
    let mut cavs: Vec<Option<Cav>> = vec![None; d.cavs.len()];
    let mut pairs = Vec::new();
    while cavs.iter().any(Option::is_none) {
        let ready = (0..d.cavs.len())
            .find(|&i| cavs[i].is_none() && depends_on(&d.cavs[i]).iter().all(|&j| cavs[j].is_some()))
            .unwrap_or_else(|| panic!("{:?}: the placements of its CAVs depend on each other in a circle", d.kind));
        let (i, c) = (ready, &d.cavs[ready]);
        let lane_len = map.lane_by_name(c.lane).unwrap_or_else(|| panic!("{:?}: no lane {}", d.kind, c.lane)).length();
        let mut cur = Cav { lane: c.lane, offset: 0.0, speed: 6.0, cmds: c.cmds.clone(), end: c.end };
        if let Speed::Fixed(v) = c.speed {
            cur.speed = v;
        }
        let other = |j: usize| cavs[j].as_ref().expect("resolved before");
        let gap_with = |cav: &Cav, with: &Cav, mode: Mode, lead: f64| -> Option<f64> {
            let (_, ta, tb) = arrival_gap(&d.map, map, with, cav, mode)?;
            Some(tb - ta - lead)
        };
        match c.place {
            Place::At(o) => cur.offset = o,
            Place::Rel(of, dx) => cur.offset = other(of).offset + dx,
            Place::Match { with, lead, mode } => {
                // For a speed that is solved too, place at the middle of its range first.
                if let Speed::Match { lo, hi, .. } = c.speed {
                    cur.speed = 0.5 * (lo + hi);
                }
                let o = solve(1.0, lane_len - 1.0, |o| {
                    let mut t = cur.clone();
                    t.offset = o;
                    gap_with(&t, other(with), mode, lead)
                })
                .unwrap_or_else(|| panic!("{:?} cav{}: no offset meets cav{}", d.kind, i + 1, with + 1));
                cur.offset = round1(o);
                pairs.push(Pair { a: with, b: i, mode });
            }
        }
        if let Speed::Match { with, lead, mode, lo, hi } = c.speed {
            let v = solve(lo, hi, |v| {
                let mut t = cur.clone();
                t.speed = v;
                gap_with(&t, other(with), mode, lead)
            })
            .unwrap_or_else(|| panic!("{:?} cav{}: no speed meets cav{}", d.kind, i + 1, with + 1));
            cur.speed = round1(v);
            pairs.push(Pair { a: with, b: i, mode });
        }
        cur.offset = round1(cur.offset);
        cavs[i] = Some(cur);
    }
    (cavs.into_iter().map(|c| c.expect("all resolved")).collect(), pairs)
}

// ---------------------------------------------------------------------------------------------
// The suite.

use Mode::{Approach, Crossing};
use Side::{Left as L, Right as R};

fn four_way() -> MapSpec {
    MapSpec::FourWay(JunctionParams::default())
}
fn four_way_with(f: impl FnOnce(&mut JunctionParams)) -> MapSpec {
    let mut p = JunctionParams::default();
    f(&mut p);
    MapSpec::FourWay(p)
}
fn t_junction() -> MapSpec {
    MapSpec::TJunction(JunctionParams::default())
}
fn t_junction_with(f: impl FnOnce(&mut JunctionParams)) -> MapSpec {
    let mut p = JunctionParams::default();
    f(&mut p);
    MapSpec::TJunction(p)
}
fn highway(lanes: usize) -> MapSpec {
    MapSpec::Highway(HighwayParams { lanes, ..HighwayParams::default() })
}
fn on_ramp(f: impl FnOnce(&mut OnRampParams)) -> MapSpec {
    let mut p = OnRampParams::default();
    f(&mut p);
    MapSpec::HighwayOnRamp(p)
}

/// Matches the offset of this CAV against CAV `with` (same arrival, or `lead` seconds later).
fn at_match(with: usize, lead: f64, mode: Mode) -> Place {
    Place::Match { with, lead, mode }
}

fn straight_straight() -> Vec<Design> {
    use ScenarioKind::StraightStraight as K;
    let m = |w| at_match(w, 0.0, Crossing);
    vec![
        design(
            K,
            four_way(),
            "cav1 goes straight north from s_in_0, cav2 straight west from e_in_0; they reach \
             the crossing in the north-east of the junction together",
            vec![cav("s_in_0", Place::At(46.0), 6.0).straight(), cav("e_in_0", m(0), 7.0).straight()],
        ),
        design(
            K,
            four_way(),
            "cav1 goes straight east from w_in_1, cav2 straight north from s_in_1; their \
             paths cross just south-east of the junction centre at the same time",
            vec![cav("w_in_1", Place::At(51.0), 5.0).straight(), cav("s_in_1", m(0), 7.5).straight()],
        ),
        design(
            K,
            four_way(),
            "cav1 goes straight south from n_in_0 at cruise speed, cav2 straight east from \
             w_in_1 starting slow; they cross in the south-west of the junction together",
            vec![cav("n_in_0", Place::At(41.0), 8.0).straight(), cav("w_in_1", m(0), 4.5).straight()],
        ),
        design(
            K,
            four_way_with(|p| p.arm_length = 60.0),
            "on a junction with 60 m arms, cav1 goes straight west from e_in_1, cav2 straight \
             south from n_in_1; they cross north-west of the centre together",
            vec![cav("e_in_1", Place::At(28.0), 6.5).straight(), cav("n_in_1", m(0), 5.5).straight()],
        ),
    ]
}

/// Length of the junction arms (the builders' default).
const ARM: f64 = 80.0;

/// `d` metres before the junction: for a CAV that turns there, inside the 15 m before the turn
/// where it already drives at turn speed, so its timing does not hang on how it brakes for it.
fn zone(d: f64) -> Place {
    assert!(d < TURN_LOOKAHEAD, "a turner placed {d} m before the junction is outside the turn zone");
    Place::At(ARM - d)
}

fn straight_left() -> Vec<Design> {
    use ScenarioKind::StraightLeft as K;
    let m = |w| at_match(w, 0.0, Crossing);
    vec![
        design(
            K,
            four_way(),
            "cav1 goes straight north from s_in_0; cav2 comes from the east side road \
             (e_in_1) and turns left to the south across cav1's path at the same time",
            vec![cav("s_in_0", m(1), 7.0).straight(), cav("e_in_1", zone(12.0), 4.5).left()],
        ),
        design(
            K,
            four_way(),
            "cav1 goes straight north from the inner lane s_in_1; cav2 turns left from e_in_1 \
             to the south and crosses cav1's lane inside the junction together with it",
            vec![cav("s_in_1", m(1), 6.0).straight(), cav("e_in_1", zone(14.0), 4.2).left()],
        ),
        design(
            K,
            four_way(),
            "cav1 goes straight west from e_in_0 at cruise speed; cav2 comes from the north \
             (n_in_1) and turns left to the east across cav1's path",
            vec![cav("e_in_0", m(1), 8.0).straight(), cav("n_in_1", zone(11.0), 5.0).left()],
        ),
        design(
            K,
            four_way(),
            "cav1 goes straight east from w_in_1 starting slow; cav2 comes from the south \
             (s_in_1) and turns left to the west across cav1's lane",
            vec![cav("w_in_1", m(1), 5.0).straight(), cav("s_in_1", zone(13.0), 4.0).left()],
        ),
        design(
            K,
            t_junction(),
            "T-junction: cav1 goes straight east along the main road from w_in_0; cav2 turns \
             left out of the side road (s_in_1) to the west across cav1's path",
            vec![cav("w_in_0", m(1), 6.5).straight(), cav("s_in_1", zone(14.5), 4.8).left()],
        ),
        design(
            K,
            four_way(),
            "cav1 goes straight south from n_in_0; cav2 comes from the west (w_in_1) and \
             turns left to the north across cav1's path at the same time",
            vec![cav("n_in_0", m(1), 5.5).straight(), cav("w_in_1", zone(12.5), 4.4).left()],
        ),
    ]
}

fn opposite_lane() -> Vec<Design> {
    use ScenarioKind::OppositeLane as K;
    let m = |w| at_match(w, 0.0, Crossing);
    vec![
        design(
            K,
            four_way(),
            "cav1 turns left from s_in_1 to the west across the oncoming lanes, where cav2 \
             (n_in_1) and cav3 (n_in_0) come straight south, each reaching cav1's path with \
it",
            vec![
                cav("s_in_1", zone(13.0), 4.5).left(),
                cav("n_in_1", m(0), 7.0).straight(),
                cav("n_in_0", m(0), 6.0).straight(),
            ],
        ),
        design(
            K,
            four_way(),
            "cav1 turns left from e_in_1 to the south across the oncoming lanes, where cav2 \
             (w_in_1) and cav3 (w_in_0) come straight east; cav4 follows cav1 and turns left \
too",
            vec![
                cav("e_in_1", zone(11.0), 5.0).left(),
                cav("w_in_1", m(0), 8.0).straight(),
                cav("w_in_0", m(0), 5.5).straight(),
                cav("e_in_1", Place::Rel(0, -14.0), 6.0).left(),
            ],
        ),
        design(
            K,
            four_way(),
            "cav1 turns left from n_in_1 to the east across the oncoming lanes, where cav2 \
             (s_in_1) and cav3 (s_in_0) come straight north; cav4 follows cav2 straight",
            vec![
                cav("n_in_1", zone(14.0), 4.2).left(),
                cav("s_in_1", m(0), 6.5).straight(),
                cav("s_in_0", m(0), 7.5).straight(),
                cav("s_in_1", Place::Rel(1, -16.0), 6.5).straight(),
            ],
        ),
        design(
            K,
            four_way(),
            "cav1 turns left from w_in_1 to the north across the oncoming lanes, where cav2 \
             (e_in_1) and cav3 (e_in_0) come straight west; cav4 follows cav3 straight",
            vec![
                cav("w_in_1", zone(12.0), 4.8).left(),
                cav("e_in_1", m(0), 7.0).straight(),
                cav("e_in_0", m(0), 6.0).straight(),
                cav("e_in_0", Place::Rel(2, -15.0), 6.0).straight(),
            ],
        ),
    ]
}

fn chaos() -> Vec<Design> {
    use ScenarioKind::Chaos as K;
    let m = |w| at_match(w, 0.0, Crossing);
    vec![
        design(
            K,
            four_way(),
            "six CAVs from the south, north and east at once: cav1 turns left from s_in_1, \
             cav2 comes straight south, cav3 straight west, cav4 straight north, cav5 turns \
right from n_in_0, cav6 follows cav3 and turns right",
            vec![
                // Timed backwards from cav4: from the outer lane, even at the stop line and
                // 8 m/s it reaches the north-east crossing 2 s in, later than a chain started
                // from the turner in its turn zone can wait for it.
                cav("s_in_1", m(1), 5.0).left(),
                cav("n_in_1", m(2), 7.0).straight(),
                cav("e_in_0", m(3), 8.0).straight(),
                cav("s_in_0", Place::At(78.0), 8.0).straight(),
                cav("n_in_0", zone(10.0), 5.0).right(),
                cav("e_in_0", Place::Rel(2, -13.0), 6.0).right(),
            ],
        ),
        design(
            K,
            four_way(),
            "eight CAVs from all four approaches at once: left turns from e_in_1 and n_in_1 \
             across straight traffic from the south, west, east and north, a follower turning \
left behind the CAV from the west",
            vec![
                cav("e_in_1", zone(12.0), 5.0).left(),
                cav("s_in_0", m(0), 6.0).straight(),
                cav("w_in_1", m(0), 7.0).straight(),
                cav("n_in_1", zone(14.0), 4.5).left(),
                cav("s_in_1", m(2), 7.0).straight(),
                cav("e_in_0", m(1), 6.5).straight(),
                cav("n_in_0", m(5), 6.0).straight(),
                cav("w_in_1", Place::Rel(2, -13.0), 7.0).left(),
            ],
        ),
        design(
            K,
            t_junction(),
            "T-junction, eight CAVs from its three approaches: left turns out of the side \
             road (s_in_1) and from e_in_1 across the straight traffic of the main road, a \
right turn from s_in_0 into it, followers behind",
            vec![
                cav("s_in_1", zone(13.0), 5.0).left(),
                cav("w_in_0", m(0), 7.0).straight(),
                cav("w_in_1", m(0), 6.0).straight(),
                cav("e_in_1", zone(11.0), 4.6).left(),
                cav("e_in_1", Place::Rel(3, -13.0), 6.0).straight(),
                cav("s_in_0", zone(9.0), 5.0).right(),
                cav("w_in_0", Place::Rel(1, -13.0), 7.0).right(),
                cav("s_in_1", Place::Rel(0, -14.0), 5.0).left(),
            ],
        ),
        design(
            K,
            four_way(),
            "eight CAVs from all four approaches: straight west (e_in_1), east (w_in_0) and \
             south (n_in_1, n_in_0), left turns from the south and the west, right turns from \
the south and the east, all meeting inside the junction",
            vec![
                cav("e_in_1", Place::At(42.0), 7.0).straight(),
                cav("n_in_1", m(0), 6.0).straight(),
                cav("s_in_1", zone(12.0), 4.8).left(),
                cav("w_in_1", zone(3.0), 5.0).left(),
                cav("w_in_0", m(2), 6.5).straight(),
                cav("s_in_0", zone(8.0), 4.6).right(),
                cav("e_in_0", zone(10.0), 5.0).right(),
                cav("n_in_0", m(0), 7.5).straight(),
            ],
        ),
    ]
}

fn neighbour_lane() -> Vec<Design> {
    use ScenarioKind::NeighbourLane as K;
    let sm = |w| (w, 0.0, Approach, 4.0, 8.0);
    let beside = |lane, of, dx, (w, lead, mode, lo, hi): (usize, f64, Mode, f64, f64)| {
        cav(lane, Place::Rel(of, dx), 6.0).speed_match(w, lead, mode, lo, hi)
    };
    vec![
        design(
            K,
            highway(2),
            "two-lane highway: cav1 drives in h_1; cav2, beside it in h_0 and slightly behind \
             but faster, changes left into h_1 right next to it",
            vec![
                cav("h_1", Place::At(30.0), 4.4).end(End::AtX(180.0)),
                beside("h_0", 0, -3.3, sm(0)).change(L, 45.0).end(End::AtX(180.0)),
            ],
        ),
        design(
            K,
            highway(3),
            "three-lane highway: cav1 drives in the middle lane h_1; cav2, beside it in h_2 \
             and slightly behind, changes right into h_1 alongside it",
            vec![
                cav("h_1", Place::At(60.0), 4.2).end(End::AtX(230.0)),
                beside("h_2", 0, -3.3, sm(0)).change(R, 78.0).end(End::AtX(230.0)),
            ],
        ),
        design(
            K,
            highway(4),
            "four-lane highway: cav1 drives in h_2; cav2, beside it in h_1 and a little \
             behind, changes left into h_2 just as it draws level",
            vec![
                cav("h_2", Place::At(100.0), 4.0).end(End::AtX(280.0)),
                beside("h_1", 0, -3.5, sm(0)).change(L, 112.0).end(End::AtX(280.0)),
            ],
        ),
        design(
            K,
            four_way(),
            "on the south approach cav1 goes straight in s_in_0; cav2, beside it in s_in_1 \
             and slightly behind, changes right into s_in_0 next to it and then turns right",
            vec![
                cav("s_in_0", Place::At(36.0), 4.0).straight(),
                beside("s_in_1", 0, -3.6, sm(0)).change(R, 46.0).right(),
            ],
        ),
        design(
            K,
            four_way(),
            "on the east approach cav1 goes straight in e_in_1; cav2, beside it in e_in_0 and \
             slightly behind, changes left into e_in_1 next to it and then turns left",
            vec![
                cav("e_in_1", Place::At(41.0), 4.2).straight(),
                beside("e_in_0", 0, -3.6, sm(0)).change(L, 52.0).left(),
            ],
        ),
        design(
            K,
            t_junction(),
            "T-junction main road: cav1 goes straight east in w_in_1; cav2, beside it in \
             w_in_0 and slightly behind, changes left into w_in_1 next to it and goes \
straight on",
            vec![
                cav("w_in_1", Place::At(32.0), 4.0).straight(),
                beside("w_in_0", 0, -3.8, sm(0)).change(L, 42.0).straight(),
            ],
        ),
    ]
}

fn straight_right() -> Vec<Design> {
    use ScenarioKind::StraightRight as K;
    // The straight CAV arrives just after the turner: the turner enters the lane just ahead of it.
    let m = |w| at_match(w, STRAIGHT_RIGHT_LEAD, Approach);
    vec![
        design(
            K,
            four_way(),
            "cav1 goes straight north from s_in_0 into n_out_0; cav2 turns right from the \
             east side road (e_in_0) into the same lane just ahead of it",
            vec![cav("s_in_0", m(1), 7.0).straight(), cav("e_in_0", zone(13.0), 4.5).right()],
        ),
        design(
            K,
            four_way(),
            "cav1 goes straight east from w_in_0 into e_out_0; cav2 turns right from the \
             south (s_in_0) into the same lane just ahead of it",
            vec![cav("w_in_0", m(1), 6.0).straight(), cav("s_in_0", zone(14.5), 4.2).right()],
        ),
        design(
            K,
            four_way(),
            "cav1 comes straight south from n_in_0 at cruise speed into s_out_0; cav2 turns \
             right from the west (w_in_0) into the same lane just ahead of it",
            vec![cav("n_in_0", m(1), 8.0).straight(), cav("w_in_0", zone(11.0), 5.0).right()],
        ),
        design(
            K,
            four_way(),
            "cav1 goes straight west from e_in_0 starting slow into w_out_0; cav2 turns right \
             from the north (n_in_0) into the same lane just ahead of it",
            vec![cav("e_in_0", m(1), 5.0).straight(), cav("n_in_0", zone(14.0), 4.4).right()],
        ),
        design(
            K,
            t_junction(),
            "T-junction: cav1 goes straight east along the main road from w_in_0 into \
             e_out_0; cav2 turns right out of the side road (s_in_0) into the same lane just \
ahead of it",
            vec![cav("w_in_0", m(1), 6.5).straight(), cav("s_in_0", zone(12.0), 4.8).right()],
        ),
        design(
            K,
            t_junction_with(|p| p.lanes = 1),
            "single-lane T-junction: cav1 goes straight east along the main road from w_in_0; \
             cav2 turns right out of the side road (s_in_0) into the same lane just ahead of \
it",
            vec![cav("w_in_0", m(1), 5.5).straight(), cav("s_in_0", zone(10.0), 4.0).right()],
        ),
    ]
}

fn left_right() -> Vec<Design> {
    use ScenarioKind::LeftRight as K;
    let one = || four_way_with(|p| p.lanes = 1);
    let m = |w| at_match(w, 0.0, Approach);
    vec![
        design(
            K,
            one(),
            "single-lane junction: cav1 turns left from the east side road and cav2 right \
             from the west side road, both into s_out_0 at the same time; cav3 follows cav2 \
and goes straight east across cav1's path",
            vec![
                cav("e_in_0", zone(9.0), 4.6).left(),
                cav("w_in_0", m(0), 5.0).right(),
                cav("w_in_0", Place::Rel(1, -13.0), 5.5).straight(),
            ],
        ),
        design(
            K,
            one(),
            "single-lane junction: cav1 turns left from the west and cav2 right from the \
             east, both into n_out_0 at the same time; cav3 comes straight south across \
cav1's path, cav4 follows cav2 and turns right too",
            vec![
                cav("w_in_0", zone(8.0), 5.0).left(),
                cav("e_in_0", m(0), 4.8).right(),
                cav("n_in_0", Place::At(36.0), 6.0).straight(),
                cav("e_in_0", Place::Rel(1, -14.0), 4.5).right(),
            ],
        ),
        design(
            K,
            one(),
            "single-lane junction: cav1 turns left from the north and cav2 right from the \
             south, both into e_out_0 at the same time; cav3 follows cav1 straight south, \
cav4 comes straight west later",
            vec![
                cav("n_in_0", zone(10.0), 4.2).left(),
                cav("s_in_0", m(0), 5.2).right(),
                cav("n_in_0", Place::Rel(0, -13.0), 5.5).straight(),
                cav("e_in_0", Place::At(26.0), 6.0).straight(),
            ],
        ),
        design(
            K,
            one(),
            "single-lane junction: cav1 turns left from the south and cav2 right from the \
             north, both into w_out_0 at the same time; cav3 follows cav1 and turns right, \
cav4 follows cav2 straight south",
            vec![
                cav("s_in_0", zone(8.5), 4.8).left(),
                cav("n_in_0", m(0), 5.0).right(),
                cav("s_in_0", Place::Rel(0, -14.0), 5.0).right(),
                cav("n_in_0", Place::Rel(1, -12.0), 6.0).straight(),
            ],
        ),
    ]
}

fn highway_merge() -> Vec<Design> {
    use ScenarioKind::HighwayMerge as K;
    let m = |w, lead| at_match(w, lead, Approach);
    vec![
        design(
            K,
            on_ramp(|_| {}),
            "cav1 comes up the on-ramp and merges into m_0 where cav2 drives straight and \
             reaches the merge point with it; cav3 drives straight in m_1 beside them",
            vec![
                cav("ramp", Place::At(30.0), 6.0).end(End::AtX(128.0)),
                cav("m_0_pre", m(0, 0.0), 7.0).end(End::AtX(128.0)),
                cav("m_1_pre", Place::Rel(1, 6.0), 7.0).end(End::AtX(128.0)),
            ],
        ),
        design(
            K,
            on_ramp(|p| {
                p.merge_x = 100.0;
                p.merge_length = 40.0;
            }),
            "short ramp (merge at x = 100): cav1 merges from the ramp into m_0 between cav2, \
             which reaches the merge point with it, and cav3 following cav2; cav4 drives \
straight in m_1",
            vec![
                cav("ramp", Place::At(25.0), 5.0).end(End::AtX(112.0)),
                cav("m_0_pre", m(0, 0.0), 8.0).end(End::AtX(112.0)),
                cav("m_0_pre", Place::Rel(1, -14.0), 8.0).end(End::AtX(112.0)),
                cav("m_1_pre", Place::Rel(1, -5.0), 6.0).end(End::AtX(112.0)),
            ],
        ),
        design(
            K,
            on_ramp(|p| {
                p.lanes = 3;
                p.merge_x = 120.0;
                p.merge_length = 50.0;
            }),
            "three-lane highway, long ramp: cav1 and cav2 (following) merge from the ramp \
             into m_0, where cav3 drives straight and reaches the merge point with cav1; cav4 \
drives in m_1",
            vec![
                cav("ramp", Place::At(45.0), 7.0).end(End::AtX(135.0)),
                cav("ramp", Place::Rel(0, -12.5), 7.0).end(End::AtX(135.0)),
                cav("m_0_pre", m(0, 0.0), 6.0).end(End::AtX(135.0)),
                cav("m_1_pre", Place::Rel(2, 8.0), 6.5).end(End::AtX(135.0)),
            ],
        ),
        design(
            K,
            on_ramp(|p| p.merge_length = 35.0),
            "steep ramp (35 m merge curve): cav1 merges slowly into m_0, where cav2 drives \
             straight and reaches the merge point just ahead of it; cav3 follows cav2 and \
cav4 drives in m_1",
            vec![
                cav("ramp", Place::At(40.0), 4.5).end(End::AtX(130.0)),
                cav("m_0_pre", m(0, -0.2), 6.5).end(End::AtX(130.0)),
                cav("m_0_pre", Place::Rel(1, -11.0), 6.5).end(End::AtX(130.0)),
                cav("m_1_pre", Place::Rel(1, 7.0), 7.5).end(End::AtX(130.0)),
            ],
        ),
    ]
}

fn change_right_straight() -> Vec<Design> {
    use ScenarioKind::ChangeRightStraight as K;
    let sm = |w| (w, 0.0, Approach, 4.0, 8.0);
    let beside = |lane, of, dx, (w, lead, mode, lo, hi): (usize, f64, Mode, f64, f64)| {
        cav(lane, Place::Rel(of, dx), 6.0).speed_match(w, lead, mode, lo, hi)
    };
    vec![
        design(
            K,
            four_way(),
            "south approach: cav1 goes straight in s_in_0 with cav3 following; cav2, in \
             s_in_1 slightly behind cav1, changes right into s_in_0 beside it and turns right",
            vec![
                cav("s_in_0", Place::At(42.0), 4.0).straight(),
                beside("s_in_1", 0, -3.6, sm(0)).change(R, 52.0).right(),
                cav("s_in_0", Place::Rel(0, -13.0), 5.0).straight(),
            ],
        ),
        design(
            K,
            four_way(),
            "east approach: two CAVs in e_in_1 (cav2, cav4) change right into e_in_0, each \
             beside one of the two CAVs going straight there (cav1, cav3)",
            vec![
                cav("e_in_0", Place::At(38.0), 4.0).straight(),
                beside("e_in_1", 0, -3.6, sm(0)).change(R, 48.0).straight(),
                cav("e_in_0", Place::Rel(0, -15.0), 4.2).straight(),
                beside("e_in_1", 2, -3.6, sm(2)).change(R, 33.0).straight(),
            ],
        ),
        design(
            K,
            four_way(),
            "north approach: cav1, in n_in_1 slightly ahead of cav2 and slower, changes right \
             into n_in_0 beside it and turns right; cav2 goes straight, cav3 follows cav1 \
straight in n_in_1, cav4 follows cav2",
            vec![
                cav("n_in_1", Place::At(46.0), 4.0).change(R, 53.0).right(),
                cav("n_in_0", Place::Rel(0, -3.6), 6.0).speed_match(0, 0.0, Approach, 4.0, 8.0).straight(),
                cav("n_in_1", Place::Rel(0, -14.0), 6.0).straight(),
                cav("n_in_0", Place::Rel(1, -16.0), 6.0).straight(),
            ],
        ),
        design(
            K,
            t_junction(),
            "T-junction main road: cav2, in w_in_1 slightly behind cav1, changes right into \
             w_in_0 beside it and turns right into the side road; cav1 goes straight, cav3 \
follows it and turns right, cav4 goes straight in w_in_1 ahead",
            vec![
                cav("w_in_0", Place::At(40.0), 4.2).straight(),
                beside("w_in_1", 0, -3.6, sm(0)).change(R, 48.0).right(),
                cav("w_in_0", Place::Rel(0, -15.0), 5.0).right(),
                cav("w_in_1", Place::Rel(0, 12.0), 6.0).straight(),
            ],
        ),
    ]
}

fn highway_lane_change() -> Vec<Design> {
    use ScenarioKind::HighwayLaneChange as K;
    let hw = || highway(4);
    let sm = |w| (w, 0.0, Approach, 4.0, 8.0);
    let beside = |lane, of, dx, (w, lead, mode, lo, hi): (usize, f64, Mode, f64, f64)| {
        cav(lane, Place::Rel(of, dx), 6.0).speed_match(w, lead, mode, lo, hi)
    };
    let m = |w| at_match(w, 0.0, Approach);
    let e = |x| End::AtX(x);
    vec![
        design(
            K,
            hw(),
            "six CAVs on a four-lane highway: cav1 (h_0) and cav2 (h_2) change into h_1 side \
             by side at the same spot; cav4 (h_3) cuts into h_2 next to cav3; cav5 and cav6 \
drive on behind",
            vec![
                cav("h_0", Place::At(40.0), 6.0).change(L, 70.0).end(e(300.0)),
                cav("h_2", m(0), 6.0).change(R, 70.0).end(e(300.0)),
                cav("h_2", Place::At(64.0), 4.0).end(e(300.0)),
                beside("h_3", 2, -3.3, sm(2)).change(R, 80.0).end(e(300.0)),
                cav("h_1", Place::At(20.0), 8.0).end(e(300.0)),
                cav("h_0", Place::At(25.0), 7.0).change(L, 120.0).end(e(300.0)),
            ],
        ),
        design(
            K,
            hw(),
            "seven CAVs on a four-lane highway: cav1 (h_1) and cav2 (h_2) swap lanes; cav3 \
             (h_0) and cav4 (h_2) converge on h_1 further on; cav6 cuts left into h_3 next to \
cav5; cav7 drives straight behind",
            vec![
                cav("h_1", Place::At(50.0), 7.0).change(L, 75.0).end(e(380.0)),
                beside("h_2", 0, 4.0, (0, 0.0, Approach, 4.0, 7.0)).change(R, 75.0).end(e(380.0)),
                cav("h_0", Place::At(92.0), 5.0).change(L, 118.0).end(e(380.0)),
                cav("h_2", m(2), 5.0).change(R, 118.0).end(e(380.0)),
                cav("h_3", Place::At(72.0), 4.0).end(e(380.0)),
                beside("h_2", 4, -3.3, sm(4)).change(L, 86.0).end(e(380.0)),
                cav("h_0", Place::At(30.0), 8.0).end(e(380.0)),
            ],
        ),
        design(
            K,
            hw(),
            "eight CAVs on a four-lane highway: cav1 crosses from h_0 to h_2 and cav2 from \
             h_3 to h_1, two lane changes each, crossing each other; cav3 drives in h_1 just \
ahead of cav1 as it cuts in, cav4 in h_2 ahead of cav2; cav5 changes left later; \
three more drive straight",
            vec![
                cav("h_0", Place::At(40.0), 7.5).change(L, 70.0).change(L, 100.0).end(e(440.0)),
                cav("h_3", m(0), 7.5).change(R, 70.0).change(R, 100.0).end(e(440.0)),
                beside("h_1", 0, 3.4, (0, 0.0, Approach, 4.0, 7.5)).end(e(440.0)),
                cav("h_2", Place::At(60.0), 5.0).end(e(440.0)),
                cav("h_0", Place::At(62.0), 5.0).change(L, 140.0).end(e(440.0)),
                cav("h_3", Place::At(20.0), 7.0).end(e(440.0)),
                cav("h_1", Place::At(15.0), 8.0).end(e(440.0)),
                cav("h_0", Place::At(25.0), 6.5).end(e(440.0)),
            ],
        ),
        design(
            K,
            hw(),
            "eight CAVs on a four-lane highway: two lane swaps side by side (h_0 with h_1, \
             h_2 with h_3), then cav5 (h_1) and cav6 (h_3) converge on h_2; cav7 and cav8 \
drive straight behind",
            vec![
                cav("h_0", Place::At(60.0), 7.5).change(L, 85.0).end(e(480.0)),
                beside("h_1", 0, 4.0, (0, 0.0, Approach, 4.0, 7.5)).change(R, 85.0).end(e(480.0)),
                cav("h_2", Place::At(80.0), 7.0).change(L, 105.0).end(e(480.0)),
                beside("h_3", 2, 4.0, (2, 0.0, Approach, 4.0, 7.0)).change(R, 105.0).end(e(480.0)),
                cav("h_1", Place::At(112.0), 5.0).change(L, 140.0).end(e(480.0)),
                cav("h_3", m(4), 5.0).change(R, 140.0).end(e(480.0)),
                cav("h_0", Place::At(35.0), 8.0).end(e(480.0)),
                cav("h_2", Place::At(40.0), 6.0).end(e(480.0)),
            ],
        ),
    ]
}

// ---------------------------------------------------------------------------------------------
// Output.

fn category_prefix(kind: ScenarioKind) -> &'static str {
    match kind.category() {
        colmin_sim::scenario::Category::IC => "ic",
        colmin_sim::scenario::Category::LM => "lm",
        colmin_sim::scenario::Category::LC => "lc",
    }
}

fn fmt_f(x: f64) -> String {
    let r = round1(x);
    if r == r.trunc() {
        format!("{r:.1}")
    } else {
        format!("{r}")
    }
}

fn map_toml(m: &MapSpec) -> String {
    let mut s = String::new();
    let jp = |s: &mut String, p: &JunctionParams| {
        let d = JunctionParams::default();
        if p.lanes != d.lanes {
            let _ = writeln!(s, "lanes = {}", p.lanes);
        }
        if p.lane_width != d.lane_width {
            let _ = writeln!(s, "lane_width = {}", fmt_f(p.lane_width));
        }
        if p.arm_length != d.arm_length {
            let _ = writeln!(s, "arm_length = {}", fmt_f(p.arm_length));
        }
        if p.corner_margin != d.corner_margin {
            let _ = writeln!(s, "corner_margin = {}", fmt_f(p.corner_margin));
        }
    };
    match m {
        MapSpec::FourWay(p) => {
            s.push_str("builder = \"four_way\"\n");
            jp(&mut s, p);
        }
        MapSpec::TJunction(p) => {
            s.push_str("builder = \"t_junction\"\n");
            jp(&mut s, p);
        }
        MapSpec::Highway(p) => {
            let d = HighwayParams::default();
            s.push_str("builder = \"highway\"\n");
            if p.lanes != d.lanes {
                let _ = writeln!(s, "lanes = {}", p.lanes);
            }
            if p.lane_width != d.lane_width {
                let _ = writeln!(s, "lane_width = {}", fmt_f(p.lane_width));
            }
            if p.length != d.length {
                let _ = writeln!(s, "length = {}", fmt_f(p.length));
            }
        }
        MapSpec::HighwayOnRamp(p) => {
            let d = OnRampParams::default();
            s.push_str("builder = \"highway_on_ramp\"\n");
            if p.lanes != d.lanes {
                let _ = writeln!(s, "lanes = {}", p.lanes);
            }
            for (name, v, dv) in [
                ("lane_width", p.lane_width, d.lane_width),
                ("length", p.length, d.length),
                ("merge_x", p.merge_x, d.merge_x),
                ("merge_length", p.merge_length, d.merge_length),
                ("ramp_offset", p.ramp_offset, d.ramp_offset),
            ] {
                if v != dv {
                    let _ = writeln!(s, "{name} = {}", fmt_f(v));
                }
            }
        }
    }
    s
}

fn route_toml(cmds: &[RouteCommand]) -> String {
    let items: Vec<String> = cmds
        .iter()
        .map(|c| match c {
            RouteCommand::Turn { turn } => format!("{{ turn = \"{}\" }}", turn.as_str()),
            RouteCommand::Change { change, at, length } => {
                let side = if *change == Side::Left { "left" } else { "right" };
                if *length == 25.0 {
                    format!("{{ change = \"{side}\", at = {} }}", fmt_f(*at))
                } else {
                    format!("{{ change = \"{side}\", at = {}, length = {} }}", fmt_f(*at), fmt_f(*length))
                }
            }
            RouteCommand::Lanes { lanes } => {
                let l: Vec<String> = lanes.iter().map(|n| format!("\"{n}\"")).collect();
                format!("{{ lanes = [{}] }}", l.join(", "))
            }
        })
        .collect();
    format!("[{}]", items.join(", "))
}

/// One generated file, with what the generator measured on it.
struct Generated {
    name: String,
    kind: ScenarioKind,
    text: String,
    /// (a, b, t_a, t_b) per designed conflict, CAV indices from 0.
    gaps: Vec<(usize, usize, f64, f64)>,
}

fn generate(d: &Design, name: &str) -> Generated {
    let map = d.map.build().unwrap_or_else(|e| panic!("{name}: map does not build: {e}"));
    let (cavs, pairs) = resolve(d, &map);
    // Everything the file says, checked through the loader.
    let mut body = String::new();
    let _ = writeln!(body, "name = \"{name}\"");
    let _ = writeln!(body, "kind = \"{}\"", d.kind.as_str());
    let _ = writeln!(body, "description = \"{}\"", d.description.replace('"', "'"));
    let _ = writeln!(body, "\n[map]\n{}", map_toml(&d.map).trim_end());
    for (i, c) in cavs.iter().enumerate() {
        let lane_len = map.lane_by_name(c.lane).map(|l| l.length()).unwrap_or(0.0);
        assert!(
            c.offset > 0.0 && c.offset < lane_len,
            "{name} cav{}: offset {} outside lane {} ({lane_len} m)",
            i + 1,
            c.offset,
            c.lane
        );
        assert!((4.0..=8.0).contains(&c.speed), "{name} cav{}: speed {} outside 4..8 m/s", i + 1, c.speed);
        let len = c.length(&map).unwrap_or_else(|| panic!("{name} cav{}: route does not build", i + 1));
        let _ = writeln!(body, "\n[[cav]]");
        let _ = writeln!(body, "lane = \"{}\"", c.lane);
        let _ = writeln!(body, "offset = {}", fmt_f(c.offset));
        let _ = writeln!(body, "speed = {}", fmt_f(c.speed));
        let cmds = c.commands();
        if !cmds.is_empty() {
            let _ = writeln!(body, "route = {}", route_toml(&cmds));
        }
        let _ = writeln!(body, "length = {}", fmt_f(len));
    }
    let scenario =
        Scenario::from_toml_str(&body, name).unwrap_or_else(|e| panic!("generated file does not load: {e}\n{body}"));
    for (i, a) in scenario.routes.iter().enumerate() {
        for (j, b) in scenario.routes.iter().enumerate().skip(i + 1) {
            let gap = a.path.start().dist(b.path.start());
            assert!(gap >= MIN_SPAWN_GAP, "{name}: cav{} and cav{} spawn {gap:.2} m apart", i + 1, j + 1);
        }
    }
    let mut gaps = Vec::new();
    let mut header = String::new();
    for p in &pairs {
        let (c, ta, tb) = arrival_gap(&d.map, &map, &cavs[p.a], &cavs[p.b], p.mode)
            .unwrap_or_else(|| panic!("{name}: cav{} and cav{} do not meet", p.a + 1, p.b + 1));
        assert!(
            (tb - ta).abs() < MAX_DESIGN_GAP,
            "{name}: cav{} {ta:.2} s and cav{} {tb:.2} s at the conflict",
            p.a + 1,
            p.b + 1
        );
        let what = if p.mode == Mode::Crossing { "cross" } else { "meet" };
        let _ = writeln!(
            header,
            "# cav{} and cav{} {what} at ({:.1}, {:.1}): arrival {ta:.2} s and {tb:.2} s (gap {:.2} s).",
            p.a + 1,
            p.b + 1,
            c.point.x,
            c.point.y,
            (tb - ta).abs()
        );
        gaps.push((p.a, p.b, ta, tb));
    }
    let text = format!(
        "# Generated by `cargo run --release -p colmin-bench --example gen_interdrive` (crates/bench/examples/gen_interdrive.rs);\n\
         # edit and rerun the generator rather than this file.\n\
         # Arrival times: each CAV driven alone through the closed loop (method none, default configuration).\n\
         {header}\n{body}"
    );
    Generated { name: name.to_string(), kind: d.kind, text, gaps }
}

fn suite() -> Vec<Design> {
    let mut all = Vec::new();
    all.extend(straight_straight());
    all.extend(straight_left());
    all.extend(opposite_lane());
    all.extend(chaos());
    all.extend(neighbour_lane());
    all.extend(straight_right());
    all.extend(left_right());
    all.extend(highway_merge());
    all.extend(change_right_straight());
    all.extend(highway_lane_change());
    all
}

fn out_dir() -> PathBuf {
    let args: Vec<String> = std::env::args().collect();
    if let Some(k) = args.iter().position(|a| a == "--out") {
        if let Some(d) = args.get(k + 1) {
            return PathBuf::from(d);
        }
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios/interdrive")
}

fn main() {
    let check = std::env::args().any(|a| a == "--check");
    let designs = suite();
    let mut counters: std::collections::BTreeMap<ScenarioKind, usize> = Default::default();
    let mut generated = Vec::new();
    let mut failed = Vec::new();
    for d in &designs {
        let n = counters.entry(d.kind).or_insert(0);
        *n += 1;
        let name = format!("{}_{}_{:02}", category_prefix(d.kind), d.kind.as_str(), n);
        // Every design is checked (the failures of all of them reported) before anything is written.
        match std::panic::catch_unwind(|| generate(d, &name)) {
            Ok(g) => generated.push(g),
            Err(_) => failed.push(name),
        }
    }
    if !failed.is_empty() {
        eprintln!("{} design(s) failed: {}", failed.len(), failed.join(", "));
        std::process::exit(1);
    }
    assert_eq!(generated.len(), 46, "the suite has 46 routes");
    let dir = out_dir();
    if !check {
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("cannot create {}: {e}", dir.display()));
        // Remove stale generated files first, so a renamed design leaves nothing behind.
        if let Ok(entries) = std::fs::read_dir(&dir) {
            for e in entries.flatten() {
                let p = e.path();
                if p.extension().is_some_and(|x| x == "toml") {
                    std::fs::remove_file(&p).unwrap_or_else(|err| panic!("cannot remove {}: {err}", p.display()));
                }
            }
        }
    }
    let mut stale = 0;
    for g in &generated {
        let path = dir.join(format!("{}.toml", g.name));
        if check {
            let on_disk = std::fs::read_to_string(&path).unwrap_or_default();
            if on_disk != g.text {
                println!("differs: {}", path.display());
                stale += 1;
            }
        } else {
            std::fs::write(&path, &g.text).unwrap_or_else(|e| panic!("cannot write {}: {e}", path.display()));
        }
    }
    // Summary: per type, the estimated arrival-time gaps of the designed conflicts.
    println!("{:<24} {:>6} {:>6} {:>9} {:>9} {:>9}", "type", "routes", "pairs", "min gap", "mean gap", "max gap");
    for kind in ScenarioKind::ALL {
        let gs: Vec<f64> = generated
            .iter()
            .filter(|g| g.kind == kind)
            .flat_map(|g| g.gaps.iter().map(|x| (x.3 - x.2).abs()))
            .collect();
        let routes = generated.iter().filter(|g| g.kind == kind).count();
        let (mn, mx) = gs.iter().fold((f64::INFINITY, 0.0_f64), |(a, b), &x| (a.min(x), b.max(x)));
        let mean = gs.iter().sum::<f64>() / gs.len().max(1) as f64;
        println!("{:<24} {:>6} {:>6} {:>8.2}s {:>8.2}s {:>8.2}s", kind.as_str(), routes, gs.len(), mn, mean, mx);
    }
    if std::env::args().any(|a| a == "--verbose") {
        for g in &generated {
            for (a, b, ta, tb) in &g.gaps {
                println!("{:<32} cav{} {:>5.2}s  cav{} {:>5.2}s  gap {:+.2}s", g.name, a + 1, ta, b + 1, tb, tb - ta);
            }
        }
    }
    if check {
        if stale > 0 {
            eprintln!("{stale} file(s) differ from the generator's output; rerun without --check");
            std::process::exit(1);
        }
        println!("all {} files match the generator", generated.len());
    } else {
        println!("wrote {} files to {}", generated.len(), dir.display());
    }
}
