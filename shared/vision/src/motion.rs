//! Global image motion between consecutive frames of a panning camera, as a
//! translation: `curr(x, y) ≈ prev(x − dx, y − dy)`.
//!
//! Coarse to fine: both frames are box-averaged 4x4 and that again 2x2 (8x8 in
//! all); the shift minimising the mean absolute difference over the overlap is
//! searched exhaustively at 1/8 scale, refined within ±1 at 1/4 scale, then within
//! ±2 px at full resolution on every fourth row: about 3 M absolute differences
//! for a 640x512 frame and ±48 px, most of them in vectorised row loops (an
//! exhaustive search at 1/4 scale alone needs 13 M). Buffers are kept between calls.

use crate::detector::GrayRef;

/// Reusable estimator.
#[derive(Debug, Default)]
pub struct MotionEstimator {
    small_prev: Vec<u16>,
    small_curr: Vec<u16>,
    tiny_prev: Vec<u16>,
    tiny_curr: Vec<u16>,
}

const SCALE: usize = 4;

/// Largest shift searched, px.
pub const MAX_SHIFT: i32 = 256;

/// 2x2 sums of a `w x h` image of sums (values stay below 2^16 for 8x8 blocks of
/// u8).
fn halve(src: &[u16], w: usize, h: usize, out: &mut Vec<u16>) -> (usize, usize) {
    let (tw, th) = (w / 2, h / 2);
    out.clear();
    out.resize(tw * th, 0);
    for ty in 0..th {
        let (r0, r1) = (&src[2 * ty * w..], &src[(2 * ty + 1) * w..]);
        for (tx, v) in out[ty * tw..(ty + 1) * tw].iter_mut().enumerate() {
            *v = r0[2 * tx] + r0[2 * tx + 1] + r1[2 * tx] + r1[2 * tx + 1];
        }
    }
    (tw, th)
}

/// The shift within `cx ± r`, `cy ± r` with the smallest mean absolute difference
/// of two `w x h` images (ties go to the smaller shift: a still camera).
#[allow(clippy::too_many_arguments)]
fn search<'a, T: Copy + Into<i32> + 'a>(
    prev_row: impl Fn(usize) -> &'a [T] + Copy,
    curr_row: impl Fn(usize) -> &'a [T] + Copy,
    w: usize,
    h: usize,
    (cx, cy): (i32, i32),
    r: i32,
    step: usize,
) -> (i32, i32) {
    let mut best = (cx, cy);
    let mut best_v = f64::INFINITY;
    for dy in cy - r..=cy + r {
        for dx in cx - r..=cx + r {
            if let Some(v) = mad(prev_row, curr_row, w, h, dx, dy, step) {
                let v = v + 1e-6 * (dx * dx + dy * dy) as f64;
                if v < best_v {
                    best_v = v;
                    best = (dx, dy);
                }
            }
        }
    }
    best
}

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
/// overlap of two `w x h` images given by their rows, every `step`-th row (all
/// columns: the inner loop vectorises); None when the overlap is too small.
#[allow(clippy::too_many_arguments)]
fn mad<'a, T: Copy + Into<i32> + 'a>(
    prev_row: impl Fn(usize) -> &'a [T] + Copy,
    curr_row: impl Fn(usize) -> &'a [T] + Copy,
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
    let mut sum = 0u64;
    let mut n = 0u64;
    let (px0, px1) = ((x0 as i32 - dx) as usize, (x1 as i32 - dx) as usize);
    for y in (y0..y1).step_by(step) {
        let c = &curr_row(y)[x0..x1];
        let p = &prev_row((y as i32 - dy) as usize)[px0..px1];
        let row: u32 = c
            .iter()
            .zip(p)
            .map(|(&a, &b)| (a.into() - b.into()).unsigned_abs())
            .sum();
        sum += row as u64;
        n += c.len() as u64;
    }
    (n > 0).then(|| sum as f64 / n as f64)
}

impl MotionEstimator {
    /// Estimates the translation of `curr` against `prev` within ±`max_shift` px
    /// (at most ±[`MAX_SHIFT`]). Frames must have the same size; returns (0, 0)
    /// for frames too small.
    pub fn estimate(&mut self, prev: GrayRef<'_>, curr: GrayRef<'_>, max_shift: i32) -> (i32, i32) {
        if prev.width != curr.width
            || prev.height != curr.height
            || curr.width < 64
            || curr.height < 64
        {
            return (0, 0);
        }
        let max_shift = max_shift.clamp(0, MAX_SHIFT);
        let (sw, sh) = downscale(prev, &mut self.small_prev);
        downscale(curr, &mut self.small_curr);
        let (tw, th) = halve(&self.small_prev, sw, sh, &mut self.tiny_prev);
        halve(&self.small_curr, sw, sh, &mut self.tiny_curr);
        let (tp, tc) = (self.tiny_prev.as_slice(), self.tiny_curr.as_slice());
        let coarse = search(
            |y| &tp[y * tw..(y + 1) * tw],
            |y| &tc[y * tw..(y + 1) * tw],
            tw,
            th,
            (0, 0),
            (max_shift / (2 * SCALE) as i32).max(1),
            1,
        );
        let (sp, sc) = (self.small_prev.as_slice(), self.small_curr.as_slice());
        let mid = search(
            |y| &sp[y * sw..(y + 1) * sw],
            |y| &sc[y * sw..(y + 1) * sw],
            sw,
            sh,
            (coarse.0 * 2, coarse.1 * 2),
            1,
            1,
        );
        let fine = search(
            |y| prev.row(y),
            |y| curr.row(y),
            curr.width,
            curr.height,
            (mid.0 * SCALE as i32, mid.1 * SCALE as i32),
            2,
            4,
        );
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
