//! Tyre-mark geometry: resampling a mark polyline, and the pruned distance from a point to a
//! simulated wheel path (bounding boxes of [`CHUNK_SEGMENTS`] segments).

use crate::geom::Vec2;
use crate::motion::WheelPathPoint;

/// Wheel-path segments per bounding box in the mark distance search.
const CHUNK_SEGMENTS: usize = 16;

#[derive(Clone, Copy, Debug)]
pub(super) struct Chunk {
    min: Vec2,
    max: Vec2,
    /// First point index; the chunk covers segments first..last (points first..=last).
    first: usize,
    last: usize,
}

/// Points every `spacing` m of arc length along `points`, first and last included.
pub(super) fn resample(points: &[Vec2], spacing: f64) -> Vec<Vec2> {
    let mut out = vec![points[0]];
    let mut next = spacing; // arc length of the next sample
    let mut s0 = 0.0; // arc length at the start of the current segment
    for w in points.windows(2) {
        let len = (w[1] - w[0]).norm();
        while len > 0.0 && next < s0 + len {
            out.push(w[0] + (w[1] - w[0]) * ((next - s0) / len));
            next += spacing;
        }
        s0 += len;
    }
    let last = points[points.len() - 1];
    if (last - out[out.len() - 1]).norm() > 1e-9 {
        out.push(last);
    }
    out
}

pub(super) fn build_chunks(path: &[WheelPathPoint], chunks: &mut Vec<Chunk>) {
    chunks.clear();
    let last = path.len() - 1;
    let mut first = 0;
    loop {
        let end = (first + CHUNK_SEGMENTS).min(last);
        let mut min = path[first].position_m;
        let mut max = min;
        for p in &path[first + 1..=end] {
            min = min.inf(&p.position_m);
            max = max.sup(&p.position_m);
        }
        chunks.push(Chunk { min, max, first, last: end });
        if end == last {
            break;
        }
        first = end;
    }
}

#[inline]
fn segment_distance_sq(p: Vec2, a: Vec2, b: Vec2) -> f64 {
    let ab = b - a;
    let len2 = ab.norm_squared();
    let s = if len2 > 0.0 { ((p - a).dot(&ab) / len2).clamp(0.0, 1.0) } else { 0.0 };
    (p - (a + ab * s)).norm_squared()
}

#[inline]
fn box_distance_sq(p: Vec2, c: &Chunk) -> f64 {
    let dx = (c.min.x - p.x).max(p.x - c.max.x).max(0.0);
    let dy = (c.min.y - p.y).max(p.y - c.max.y).max(0.0);
    dx * dx + dy * dy
}

#[inline]
fn chunk_distance_sq(p: Vec2, path: &[WheelPathPoint], c: &Chunk) -> f64 {
    if c.first == c.last {
        return (p - path[c.first].position_m).norm_squared();
    }
    let mut best = f64::INFINITY;
    for j in c.first..c.last {
        best = best.min(segment_distance_sq(p, path[j].position_m, path[j + 1].position_m));
    }
    best
}

/// Squared distance from `p` to the polyline `path`, m²; `hint` is the chunk that was nearest for
/// the previous point and is searched first so that far chunks are pruned by their boxes.
pub(super) fn path_distance_sq(p: Vec2, path: &[WheelPathPoint], chunks: &[Chunk], hint: &mut usize) -> f64 {
    let start = (*hint).min(chunks.len() - 1);
    let mut best = chunk_distance_sq(p, path, &chunks[start]);
    let mut best_c = start;
    for (ci, c) in chunks.iter().enumerate() {
        if ci != start && box_distance_sq(p, c) < best {
            let d = chunk_distance_sq(p, path, c);
            if d < best {
                best = d;
                best_c = ci;
            }
        }
    }
    *hint = best_c;
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::marks::point_segment_distance;

    fn wp(x: f64, y: f64) -> WheelPathPoint {
        WheelPathPoint { position_m: Vec2::new(x, y), t_s: 0.0, marking: false, intensity: 0.0 }
    }

    fn close(a: Vec2, b: Vec2) -> bool {
        (a - b).norm() < 1e-12
    }

    #[test]
    fn resampling_keeps_both_ends_and_steps_along_corners() {
        // Straight [0,0]→[1,0.4]: length √1.16 = 1.0770 m → s = 0, .25, .5, .75, 1.0 and the end.
        let pts = [Vec2::new(0.0, 0.0), Vec2::new(1.0, 0.4)];
        let r = resample(&pts, 0.25);
        assert_eq!(r.len(), 6);
        let dir = Vec2::new(1.0, 0.4) / 1.16f64.sqrt();
        for (i, q) in r.iter().take(5).enumerate() {
            assert!(close(*q, dir * (0.25 * i as f64)), "{i}: {q:?}");
        }
        assert!(close(r[5], pts[1]));
        // Corner: (0,0)→(0.3,0)→(0.3,0.3), length 0.6: s = 0, 0.25, 0.5 (= (0.3, 0.2)), end.
        let pts = [Vec2::new(0.0, 0.0), Vec2::new(0.3, 0.0), Vec2::new(0.3, 0.3)];
        let r = resample(&pts, 0.25);
        assert_eq!(r.len(), 4);
        assert!(close(r[1], Vec2::new(0.25, 0.0)));
        assert!(close(r[2], Vec2::new(0.3, 0.2)));
        assert!(close(r[3], Vec2::new(0.3, 0.3)));
        // Exactly 0.5 m: the end coincides with a step and is not doubled.
        assert_eq!(resample(&[Vec2::new(0.0, 0.0), Vec2::new(0.5, 0.0)], 0.25).len(), 3);
        // Duplicate points are harmless.
        let r = resample(&[Vec2::new(0.0, 0.0), Vec2::new(0.0, 0.0), Vec2::new(0.5, 0.0)], 0.25);
        assert_eq!(r.len(), 3);
    }

    #[test]
    fn pruned_path_distance_equals_brute_force() {
        // A winding path of 500 points and query points around it; exact equality expected (same
        // segment arithmetic), checked to 1e-12 m².
        let path: Vec<WheelPathPoint> = (0..500)
            .map(|i| {
                let s = i as f64 * 0.05;
                wp(s + 2.0 * (s * 0.7).sin(), 3.0 * (s * 0.3).cos())
            })
            .collect();
        let mut chunks = Vec::new();
        build_chunks(&path, &mut chunks);
        let mut hint = 0;
        for i in 0..400 {
            let a = i as f64 * 0.173;
            let q = Vec2::new(12.0 + 14.0 * (a * 0.37).cos(), 4.0 * (a * 1.3).sin());
            let brute = path
                .windows(2)
                .map(|w| point_segment_distance(q, w[0].position_m, w[1].position_m))
                .fold(f64::INFINITY, f64::min);
            let fast = path_distance_sq(q, &path, &chunks, &mut hint).sqrt();
            assert!((fast - brute).abs() < 1e-12, "{i}: {fast} vs {brute}");
        }
        // One-point path: distance to the point.
        let single = [wp(1.0, 1.0)];
        build_chunks(&single, &mut chunks);
        let d2 = path_distance_sq(Vec2::new(4.0, 5.0), &single, &chunks, &mut hint);
        assert!((d2 - 25.0).abs() < 1e-12);
    }
}
