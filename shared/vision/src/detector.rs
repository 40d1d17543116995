//! The seed-001 motion detector: absolute difference of two consecutive frames,
//! binary threshold between `thresh_min` and `thresh_max`, dilation with a 3x3 kernel
//! repeated `dilate_iterations` times, connected components (8-connectivity), and a
//! minimum area.
//!
//! Repeated 3x3 dilation equals one dilation with a `(2·D_I+1)`-square, which is
//! separable. Both passes here cost O(1) per pixel whatever `D_I` is: the horizontal
//! pass expands runs of set pixels, the vertical pass keeps a running count per
//! column of the set pixels in the `2·D_I+1` rows around the output row. Components
//! are labelled on the run-length encoding of the dilated rows as they are produced,
//! so the dilated image is never stored.
//!
//! Each detection reports two boxes: the dilated blob (what groups nearby pixels into
//! one object) and the tight box of the undilated difference pixels inside it (the
//! object itself).
//!
//! ```text
//! prev      curr      |diff|>=30   dilate D_I=1   component box    tight box
//! . . . .   . . . .   . . . . .    # # # . .      x0=0 y0=0        x0=1 y0=1
//! . . . .   . # . .   . # . . .    # # # . .      x1=3 y1=3        x1=2 y1=2
//! . . . .   . . . .   . . . . .    # # # . .
//! ```

use serde::{Deserialize, Serialize};

/// Parameters of the detector (seed-001 defaults).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectorParams {
    /// Lowest absolute difference that counts as motion (`Thresh_MIN`).
    pub thresh_min: u8,
    /// Highest absolute difference that counts as motion (`Thresh_MAX`).
    pub thresh_max: u8,
    /// Iterations of the 3x3 dilation (`D_I`).
    pub dilate_iterations: u32,
    /// Smallest number of undilated difference pixels in a component.
    pub min_area: u32,
    /// Detections kept per frame (the largest components win).
    pub max_detections: usize,
    /// Refine each tight box on the current frame: the extent of the pixels that
    /// deviate from the local background by at least `refine_fraction` of the
    /// strongest deviation (the object now, not the union of its old and new
    /// positions that the difference shows).
    pub refine_boxes: bool,
    pub refine_fraction: f32,
}

impl Default for DetectorParams {
    fn default() -> Self {
        Self {
            thresh_min: 30,
            thresh_max: 255,
            dilate_iterations: 15,
            min_area: 1,
            max_detections: 256,
            refine_boxes: true,
            refine_fraction: 0.5,
        }
    }
}

impl DetectorParams {
    /// The first value out of range: its key within `[detector]` and why.
    pub fn validate(&self) -> Result<(), (String, String)> {
        let bad = |k: &str, r: &str| Err((k.to_string(), r.to_string()));
        if self.thresh_min > self.thresh_max {
            return bad("thresh_min", "must not exceed detector.thresh_max");
        }
        if self.thresh_min == 0 {
            return bad("thresh_min", "must be >= 1");
        }
        if self.dilate_iterations > 200 {
            return bad("dilate_iterations", "must be 0..=200");
        }
        if self.max_detections == 0 || self.max_detections > 4096 {
            return bad("max_detections", "must be 1..=4096");
        }
        Ok(())
    }
}

/// Box with inclusive-exclusive pixel bounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, PartialOrd, Ord)]
pub struct PixelBox {
    pub x0: u32,
    pub y0: u32,
    pub x1: u32,
    pub y1: u32,
}

impl PixelBox {
    pub fn width(&self) -> u32 {
        self.x1 - self.x0
    }
    pub fn height(&self) -> u32 {
        self.y1 - self.y0
    }
    /// `(left, top, width, height)` in floating point.
    pub fn ltwh(&self) -> (f32, f32, f32, f32) {
        (
            self.x0 as f32,
            self.y0 as f32,
            self.width() as f32,
            self.height() as f32,
        )
    }
}

/// One connected component of the dilated difference mask.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    /// Box of the dilated component.
    pub blob: PixelBox,
    /// Box of the undilated difference pixels inside the component.
    pub tight: PixelBox,
    /// Number of undilated difference pixels.
    pub pixels: u32,
    /// Centroid of the undilated difference pixels.
    pub cx: f32,
    pub cy: f32,
    /// The head of a streak (see [`crate::streak`]), not a whole component.
    pub head: bool,
}

impl Detection {
    /// Share of the tight box covered by difference pixels, 0..=1: near 1 for a
    /// compact object, low for the scattered edges of a cloud or of ground texture,
    /// and low too for a large object moving slowly, whose difference is only its
    /// outline. With `refine_boxes` the box is the refined one (the object now).
    pub fn fill(&self) -> f32 {
        let area = (self.tight.width() * self.tight.height()).max(1) as f32;
        (self.pixels as f32 / area).min(1.0)
    }
}

/// Errors of the detector's input checks.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DetectError {
    #[error("frame is {got_w}x{got_h}, detector was built for {want_w}x{want_h}")]
    SizeMismatch {
        got_w: usize,
        got_h: usize,
        want_w: usize,
        want_h: usize,
    },
    #[error("buffer of {len} bytes too small for {width}x{height} with stride {stride}")]
    BufferTooSmall {
        len: usize,
        width: usize,
        height: usize,
        stride: usize,
    },
    #[error("thresh_min {min} above thresh_max {max}")]
    BadThresholds { min: u8, max: u8 },
}

/// A gray image borrowed from a caller (a frame sample, a test buffer).
#[derive(Debug, Clone, Copy)]
pub struct GrayRef<'a> {
    pub data: &'a [u8],
    pub width: usize,
    pub height: usize,
    pub stride: usize,
}

impl<'a> GrayRef<'a> {
    pub fn new(data: &'a [u8], width: usize, height: usize, stride: usize) -> Self {
        Self {
            data,
            width,
            height,
            stride,
        }
    }
    fn check(&self) -> Result<(), DetectError> {
        let need = if self.height == 0 {
            0
        } else {
            self.stride * (self.height - 1) + self.width
        };
        if self.stride < self.width || self.data.len() < need {
            return Err(DetectError::BufferTooSmall {
                len: self.data.len(),
                width: self.width,
                height: self.height,
                stride: self.stride,
            });
        }
        Ok(())
    }
    #[inline]
    pub fn row(&self, y: usize) -> &'a [u8] {
        &self.data[y * self.stride..y * self.stride + self.width]
    }
}

#[derive(Debug, Clone, Copy)]
struct Run {
    y: u32,
    start: u32,
    end: u32, // exclusive
    parent: u32,
}

#[derive(Debug, Clone, Copy)]
struct Stats {
    blob: PixelBox,
    tight: PixelBox,
    pixels: u32,
    sum_x: u64,
    sum_y: u64,
}

/// Reusable detector: all buffers are allocated once for a frame size.
#[derive(Debug)]
pub struct Detector {
    params: DetectorParams,
    width: usize,
    height: usize,
    /// Thresholded mask, 0/1 per pixel.
    mask: Vec<u8>,
    /// Horizontally dilated mask, 0/1 per pixel.
    hmask: Vec<u8>,
    /// Does row y of `mask` hold any set pixel?
    row_active: Vec<bool>,
    /// Per-column count of set `hmask` pixels in the vertical window.
    counts: Vec<u16>,
    runs: Vec<Run>,
    stats: Vec<Stats>,
    root_slot: Vec<u32>,
    /// Timings of the last call, ns: threshold, horizontal, vertical+labelling.
    pub last_step_ns: [u64; 3],
    pub measure_steps: bool,
}

impl Detector {
    pub fn new(params: DetectorParams, width: usize, height: usize) -> Result<Self, DetectError> {
        if params.thresh_min > params.thresh_max {
            return Err(DetectError::BadThresholds {
                min: params.thresh_min,
                max: params.thresh_max,
            });
        }
        Ok(Self {
            params,
            width,
            height,
            mask: vec![0; width * height],
            hmask: vec![0; width * height],
            row_active: vec![false; height],
            counts: vec![0; width],
            runs: Vec::with_capacity(4096),
            stats: Vec::with_capacity(1024),
            root_slot: Vec::with_capacity(4096),
            last_step_ns: [0; 3],
            measure_steps: false,
        })
    }

    pub fn params(&self) -> &DetectorParams {
        &self.params
    }
    pub fn width(&self) -> usize {
        self.width
    }
    pub fn height(&self) -> usize {
        self.height
    }

    /// The thresholded (undilated) mask of the last call, 0/1 per pixel, row-major.
    pub fn mask(&self) -> &[u8] {
        &self.mask
    }

    /// Detects moving objects between `prev` and `curr`; `out` is cleared first.
    pub fn detect(
        &mut self,
        prev: GrayRef<'_>,
        curr: GrayRef<'_>,
        out: &mut Vec<Detection>,
    ) -> Result<(), DetectError> {
        self.detect_shifted(prev, curr, (0, 0), out)
    }

    /// Like [`Detector::detect`] for a camera that moved: `curr(x, y)` is compared
    /// with `prev(x − dx, y − dy)` (see [`crate::motion`]); the border the shift
    /// uncovers is masked.
    pub fn detect_shifted(
        &mut self,
        prev: GrayRef<'_>,
        curr: GrayRef<'_>,
        shift: (i32, i32),
        out: &mut Vec<Detection>,
    ) -> Result<(), DetectError> {
        out.clear();
        self.check_sizes(&[prev, curr])?;
        let t0 = self.measure_steps.then(std::time::Instant::now);
        self.threshold(prev, curr, shift);
        self.group_and_collect(curr, t0, out);
        Ok(())
    }

    /// Detects objects that moved too slowly for consecutive frames, on a still
    /// camera: a pixel counts where `curr` differs from both `old` and `older`
    /// (frames some way back, e.g. k and 2k frames), so the object now is found
    /// and the places it left at either earlier frame (where `curr` shows the
    /// background again) are not. `out` is cleared first.
    pub fn detect_still(
        &mut self,
        older: GrayRef<'_>,
        old: GrayRef<'_>,
        curr: GrayRef<'_>,
        out: &mut Vec<Detection>,
    ) -> Result<(), DetectError> {
        out.clear();
        self.check_sizes(&[older, old, curr])?;
        let t0 = self.measure_steps.then(std::time::Instant::now);
        let (lo, hi) = (self.params.thresh_min, self.params.thresh_max);
        let w = self.width;
        for y in 0..self.height {
            let m = &mut self.mask[y * w..(y + 1) * w];
            let (a, b, c) = (&older.row(y)[..w], &old.row(y)[..w], &curr.row(y)[..w]);
            let mut any = 0u8;
            for (((m, &a), &b), &c) in m.iter_mut().zip(a).zip(b).zip(c) {
                let d = a.abs_diff(c).min(b.abs_diff(c));
                let v = ((d >= lo) & (d <= hi)) as u8;
                *m = v;
                any |= v;
            }
            self.row_active[y] = any != 0;
        }
        self.group_and_collect(curr, t0, out);
        Ok(())
    }

    fn check_sizes(&self, imgs: &[GrayRef<'_>]) -> Result<(), DetectError> {
        for img in imgs {
            if img.width != self.width || img.height != self.height {
                return Err(DetectError::SizeMismatch {
                    got_w: img.width,
                    got_h: img.height,
                    want_w: self.width,
                    want_h: self.height,
                });
            }
            img.check()?;
        }
        Ok(())
    }

    /// Dilation, labelling and boxes of the thresholded mask (`t0`: when the
    /// threshold started, with `measure_steps`).
    fn group_and_collect(
        &mut self,
        curr: GrayRef<'_>,
        t0: Option<std::time::Instant>,
        out: &mut Vec<Detection>,
    ) {
        let t1 = self.measure_steps.then(std::time::Instant::now);
        self.dilate_rows();
        let t2 = self.measure_steps.then(std::time::Instant::now);
        self.dilate_columns_and_label();
        self.collect(out);
        if self.params.refine_boxes {
            let f = self.params.refine_fraction;
            let floor = self.params.thresh_min / 2;
            for d in out.iter_mut() {
                d.tight = refine_box(curr, d.tight, f, floor);
            }
        }
        if let (Some(t0), Some(t1), Some(t2)) = (t0, t1, t2) {
            let t3 = std::time::Instant::now();
            self.last_step_ns = [
                (t1 - t0).as_nanos() as u64,
                (t2 - t1).as_nanos() as u64,
                (t3 - t2).as_nanos() as u64,
            ];
        }
    }

    fn threshold(&mut self, prev: GrayRef<'_>, curr: GrayRef<'_>, (dx, dy): (i32, i32)) {
        let (lo, hi) = (self.params.thresh_min, self.params.thresh_max);
        let w = self.width;
        let h = self.height as i32;
        // Columns of `curr` whose shifted counterpart lies inside `prev`.
        let x0 = dx.clamp(0, w as i32) as usize;
        let x1 = (w as i32 + dx.min(0)).clamp(0, w as i32) as usize;
        for y in 0..self.height {
            let m = &mut self.mask[y * w..(y + 1) * w];
            let py = y as i32 - dy;
            if py < 0 || py >= h || x1 <= x0 {
                m.fill(0);
                self.row_active[y] = false;
                continue;
            }
            let p = &prev.row(py as usize)[(x0 as i32 - dx) as usize..(x1 as i32 - dx) as usize];
            let c = &curr.row(y)[x0..x1];
            m[..x0].fill(0);
            m[x1..].fill(0);
            let m = &mut m[x0..x1];
            let mut any = 0u8;
            for ((m, &a), &b) in m.iter_mut().zip(p).zip(c) {
                let d = a.abs_diff(b);
                let v = ((d >= lo) & (d <= hi)) as u8;
                *m = v;
                any |= v;
            }
            self.row_active[y] = any != 0;
        }
    }

    fn dilate_rows(&mut self) {
        let w = self.width;
        let r = self.params.dilate_iterations as usize;
        for y in 0..self.height {
            if !self.row_active[y] {
                continue;
            }
            let m = &self.mask[y * w..(y + 1) * w];
            let h = &mut self.hmask[y * w..(y + 1) * w];
            h.fill(0);
            let mut x = 0;
            // Expand each run of set pixels by r on both sides.
            let mut filled_to = 0usize; // hmask[..filled_to] is final
            while x < w {
                // Skip zero bytes eight at a time.
                while x + 8 <= w
                    && <[u8; 8]>::try_from(&m[x..x + 8]).is_ok_and(|b| u64::from_ne_bytes(b) == 0)
                {
                    x += 8;
                }
                while x < w && m[x] == 0 {
                    x += 1;
                }
                if x >= w {
                    break;
                }
                let start = x;
                while x < w && m[x] != 0 {
                    x += 1;
                }
                let lo = start.saturating_sub(r).max(filled_to);
                let hi = (x + r).min(w);
                if lo < hi {
                    h[lo..hi].fill(1);
                    filled_to = hi;
                }
            }
        }
    }

    fn dilate_columns_and_label(&mut self) {
        let w = self.width;
        let hgt = self.height;
        let r = self.params.dilate_iterations as usize;
        self.counts.fill(0);
        self.runs.clear();
        let mut active_in_window = 0usize;
        // Window for output row y: rows [y-r, y+r]. Preload rows [0, r-1].
        for yy in 0..r.min(hgt) {
            if self.row_active[yy] {
                add_row(&mut self.counts, &self.hmask[yy * w..(yy + 1) * w]);
                active_in_window += 1;
            }
        }
        let mut prev_runs = 0..0usize;
        for y in 0..hgt {
            let add = y + r;
            if add < hgt && self.row_active[add] {
                add_row(&mut self.counts, &self.hmask[add * w..(add + 1) * w]);
                active_in_window += 1;
            }
            if y > r {
                let sub = y - r - 1;
                if self.row_active[sub] {
                    sub_row(&mut self.counts, &self.hmask[sub * w..(sub + 1) * w]);
                    active_in_window -= 1;
                }
            }
            if active_in_window == 0 {
                prev_runs = self.runs.len()..self.runs.len();
                continue;
            }
            let row_start = self.runs.len();
            let mut x = 0;
            let counts = &self.counts;
            while x < w {
                while x + 4 <= w && (counts[x] | counts[x + 1] | counts[x + 2] | counts[x + 3]) == 0
                {
                    x += 4;
                }
                while x < w && counts[x] == 0 {
                    x += 1;
                }
                if x >= w {
                    break;
                }
                let start = x;
                while x < w && counts[x] != 0 {
                    x += 1;
                }
                let idx = self.runs.len() as u32;
                self.runs.push(Run {
                    y: y as u32,
                    start: start as u32,
                    end: x as u32,
                    parent: idx,
                });
            }
            // Union with overlapping runs of the previous row (8-connectivity).
            let cur = row_start..self.runs.len();
            let mut j = prev_runs.start;
            for i in cur.clone() {
                let (s, e) = (self.runs[i].start, self.runs[i].end);
                while j < prev_runs.end && self.runs[j].end < s {
                    j += 1;
                }
                let mut k = j;
                while k < prev_runs.end && self.runs[k].start <= e {
                    union(&mut self.runs, i as u32, k as u32);
                    k += 1;
                }
            }
            prev_runs = cur;
        }
    }

    fn collect(&mut self, out: &mut Vec<Detection>) {
        let w = self.width;
        self.stats.clear();
        self.root_slot.clear();
        self.root_slot.resize(self.runs.len(), u32::MAX);
        for i in 0..self.runs.len() {
            let root = find(&mut self.runs, i as u32) as usize;
            let run = self.runs[i];
            let slot = if self.root_slot[root] == u32::MAX {
                self.root_slot[root] = self.stats.len() as u32;
                self.stats.push(Stats {
                    blob: PixelBox {
                        x0: run.start,
                        y0: run.y,
                        x1: run.end,
                        y1: run.y + 1,
                    },
                    tight: PixelBox {
                        x0: u32::MAX,
                        y0: u32::MAX,
                        x1: 0,
                        y1: 0,
                    },
                    pixels: 0,
                    sum_x: 0,
                    sum_y: 0,
                });
                self.stats.len() - 1
            } else {
                self.root_slot[root] as usize
            };
            let st = &mut self.stats[slot];
            st.blob.x0 = st.blob.x0.min(run.start);
            st.blob.x1 = st.blob.x1.max(run.end);
            st.blob.y1 = st.blob.y1.max(run.y + 1);
            let y = run.y as usize;
            if !self.row_active[y] {
                continue;
            }
            let m = &self.mask[y * w + run.start as usize..y * w + run.end as usize];
            let mut n = 0u32;
            let mut sx = 0u64;
            let mut first = u32::MAX;
            let mut last = 0u32;
            for (dx, &v) in m.iter().enumerate() {
                if v != 0 {
                    let x = run.start + dx as u32;
                    n += 1;
                    sx += x as u64;
                    first = first.min(x);
                    last = x;
                }
            }
            if n > 0 {
                st.tight.x0 = st.tight.x0.min(first);
                st.tight.x1 = st.tight.x1.max(last + 1);
                st.tight.y0 = st.tight.y0.min(run.y);
                st.tight.y1 = st.tight.y1.max(run.y + 1);
                st.pixels += n;
                st.sum_x += sx;
                st.sum_y += run.y as u64 * n as u64;
            }
        }
        let min_area = self.params.min_area.max(1);
        for st in &self.stats {
            if st.pixels < min_area {
                continue;
            }
            out.push(Detection {
                blob: st.blob,
                tight: st.tight,
                pixels: st.pixels,
                cx: st.sum_x as f32 / st.pixels as f32 + 0.5,
                cy: st.sum_y as f32 / st.pixels as f32 + 0.5,
                head: false,
            });
        }
        if out.len() > self.params.max_detections {
            out.sort_unstable_by_key(|d| std::cmp::Reverse(d.pixels));
            out.truncate(self.params.max_detections);
        }
    }
}

#[inline]
fn add_row(counts: &mut [u16], row: &[u8]) {
    for (c, &v) in counts.iter_mut().zip(row) {
        *c += v as u16;
    }
}

#[inline]
fn sub_row(counts: &mut [u16], row: &[u8]) {
    for (c, &v) in counts.iter_mut().zip(row) {
        *c -= v as u16;
    }
}

fn find(runs: &mut [Run], mut i: u32) -> u32 {
    while runs[i as usize].parent != i {
        let p = runs[i as usize].parent;
        runs[i as usize].parent = runs[p as usize].parent;
        i = p;
    }
    i
}

fn union(runs: &mut [Run], a: u32, b: u32) {
    let ra = find(runs, a);
    let rb = find(runs, b);
    if ra != rb {
        // Keep the smaller index as root (it belongs to an earlier row).
        let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
        runs[hi as usize].parent = lo;
    }
}

/// `b` grown by `g` pixels on every side, clamped to a `w x h` image.
pub(crate) fn grow_box(b: &PixelBox, g: i64, w: i64, h: i64) -> PixelBox {
    PixelBox {
        x0: (b.x0 as i64 - g).clamp(0, w) as u32,
        y0: (b.y0 as i64 - g).clamp(0, h) as u32,
        x1: (b.x1 as i64 + g).clamp(0, w) as u32,
        y1: (b.y1 as i64 + g).clamp(0, h) as u32,
    }
}

/// Median of the pixels of `outer` outside `inner` (the local background).
fn ring_median(img: GrayRef<'_>, outer: &PixelBox, inner: &PixelBox) -> Option<u8> {
    let mut hist = [0u32; 256];
    let mut n = 0u32;
    for y in outer.y0..outer.y1 {
        let row = img.row(y as usize);
        for x in outer.x0..outer.x1 {
            if y >= inner.y0 && y < inner.y1 && x >= inner.x0 && x < inner.x1 {
                continue;
            }
            hist[row[x as usize] as usize] += 1;
            n += 1;
        }
    }
    if n == 0 {
        return None;
    }
    let mut acc = 0;
    for (v, &c) in hist.iter().enumerate() {
        acc += c;
        if acc * 2 >= n {
            return Some(v as u8);
        }
    }
    None
}

/// Strongest deviation from `bg` inside `region`.
fn peak_deviation(img: GrayRef<'_>, region: &PixelBox, bg: u8) -> u8 {
    let mut peak = 0u8;
    for y in region.y0..region.y1 {
        for &v in &img.row(y as usize)[region.x0 as usize..region.x1 as usize] {
            peak = peak.max(v.abs_diff(bg));
        }
    }
    peak
}

/// Extent of the pixels of `region` that deviate from `bg` by at least `level`.
fn extent_at(img: GrayRef<'_>, region: &PixelBox, bg: u8, level: u8) -> Option<PixelBox> {
    let mut out = PixelBox {
        x0: u32::MAX,
        y0: u32::MAX,
        x1: 0,
        y1: 0,
    };
    let (x0, x1) = (region.x0 as usize, region.x1 as usize);
    for y in region.y0..region.y1 {
        // The first and the last such pixel of the row: scans that stop early.
        let row = &img.row(y as usize)[x0..x1];
        let hit = |v: &u8| v.abs_diff(bg) >= level;
        let Some(first) = row.iter().position(hit) else {
            continue;
        };
        let last = row.iter().rposition(hit).unwrap_or(first);
        out.x0 = out.x0.min((x0 + first) as u32);
        out.x1 = out.x1.max((x0 + last + 1) as u32);
        out.y0 = out.y0.min(y);
        out.y1 = out.y1.max(y + 1);
    }
    (out.x1 > out.x0).then_some(out)
}

/// The detector in `slot`, (re)built for frames of `curr`'s size.
pub(crate) fn sized_detector<'a>(
    slot: &'a mut Option<Detector>,
    params: DetectorParams,
    curr: GrayRef<'_>,
) -> Result<&'a mut Detector, DetectError> {
    let fits = slot
        .as_ref()
        .is_some_and(|d| d.width() == curr.width && d.height() == curr.height);
    if !fits {
        *slot = None;
    }
    match slot {
        Some(d) => Ok(d),
        None => Ok(slot.insert(Detector::new(params, curr.width, curr.height)?)),
    }
}

/// Looks for a compact object around an expected box (a track's prediction) in
/// `img` when the frame difference shows nothing (the object is still or moves
/// less than its size): the pixels of the region (the box grown by `margin`) that
/// deviate from the local background by at least half the strongest deviation,
/// which must reach `min_contrast`. Returns None when nothing stands out, or when
/// what stands out touches the region's border (an edge of a cloud or a tree line
/// rather than an object), or is far larger than `expected`.
pub fn find_object_near(
    img: GrayRef<'_>,
    expected: PixelBox,
    margin: u32,
    min_contrast: u8,
) -> Option<PixelBox> {
    let (w, h) = (img.width as i64, img.height as i64);
    let region = grow_box(&expected, margin as i64, w, h);
    if region.x1 <= region.x0 + 2 || region.y1 <= region.y0 + 2 {
        return None;
    }
    // Background: median of the region's outermost ring of pixels.
    let inner = grow_box(&region, -1, w, h);
    let bg = ring_median(img, &region, &inner)?;
    let peak = peak_deviation(img, &region, bg);
    if peak < min_contrast.max(1) {
        return None;
    }
    let out = extent_at(img, &region, bg, (peak / 2).max(1))?;
    let touches =
        out.x0 <= region.x0 || out.y0 <= region.y0 || out.x1 >= region.x1 || out.y1 >= region.y1;
    let area = (out.width() * out.height()) as u64;
    let expected_area = (expected.width().max(1) * expected.height().max(1)) as u64;
    if touches || area > 4 * expected_area + 16 {
        return None;
    }
    Some(out)
}

/// Texture of the background around an object: the mean absolute difference of
/// horizontally and vertically neighbouring pixels of `img` in the ring between
/// `object` grown by 2 px and grown by `2 + margin` px, in grey levels. Open sky
/// and plain cloud give about 0–2; grass, foliage, buildings and tree lines 5–20.
/// 0 when the ring is empty (an object filling the frame).
pub fn surround_texture(img: GrayRef<'_>, object: &PixelBox, margin: u32) -> f32 {
    let (w, h) = (img.width as i64, img.height as i64);
    let inner = grow_box(object, 2, w, h);
    let outer = grow_box(object, 2 + margin as i64, w, h);
    let mut sum = 0u64;
    let mut n = 0u64;
    for y in outer.y0..outer.y1.saturating_sub(1) {
        let row = img.row(y as usize);
        let below = img.row(y as usize + 1);
        let in_rows = y >= inner.y0 && y < inner.y1;
        for x in outer.x0..outer.x1.saturating_sub(1) {
            if in_rows && x >= inner.x0 && x < inner.x1 {
                continue;
            }
            let (x, v) = (x as usize, row[x as usize] as i32);
            sum += ((row[x + 1] as i32 - v).abs() + (below[x] as i32 - v).abs()) as u64;
            n += 2;
        }
    }
    if n == 0 {
        0.0
    } else {
        sum as f32 / n as f32
    }
}

/// The extent of the object in `img` around `tight`: the background is the median
/// of a ring 3 px outside the box grown by 2 px; object pixels deviate from it by at
/// least `fraction` of the strongest deviation inside and by at least `floor`.
/// Returns `tight` unchanged when nothing stands out.
pub fn refine_box(img: GrayRef<'_>, tight: PixelBox, fraction: f32, floor: u8) -> PixelBox {
    let (w, h) = (img.width as i64, img.height as i64);
    let region = grow_box(&tight, 2, w, h);
    let ring = grow_box(&region, 3, w, h);
    let Some(bg) = ring_median(img, &ring, &region) else {
        return tight;
    };
    let peak = peak_deviation(img, &region, bg);
    if peak < floor.max(1) {
        return tight;
    }
    let level = ((peak as f32 * fraction).round() as u8).max(floor).max(1);
    extent_at(img, &region, bg, level).unwrap_or(tight)
}

/// Straightforward reference of the same chain: per-pixel threshold, `D_I` times a
/// 3x3 dilation, flood-fill labelling. Slow; for tests and benchmarks.
pub fn reference_detect(
    params: &DetectorParams,
    prev: GrayRef<'_>,
    curr: GrayRef<'_>,
) -> Vec<Detection> {
    let (w, h) = (curr.width, curr.height);
    let mut mask = vec![0u8; w * h];
    for y in 0..h {
        for x in 0..w {
            let d = prev.row(y)[x].abs_diff(curr.row(y)[x]);
            mask[y * w + x] = (d >= params.thresh_min && d <= params.thresh_max) as u8;
        }
    }
    let mut dil = mask.clone();
    for _ in 0..params.dilate_iterations {
        let src = dil.clone();
        for y in 0..h {
            for x in 0..w {
                let mut v = 0;
                for dy in -1i64..=1 {
                    for dx in -1i64..=1 {
                        let (yy, xx) = (y as i64 + dy, x as i64 + dx);
                        if yy >= 0 && xx >= 0 && (yy as usize) < h && (xx as usize) < w {
                            v |= src[yy as usize * w + xx as usize];
                        }
                    }
                }
                dil[y * w + x] = v;
            }
        }
    }
    let mut label = vec![0u32; w * h];
    let mut out = Vec::new();
    let mut next = 1;
    for y0 in 0..h {
        for x0 in 0..w {
            if dil[y0 * w + x0] == 0 || label[y0 * w + x0] != 0 {
                continue;
            }
            let mut stack = vec![(x0, y0)];
            label[y0 * w + x0] = next;
            let mut blob = PixelBox {
                x0: x0 as u32,
                y0: y0 as u32,
                x1: x0 as u32 + 1,
                y1: y0 as u32 + 1,
            };
            let mut tight = PixelBox {
                x0: u32::MAX,
                y0: u32::MAX,
                x1: 0,
                y1: 0,
            };
            let (mut n, mut sx, mut sy) = (0u32, 0u64, 0u64);
            while let Some((x, y)) = stack.pop() {
                blob.x0 = blob.x0.min(x as u32);
                blob.y0 = blob.y0.min(y as u32);
                blob.x1 = blob.x1.max(x as u32 + 1);
                blob.y1 = blob.y1.max(y as u32 + 1);
                if mask[y * w + x] != 0 {
                    n += 1;
                    sx += x as u64;
                    sy += y as u64;
                    tight.x0 = tight.x0.min(x as u32);
                    tight.y0 = tight.y0.min(y as u32);
                    tight.x1 = tight.x1.max(x as u32 + 1);
                    tight.y1 = tight.y1.max(y as u32 + 1);
                }
                for dy in -1i64..=1 {
                    for dx in -1i64..=1 {
                        let (yy, xx) = (y as i64 + dy, x as i64 + dx);
                        if yy >= 0 && xx >= 0 && (yy as usize) < h && (xx as usize) < w {
                            let i = yy as usize * w + xx as usize;
                            if dil[i] != 0 && label[i] == 0 {
                                label[i] = next;
                                stack.push((xx as usize, yy as usize));
                            }
                        }
                    }
                }
            }
            next += 1;
            if n >= params.min_area.max(1) {
                out.push(Detection {
                    blob,
                    tight,
                    pixels: n,
                    cx: sx as f32 / n as f32 + 0.5,
                    cy: sy as f32 / n as f32 + 0.5,
                    head: false,
                });
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> u32 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 33) as u32
        }
    }

    fn random_pair(rng: &mut Lcg, w: usize, h: usize, density: u32) -> (Vec<u8>, Vec<u8>) {
        let prev: Vec<u8> = (0..w * h).map(|_| 100 + (rng.next() % 8) as u8).collect();
        let mut curr = prev.clone();
        for v in curr.iter_mut() {
            if rng.next() % 1000 < density {
                *v = (rng.next() % 256) as u8;
            }
        }
        (prev, curr)
    }

    fn sorted(mut v: Vec<Detection>) -> Vec<(PixelBox, PixelBox, u32)> {
        let mut k: Vec<_> = v.drain(..).map(|d| (d.blob, d.tight, d.pixels)).collect();
        k.sort();
        k
    }

    #[test]
    fn detector_equals_brute_force_reference_on_random_frames() {
        let mut rng = Lcg(42);
        for case in 0..40 {
            let w = 8 + (rng.next() % 60) as usize;
            let h = 6 + (rng.next() % 40) as usize;
            let params = DetectorParams {
                thresh_min: 20 + (rng.next() % 40) as u8,
                thresh_max: 200 + (rng.next() % 56) as u8,
                dilate_iterations: rng.next() % 6,
                min_area: 1 + rng.next() % 3,
                max_detections: 10_000,
                refine_boxes: false,
                refine_fraction: 0.5,
            };
            let density = 5 + rng.next() % 30;
            let (prev, curr) = random_pair(&mut rng, w, h, density);
            let p = GrayRef::new(&prev, w, h, w);
            let c = GrayRef::new(&curr, w, h, w);
            let mut det = Detector::new(params, w, h).unwrap();
            let mut out = Vec::new();
            det.detect(p, c, &mut out).unwrap();
            let want = reference_detect(&params, p, c);
            assert_eq!(sorted(out), sorted(want), "case {case}: {w}x{h} {params:?}");
        }
    }

    #[test]
    fn detector_reused_across_frames_gives_the_same_answer_as_a_fresh_one() {
        let mut rng = Lcg(7);
        let (w, h) = (50, 30);
        let params = DetectorParams {
            dilate_iterations: 3,
            refine_boxes: false,
            ..Default::default()
        };
        let mut det = Detector::new(params, w, h).unwrap();
        let mut out = Vec::new();
        for _ in 0..5 {
            let (prev, curr) = random_pair(&mut rng, w, h, 20);
            let p = GrayRef::new(&prev, w, h, w);
            let c = GrayRef::new(&curr, w, h, w);
            det.detect(p, c, &mut out).unwrap();
            assert_eq!(sorted(out.clone()), sorted(reference_detect(&params, p, c)));
        }
    }

    #[test]
    fn single_changed_pixel_gives_a_dilated_blob_and_a_one_pixel_tight_box() {
        let (w, h) = (20, 20);
        let prev = vec![50u8; w * h];
        let mut curr = prev.clone();
        curr[10 * w + 5] = 200;
        let params = DetectorParams {
            dilate_iterations: 2,
            refine_boxes: false,
            ..Default::default()
        };
        let mut det = Detector::new(params, w, h).unwrap();
        let mut out = Vec::new();
        det.detect(
            GrayRef::new(&prev, w, h, w),
            GrayRef::new(&curr, w, h, w),
            &mut out,
        )
        .unwrap();
        assert_eq!(out.len(), 1);
        assert_eq!(
            out[0].blob,
            PixelBox {
                x0: 3,
                y0: 8,
                x1: 8,
                y1: 13
            }
        );
        assert_eq!(
            out[0].tight,
            PixelBox {
                x0: 5,
                y0: 10,
                x1: 6,
                y1: 11
            }
        );
        assert_eq!((out[0].cx, out[0].cy), (5.5, 10.5));
    }

    #[test]
    fn two_objects_closer_than_twice_the_dilation_merge_into_one() {
        let (w, h) = (40, 10);
        let prev = vec![0u8; w * h];
        let mut curr = prev.clone();
        curr[5 * w + 10] = 255;
        curr[5 * w + 14] = 255;
        curr[5 * w + 30] = 255;
        let params = DetectorParams {
            dilate_iterations: 2,
            refine_boxes: false,
            ..Default::default()
        };
        let mut det = Detector::new(params, w, h).unwrap();
        let mut out = Vec::new();
        det.detect(
            GrayRef::new(&prev, w, h, w),
            GrayRef::new(&curr, w, h, w),
            &mut out,
        )
        .unwrap();
        assert_eq!(out.len(), 2);
        let merged = out.iter().find(|d| d.pixels == 2).unwrap();
        assert_eq!((merged.tight.x0, merged.tight.x1), (10, 15));
    }

    #[test]
    fn refined_box_is_the_object_now_not_its_old_and_new_positions() {
        // A dark 4x3 object on a flat sky moves 3 px to the right.
        let (w, h) = (40, 20);
        let sky = 150u8;
        let mut prev = vec![sky; w * h];
        let mut curr = vec![sky; w * h];
        for y in 8..11 {
            for x in 10..14 {
                prev[y * w + x] = 40;
                curr[y * w + x + 3] = 40;
            }
        }
        let mut det = Detector::new(DetectorParams::default(), w, h).unwrap();
        let mut out = Vec::new();
        det.detect(
            GrayRef::new(&prev, w, h, w),
            GrayRef::new(&curr, w, h, w),
            &mut out,
        )
        .unwrap();
        assert_eq!(out.len(), 1);
        assert_eq!(
            out[0].tight,
            PixelBox {
                x0: 13,
                y0: 8,
                x1: 17,
                y1: 11
            }
        );
    }

    #[test]
    fn object_that_stopped_moving_is_found_near_its_expected_box() {
        let (w, h) = (40, 30);
        let mut img = vec![150u8; w * h];
        for y in 12..15 {
            for x in 20..24 {
                img[y * w + x] = 60;
            }
        }
        let g = GrayRef::new(&img, w, h, w);
        let expected = PixelBox {
            x0: 19,
            y0: 11,
            x1: 23,
            y1: 14,
        };
        assert_eq!(
            find_object_near(g, expected, 4, 30),
            Some(PixelBox {
                x0: 20,
                y0: 12,
                x1: 24,
                y1: 15
            })
        );
        // Flat sky: nothing there.
        let flat = vec![150u8; w * h];
        assert_eq!(
            find_object_near(GrayRef::new(&flat, w, h, w), expected, 4, 30),
            None
        );
        // An edge (bright above, dark below) runs through the region: not an object.
        let mut edge = vec![150u8; w * h];
        for v in edge.iter_mut().skip(13 * w) {
            *v = 60;
        }
        assert_eq!(
            find_object_near(GrayRef::new(&edge, w, h, w), expected, 4, 30),
            None
        );
    }

    #[test]
    fn shifted_detection_of_a_panning_view_finds_only_the_moving_object() {
        // Textured background panning by (6, -2) px; a dark square moves on it.
        let (w, h) = (120, 80);
        let bg = |x: i32, y: i32| {
            (100.0 + 60.0 * ((x as f64) * 0.3).sin() * ((y as f64) * 0.2).cos()) as u8
        };
        let mut prev = vec![0u8; w * h];
        let mut curr = vec![0u8; w * h];
        for y in 0..h as i32 {
            for x in 0..w as i32 {
                prev[y as usize * w + x as usize] = bg(x, y);
                curr[y as usize * w + x as usize] = bg(x - 6, y + 2);
            }
        }
        for y in 40..44 {
            for x in 60..64 {
                curr[y * w + x] = 0;
            }
        }
        let params = DetectorParams {
            dilate_iterations: 1,
            ..Default::default()
        };
        let mut det = Detector::new(params, w, h).unwrap();
        let mut out = Vec::new();
        let (p, c) = (GrayRef::new(&prev, w, h, w), GrayRef::new(&curr, w, h, w));
        det.detect(p, c, &mut out).unwrap();
        assert!(
            out.len() > 3,
            "the uncompensated difference fires everywhere"
        );
        det.detect_shifted(p, c, (6, -2), &mut out).unwrap();
        assert_eq!(out.len(), 1, "{out:?}");
        assert_eq!((out[0].tight.x0, out[0].tight.y0), (60, 40));
    }

    #[test]
    fn the_background_of_an_object_on_plain_sky_is_smooth_and_on_a_field_is_textured() {
        let (w, h) = (120usize, 80usize);
        let mut img = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                img[y * w + x] = if y < 40 {
                    (150 + y / 10) as u8
                } else {
                    (60 + (x * 37 + y * 91) % 40) as u8
                };
            }
        }
        let object = |x0: u32, y0: u32| PixelBox {
            x0,
            y0,
            x1: x0 + 6,
            y1: y0 + 6,
        };
        for b in [object(30, 12), object(80, 55)] {
            for y in b.y0..b.y1 {
                for x in b.x0..b.x1 {
                    img[y as usize * w + x as usize] = 20;
                }
            }
        }
        let g = GrayRef::new(&img, w, h, w);
        let sky = surround_texture(g, &object(30, 12), 8);
        let field = surround_texture(g, &object(80, 55), 8);
        assert!(sky < 1.0, "sky {sky}");
        assert!(field > 5.0, "field {field}");
        // An object filling the frame has no background.
        let all = PixelBox {
            x0: 0,
            y0: 0,
            x1: w as u32,
            y1: h as u32,
        };
        assert_eq!(surround_texture(g, &all, 8), 0.0);
    }

    #[test]
    fn the_slow_difference_finds_an_object_where_it_is_now_not_where_it_was() {
        let (w, h) = (80, 40);
        let frame = |x0: usize| {
            let mut f = vec![150u8; w * h];
            for y in 20..24 {
                f[y * w + x0..y * w + x0 + 4].fill(40);
            }
            f
        };
        let (older, old, curr) = (frame(10), frame(30), frame(50));
        let params = DetectorParams {
            dilate_iterations: 1,
            ..Default::default()
        };
        let mut det = Detector::new(params, w, h).unwrap();
        fn g(f: &[u8]) -> GrayRef<'_> {
            GrayRef::new(f, 80, 40, 80)
        }
        let mut out = Vec::new();
        det.detect_still(g(&older), g(&old), g(&curr), &mut out)
            .unwrap();
        assert_eq!(out.len(), 1, "{out:?}");
        let b = out[0].tight;
        assert_eq!((b.x0, b.y0, b.x1, b.y1), (50, 20, 54, 24));
        // The consecutive difference shows the old place too.
        det.detect(g(&old), g(&curr), &mut out).unwrap();
        assert_eq!(out.len(), 2, "{out:?}");
        // Frames of another size are an error.
        let small = vec![150u8; 40 * 40];
        assert!(det
            .detect_still(
                GrayRef::new(&small, 40, 40, 40),
                g(&old),
                g(&curr),
                &mut out
            )
            .is_err());
    }

    #[test]
    fn frame_of_the_wrong_size_is_an_error_not_a_panic() {
        let mut det = Detector::new(DetectorParams::default(), 16, 16).unwrap();
        let a = vec![0u8; 16 * 16];
        let b = vec![0u8; 15 * 16];
        let mut out = Vec::new();
        assert!(matches!(
            det.detect(
                GrayRef::new(&a, 16, 16, 16),
                GrayRef::new(&b, 15, 16, 15),
                &mut out
            ),
            Err(DetectError::SizeMismatch { .. })
        ));
        assert!(matches!(
            det.detect(
                GrayRef::new(&a, 16, 16, 16),
                GrayRef::new(&b, 16, 16, 16),
                &mut out
            ),
            Err(DetectError::BufferTooSmall { .. })
        ));
    }
}
