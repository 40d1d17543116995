//! Global image motion between consecutive frames of a panning camera, as a
//! translation: `curr(x, y) ≈ prev(x − dx, y − dy)`.
//!
//! Coarse to fine: both frames are box-averaged 4x4, the shift minimising the mean
//! absolute difference over the overlap is searched exhaustively at that scale,
//! then refined at full resolution within ±3 px on a 2x2-subsampled grid. Buffers
//! are kept between calls.

use crate::detector::GrayRef;

/// Reusable estimator.
#[derive(Debug, Default)]
pub struct MotionEstimator {
    small_prev: Vec<u16>,
    small_curr: Vec<u16>,
}

const SCALE: usize = 4;

fn downscale(img: GrayRef<'_>, out: &mut Vec<u16>) -> (usize, usize) {
    let (sw, sh) = (img.width / SCALE, img.height / SCALE);
    out.clear();
    out.resize(sw * sh, 0);
    for sy in 0..sh {
        for dy in 0..SCALE {
            let row = img.row(sy * SCALE + dy);
            let o = &mut out[sy * sw..(sy + 1) * sw];
            for (sx, v) in o.iter_mut().enumerate() {
                let s = &row[sx * SCALE..sx * SCALE + SCALE];
                *v += s.iter().map(|&p| p as u16).sum::<u16>();
            }
        }
    }
    (sw, sh)
}

/// Mean absolute difference of `curr(x, y)` and `prev(x − dx, y − dy)` over the
/// overlap of two `w x h` images given by their rows, sampling every `step`
/// pixels; None when the overlap is too small.
#[allow(clippy::too_many_arguments)]
fn mad<'a, T: Copy + Into<i32> + 'a>(
    prev_row: impl Fn(usize) -> &'a [T],
    curr_row: impl Fn(usize) -> &'a [T],
    w: usize,
    h: usize,
    dx: i32,
    dy: i32,
    step: usize,
) -> Option<f64> {
    let x0 = dx.max(0) as usize;
    let x1 = (w as i32 + dx.min(0)) as usize;
    let y0 = dy.max(0) as usize;
    let y1 = (h as i32 + dy.min(0)) as usize;
    if x1 <= x0 + w / 4 || y1 <= y0 + h / 4 {
        return None;
    }
    let mut sum = 0i64;
    let mut n = 0i64;
    for y in (y0..y1).step_by(step) {
        let c = curr_row(y);
        let p = prev_row((y as i32 - dy) as usize);
        for x in (x0..x1).step_by(step) {
            sum += (c[x].into() - p[(x as i32 - dx) as usize].into()).abs() as i64;
            n += 1;
        }
    }
    (n > 0).then(|| sum as f64 / n as f64)
}

impl MotionEstimator {
    /// Estimates the translation of `curr` against `prev` within ±`max_shift` px.
    /// Frames must have the same size; returns (0, 0) for frames too small.
    pub fn estimate(&mut self, prev: GrayRef<'_>, curr: GrayRef<'_>, max_shift: i32) -> (i32, i32) {
        if prev.width != curr.width
            || prev.height != curr.height
            || curr.width < 64
            || curr.height < 64
        {
            return (0, 0);
        }
        let (sw, sh) = downscale(prev, &mut self.small_prev);
        downscale(curr, &mut self.small_curr);
        let r = (max_shift / SCALE as i32).max(1);
        let mut best = (0, 0);
        let mut best_v = f64::INFINITY;
        for dy in -r..=r {
            for dx in -r..=r {
                let (sp, sc) = (self.small_prev.as_slice(), self.small_curr.as_slice());
                if let Some(v) = mad(
                    |y| &sp[y * sw..(y + 1) * sw],
                    |y| &sc[y * sw..(y + 1) * sw],
                    sw,
                    sh,
                    dx,
                    dy,
                    1,
                ) {
                    // Prefer the smaller shift on ties (a still camera).
                    let v = v + 1e-6 * (dx * dx + dy * dy) as f64;
                    if v < best_v {
                        best_v = v;
                        best = (dx, dy);
                    }
                }
            }
        }
        // Refine at full resolution.
        let (w, h) = (curr.width, curr.height);
        let (cx, cy) = (best.0 * SCALE as i32, best.1 * SCALE as i32);
        let mut fine = (cx, cy);
        let mut fine_v = f64::INFINITY;
        for dy in cy - 3..=cy + 3 {
            for dx in cx - 3..=cx + 3 {
                if let Some(v) = mad(|y| prev.row(y), |y| curr.row(y), w, h, dx, dy, 2) {
                    let v = v + 1e-6 * (dx * dx + dy * dy) as f64;
                    if v < fine_v {
                        fine_v = v;
                        fine = (dx, dy);
                    }
                }
            }
        }
        fine
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A textured scene (smooth blobs) seen through a window that moves.
    fn scene(w: usize, h: usize, ox: i32, oy: i32) -> Vec<u8> {
        let mut img = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let (fx, fy) = ((x as i32 + ox) as f64, (y as i32 + oy) as f64);
                let v = 120.0
                    + 40.0 * (fx * 0.05).sin() * (fy * 0.07).cos()
                    + 25.0 * (fx * 0.013 + fy * 0.021).sin()
                    + 15.0 * ((fx * 0.11).sin() * (fy * 0.09).sin());
                img[y * w + x] = v.clamp(0.0, 255.0) as u8;
            }
        }
        img
    }

    #[test]
    fn known_shifts_of_a_panning_sequence_are_recovered() {
        let (w, h) = (320, 256);
        let mut est = MotionEstimator::default();
        for &(dx, dy) in &[(0, 0), (5, -3), (-17, 9), (30, 22), (-2, 1)] {
            // The camera pans by (-dx, -dy): content moves by (dx, dy).
            let prev = scene(w, h, 100, 80);
            let curr = scene(w, h, 100 - dx, 80 - dy);
            let got = est.estimate(
                GrayRef::new(&prev, w, h, w),
                GrayRef::new(&curr, w, h, w),
                40,
            );
            assert_eq!(got, (dx, dy));
        }
    }
}
