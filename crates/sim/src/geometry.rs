//! Plane geometry for the world: points, polylines with arc length, oriented boxes and the
//! separating-axis test. Everything is `f64` in metres and radians, world frame, x east, y north.

use serde::{Deserialize, Serialize};

/// A point or vector in the plane.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Vec2 {
    pub x: f64,
    pub y: f64,
}

impl Vec2 {
    /// A point from its coordinates.
    pub const fn new(x: f64, y: f64) -> Self {
        Self { x, y }
    }
    /// The unit vector at angle `a` (radians, counter-clockwise from +x).
    pub fn from_angle(a: f64) -> Self {
        Self::new(a.cos(), a.sin())
    }
    pub fn dot(self, o: Vec2) -> f64 {
        self.x * o.x + self.y * o.y
    }
    /// The z component of the 3D cross product: positive when `o` is to the left of `self`.
    pub fn cross(self, o: Vec2) -> f64 {
        self.x * o.y - self.y * o.x
    }
    pub fn norm(self) -> f64 {
        // Not `hypot`: coordinates here are metres, far from overflow, and this is 5x cheaper.
        (self.x * self.x + self.y * self.y).sqrt()
    }
    pub fn norm_sq(self) -> f64 {
        self.x * self.x + self.y * self.y
    }
    pub fn dist(self, o: Vec2) -> f64 {
        (self - o).norm()
    }
    pub fn dist_sq(self, o: Vec2) -> f64 {
        (self - o).norm_sq()
    }
    /// The angle of the vector (radians, `atan2`).
    pub fn angle(self) -> f64 {
        self.y.atan2(self.x)
    }
    /// Rotated by +90 degrees (the left normal).
    pub fn perp(self) -> Vec2 {
        Vec2::new(-self.y, self.x)
    }
    /// The unit vector in this direction, or zero for a zero vector.
    pub fn normalized(self) -> Vec2 {
        let n = self.norm();
        if n > 1e-12 {
            self * (1.0 / n)
        } else {
            Vec2::default()
        }
    }
    /// Linear interpolation from `self` (t = 0) to `o` (t = 1).
    pub fn lerp(self, o: Vec2, t: f64) -> Vec2 {
        self + (o - self) * t
    }
    pub fn is_finite(self) -> bool {
        self.x.is_finite() && self.y.is_finite()
    }
}

impl std::ops::Add for Vec2 {
    type Output = Vec2;
    fn add(self, o: Vec2) -> Vec2 {
        Vec2::new(self.x + o.x, self.y + o.y)
    }
}
impl std::ops::Sub for Vec2 {
    type Output = Vec2;
    fn sub(self, o: Vec2) -> Vec2 {
        Vec2::new(self.x - o.x, self.y - o.y)
    }
}
impl std::ops::Mul<f64> for Vec2 {
    type Output = Vec2;
    fn mul(self, k: f64) -> Vec2 {
        Vec2::new(self.x * k, self.y * k)
    }
}
impl std::ops::Neg for Vec2 {
    type Output = Vec2;
    fn neg(self) -> Vec2 {
        Vec2::new(-self.x, -self.y)
    }
}

/// Wraps an angle to (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    let mut a = a % std::f64::consts::TAU;
    if a <= -std::f64::consts::PI {
        a += std::f64::consts::TAU;
    } else if a > std::f64::consts::PI {
        a -= std::f64::consts::TAU;
    }
    a
}

/// Where a point projects onto a polyline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    /// Arc length of the foot point.
    pub s: f64,
    /// Signed lateral offset, positive to the left of the direction of travel.
    pub lateral: f64,
    /// Index of the segment the foot point lies on.
    pub segment: usize,
}

/// A polyline with cumulative arc length, the centre line of a lane or a route. Segment
/// directions and headings are precomputed: pose look-ups are on the simulator's hot path.
#[derive(Debug, Clone, PartialEq)]
pub struct Polyline {
    points: Vec<Vec2>,
    s: Vec<f64>,
    /// Unit direction of each segment.
    dirs: Vec<Vec2>,
    /// Heading of each segment, radians.
    headings: Vec<f64>,
}

impl Polyline {
    /// A polyline through `points`; consecutive duplicates are dropped. At least two distinct
    /// points are needed, else `None`.
    pub fn new(points: Vec<Vec2>) -> Option<Self> {
        let mut pts: Vec<Vec2> = Vec::with_capacity(points.len());
        for p in points {
            if !p.is_finite() {
                return None;
            }
            if pts.last().is_none_or(|q| q.dist(p) > 1e-6) {
                pts.push(p);
            }
        }
        if pts.len() < 2 {
            return None;
        }
        let mut s = Vec::with_capacity(pts.len());
        let mut acc = 0.0;
        s.push(0.0);
        for w in pts.windows(2) {
            acc += w[0].dist(w[1]);
            s.push(acc);
        }
        let dirs: Vec<Vec2> = pts.windows(2).map(|w| (w[1] - w[0]).normalized()).collect();
        let headings = dirs.iter().map(|d| d.angle()).collect();
        Some(Self { points: pts, s, dirs, headings })
    }
    pub fn points(&self) -> &[Vec2] {
        &self.points
    }
    /// Cumulative arc length at each point.
    pub fn arc_lengths(&self) -> &[f64] {
        &self.s
    }
    pub fn length(&self) -> f64 {
        *self.s.last().unwrap_or(&0.0)
    }
    pub fn start(&self) -> Vec2 {
        self.points[0]
    }
    pub fn end(&self) -> Vec2 {
        self.points[self.points.len() - 1]
    }
    fn segment_at(&self, s: f64) -> usize {
        // Index i with s[i] <= s < s[i+1], clamped to the segments.
        let n = self.points.len();
        match self.s.binary_search_by(|v| v.total_cmp(&s)) {
            Ok(i) => i.min(n - 2),
            Err(i) => i.saturating_sub(1).min(n - 2),
        }
    }
    /// The point at arc length `s` (clamped to the ends).
    pub fn point_at(&self, s: f64) -> Vec2 {
        let i = self.segment_at(s);
        let (s0, s1) = (self.s[i], self.s[i + 1]);
        let t = ((s - s0) / (s1 - s0)).clamp(0.0, 1.0);
        self.points[i].lerp(self.points[i + 1], t)
    }
    /// The heading (radians) of the segment at arc length `s`.
    pub fn heading_at(&self, s: f64) -> f64 {
        self.headings[self.segment_at(s)]
    }
    /// The unit direction of the segment at arc length `s`.
    pub fn direction_at(&self, s: f64) -> Vec2 {
        self.dirs[self.segment_at(s)]
    }
    /// Point and heading at `s`, with a lateral offset (positive left).
    pub fn pose_at(&self, s: f64, lateral: f64) -> (Vec2, f64) {
        let i = self.segment_at(s);
        let (s0, s1) = (self.s[i], self.s[i + 1]);
        let t = ((s - s0) / (s1 - s0)).clamp(0.0, 1.0);
        let p = self.points[i].lerp(self.points[i + 1], t);
        (p + self.dirs[i].perp() * lateral, self.headings[i])
    }
    fn project_segment(&self, p: Vec2, i: usize) -> (f64, Projection) {
        let a = self.points[i];
        let b = self.points[i + 1];
        let ab = b - a;
        let len_sq = ab.norm_sq().max(1e-12);
        let t = ((p - a).dot(ab) / len_sq).clamp(0.0, 1.0);
        let foot = a + ab * t;
        let d_sq = p.dist_sq(foot);
        let lateral = self.dirs[i].cross(p - a);
        let proj = Projection { s: self.s[i] + t * (self.s[i + 1] - self.s[i]), lateral, segment: i };
        (d_sq, proj)
    }
    /// The segment window `[from, to)` covering arc lengths `s0..=s1`, for [`project_window`](Self::project_window).
    pub fn segments_between(&self, s0: f64, s1: f64) -> (usize, usize) {
        (self.segment_at(s0), self.segment_at(s1) + 1)
    }
    /// The nearest point of the whole polyline to `p`.
    pub fn project(&self, p: Vec2) -> Projection {
        self.project_window(p, 0, self.points.len())
    }
    /// The nearest point among segments `[from, to)`, for tracking a moving point cheaply: pass
    /// a window around the last known segment.
    pub fn project_window(&self, p: Vec2, from: usize, to: usize) -> Projection {
        let last = self.points.len() - 1;
        let from = from.min(last - 1);
        let to = to.clamp(from + 1, last);
        let mut best = self.project_segment(p, from);
        for i in from + 1..to {
            let c = self.project_segment(p, i);
            if c.0 < best.0 {
                best = c;
            }
        }
        best.1
    }
    /// Resampled every `step` metres (the last point kept).
    pub fn resampled(&self, step: f64) -> Polyline {
        let len = self.length();
        let n = (len / step).ceil().max(1.0) as usize;
        let pts = (0..=n).map(|k| self.point_at(len * k as f64 / n as f64)).collect();
        Polyline::new(pts).unwrap_or_else(|| self.clone())
    }
}

/// A cubic Bezier curve sampled into `n + 1` points.
pub fn cubic_bezier(p0: Vec2, p1: Vec2, p2: Vec2, p3: Vec2, n: usize) -> Vec<Vec2> {
    (0..=n)
        .map(|k| {
            let t = k as f64 / n as f64;
            let u = 1.0 - t;
            p0 * (u * u * u) + p1 * (3.0 * u * u * t) + p2 * (3.0 * u * t * t) + p3 * (t * t * t)
        })
        .collect()
}

/// Distance from `p` to the segment from `a` to `b`.
pub fn point_segment_distance(p: Vec2, a: Vec2, b: Vec2) -> f64 {
    let ab = b - a;
    let len_sq = ab.norm_sq();
    let t = if len_sq > 0.0 { ((p - a).dot(ab) / len_sq).clamp(0.0, 1.0) } else { 0.0 };
    p.dist(a + ab * t)
}

/// An oriented box: centre, heading (with its unit vector), half extents along and across the
/// heading.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Obb {
    pub center: Vec2,
    pub heading: f64,
    /// Unit vector along `heading`.
    pub axis: Vec2,
    pub half_length: f64,
    pub half_width: f64,
}

impl Obb {
    /// A box from its centre, heading and full length and width.
    pub fn new(center: Vec2, heading: f64, length: f64, width: f64) -> Obb {
        Obb { center, heading, axis: Vec2::from_angle(heading), half_length: length / 2.0, half_width: width / 2.0 }
    }
    /// Radius of the circle around the box, for the broad phase.
    pub fn bounding_radius(&self) -> f64 {
        (self.half_length * self.half_length + self.half_width * self.half_width).sqrt()
    }
    /// The box's corners, counter-clockwise from front-left.
    pub fn corners(&self) -> [Vec2; 4] {
        let f = self.axis;
        let l = f.perp();
        let (a, b) = (f * self.half_length, l * self.half_width);
        let c = self.center;
        [c + a + b, c - a + b, c - a - b, c + a - b]
    }
    /// Separating-axis test: whether two oriented boxes overlap (touching counts as overlap).
    pub fn intersects(&self, o: &Obb) -> bool {
        let d = o.center - self.center;
        let r = self.bounding_radius() + o.bounding_radius();
        if d.norm_sq() > r * r {
            return false;
        }
        let (fa, fb) = (self.axis, o.axis);
        let axes = [fa, fa.perp(), fb, fb.perp()];
        let (ea, la) = (fa * self.half_length, fa.perp() * self.half_width);
        let (eb, lb) = (fb * o.half_length, fb.perp() * o.half_width);
        for ax in axes {
            let ra = ea.dot(ax).abs() + la.dot(ax).abs();
            let rb = eb.dot(ax).abs() + lb.dot(ax).abs();
            if d.dot(ax).abs() > ra + rb {
                return false;
            }
        }
        true
    }
    /// Signed clearance between two boxes: the shortest distance between their outlines when
    /// they are apart, and minus the penetration depth (the least overlap along the four
    /// separating axes) when they overlap; 0 when they touch.
    pub fn clearance(&self, o: &Obb) -> f64 {
        let d = o.center - self.center;
        let (fa, fb) = (self.axis, o.axis);
        let (ea, la) = (fa * self.half_length, fa.perp() * self.half_width);
        let (eb, lb) = (fb * o.half_length, fb.perp() * o.half_width);
        let mut least_overlap = f64::INFINITY;
        for ax in [fa, fa.perp(), fb, fb.perp()] {
            let ra = ea.dot(ax).abs() + la.dot(ax).abs();
            let rb = eb.dot(ax).abs() + lb.dot(ax).abs();
            let overlap = ra + rb - d.dot(ax).abs();
            if overlap < 0.0 {
                least_overlap = overlap;
                break;
            }
            least_overlap = least_overlap.min(overlap);
        }
        if least_overlap >= 0.0 {
            return -least_overlap;
        }
        // Apart: the nearest pair of outline points is a corner of one box and an edge of the other.
        let (ca, cb) = (self.corners(), o.corners());
        let mut best = f64::INFINITY;
        for (corners, edges) in [(&ca, &cb), (&cb, &ca)] {
            for &p in corners.iter() {
                for k in 0..4 {
                    best = best.min(point_segment_distance(p, edges[k], edges[(k + 1) % 4]));
                }
            }
        }
        best
    }
    /// Whether a point lies inside the box.
    pub fn contains(&self, p: Vec2) -> bool {
        let f = self.axis;
        let d = p - self.center;
        d.dot(f).abs() <= self.half_length && d.dot(f.perp()).abs() <= self.half_width
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn boxed(x: f64, y: f64, h: f64) -> Obb {
        Obb::new(Vec2::new(x, y), h, 4.9, 2.1)
    }

    #[test]
    fn polyline_arc_length_and_projection() {
        let p = Polyline::new(vec![Vec2::new(0.0, 0.0), Vec2::new(10.0, 0.0), Vec2::new(10.0, 10.0)]).unwrap();
        assert_eq!(p.length(), 20.0);
        assert_eq!(p.point_at(15.0), Vec2::new(10.0, 5.0));
        let pr = p.project(Vec2::new(4.0, 1.5));
        assert!((pr.s - 4.0).abs() < 1e-9 && (pr.lateral - 1.5).abs() < 1e-9);
        let pr = p.project(Vec2::new(11.0, 6.0));
        assert!((pr.s - 16.0).abs() < 1e-9 && (pr.lateral + 1.0).abs() < 1e-9, "{pr:?}");
        assert!(Polyline::new(vec![Vec2::new(1.0, 1.0), Vec2::new(1.0, 1.0)]).is_none());
    }

    #[test]
    fn sat_separates_side_by_side_boxes_and_detects_rotated_overlap() {
        // Two cars in neighbouring 3.8 m lanes do not touch.
        assert!(!boxed(0.0, 0.0, 0.0).intersects(&boxed(0.0, 3.8, 0.0)));
        // Bumper to bumper with 0.1 m gap: no contact; overlapping by 0.1 m: contact.
        assert!(!boxed(0.0, 0.0, 0.0).intersects(&boxed(5.0, 0.0, 0.0)));
        assert!(boxed(0.0, 0.0, 0.0).intersects(&boxed(4.8, 0.0, 0.0)));
        // A T-bone: perpendicular car whose nose reaches the side of the other.
        assert!(boxed(0.0, 0.0, 0.0).intersects(&boxed(0.0, 3.4, std::f64::consts::FRAC_PI_2)));
        assert!(!boxed(0.0, 0.0, 0.0).intersects(&boxed(0.0, 3.6, std::f64::consts::FRAC_PI_2)));
        // Corner-to-corner at 45 degrees: the circles overlap, the boxes do not.
        let a = boxed(0.0, 0.0, 0.0);
        let b = boxed(4.6, 2.6, std::f64::consts::FRAC_PI_4);
        assert_eq!(a.intersects(&b), b.intersects(&a));
    }

    #[test]
    fn clearance_is_the_gap_between_outlines_and_minus_the_penetration_when_they_overlap() {
        // Neighbouring 3.5 m lanes: 3.5 - 2.1 = 1.4 m between the sides.
        assert!((boxed(0.0, 0.0, 0.0).clearance(&boxed(1.0, 3.5, 0.0)) - 1.4).abs() < 1e-9);
        // Nose to tail, 1 m apart.
        assert!((boxed(0.0, 0.0, 0.0).clearance(&boxed(5.9, 0.0, 0.0)) - 1.0).abs() < 1e-9);
        // Overlapping by 0.5 m nose to tail, and touching.
        assert!((boxed(0.0, 0.0, 0.0).clearance(&boxed(4.4, 0.0, 0.0)) + 0.5).abs() < 1e-9);
        assert!(boxed(0.0, 0.0, 0.0).clearance(&boxed(4.9, 0.0, 0.0)).abs() < 1e-9);
        // Corner to corner: the distance between the two nearest corners.
        let b = boxed(4.9 + 3.0, 2.1 + 4.0, 0.0);
        assert!((boxed(0.0, 0.0, 0.0).clearance(&b) - 5.0).abs() < 1e-9);
        // Rotated: a perpendicular car 1 m short of the other's side, either way round.
        let t = boxed(0.0, 1.05 + 2.45 + 1.0, std::f64::consts::FRAC_PI_2);
        let a = boxed(0.0, 0.0, 0.0);
        assert!((a.clearance(&t) - 1.0).abs() < 1e-9 && (t.clearance(&a) - 1.0).abs() < 1e-9);
        assert_eq!(a.clearance(&t) < 0.0, a.intersects(&t));
    }

    #[test]
    fn wrap_angle_stays_in_range() {
        for k in -20..20 {
            let a = wrap_angle(k as f64 * 0.9);
            assert!(a > -std::f64::consts::PI && a <= std::f64::consts::PI);
        }
    }
}
