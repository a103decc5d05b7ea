//! Tyre marks: the stretches of a wheel's contact path where it was marking (physics.md §7).

use crate::geom::Vec2;
use crate::motion::runout::WheelPathPoint;

/// Douglas–Peucker tolerance for mark polylines, m.
pub const MARK_SIMPLIFY_TOLERANCE_M: f64 = 0.01;

/// One continuous tyre mark.
#[derive(Clone, Debug, PartialEq)]
pub struct MarkPolyline {
    /// The points kept after simplification, in path order.
    pub points: Vec<WheelPathPoint>,
}

/// Split a wheel path into mark polylines (a new one whenever the mark state toggles) and simplify
/// each by Douglas–Peucker at [`MARK_SIMPLIFY_TOLERANCE_M`].
pub fn mark_polylines(path: &[WheelPathPoint]) -> Vec<MarkPolyline> {
    let mut marks = Vec::new();
    let mut start: Option<usize> = None;
    for (i, p) in path.iter().enumerate() {
        match (start, p.marking) {
            (None, true) => start = Some(i),
            (Some(s), false) => {
                // The toggle point closes the mark where it ends.
                marks.push(simplified(&path[s..=i]));
                start = None;
            }
            _ => {}
        }
    }
    if let Some(s) = start {
        marks.push(simplified(&path[s..]));
    }
    marks.retain(|m| m.points.len() >= 2);
    marks
}

fn simplified(points: &[WheelPathPoint]) -> MarkPolyline {
    let positions: Vec<Vec2> = points.iter().map(|p| p.position_m).collect();
    let keep = douglas_peucker(&positions, MARK_SIMPLIFY_TOLERANCE_M);
    MarkPolyline { points: keep.into_iter().map(|i| points[i]).collect() }
}

/// Indices of the points Douglas–Peucker keeps at tolerance `tol_m` (first and last always).
pub fn douglas_peucker(points: &[Vec2], tol_m: f64) -> Vec<usize> {
    if points.len() <= 2 {
        return (0..points.len()).collect();
    }
    let mut keep = vec![false; points.len()];
    keep[0] = true;
    keep[points.len() - 1] = true;
    // Explicit stack: a long mark must not recurse deeply.
    let mut stack = vec![(0usize, points.len() - 1)];
    while let Some((a, b)) = stack.pop() {
        let (mut worst, mut worst_d) = (0usize, 0.0f64);
        for i in a + 1..b {
            let d = point_segment_distance(points[i], points[a], points[b]);
            if d > worst_d {
                worst = i;
                worst_d = d;
            }
        }
        if worst_d > tol_m {
            keep[worst] = true;
            stack.push((a, worst));
            stack.push((worst, b));
        }
    }
    keep.iter().enumerate().filter_map(|(i, &k)| k.then_some(i)).collect()
}

/// Distance from `p` to the segment `a`–`b`, m.
pub fn point_segment_distance(p: Vec2, a: Vec2, b: Vec2) -> f64 {
    let ab = b - a;
    let len2 = ab.norm_squared();
    let s = if len2 > 0.0 { ((p - a).dot(&ab) / len2).clamp(0.0, 1.0) } else { 0.0 };
    (p - (a + ab * s)).norm()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pt(x: f64, y: f64, marking: bool) -> WheelPathPoint {
        WheelPathPoint { position_m: Vec2::new(x, y), t_s: x, marking, intensity: 1.0 }
    }

    #[test]
    fn straight_mark_collapses_to_its_ends_and_toggles_split() {
        let mut path: Vec<_> = (0..20).map(|i| pt(i as f64 * 0.05, 0.0, true)).collect();
        path.extend((20..30).map(|i| pt(i as f64 * 0.05, 0.0, false)));
        path.extend((30..40).map(|i| pt(i as f64 * 0.05, 0.3, true)));
        let marks = mark_polylines(&path);
        assert_eq!(marks.len(), 2);
        assert_eq!(marks[0].points.len(), 2);
        assert_eq!(marks[0].points[0].position_m, Vec2::new(0.0, 0.0));
        // The first mark ends at the toggle point (x = 1.0).
        assert!((marks[0].points[1].position_m.x - 1.0).abs() < 1e-12);
    }

    #[test]
    fn arc_keeps_points_within_tolerance() {
        let pts: Vec<Vec2> = (0..=100)
            .map(|i| {
                let a = i as f64 * 0.0314;
                Vec2::new(5.0 * a.cos(), 5.0 * a.sin())
            })
            .collect();
        let keep = douglas_peucker(&pts, 0.01);
        // Every dropped point lies within the tolerance of the kept polyline.
        for (i, p) in pts.iter().enumerate() {
            let seg = keep.windows(2).find(|w| w[0] <= i && i <= w[1]).unwrap();
            assert!(point_segment_distance(*p, pts[seg[0]], pts[seg[1]]) <= 0.01 + 1e-12);
        }
        assert!(keep.len() < pts.len());
    }
}
