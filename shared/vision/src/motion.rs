//! Global image motion between consecutive frames of a panning camera, as a
//! translation: `curr(x, y) ≈ prev(x − dx, y − dy)`.
//!
//! Coarse to fine: both frames are box-averaged 4x4 and that again 2x2 (8x8 in
//! all); the shift minimising the mean absolute difference over the overlap is
//! searched exhaustively at 1/8 scale, refined within ±1 at 1/4 scale, then within
//! ±2 px at full resolution on every fourth row: about 3 M absolute differences
//! for a 640x512 frame and ±48 px, most of them in vectorised row loops (an
//! exhaustive search at 1/4 scale alone needs 13 M). Buffers are kept between calls.
//!
//! A camera that zooms or rolls moves every part of the image differently, and a
//! translation leaves the whole background in the difference.
//! [`MotionEstimator::estimate_similarity`] also measures the local shifts of a
//! grid of textured blocks around the global one (to a tenth of a pixel, by a
//! parabola through the mean absolute differences) and fits a similarity
//! (translation, scale, rotation) to them, robustly; [`warp_into`] resamples the
//! previous frame by it so that the difference shows the moving objects only.

use crate::detector::GrayRef;

/// A similarity of image coordinates, previous frame to current:
/// `x' = a·x − b·y + tx`, `y' = b·x + a·y + ty` (scale `√(a² + b²)`, rotation
/// `atan2(b, a)`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    /// Scale times the cosine of the rotation.
    pub a: f64,
    /// Scale times the sine of the rotation.
    pub b: f64,
    /// Shift, px.
    pub tx: f64,
    /// Shift, px.
    pub ty: f64,
}

impl Similarity {
    /// A shift by (`dx`, `dy`) px alone.
    pub fn translation(dx: f64, dy: f64) -> Self {
        Self {
            a: 1.0,
            b: 0.0,
            tx: dx,
            ty: dy,
        }
    }

    /// A zoom of `zoom` and a roll of `roll_deg` about the centre of a `w x h`
    /// frame, then a shift.
    pub fn about_centre(w: usize, h: usize, zoom: f64, roll_deg: f64, shift: (f64, f64)) -> Self {
        let (a, b) = (
            zoom * roll_deg.to_radians().cos(),
            zoom * roll_deg.to_radians().sin(),
        );
        let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
        Self {
            a,
            b,
            tx: cx - (a * cx - b * cy) + shift.0,
            ty: cy - (b * cx + a * cy) + shift.1,
        }
    }

    /// Where the point `(x, y)` of the previous frame is in the current one.
    pub fn apply(&self, x: f64, y: f64) -> (f64, f64) {
        (
            self.a * x - self.b * y + self.tx,
            self.b * x + self.a * y + self.ty,
        )
    }

    /// Its scale.
    pub fn scale(&self) -> f64 {
        self.a.hypot(self.b)
    }

    /// Rotation, radians.
    pub fn angle(&self) -> f64 {
        self.b.atan2(self.a)
    }

    /// The largest distance, over the corners of a `w x h` frame, between where
    /// this transform and the translation `(dx, dy)` put a point.
    pub fn deviation_from(&self, (dx, dy): (f64, f64), w: usize, h: usize) -> f64 {
        let (w, h) = (w as f64, h as f64);
        [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h)]
            .iter()
            .map(|&(x, y)| {
                let (px, py) = self.apply(x, y);
                (px - x - dx).hypot(py - y - dy)
            })
            .fold(0.0, f64::max)
    }
}

/// Side of the blocks whose local shifts the similarity is fitted to, px.
const BLOCK: usize = 32;
/// Blocks across and down the frame.
const GRID: (usize, usize) = (7, 6);
/// Local shifts are searched within this many px of the global one (a 1.5 %
/// zoom moves a corner of a 640x512 frame by 6 px).
const LOCAL_RADIUS: i32 = 8;
/// Radius of the full-resolution search around the 1/4-scale shift of a block.
const FINE_RADIUS: i32 = 3;
/// A block counts only when its mean absolute difference rises by at least this
/// many grey levels one px off its best shift, in both directions of both axes
/// (plain sky, or an edge that only fixes one axis, does not).
const MIN_CURVATURE: f64 = 0.3;
/// Fewest blocks a similarity is fitted to.
const MIN_BLOCKS: usize = 6;
/// Blocks farther than this from the fit (px) are dropped and it is refitted.
const INLIER_PX: f64 = 1.0;

/// Reusable estimator.
#[derive(Debug, Default)]
pub struct MotionEstimator {
    /// Column sums of one row band while downscaling.
    rows: Vec<u16>,
    small_prev: Vec<u16>,
    small_curr: Vec<u16>,
    tiny_prev: Vec<u16>,
    tiny_curr: Vec<u16>,
    /// Block matching of the similarity: costs of one block's shifts, block
    /// centres in the previous and the current frame, inlier flags.
    mads: Vec<f64>,
    from: Vec<(f64, f64)>,
    to: Vec<(f64, f64)>,
    keep: Vec<bool>,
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
fn search<'a, T: Sad + 'a>(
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

/// Sum of absolute differences of two rows (over the shorter one's length).
pub(crate) trait Sad: Copy {
    fn sad(a: &[Self], b: &[Self]) -> u32;
}

impl Sad for u8 {
    /// Sixteen u32 lanes over fixed-size chunks: the form the compiler turns
    /// into full-width vector code (about 2.3x the plain iterator's speed).
    fn sad(a: &[u8], b: &[u8]) -> u32 {
        const L: usize = 16;
        let n = a.len().min(b.len());
        let (ea, eb) = (a[..n].chunks_exact(L), b[..n].chunks_exact(L));
        let tail: u32 = ea
            .remainder()
            .iter()
            .zip(eb.remainder())
            .map(|(&x, &y)| x.abs_diff(y) as u32)
            .sum();
        let mut acc = [0u32; L];
        for (xa, xb) in ea.zip(eb) {
            let (Ok(xa), Ok(xb)) = (<&[u8; L]>::try_from(xa), <&[u8; L]>::try_from(xb)) else {
                continue;
            };
            for k in 0..L {
                acc[k] += xa[k].abs_diff(xb[k]) as u32;
            }
        }
        acc.iter().sum::<u32>() + tail
    }
}

impl Sad for u16 {
    /// The plain iterator vectorises well for u16.
    fn sad(a: &[u16], b: &[u16]) -> u32 {
        a.iter().zip(b).map(|(&x, &y)| x.abs_diff(y) as u32).sum()
    }
}

/// Box sums of `img` over `SCALE x SCALE` blocks into `out`; `rows` is scratch
/// (one row of column sums).
fn downscale(img: GrayRef<'_>, rows: &mut Vec<u16>, out: &mut Vec<u16>) -> (usize, usize) {
    let (sw, sh) = (img.width / SCALE, img.height / SCALE);
    let w = sw * SCALE;
    out.clear();
    out.resize(sw * sh, 0);
    rows.clear();
    rows.resize(w, 0);
    for sy in 0..sh {
        rows.fill(0);
        for dy in 0..SCALE {
            let row = &img.row(sy * SCALE + dy)[..w];
            for (acc, &p) in rows.iter_mut().zip(row) {
                *acc += p as u16;
            }
        }
        for (v, c) in out[sy * sw..(sy + 1) * sw]
            .iter_mut()
            .zip(rows.chunks_exact(SCALE))
        {
            *v = c.iter().sum();
        }
    }
    (sw, sh)
}

/// Mean absolute difference of `curr(x, y)` and `prev(x − dx, y − dy)` over the
/// overlap of two `w x h` images given by their rows, every `step`-th row (all
/// columns: the inner loop vectorises); None when the overlap is too small.
#[allow(clippy::too_many_arguments)]
fn mad<'a, T: Sad + 'a>(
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
        sum += T::sad(c, p) as u64;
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
        let (sw, sh) = downscale(prev, &mut self.rows, &mut self.small_prev);
        downscale(curr, &mut self.rows, &mut self.small_curr);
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

    /// The camera motion as a similarity: the global translation
    /// ([`MotionEstimator::estimate`]), then the local shifts of a grid of
    /// textured blocks within ±8 px of it, with sub-pixel parabolas, and a
    /// least-squares similarity fitted to them (refitted without the blocks off
    /// it by more than 1 px: moving objects, repeated texture). Returns the
    /// translation alone when fewer than six blocks are textured (plain sky) or
    /// they do not span the frame, and the integer translation in any case.
    #[expect(
        clippy::too_many_lines,
        reason = "the steps of one estimate (blocks, sub-pixel peaks, fit, refit) share the per-frame buffers and read as the method does"
    )]
    pub fn estimate_similarity(
        &mut self,
        prev: GrayRef<'_>,
        curr: GrayRef<'_>,
        max_shift: i32,
    ) -> (Similarity, (i32, i32)) {
        let t = self.estimate(prev, curr, max_shift);
        let global = Similarity::translation(t.0 as f64, t.1 as f64);
        let (w, h) = (curr.width, curr.height);
        if prev.width != w || prev.height != h || w < BLOCK * 2 || h < BLOCK * 2 {
            return (global, t);
        }
        self.from.clear();
        self.to.clear();
        let r = LOCAL_RADIUS;
        let side = (2 * r + 1) as usize;
        let (sw, sh) = (w / SCALE, h / SCALE);
        for gy in 0..GRID.1 {
            for gx in 0..GRID.0 {
                let x0 = (w - BLOCK) * gx / (GRID.0 - 1);
                let y0 = (h - BLOCK) * gy / (GRID.1 - 1);
                // At 1/4 scale within ±r/4 of the global shift, then at full
                // resolution within ±2 px of that.
                let (sx, sy) = (x0 / SCALE, y0 / SCALE);
                let sb = BLOCK / SCALE;
                let sr = r / SCALE as i32;
                let cs = (2 * sr + 1) as usize;
                let mut grid = [f64::INFINITY; 25];
                let mut coarse = (u32::MAX, 0, 0);
                for j in -sr..=sr {
                    for i in -sr..=sr {
                        let (dx, dy) = (t.0 / SCALE as i32 + i, t.1 / SCALE as i32 + j);
                        let (px, py) = (sx as i32 - dx, sy as i32 - dy);
                        if px < 0 || py < 0 || px as usize + sb > sw || py as usize + sb > sh {
                            continue;
                        }
                        let mut v = 0u32;
                        for y in 0..sb {
                            let c = &self.small_curr[(sy + y) * sw + sx..][..sb];
                            let p = &self.small_prev[(py as usize + y) * sw + px as usize..][..sb];
                            v += u16::sad(c, p);
                        }
                        grid[(j + sr) as usize * cs + (i + sr) as usize] = v as f64;
                        if v < coarse.0 {
                            coarse = (v, i, j);
                        }
                    }
                }
                if coarse.0 == u32::MAX {
                    continue;
                }
                // The coarse minimum to a fraction of its 4-px step.
                let (ci, cj) = (coarse.1 + sr, coarse.2 + sr);
                let g = |i: i32, j: i32| {
                    if i < 0 || j < 0 || i >= cs as i32 || j >= cs as i32 {
                        f64::INFINITY
                    } else {
                        grid[j as usize * cs + i as usize]
                    }
                };
                let sub = |l: f64, c: f64, r: f64| {
                    if l.is_finite() && r.is_finite() {
                        parabola_min(l, c, r)
                    } else {
                        0.0
                    }
                };
                let c0 = g(ci, cj);
                let fx = sub(g(ci - 1, cj), c0, g(ci + 1, cj));
                let fy = sub(g(ci, cj - 1), c0, g(ci, cj + 1));
                let centre = (
                    ((t.0 / SCALE as i32 + coarse.1) as f64 + fx) * SCALE as f64,
                    ((t.1 / SCALE as i32 + coarse.2) as f64 + fy) * SCALE as f64,
                );
                let centre = (centre.0.round() as i32, centre.1.round() as i32);
                self.mads.clear();
                self.mads.resize(side * side, f64::INFINITY);
                let mut best = (f64::INFINITY, 0usize);
                for j in 0..side {
                    for i in 0..side {
                        let (dx, dy) = (t.0 + i as i32 - r, t.1 + j as i32 - r);
                        if (dx - centre.0).abs() > FINE_RADIUS
                            || (dy - centre.1).abs() > FINE_RADIUS
                        {
                            continue;
                        }
                        if let Some(v) = block_mad(prev, curr, x0, y0, dx, dy) {
                            self.mads[j * side + i] = v;
                            if v < best.0 {
                                best = (v, j * side + i);
                            }
                        }
                    }
                }
                let (bi, bj) = (best.1 % side, best.1 / side);
                if bi == 0 || bj == 0 || bi + 1 == side || bj + 1 == side {
                    continue;
                }
                let at = |i: usize, j: usize| self.mads[j * side + i];
                let (c, l, rr, u, d) = (
                    at(bi, bj),
                    at(bi - 1, bj),
                    at(bi + 1, bj),
                    at(bi, bj - 1),
                    at(bi, bj + 1),
                );
                if [l, rr, u, d]
                    .iter()
                    .any(|v| !v.is_finite() || *v - c < MIN_CURVATURE)
                {
                    continue;
                }
                let dx = (t.0 + bi as i32 - r) as f64 + parabola_min(l, c, rr);
                let dy = (t.1 + bj as i32 - r) as f64 + parabola_min(u, c, d);
                // The block's centre in the current frame came from `centre − d`.
                let (cx, cy) = ((x0 + BLOCK / 2) as f64, (y0 + BLOCK / 2) as f64);
                self.from.push((cx - dx, cy - dy));
                self.to.push((cx, cy));
            }
        }
        let n = self.from.len();
        let spans = |pts: &[(f64, f64)]| {
            let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
            for p in pts {
                (x0, x1, y0, y1) = (x0.min(p.0), x1.max(p.0), y0.min(p.1), y1.max(p.1));
            }
            (x1 - x0).max(y1 - y0) >= (w.min(h) / 3) as f64
        };
        if n < MIN_BLOCKS || !spans(&self.to) {
            return (global, t);
        }
        self.keep.clear();
        self.keep.resize(n, true);
        let Some(mut m) = fit_similarity(&self.from, &self.to, &self.keep) else {
            return (global, t);
        };
        for _ in 0..2 {
            for k in 0..n {
                let (px, py) = m.apply(self.from[k].0, self.from[k].1);
                self.keep[k] = (px - self.to[k].0).hypot(py - self.to[k].1) <= INLIER_PX;
            }
            if self.keep.iter().filter(|k| **k).count() < MIN_BLOCKS {
                return (global, t);
            }
            match fit_similarity(&self.from, &self.to, &self.keep) {
                Some(f) => m = f,
                None => return (global, t),
            }
        }
        (m, t)
    }
}

/// The similarity (a, b, tx, ty) mapping `from` onto `to` in the least-squares
/// sense, over the points with `keep` set; None if they are fewer than two or do
/// not spread.
fn fit_similarity(from: &[(f64, f64)], to: &[(f64, f64)], keep: &[bool]) -> Option<Similarity> {
    let n = keep.iter().filter(|k| **k).count();
    if n < 2 {
        return None;
    }
    let pts = || {
        from.iter()
            .zip(to)
            .zip(keep)
            .filter(|(_, k)| **k)
            .map(|(p, _)| p)
    };
    let (mut fx, mut fy, mut tx, mut ty) = (0.0, 0.0, 0.0, 0.0);
    for (f, t) in pts() {
        fx += f.0;
        fy += f.1;
        tx += t.0;
        ty += t.1;
    }
    let n = n as f64;
    let (fx, fy, tx, ty) = (fx / n, fy / n, tx / n, ty / n);
    let (mut sff, mut sa, mut sb) = (0.0, 0.0, 0.0);
    for (f, t) in pts() {
        let (qx, qy, px, py) = (f.0 - fx, f.1 - fy, t.0 - tx, t.1 - ty);
        sff += qx * qx + qy * qy;
        sa += qx * px + qy * py;
        sb += qx * py - qy * px;
    }
    if sff < 1.0 {
        return None;
    }
    let (a, b) = (sa / sff, sb / sff);
    Some(Similarity {
        a,
        b,
        tx: tx - (a * fx - b * fy),
        ty: ty - (b * fx + a * fy),
    })
}

/// Offset of the minimum of the parabola through `(−1, l)`, `(0, c)`, `(1, r)`,
/// within ±0.5.
fn parabola_min(l: f64, c: f64, r: f64) -> f64 {
    let d = l + r - 2.0 * c;
    if d <= 0.0 {
        return 0.0;
    }
    (0.5 * (l - r) / d).clamp(-0.5, 0.5)
}

/// Mean absolute difference of the `BLOCK`-square of `curr` at `(x0, y0)` and the
/// square of `prev` at `(x0 − dx, y0 − dy)` (every second row); None when that
/// lies outside `prev`.
fn block_mad(
    prev: GrayRef<'_>,
    curr: GrayRef<'_>,
    x0: usize,
    y0: usize,
    dx: i32,
    dy: i32,
) -> Option<f64> {
    let (px, py) = (x0 as i32 - dx, y0 as i32 - dy);
    if px < 0 || py < 0 || px as usize + BLOCK > prev.width || py as usize + BLOCK > prev.height {
        return None;
    }
    let (px, py) = (px as usize, py as usize);
    let mut sum = 0u32;
    for y in (0..BLOCK).step_by(2) {
        let c = &curr.row(y0 + y)[x0..x0 + BLOCK];
        let p = &prev.row(py + y)[px..px + BLOCK];
        sum += u8::sad(c, p);
    }
    Some(sum as f64 / (BLOCK * BLOCK / 2) as f64)
}

/// Resamples `prev` by `m` into `out` (`curr.width x curr.height`, bilinear,
/// every run of [`RUN`] pixels of a row at the source offset of its centre):
/// `out(x') = prev(m⁻¹(x'))`, so that `out` shows the previous frame as the
/// current camera pose sees it. Where `m⁻¹(x')` falls outside `prev`, `out` takes
/// `curr`'s own pixel (no difference: the border the motion leaves is masked).
pub fn warp_into(prev: GrayRef<'_>, curr: GrayRef<'_>, m: &Similarity, out: &mut Vec<u8>) {
    warp_rows(prev, curr, m, out, true);
}

/// [`warp_into`] pixel by pixel, each at its own source position: the reference
/// the run-based warp is tested and benchmarked against.
pub fn reference_warp_into(
    prev: GrayRef<'_>,
    curr: GrayRef<'_>,
    m: &Similarity,
    out: &mut Vec<u8>,
) {
    warp_rows(prev, curr, m, out, false);
}

fn warp_rows(prev: GrayRef<'_>, curr: GrayRef<'_>, m: &Similarity, out: &mut Vec<u8>, runs: bool) {
    let (w, h) = (curr.width, curr.height);
    out.clear();
    out.resize(w * h, 0);
    let d = m.a * m.a + m.b * m.b;
    if d <= 0.0 || prev.width != w || prev.height != h {
        for y in 0..h {
            out[y * w..(y + 1) * w].copy_from_slice(curr.row(y));
        }
        return;
    }
    let (ia, ib) = (m.a / d, m.b / d);
    // Source position of (x', y'): x = ia·(x'−tx) + ib·(y'−ty),
    // y = −ib·(x'−tx) + ia·(y'−ty); in 16.16 fixed point along each row.
    const ONE: f64 = 65536.0;
    let (sx, sy) = ((ia * ONE).round() as i64, (-ib * ONE).round() as i64);
    let (wmax, hmax) = ((w - 1) as i64, (h - 1) as i64);
    let (data, stride) = (prev.data, prev.stride);
    for y in 0..h {
        let (ox, oy) = (-m.tx, y as f64 - m.ty);
        let qx0 = ((ia * ox + ib * oy) * ONE).round() as i64;
        let qy0 = ((-ib * ox + ia * oy) * ONE).round() as i64;
        // The columns whose source (and its right and lower neighbours) lies
        // inside `prev`: the condition is linear in x, so they form one range,
        // found in floating point and then made exact.
        let inside = |x: i64| {
            let (qx, qy) = (qx0 + sx * x, qy0 + sy * x);
            qx >= 0 && qy >= 0 && (qx >> 16) < wmax && (qy >> 16) < hmax
        };
        let (mut lo, mut hi) = (0f64, w as f64);
        for (q0, s, max) in [(qx0, sx, wmax), (qy0, sy, hmax)] {
            let (a, b) = (
                -q0 as f64 / s as f64,
                ((max << 16) - 1 - q0) as f64 / s as f64,
            );
            if s == 0 {
                if q0 < 0 || q0 >> 16 >= max {
                    hi = 0.0;
                }
            } else {
                lo = lo.max(a.min(b).floor());
                hi = hi.min(a.max(b).ceil() + 1.0);
            }
        }
        let (mut lo, mut hi) = (
            lo.clamp(0.0, w as f64) as i64,
            hi.clamp(0.0, w as f64) as i64,
        );
        while lo < hi && !inside(lo) {
            lo += 1;
        }
        while hi > lo && !inside(hi - 1) {
            hi -= 1;
        }
        let (lo, hi) = (lo as usize, hi.max(lo) as usize);
        let crow = curr.row(y);
        let orow = &mut out[y * w..(y + 1) * w];
        orow[..lo].copy_from_slice(&crow[..lo]);
        orow[hi..].copy_from_slice(&crow[hi..]);
        // Runs of RUN pixels share the source offset of their centre (one pair of
        // source rows and one pair of weights: the arithmetic runs in vector
        // lanes); a run whose shared offset would read outside `prev`, and the
        // row's last partial run, are resampled pixel by pixel.
        let mut x = lo;
        while x < hi {
            let end = (x + RUN).min(hi);
            let seg = &mut orow[x..end];
            let c2 = (x + end - 1) as i64; // twice the run's centre
            let (cqx, cqy) = (qx0 + sx * c2 / 2, qy0 + sy * c2 / 2);
            // Source of the run's first pixel under the centre's offset.
            let first = cqx - ((end - x - 1) as i64) * ONE as i64 / 2;
            let (ix, iy) = (first >> 16, cqy >> 16);
            let full = end - x == RUN;
            if runs && full && first >= 0 && cqy >= 0 && ix + (RUN as i64) < wmax + 1 && iy < hmax {
                let (fx, fy) = (((first >> 8) & 0xFF) as u16, ((cqy >> 8) & 0xFF) as u32);
                let i = iy as usize * stride + ix as usize;
                let (Ok(r0), Ok(r1), Ok(o)) = (
                    <&[u8; RUN + 1]>::try_from(&data[i..i + RUN + 1]),
                    <&[u8; RUN + 1]>::try_from(&data[i + stride..i + stride + RUN + 1]),
                    <&mut [u8; RUN]>::try_from(seg),
                ) else {
                    break;
                };
                let (mut top, mut bot) = ([0u16; RUN], [0u16; RUN]);
                for k in 0..RUN {
                    top[k] = r0[k] as u16 * (256 - fx) + r0[k + 1] as u16 * fx;
                    bot[k] = r1[k] as u16 * (256 - fx) + r1[k + 1] as u16 * fx;
                }
                for k in 0..RUN {
                    let v = top[k] as u32 * (256 - fy) + bot[k] as u32 * fy + (1 << 15);
                    o[k] = (v >> 16) as u8;
                }
            } else {
                let (mut qx, mut qy) = (qx0 + sx * x as i64, qy0 + sy * x as i64);
                for o in seg.iter_mut() {
                    let i = (qy >> 16) as usize * stride + (qx >> 16) as usize;
                    let (fx, fy) = (((qx >> 8) & 0xFF) as u32, ((qy >> 8) & 0xFF) as u32);
                    let top = data[i] as u32 * (256 - fx) + data[i + 1] as u32 * fx;
                    let bot =
                        data[i + stride] as u32 * (256 - fx) + data[i + stride + 1] as u32 * fx;
                    *o = ((top * (256 - fy) + bot * fy + (1 << 15)) >> 16) as u8;
                    qx += sx;
                    qy += sy;
                }
            }
            x = end;
        }
    }
}

/// Pixels of a row [`warp_into`] resamples at one source offset: over 8 px a
/// 1.5 % zoom or a 0.4° roll moves the offset by at most 0.06 px.
const RUN: usize = 8;

#[cfg(test)]
mod tests {
    use super::*;

    /// The textured world (smooth blobs) at `(fx, fy)`.
    fn world(fx: f64, fy: f64) -> f64 {
        120.0
            + 40.0 * (fx * 0.05).sin() * (fy * 0.07).cos()
            + 25.0 * (fx * 0.013 + fy * 0.021).sin()
            + 15.0 * ((fx * 0.11).sin() * (fy * 0.09).sin())
    }

    /// The world seen through a window that moves.
    fn scene(w: usize, h: usize, ox: i32, oy: i32) -> Vec<u8> {
        view(w, h, |x, y| (x + ox as f64, y + oy as f64))
    }

    /// The image whose pixel `(x, y)` shows the world at `at(x, y)`.
    fn view(w: usize, h: usize, at: impl Fn(f64, f64) -> (f64, f64)) -> Vec<u8> {
        let mut img = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let (fx, fy) = at(x as f64, y as f64);
                img[y * w + x] = world(fx, fy).round().clamp(0.0, 255.0) as u8;
            }
        }
        img
    }

    /// The previous frame shows the world at pixel + (100, 80); the current one
    /// shows it through `m`: its pixel `m(p)` sees what the previous pixel `p` did.
    fn zoomed_pair(w: usize, h: usize, m: &Similarity) -> (Vec<u8>, Vec<u8>) {
        let prev = view(w, h, |x, y| (x + 100.0, y + 80.0));
        let d = m.a * m.a + m.b * m.b;
        let curr = view(w, h, |x, y| {
            let (ox, oy) = (x - m.tx, y - m.ty);
            let (px, py) = ((m.a * ox + m.b * oy) / d, (-m.b * ox + m.a * oy) / d);
            (px + 100.0, py + 80.0)
        });
        (prev, curr)
    }

    #[test]
    fn row_differences_sum_to_the_plain_sum_at_every_length() {
        let mut v = 12345u32;
        let mut next = || {
            v = v.wrapping_mul(1103515245).wrapping_add(12345);
            (v >> 16) as u8
        };
        for n in [0, 1, 15, 16, 17, 100, 640, 4095, 4096, 4097, 9000] {
            let a: Vec<u8> = (0..n).map(|_| next()).collect();
            let b: Vec<u8> = (0..n).map(|_| next()).collect();
            let plain: u32 = a.iter().zip(&b).map(|(&x, &y)| x.abs_diff(y) as u32).sum();
            assert_eq!(u8::sad(&a, &b), plain, "u8, {n} pixels");
            let a16: Vec<u16> = a.iter().map(|&x| x as u16 * 64).collect();
            let b16: Vec<u16> = b.iter().map(|&x| x as u16 * 64).collect();
            assert_eq!(u16::sad(&a16, &b16), plain * 64, "u16, {n} pixels");
        }
        let (z, f) = (vec![0u8; 9000], vec![255u8; 9000]);
        assert_eq!(u8::sad(&z, &f), 9000 * 255);
    }

    #[test]
    fn a_known_zoom_and_roll_of_a_panning_camera_are_recovered() {
        let (w, h) = (640, 512);
        let mut est = MotionEstimator::default();
        for &(zoom, roll, shift) in &[
            (1.012, 0.0, (0.0, 0.0)),
            (0.99, 0.25, (7.0, -4.0)),
            (1.0, -0.4, (-12.0, 3.0)),
            (1.015, 0.2, (3.5, 9.25)),
        ] {
            let truth = Similarity::about_centre(w, h, zoom, roll, shift);
            let (prev, curr) = zoomed_pair(w, h, &truth);
            let (got, _) = est.estimate_similarity(
                GrayRef::new(&prev, w, h, w),
                GrayRef::new(&curr, w, h, w),
                48,
            );
            let what = format!("zoom {zoom} roll {roll} shift {shift:?}: {got:?}");
            assert!((got.scale() - zoom).abs() < 1e-3, "{what}");
            assert!((got.angle().to_degrees() - roll).abs() < 0.05, "{what}");
            // Where the transform puts every corner, to a third of a pixel.
            assert!(got.deviation_from((0.0, 0.0), w, h) > 0.0);
            for (x, y) in [(0.0, 0.0), (640.0, 0.0), (0.0, 512.0), (640.0, 512.0)] {
                let (gx, gy) = got.apply(x, y);
                let (tx, ty) = truth.apply(x, y);
                assert!((gx - tx).hypot(gy - ty) < 0.35, "{what} at ({x}, {y})");
            }
        }
    }

    #[test]
    fn the_previous_frame_warped_by_the_motion_matches_the_current_one() {
        let (w, h) = (640, 512);
        let truth = Similarity::about_centre(w, h, 1.01, 0.3, (4.0, -2.0));
        let (prev, curr) = zoomed_pair(w, h, &truth);
        let (p, c) = (GrayRef::new(&prev, w, h, w), GrayRef::new(&curr, w, h, w));
        let mad = |a: &[u8]| {
            a.iter()
                .zip(&curr)
                .map(|(&x, &y)| (x as i32 - y as i32).unsigned_abs() as f64)
                .sum::<f64>()
                / a.len() as f64
        };
        let mut est = MotionEstimator::default();
        let (m, t) = est.estimate_similarity(p, c, 48);
        let mut warped = Vec::new();
        warp_into(p, c, &m, &mut warped);
        let mut shifted = Vec::new();
        warp_into(
            p,
            c,
            &Similarity::translation(t.0 as f64, t.1 as f64),
            &mut shifted,
        );
        let (by_similarity, by_shift) = (mad(&warped), mad(&shifted));
        assert!(by_similarity < 1.0, "{by_similarity}");
        assert!(
            by_shift > 4.0 * by_similarity,
            "{by_shift} vs {by_similarity}"
        );
    }

    #[test]
    fn runs_sharing_one_source_offset_stay_within_a_grey_level_of_per_pixel_bilinear() {
        let (w, h) = (640, 512);
        let truth = Similarity::about_centre(w, h, 1.015, 0.4, (6.5, -3.25));
        let (prev, curr) = zoomed_pair(w, h, &truth);
        let (p, c) = (GrayRef::new(&prev, w, h, w), GrayRef::new(&curr, w, h, w));
        let mut out = Vec::new();
        warp_into(p, c, &truth, &mut out);
        // Per-pixel bilinear at the exact inverse position, where it lies inside.
        let d = truth.a * truth.a + truth.b * truth.b;
        let (ia, ib) = (truth.a / d, truth.b / d);
        let (mut worst, mut sum, mut n) = (0.0f64, 0.0, 0usize);
        for y in 0..h {
            for x in 0..w {
                let (ox, oy) = (x as f64 - truth.tx, y as f64 - truth.ty);
                let (sx, sy) = (ia * ox + ib * oy, -ib * ox + ia * oy);
                if sx < 1.0 || sy < 1.0 || sx > (w - 3) as f64 || sy > (h - 3) as f64 {
                    continue;
                }
                let (x0, y0) = (sx.floor() as usize, sy.floor() as usize);
                let (fx, fy) = (sx - x0 as f64, sy - y0 as f64);
                let at = |x: usize, y: usize| prev[y * w + x] as f64;
                let top = at(x0, y0) * (1.0 - fx) + at(x0 + 1, y0) * fx;
                let bot = at(x0, y0 + 1) * (1.0 - fx) + at(x0 + 1, y0 + 1) * fx;
                let e = (out[y * w + x] as f64 - (top * (1.0 - fy) + bot * fy)).abs();
                worst = worst.max(e);
                sum += e;
                n += 1;
            }
        }
        assert!(n > w * h * 9 / 10, "{n} pixels compared");
        assert!(worst <= 1.5, "worst {worst}");
        assert!(sum / (n as f64) < 0.5, "mean {}", sum / n as f64);
    }

    #[test]
    fn a_warp_by_a_whole_pixel_shift_moves_the_frame_and_masks_the_border_it_leaves() {
        let (w, h) = (64, 48);
        let prev: Vec<u8> = (0..w * h).map(|i| (i * 7 % 251) as u8).collect();
        let curr = vec![9u8; w * h];
        let mut out = Vec::new();
        let (p, c) = (GrayRef::new(&prev, w, h, w), GrayRef::new(&curr, w, h, w));
        warp_into(p, c, &Similarity::translation(3.0, -2.0), &mut out);
        for y in 0..h {
            for x in 0..w {
                let (sx, sy) = (x as i64 - 3, y as i64 + 2);
                // Inside (with the right and lower neighbours): the shifted
                // previous pixel; elsewhere the current one.
                let want = if sx >= 0 && sy >= 0 && sx < w as i64 - 1 && sy < h as i64 - 1 {
                    prev[sy as usize * w + sx as usize]
                } else {
                    9
                };
                assert_eq!(out[y * w + x], want, "({x}, {y})");
            }
        }
    }

    #[test]
    fn plain_sky_gives_the_translation_alone() {
        let (w, h) = (320, 256);
        let sky = vec![140u8; w * h];
        let g = GrayRef::new(&sky, w, h, w);
        let (m, t) = MotionEstimator::default().estimate_similarity(g, g, 48);
        assert_eq!((m, t), (Similarity::translation(0.0, 0.0), (0, 0)));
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
