//! Single-frame search for compact objects on the sky.
//!
//! The frame difference sees nothing of a target the camera holds still (a
//! pan/tilt platform that follows it perfectly, a distant aircraft flying
//! straight at the camera). This search looks at one frame alone: every pixel is
//! compared with the mean of the square of side `2·radius + 1` around it, the
//! pixels that deviate by at least `contrast` grey levels are grouped by the
//! detector's own chain (one 3x3 dilation, labelling, refined boxes), and the
//! compact groups are returned as candidates, largest first.
//!
//! Contrast alone cannot tell a drone from a small cloud puff, so the candidates
//! are meant for a learned check (the snapshot classifier) before they start a
//! track: see [`crate::CameraTracker::set_verifier`].
//!
//! All buffers are kept between calls; a call allocates nothing once the first
//! frame has sized them.

use serde::{Deserialize, Serialize};

use crate::detector::{
    grow_box, sized_detector, DetectError, Detection, Detector, DetectorParams, GrayRef, PixelBox,
};
use crate::streak::{streak_head, Cut};

/// Settings of the sky search.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SkySearchParams {
    /// Search every this many frames (0: never).
    pub every_frames: u32,
    /// Deviation from the local mean that counts, grey levels.
    pub contrast: u8,
    /// Half the side of the square the local mean is taken over, px.
    pub radius_px: u32,
    /// Candidates checked per search at most (the largest win).
    pub max_candidates: usize,
    /// Probability of being a target (not cloud or clutter) the check must give
    /// before a candidate starts or confirms a track.
    pub min_probability: f32,
    /// A tentative track of the frame difference with this many clean hits is
    /// checked by the same model once (on a frame with no sky-search check); a
    /// target is confirmed at once instead of after `confirm_hits` (0: never).
    pub check_tentative_hits: u32,
    /// A tentative track with this many hits of any kind (also against ground,
    /// trees or buildings, which never confirm it by hits) is checked by the same
    /// model once too, after those with `check_tentative_hits` clean hits; a
    /// target is confirmed at once (0: never). A target in front of trees, or a
    /// large slow aircraft whose difference is only its outline, is otherwise
    /// confirmed only once its hits are clean.
    pub check_clutter_hits: u32,
    /// A checked tentative track the model gives less than this probability of
    /// being a target is not confirmed by clean hits alone (only by a later
    /// verified measurement); 0: a rejection changes nothing.
    pub reject_below: f32,
    /// A candidate that is a long straight streak (a contrail) is replaced by its
    /// head, where the aircraft is: the streak's pixels within this many px of the
    /// end the frame's edge does not cut, else of the end that stands out more
    /// (see [`crate::streak`]); the local search then follows that head. 0:
    /// streaks are dropped.
    pub contrail_head_px: f32,
}

impl Default for SkySearchParams {
    /// The values of every camera (docs/configuration.md): a search every half
    /// second, and the model's look confirms, rejects and finds contrail heads.
    fn default() -> Self {
        Self {
            every_frames: 15,
            contrast: 22,
            min_probability: 0.98,
            // tracks on clutter hits are looked at too
            check_clutter_hits: 10,
            // what the model rejects is confirmed by no number of hits
            reject_below: 0.6,
            // an aircraft at the tip of its own contrail
            contrail_head_px: 40.0,
            ..Self::off()
        }
    }
}

impl SkySearchParams {
    /// No search, and no model checks beyond those of tentative tracks.
    pub fn off() -> Self {
        Self {
            every_frames: 0,
            contrast: 25,
            radius_px: 24,
            max_candidates: 4,
            min_probability: 0.95,
            check_tentative_hits: 3,
            check_clutter_hits: 0,
            reject_below: 0.0,
            contrail_head_px: 0.0,
        }
    }

    /// The first value out of range: its key within `[tracker_stage.sky_search]`
    /// and why.
    pub fn validate(&self) -> Result<(), (String, String)> {
        let bad = |k: &str, r: &str| Err((k.to_string(), r.to_string()));
        if self.contrast == 0 {
            return bad("contrast", "must be 1..=255");
        }
        if !(1..=256).contains(&self.radius_px) {
            return bad("radius_px", "must be 1..=256");
        }
        if !(1..=64).contains(&self.max_candidates) {
            return bad("max_candidates", "must be 1..=64");
        }
        let mp = self.min_probability;
        if !(mp.is_finite() && (0.0..=1.0).contains(&mp)) {
            return bad("min_probability", "must be 0..=1");
        }
        let rb = self.reject_below;
        if !(rb.is_finite() && (0.0..=1.0).contains(&rb) && rb <= mp) {
            return bad("reject_below", "must be 0..=1 and at most min_probability");
        }
        let hp = self.contrail_head_px;
        if !(hp.is_finite() && (0.0..=256.0).contains(&hp)) {
            return bad("contrail_head_px", "must be 0..=256");
        }
        for (key, v) in [
            ("check_tentative_hits", self.check_tentative_hits),
            ("check_clutter_hits", self.check_clutter_hits),
        ] {
            if v > 1000 {
                return bad(key, "must be 0..=1000");
            }
        }
        Ok(())
    }
}

/// Candidates of one frame are dropped when they are less compact than this
/// (object pixels per box pixel)...
const MIN_FILL: f32 = 0.2;
/// ...longer than this many times their width (a streak, a wire, a contrail)...
const MAX_ELONGATION: u32 = 6;
/// ...or within this many pixels of the frame's edge (cut by it: not a whole
/// object, or the edge of the view itself).
const EDGE_PX: u32 = 3;

/// The single-frame sky search of one camera.
#[derive(Debug, Default)]
pub struct SkySearch {
    params: SkySearchParams,
    /// Local mean of the last frame, one byte per pixel.
    mean: Vec<u8>,
    /// Per-column sums of the rows in the vertical window.
    columns: Vec<u32>,
    /// Reciprocals of the pixel counts of one row of windows.
    recip: Vec<u64>,
    detector: Option<Detector>,
    dets: Vec<Detection>,
}

impl SkySearch {
    /// A search with these parameters.
    pub fn new(params: SkySearchParams) -> Self {
        Self {
            params,
            ..Default::default()
        }
    }

    /// What it was built with.
    pub fn params(&self) -> &SkySearchParams {
        &self.params
    }

    /// Compact objects of `curr`, the largest first, at most `max_candidates`.
    pub fn candidates(&mut self, curr: GrayRef<'_>) -> Result<&[Detection], DetectError> {
        let (w, h) = (curr.width, curr.height);
        let params = DetectorParams {
            thresh_min: self.params.contrast.max(1),
            thresh_max: 255,
            dilate_iterations: 1,
            min_area: 2,
            max_detections: 64,
            refine_boxes: true,
            refine_fraction: 0.5,
        };
        let det = sized_detector(&mut self.detector, params, curr)?;
        // Sized with the detector (no allocation once they fit).
        let r = self.params.radius_px as usize;
        self.mean.resize(w * h, 0);
        self.columns.resize(w, 0);
        self.recip.resize(2 * r + 2, 0);
        box_mean(curr, r, &mut self.columns, &mut self.recip, &mut self.mean)?;
        det.detect(GrayRef::new(&self.mean, w, h, w), curr, &mut self.dets)?;
        let (fw, fh) = (w as u32, h as u32);
        let head_px = self.params.contrail_head_px;
        if head_px > 0.0 {
            let mean = &self.mean;
            let off_mean = |x: usize, y: usize, v: u8| v.abs_diff(mean[y * w + x]);
            // The frame's edge cuts a trail.
            let cut = Cut {
                inside: PixelBox {
                    x0: 0,
                    y0: 0,
                    x1: fw,
                    y1: fh,
                },
                px: EDGE_PX,
            };
            for d in self.dets.iter_mut().filter(|d| !is_compact(d)) {
                let region = grow_box(&d.tight, 1, w as i64, h as i64);
                if let Some((head, pixels)) =
                    streak_head(curr, region, self.params.contrast, head_px, cut, off_mean)
                {
                    d.tight = head;
                    d.pixels = pixels;
                    d.cx = 0.5 * (head.x0 + head.x1) as f32;
                    d.cy = 0.5 * (head.y0 + head.y1) as f32;
                    d.head = true;
                }
            }
        }
        self.dets.retain(|d| {
            let b = d.tight;
            let (bw, bh) = (b.width(), b.height());
            b.x0 >= EDGE_PX
                && b.y0 >= EDGE_PX
                && b.x1 + EDGE_PX <= fw
                && b.y1 + EDGE_PX <= fh
                && bw * 3 <= fw
                && bh * 3 <= fh
                && (d.head || is_compact(d))
        });
        self.dets
            .sort_by_key(|d| std::cmp::Reverse((d.pixels, d.tight.x0, d.tight.y0)));
        self.dets.truncate(self.params.max_candidates);
        Ok(&self.dets)
    }
}

/// Neither elongated (sides within [`MAX_ELONGATION`] of each other) nor
/// scattered (its pixels fill at least [`MIN_FILL`] of its box).
fn is_compact(d: &Detection) -> bool {
    let (bw, bh) = (d.tight.width(), d.tight.height());
    bw.max(bh) <= MAX_ELONGATION * bw.min(bh).max(1) && d.fill() >= MIN_FILL
}

/// Mean of the square of side `2r + 1` around every pixel of `img` into `out`
/// (`img.width` bytes per row), over the part of the square inside the image,
/// rounded to the nearest grey level. `columns` holds `img.width` sums, `recip`
/// `2r + 2` reciprocals (divisions by the pixel count are multiplications).
fn box_mean(
    img: GrayRef<'_>,
    r: usize,
    columns: &mut [u32],
    recip: &mut [u64],
    out: &mut [u8],
) -> Result<(), DetectError> {
    let (w, h) = (img.width, img.height);
    if columns.len() < w || out.len() < w * h || recip.len() < 2 * r + 2 {
        return Err(DetectError::BufferTooSmall {
            len: out.len(),
            width: w,
            height: h,
            stride: w,
        });
    }
    if w == 0 || h == 0 {
        return Ok(());
    }
    columns.fill(0);
    // Rows [0, r) of the first window.
    for y in 0..r.min(h) {
        for (c, &v) in columns.iter_mut().zip(img.row(y)) {
            *c += v as u32;
        }
    }
    let mut recip_rows = 0;
    for y in 0..h {
        if y + r < h {
            for (c, &v) in columns.iter_mut().zip(img.row(y + r)) {
                *c += v as u32;
            }
        }
        if y > r {
            for (c, &v) in columns.iter_mut().zip(img.row(y - r - 1)) {
                *c -= v as u32;
            }
        }
        let rows = (y + r).min(h - 1) + 1 - y.saturating_sub(r);
        if rows != recip_rows {
            // ceil(2^32 / n) for n = rows·cols: (x·m) >> 32 = floor(x / n) for
            // every x < 2^32 / n... and here x ≤ 256·n < 2^21, n < 2^18.
            for (cols, m) in recip.iter_mut().enumerate().skip(1) {
                let n = (rows * cols) as u64;
                *m = (1u64 << 32).div_ceil(n);
            }
            recip_rows = rows;
        }
        let o = &mut out[y * w..(y + 1) * w];
        let mean = |sum: u64, cols: usize| {
            let n = (rows * cols) as u64;
            (((sum + n / 2) * recip[cols]) >> 32) as u8
        };
        // Horizontal running sum of the column sums over [x - r, x + r]: the
        // left edge (nothing leaves the window yet), the interior (full windows,
        // one division constant) and the right edge.
        let mut sum: u64 = columns[..r.min(w)].iter().map(|&c| c as u64).sum();
        let left_end = (r + 1).min(w);
        for x in 0..left_end {
            if x + r < w {
                sum += columns[x + r] as u64;
            }
            o[x] = mean(sum, (x + r).min(w - 1) + 1);
        }
        let inner_end = w.saturating_sub(r).max(left_end);
        let full = 2 * r + 1;
        let (n, m) = ((rows * full) as u64, recip[full]);
        for x in left_end..inner_end {
            sum += columns[x + r] as u64;
            sum -= columns[x - r - 1] as u64;
            o[x] = (((sum + n / 2) * m) >> 32) as u8;
        }
        for x in inner_end..w {
            if x + r < w {
                sum += columns[x + r] as u64;
            }
            if x > r {
                sum -= columns[x - r - 1] as u64;
            }
            o[x] = mean(sum, (x + r).min(w - 1) + 1 - x.saturating_sub(r));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 200x160 sky with a gentle gradient (grey 120..160 left to right).
    fn sky() -> Vec<u8> {
        let (w, h) = (200, 160);
        (0..w * h).map(|i| (120 + (i % w) * 40 / w) as u8).collect()
    }

    fn paint(img: &mut [u8], (x0, y0, x1, y1): (usize, usize, usize, usize), v: u8) {
        for y in y0..y1 {
            img[y * 200 + x0..y * 200 + x1].fill(v);
        }
    }

    #[test]
    fn the_box_mean_equals_the_mean_of_the_square_inside_the_image() {
        let img: Vec<u8> = (0..30 * 20).map(|i| ((i * 37) % 251) as u8).collect();
        let (w, h, r) = (30usize, 20usize, 3usize);
        let mut cols = vec![0; w];
        let mut recip = vec![0; 2 * r + 2];
        let mut out = vec![0; w * h];
        box_mean(
            GrayRef::new(&img, w, h, w),
            r,
            &mut cols,
            &mut recip,
            &mut out,
        )
        .unwrap();
        for y in 0..h {
            for x in 0..w {
                let (mut s, mut n) = (0u32, 0u32);
                for yy in y.saturating_sub(r)..(y + r + 1).min(h) {
                    for xx in x.saturating_sub(r)..(x + r + 1).min(w) {
                        s += img[yy * w + xx] as u32;
                        n += 1;
                    }
                }
                assert_eq!(out[y * w + x] as u32, (s + n / 2) / n, "pixel ({x}, {y})");
            }
        }
    }

    #[test]
    fn a_still_dark_object_on_the_sky_is_a_candidate_and_the_gradient_is_not() {
        let mut img = sky();
        paint(&mut img, (80, 60, 88, 66), 40);
        let mut s = SkySearch::new(SkySearchParams {
            every_frames: 1,
            ..SkySearchParams::off()
        });
        let c = s.candidates(GrayRef::new(&img, 200, 160, 200)).unwrap();
        assert_eq!(c.len(), 1, "{c:?}");
        let b = c[0].tight;
        assert_eq!((b.x0, b.y0, b.x1, b.y1), (80, 60, 88, 66));
        // The plain gradient alone gives nothing.
        let c = s.candidates(GrayRef::new(&sky(), 200, 160, 200)).unwrap();
        assert!(c.is_empty(), "{c:?}");
    }

    #[test]
    fn streaks_edge_objects_and_scattered_specks_are_no_candidates() {
        let mut img = sky();
        // A wire across a third of the width, 2 px thick.
        paint(&mut img, (20, 30, 60, 32), 40);
        // An object cut by the left edge.
        paint(&mut img, (0, 100, 6, 108), 40);
        // Specks 3 px apart over a 13-px square, joined by the dilation (fill
        // 25 of 169 < 0.2).
        for j in 0..5 {
            for i in 0..5 {
                img[(110 + 3 * j) * 200 + 140 + 3 * i] = 30;
            }
        }
        let mut s = SkySearch::new(SkySearchParams::off());
        let c = s.candidates(GrayRef::new(&img, 200, 160, 200)).unwrap();
        assert!(c.is_empty(), "{c:?}");
    }

    #[test]
    fn the_largest_candidates_are_kept() {
        let mut img = sky();
        paint(&mut img, (20, 20, 24, 24), 40);
        paint(&mut img, (60, 20, 70, 30), 40);
        paint(&mut img, (100, 20, 106, 26), 40);
        let mut s = SkySearch::new(SkySearchParams {
            max_candidates: 2,
            ..SkySearchParams::off()
        });
        let c = s.candidates(GrayRef::new(&img, 200, 160, 200)).unwrap();
        let x0: Vec<u32> = c.iter().map(|d| d.tight.x0).collect();
        assert_eq!(x0, vec![60, 100]);
    }
}
