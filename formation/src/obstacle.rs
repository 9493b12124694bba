//! Obstacles: points (the paper's), line segments, closed polygons, and
//! passages (a straight wall with one gap, which is two rectangles).
//!
//! A segment or polygon repels from its *nearest point*, so a wall pushes the
//! same however it is described (a point-sampled wall pushes in proportion to
//! its sampling density, see paper-notes). A body strictly inside a polygon
//! is in collision; its repulsion then points out through the nearest edge.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

/// One obstacle, as written in a scenario file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum Obstacle {
    /// A point obstacle.
    Point {
        /// Position (m).
        #[serde(deserialize_with = "crate::point::exact")]
        at: [f64; 2],
    },
    /// A line segment (a thin wall).
    Segment {
        /// One end (m).
        #[serde(deserialize_with = "crate::point::exact")]
        a: [f64; 2],
        /// The other end (m).
        #[serde(deserialize_with = "crate::point::exact")]
        b: [f64; 2],
    },
    /// A closed polygon (a solid block); vertices in order, either winding.
    Polygon {
        /// Vertices (m); the last connects back to the first.
        #[serde(deserialize_with = "crate::point::exact_list")]
        vertices: Vec<[f64; 2]>,
    },
    /// A straight wall of `thickness` along the centre line `from`-`to`
    /// (its extent), with one gap of width `gap` whose centre lies
    /// `gap_offset` from the line's midpoint towards `to`. It is exactly
    /// its two blocks ([`Obstacle::blocks`]): every distance, inside test
    /// and constraint is that of the two rectangles.
    Passage {
        /// One end of the centre line (m).
        #[serde(deserialize_with = "crate::point::exact")]
        from: [f64; 2],
        /// The other end (m).
        #[serde(deserialize_with = "crate::point::exact")]
        to: [f64; 2],
        /// The wall's thickness across the line (m).
        thickness: f64,
        /// The gap's width along the line (m).
        gap: f64,
        /// The gap centre's distance from the line's midpoint towards `to`
        /// (m; default 0, a centred gap).
        #[serde(default)]
        gap_offset: f64,
    },
}

/// The numbers of an [`Obstacle::Passage`], read once for every use.
#[derive(Debug, Clone, Copy)]
struct Passage {
    from: [f64; 2],
    to: [f64; 2],
    thickness: f64,
    gap: f64,
    gap_offset: f64,
}

/// A rectangle's four corners, in order round it.
pub type Block = [[f64; 2]; 4];

/// The nearest point of an obstacle to a query point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Nearest {
    /// The nearest point on the obstacle (its boundary for a polygon).
    pub point: Vector2<f64>,
    /// Distance from the query point to `point`.
    pub distance: f64,
    /// The query point is strictly inside a polygon.
    pub inside: bool,
}

impl Nearest {
    /// Signed clearance: the distance outside, minus the distance inside.
    pub fn clearance(&self) -> f64 {
        if self.inside {
            -self.distance
        } else {
            self.distance
        }
    }
}

fn v(p: [f64; 2]) -> Vector2<f64> {
    Vector2::new(p[0], p[1])
}

/// Nearest point to `q` on the segment `a`-`b`.
pub fn nearest_on_segment(q: Vector2<f64>, a: Vector2<f64>, b: Vector2<f64>) -> Vector2<f64> {
    let ab = b - a;
    let len2 = ab.norm_squared();
    if len2 == 0.0 {
        return a;
    }
    let t = ((q - a).dot(&ab) / len2).clamp(0.0, 1.0);
    a + ab * t
}

impl Obstacle {
    /// The nearest point of this obstacle to `q`.
    pub fn nearest(&self, q: Vector2<f64>) -> Nearest {
        match self {
            Obstacle::Point { at } => {
                let p = v(*at);
                Nearest {
                    point: p,
                    distance: (q - p).norm(),
                    inside: false,
                }
            }
            Obstacle::Segment { a, b } => {
                let p = nearest_on_segment(q, v(*a), v(*b));
                Nearest {
                    point: p,
                    distance: (q - p).norm(),
                    inside: false,
                }
            }
            Obstacle::Polygon { vertices } => nearest_on_polygon(q, vertices),
            Obstacle::Passage { .. } => {
                let [a, b] = self.blocks().unwrap_or_default();
                let (na, nb) = (nearest_on_polygon(q, &a), nearest_on_polygon(q, &b));
                if nb.clearance() < na.clearance() {
                    nb
                } else {
                    na
                }
            }
        }
    }

    /// This obstacle as points, segments and polygons: a passage as its two
    /// blocks, any other type as itself (for drawing).
    pub fn primitives(&self) -> Vec<Obstacle> {
        match self.blocks() {
            Some(blocks) => blocks
                .iter()
                .map(|b| Obstacle::Polygon {
                    vertices: b.to_vec(),
                })
                .collect(),
            None => vec![self.clone()],
        }
    }

    /// A passage's two blocks, from `from` to the gap and from the gap to
    /// `to` (`None` for other types). Exact for axis-aligned walls whose
    /// numbers are exact in binary: `from = [0, -3], to = [0, 3]` gives
    /// the corners `[±0.15, -3]`, `[±0.15, -0.5]` of a 0.3 m wall.
    pub fn blocks(&self) -> Option<[Block; 2]> {
        let p = self.passage()?;
        let (a, b) = (v(p.from), v(p.to));
        let len = (b - a).norm();
        let u = (b - a) / len;
        let n = Vector2::new(-u.y, u.x) * (0.5 * p.thickness);
        let mid = 0.5 * len + p.gap_offset;
        let block = |s0: f64, s1: f64| -> Block {
            let (p, q) = (a + u * s0, a + u * s1);
            [p - n, q - n, q + n, p + n].map(|c| [c.x, c.y])
        };
        Some([block(0.0, mid - 0.5 * p.gap), block(mid + 0.5 * p.gap, len)])
    }

    /// A passage's numbers (`None` for other types).
    fn passage(&self) -> Option<Passage> {
        match *self {
            Obstacle::Passage {
                from,
                to,
                thickness,
                gap,
                gap_offset,
            } => Some(Passage {
                from,
                to,
                thickness,
                gap,
                gap_offset,
            }),
            _ => None,
        }
    }

    /// Whether `q` is strictly inside this obstacle (only polygons have an inside).
    pub fn contains(&self, q: Vector2<f64>) -> bool {
        self.nearest(q).inside
    }

    /// The repulsive force of this obstacle on a body at `q`; a passage's
    /// is the sum of its blocks' (as if they were two polygons, in order).
    pub fn force(&self, rep: &crate::field::Repulsion, q: Vector2<f64>) -> Vector2<f64> {
        if let Some([a, b]) = self.blocks() {
            return piece_force(rep, nearest_on_polygon(q, &a), q)
                + piece_force(rep, nearest_on_polygon(q, &b), q);
        }
        piece_force(rep, self.nearest(q), q)
    }

    /// The repulsive potential of this obstacle at `q` (outside only; inside,
    /// the contact value); a passage's is the sum of its blocks'.
    pub fn potential(&self, rep: &crate::field::Repulsion, q: Vector2<f64>) -> f64 {
        if let Some([a, b]) = self.blocks() {
            return nearest_potential(rep, nearest_on_polygon(q, &a))
                + nearest_potential(rep, nearest_on_polygon(q, &b));
        }
        nearest_potential(rep, self.nearest(q))
    }

    /// Checks the obstacle's numbers; `path` names it in errors.
    pub fn validate(&self, path: &str, issues: &mut Vec<crate::issue::Issue>) {
        use crate::issue::{check_point, Issue};
        match self {
            Obstacle::Passage { .. } => passage_issues(self, path, issues),
            Obstacle::Point { at } => check_point(&format!("{path}.at"), *at, issues),
            Obstacle::Segment { a, b } => {
                check_point(&format!("{path}.a"), *a, issues);
                check_point(&format!("{path}.b"), *b, issues);
                if a == b {
                    issues.push(Issue::new(
                        format!("{path}.b"),
                        format!("a segment needs two distinct ends, both are {a:?}; use a point obstacle"),
                    ));
                }
            }
            Obstacle::Polygon { vertices } => {
                if vertices.len() < 3 {
                    issues.push(Issue::new(
                        format!("{path}.vertices"),
                        format!(
                            "a polygon needs at least 3 vertices, got {}",
                            vertices.len()
                        ),
                    ));
                }
                let before = issues.len();
                for (k, p) in vertices.iter().enumerate() {
                    check_point(&format!("{path}.vertices[{k}]"), *p, issues);
                }
                if issues.len() == before && vertices.len() >= 3 {
                    polygon_shape_issues(path, vertices, issues);
                }
            }
        }
    }

    /// Axis-aligned bounding box `(min, max)`.
    pub fn bounds(&self) -> ([f64; 2], [f64; 2]) {
        let pts: Vec<[f64; 2]> = match self {
            Obstacle::Point { at } => vec![*at],
            Obstacle::Segment { a, b } => vec![*a, *b],
            Obstacle::Polygon { vertices } => vertices.clone(),
            Obstacle::Passage { .. } => self.blocks().unwrap_or_default().concat(),
        };
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for p in pts {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        (lo, hi)
    }
}

/// The repulsion on a body at `q` from a piece whose nearest point is `n`.
fn piece_force(rep: &crate::field::Repulsion, n: Nearest, q: Vector2<f64>) -> Vector2<f64> {
    if n.distance == 0.0 {
        return Vector2::zeros();
    }
    if n.inside {
        // Push out through the nearest edge, at the contact strength.
        return (n.point - q) * (rep.magnitude(0.0) / n.distance);
    }
    if !rep.in_range(n.distance) {
        return Vector2::zeros();
    }
    (q - n.point) * (rep.magnitude(n.distance) / n.distance)
}

/// The repulsive potential of a piece whose nearest point is `n`.
fn nearest_potential(rep: &crate::field::Repulsion, n: Nearest) -> f64 {
    if n.inside {
        return rep.potential(0.0);
    }
    rep.potential(n.distance)
}

/// The nearest point of the polygon `vertices` to `q`, and whether `q` is
/// strictly inside it (even-odd rule).
fn nearest_on_polygon(q: Vector2<f64>, vertices: &[[f64; 2]]) -> Nearest {
    let n = vertices.len();
    let mut best = Nearest {
        point: v(vertices[0]),
        distance: f64::INFINITY,
        inside: false,
    };
    let mut inside = false;
    for i in 0..n {
        let a = v(vertices[i]);
        let b = v(vertices[(i + 1) % n]);
        let p = nearest_on_segment(q, a, b);
        let d = (q - p).norm();
        if d < best.distance {
            best.point = p;
            best.distance = d;
        }
        // Even-odd crossing test.
        if (a.y > q.y) != (b.y > q.y) {
            let x = a.x + (q.y - a.y) / (b.y - a.y) * (b.x - a.x);
            if q.x < x {
                inside = !inside;
            }
        }
    }
    best.inside = inside && best.distance > 0.0;
    best
}

/// A passage's problems: its numbers, its line, and a gap that leaves
/// both blocks a positive length.
fn passage_issues(o: &Obstacle, path: &str, issues: &mut Vec<crate::issue::Issue>) {
    use crate::issue::{check_point, check_positive, Issue};
    let Some(p) = o.passage() else {
        return;
    };
    let (from, to, gap, gap_offset) = (p.from, p.to, p.gap, p.gap_offset);
    let before = issues.len();
    check_point(&format!("{path}.from"), from, issues);
    check_point(&format!("{path}.to"), to, issues);
    check_positive(&format!("{path}.thickness"), p.thickness, issues);
    check_positive(&format!("{path}.gap"), gap, issues);
    if !gap_offset.is_finite() {
        issues.push(Issue::new(
            format!("{path}.gap_offset"),
            format!("must be a finite number, got {gap_offset}"),
        ));
    }
    if issues.len() > before {
        return;
    }
    let len = (v(to) - v(from)).norm();
    if len == 0.0 {
        issues.push(Issue::new(
            format!("{path}.to"),
            format!("the wall's centre line needs two distinct ends, both are {from:?}"),
        ));
    } else if gap_offset.abs() + 0.5 * gap >= 0.5 * len {
        issues.push(Issue::new(
            format!("{path}.gap"),
            format!(
                "the gap (width {gap}, centre {gap_offset} m from the middle) reaches the end of the {len} m wall, so the wall is not one gap between two blocks; narrow the gap, move it towards the middle (gap_offset), or lengthen the wall (from, to)"
            ),
        ));
    }
}

/// A polygon's shape problems: repeated consecutive vertices, no area
/// (all vertices on one line or at one point) and edges that cross
/// (a bowtie), with floating-point orientation tests on the given numbers.
fn polygon_shape_issues(path: &str, vertices: &[[f64; 2]], issues: &mut Vec<crate::issue::Issue>) {
    use crate::issue::Issue;
    let n = vertices.len();
    for k in 0..n {
        if vertices[k] == vertices[(k + 1) % n] {
            issues.push(Issue::new(
                format!("{path}.vertices[{}]", (k + 1) % n),
                format!("repeats vertices[{k}] {:?}; remove it", vertices[k]),
            ));
            return;
        }
    }
    let p = |k: usize| Vector2::new(vertices[k][0], vertices[k][1]);
    let collinear = (2..n).all(|k| (p(1) - p(0)).perp(&(p(k) - p(0))) == 0.0);
    if collinear {
        issues.push(Issue::new(
            format!("{path}.vertices"),
            "the polygon has no area (its vertices lie on one line); use a segment obstacle",
        ));
        return;
    }
    if let Some((i, j)) = crossing_edges(vertices) {
        issues.push(Issue::new(
            format!("{path}.vertices"),
            format!(
                "edge {i}-{} crosses edge {j}-{}: the polygon intersects itself; order its vertices around its outline",
                (i + 1) % n,
                (j + 1) % n
            ),
        ));
    }
}

/// The first pair of non-adjacent edges that touch or cross, if any.
fn crossing_edges(v: &[[f64; 2]]) -> Option<(usize, usize)> {
    let n = v.len();
    let p = |k: usize| Vector2::new(v[k % n][0], v[k % n][1]);
    for i in 0..n {
        for j in i + 2..n {
            if i == 0 && j == n - 1 {
                continue; // adjacent through the closing edge
            }
            if segments_meet(p(i), p(i + 1), p(j), p(j + 1)) {
                return Some((i, j));
            }
        }
    }
    None
}

/// Whether segments `a-b` and `c-d` cross or touch (orientation tests).
fn segments_meet(a: Vector2<f64>, b: Vector2<f64>, c: Vector2<f64>, d: Vector2<f64>) -> bool {
    let orient = |p: Vector2<f64>, q: Vector2<f64>, r: Vector2<f64>| {
        let x = (q - p).perp(&(r - p));
        (x > 0.0) as i8 - (x < 0.0) as i8
    };
    let on = |p: Vector2<f64>, q: Vector2<f64>, r: Vector2<f64>| {
        r.x >= p.x.min(q.x) && r.x <= p.x.max(q.x) && r.y >= p.y.min(q.y) && r.y <= p.y.max(q.y)
    };
    let (o1, o2, o3, o4) = (
        orient(a, b, c),
        orient(a, b, d),
        orient(c, d, a),
        orient(c, d, b),
    );
    if o1 * o2 < 0 && o3 * o4 < 0 {
        return true;
    }
    (o1 == 0 && on(a, b, c))
        || (o2 == 0 && on(a, b, d))
        || (o3 == 0 && on(c, d, a))
        || (o4 == 0 && on(c, d, b))
}

/// The smallest signed clearance from `q` to any obstacle (`INFINITY` if none).
pub fn min_clearance(obstacles: &[Obstacle], q: Vector2<f64>) -> f64 {
    obstacles
        .iter()
        .map(|o| o.nearest(q).clearance())
        .fold(f64::INFINITY, f64::min)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::field::{Repulsion, RepulsionForm};

    fn square() -> Obstacle {
        Obstacle::Polygon {
            vertices: vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]],
        }
    }

    #[test]
    fn polygon_inside_and_nearest() {
        let s = square();
        let n = s.nearest(Vector2::new(0.5, 0.2));
        assert!(n.inside);
        assert!((n.distance - 0.2).abs() < 1e-15);
        assert!((n.clearance() + 0.2).abs() < 1e-15);
        let n = s.nearest(Vector2::new(2.0, 0.5));
        assert!(!n.inside);
        assert!((n.distance - 1.0).abs() < 1e-15);
        // Reverse winding gives the same answer.
        let r = Obstacle::Polygon {
            vertices: vec![[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]],
        };
        assert!(r.contains(Vector2::new(0.5, 0.5)));
    }

    #[test]
    fn wall_push_does_not_depend_on_sampling() {
        let rep = Repulsion {
            form: RepulsionForm::Exponential,
            k: 1.0,
            s: 4.0,
            cutoff: None,
        };
        let whole = Obstacle::Segment {
            a: [0.0, -2.0],
            b: [0.0, 2.0],
        };
        let q = Vector2::new(0.3, 0.1);
        let f_whole = whole.force(&rep, q);
        // The same wall as two segments: nearest-point repulsion of the closer half.
        let halves = [
            Obstacle::Segment {
                a: [0.0, -2.0],
                b: [0.0, 0.0],
            },
            Obstacle::Segment {
                a: [0.0, 0.0],
                b: [0.0, 2.0],
            },
        ];
        let nearest = halves
            .iter()
            .map(|o| o.nearest(q))
            .min_by(|a, b| a.distance.total_cmp(&b.distance))
            .unwrap();
        assert!((nearest.distance - 0.3).abs() < 1e-15);
        assert!((f_whole.x - rep.magnitude(0.3)).abs() < 1e-15 && f_whole.y.abs() < 1e-15);
    }

    #[test]
    fn obstacle_force_is_negative_gradient_outside() {
        let rep = Repulsion {
            form: RepulsionForm::Exponential,
            k: 0.5,
            s: 3.0,
            cutoff: None,
        };
        let h = 1e-6;
        for o in [
            square(),
            Obstacle::Segment {
                a: [-1.0, 2.0],
                b: [3.0, 2.5],
            },
            Obstacle::Point { at: [0.2, -0.7] },
        ] {
            for q in [
                Vector2::new(1.7, 0.4),
                Vector2::new(-0.5, 1.6),
                Vector2::new(1.4, 1.9),
            ] {
                let f = o.force(&rep, q);
                let fx = -(o.potential(&rep, q + Vector2::new(h, 0.0))
                    - o.potential(&rep, q - Vector2::new(h, 0.0)))
                    / (2.0 * h);
                let fy = -(o.potential(&rep, q + Vector2::new(0.0, h))
                    - o.potential(&rep, q - Vector2::new(0.0, h)))
                    / (2.0 * h);
                assert!(
                    (f.x - fx).abs() < 1e-6 && (f.y - fy).abs() < 1e-6,
                    "{o:?} at {q:?}: {f:?} vs ({fx}, {fy})"
                );
            }
        }
    }

    #[test]
    fn inside_polygon_pushes_out() {
        let rep = Repulsion {
            form: RepulsionForm::Exponential,
            k: 1.0,
            s: 4.0,
            cutoff: None,
        };
        let f = square().force(&rep, Vector2::new(0.5, 0.1));
        assert!(f.y < 0.0 && f.x.abs() < 1e-12);
    }
}
