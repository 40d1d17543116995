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

mod refine;

pub use refine::{find_object_near, plain_difference, plain_texture, refine_box, surround_texture};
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
    /// The share of the strongest deviation a refined box's pixels reach.
    pub refine_fraction: f32,
}

impl Default for DetectorParams {
    /// The values of every camera (docs/configuration.md): the seed-001 method's
    /// ([`DetectorParams::plain`]) with a lower threshold, for faint, distant
    /// targets on plain sky (clutter is the tracker stage's job).
    fn default() -> Self {
        Self {
            thresh_min: 12,
            ..Self::plain()
        }
    }
}

impl DetectorParams {
    /// The seed-001 method's thresholds (`Thresh_MIN` 30, `D_I` 15), boxes refined.
    pub fn plain() -> Self {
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
    /// First column.
    pub x0: u32,
    /// First row.
    pub y0: u32,
    /// One past the last column.
    pub x1: u32,
    /// One past the last row.
    pub y1: u32,
}

impl PixelBox {
    /// Columns, px.
    pub fn width(&self) -> u32 {
        self.x1 - self.x0
    }
    /// Rows, px.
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
    /// Centroid of the undilated difference pixels, px.
    pub cx: f32,
    /// Centroid row, px.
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
    /// A frame of another size than the detector was built for.
    #[error("frame is {got_w}x{got_h}, detector was built for {want_w}x{want_h}")]
    SizeMismatch {
        /// The frame's width.
        got_w: usize,
        /// The frame's height.
        got_h: usize,
        /// The width the detector was built for.
        want_w: usize,
        /// The height the detector was built for.
        want_h: usize,
    },
    /// A buffer shorter than its size and stride need.
    #[error("buffer of {len} bytes too small for {width}x{height} with stride {stride}")]
    BufferTooSmall {
        /// Bytes given.
        len: usize,
        /// Width, px.
        width: usize,
        /// Height, px.
        height: usize,
        /// Bytes from one row to the next.
        stride: usize,
    },
    /// `thresh_min` above `thresh_max`.
    #[error("thresh_min {min} above thresh_max {max}")]
    BadThresholds {
        /// `thresh_min`.
        min: u8,
        /// `thresh_max`.
        max: u8,
    },
}

/// A gray image borrowed from a caller (a frame sample, a test buffer).
#[derive(Debug, Clone, Copy)]
pub struct GrayRef<'a> {
    /// The pixels, row after row.
    pub data: &'a [u8],
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// Bytes from one row to the next.
    pub stride: usize,
}

impl<'a> GrayRef<'a> {
    /// The image in `data` (its size is checked where it is used).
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
    /// Row `y` (`y < height`, on a checked image), `width` bytes.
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
    /// Time the steps (for benchmarks; off by default).
    pub measure_steps: bool,
}

impl Detector {
    /// A detector for `width` × `height` frames; an error when the thresholds
    /// disagree.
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

    /// What it was built with.
    pub fn params(&self) -> &DetectorParams {
        &self.params
    }
    /// Sets the difference threshold's lower end (the camera's noise raised
    /// it); held within 1..=`thresh_max`.
    pub fn set_thresh_min(&mut self, thresh: u8) {
        self.params.thresh_min = thresh.clamp(1, self.params.thresh_max);
    }

    /// Frame width, px.
    pub fn width(&self) -> usize {
        self.width
    }
    /// Frame height, px.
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
mod tests;
