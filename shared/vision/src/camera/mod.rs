//! One camera's detection and tracking, frame after frame: the global motion of a
//! panning camera (when enabled), the frame-difference detector against the
//! (shifted) previous frame, the multi-object tracker, and the local search that
//! keeps still targets on their track. The tracker stage runs exactly this per
//! frame, and so does the in-process replay of `eval halmstad`, so both give the
//! same tracks for the same frames. With a verifier (the snapshot classifier) a
//! periodic single-frame sky search ([`crate::sky`]) starts tracks of targets the
//! camera holds still, which leave no frame difference at all.
//!
//! Every buffer lives in the [`CameraTracker`]; [`CameraTracker::step`] allocates
//! nothing once the first frame has sized the detector.

use serde::{Deserialize, Serialize};

use crate::detector::{
    find_object_near, grow_box, plain_difference, plain_texture, sized_detector, surround_texture,
    DetectError, Detection, Detector, DetectorParams,
};
use crate::motion::{warp_into, MotionEstimator, Similarity};
use crate::sky::{SkySearch, SkySearchParams};
use crate::streak::{streak_head, Cut};
use crate::tracker::{Measurement, Track, Tracker, TrackerParams};
use crate::{GrayRef, PixelBox};

/// How reported boxes relate to the object's own extent: `w' = scale·w + pad`
/// (the same for the height), about the same centre. The object's extent is what
/// the tracker follows; a labelling convention with a margin around objects (most
/// hand-drawn ground truth) is met by a scale above 1 or a positive pad.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BoxConvention {
    /// Factor on the object's width and height.
    pub scale: f32,
    /// Added to the scaled width and height, px.
    pub pad_px: f32,
}

impl Default for BoxConvention {
    fn default() -> Self {
        Self {
            scale: 1.0,
            pad_px: 0.0,
        }
    }
}

impl BoxConvention {
    /// `(x, y, w, h)` of an object box in this convention.
    pub fn apply(&self, (x, y, w, h): (f32, f32, f32, f32)) -> (f32, f32, f32, f32) {
        let nw = (w * self.scale + self.pad_px).max(1.0);
        let nh = (h * self.scale + self.pad_px).max(1.0);
        (x + (w - nw) * 0.5, y + (h - nh) * 0.5, nw, nh)
    }
}

/// How one camera's chain runs around the detector and the tracker: motion
/// compensation, clutter rules, the local and the sky search, the reported
/// boxes. These are the `[tracker_stage]` keys of a pipeline file
/// (docs/configuration.md), read straight into this type.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ChainParams {
    /// Estimate and compensate the camera's global motion before differencing.
    pub motion_compensation: bool,
    /// Largest frame-to-frame camera motion searched, px.
    pub max_shift_px: u32,
    /// With `motion_compensation` (without it, nothing): also measure zoom and roll (a similarity,
    /// [`crate::motion::MotionEstimator::estimate_similarity`]) and, where they
    /// move some corner of the frame by more than [`WARP_PX`] beyond the
    /// translation, difference against the previous frame warped by it.
    pub zoom_roll_compensation: bool,
    /// Search the current frame around the prediction of a confirmed track that
    /// no detection matched (on plain sky only when `clutter_texture` is on: an
    /// object found against more texture than that is not taken).
    pub rescue_search: bool,
    /// Boxes as reported (published and written as results).
    pub boxes: BoxConvention,
    /// A detection whose background texture ([`surround_texture`] within 8 px)
    /// exceeds this beyond the camera's own grain is clutter: it can keep a
    /// track going but not confirm a new one (0: off, every detection counts).
    /// The grain is the texture of the plainest tenth of the frame
    /// ([`plain_texture`], measured every [`GRAIN_EVERY_FRAMES`]); the two add
    /// in quadrature, as independent noises do, so a detection is clutter when
    /// its ring's texture exceeds √(clutter_texture² + grain²).
    pub clutter_texture: f32,
    /// A detection whose difference pixels fill less than this share of its box
    /// is clutter too: the scattered edges of a cloud or of textured ground that
    /// a pan or compression noise moves, not a compact object (0: off).
    pub clutter_min_fill: f32,
    /// The single-frame sky search (runs only with a verifier set).
    pub sky_search: SkySearchParams,
    /// The slow-target difference of a still camera (0: off): while the camera
    /// has not moved for `2k` frames, each frame is also compared with the
    /// frames `k` and `2k` back ([`Detector::detect_still`]), and what that
    /// finds on plain background away from every detection of the consecutive
    /// difference is a detection too, one that keeps tracks going but confirms
    /// none by itself (an object crossing less than its size in a frame leaves
    /// almost no consecutive difference).
    pub still_baseline_frames: u32,
}

impl Default for ChainParams {
    /// The values of every camera, still or moving (docs/configuration.md): the
    /// camera's own motion is measured (a still camera measures none, on one
    /// frame in [`STILL_MEASURE_EVERY`] once still, and differences as one),
    /// clutter confirms no track, a still camera also looks for slow targets,
    /// and the sky search runs.
    fn default() -> Self {
        Self {
            // a pan/tilt camera moves after its target
            motion_compensation: true,
            // ... and zooms and rolls
            zoom_roll_compensation: true,
            // detections against ground, trees, buildings confirm no track
            clutter_texture: 1.8,
            // nor do the scattered edges of clouds a pan moves
            clutter_min_fill: 0.1,
            // targets too slow for consecutive frames, on a still camera
            still_baseline_frames: 12,
            sky_search: SkySearchParams::default(),
            ..Self::plain()
        }
    }
}

impl ChainParams {
    /// The detector and the tracker alone, on a still camera: no motion
    /// compensation, no clutter rules, no slow-target difference, no sky search.
    pub fn plain() -> Self {
        Self {
            motion_compensation: false,
            max_shift_px: 48,
            zoom_roll_compensation: false,
            rescue_search: true,
            boxes: BoxConvention::default(),
            clutter_texture: 0.0,
            clutter_min_fill: 0.0,
            sky_search: SkySearchParams::off(),
            still_baseline_frames: 0,
        }
    }

    /// The first value out of range: its key within `[tracker_stage]` and why
    /// (`sky_search` needing a model is checked by the configuration, which
    /// knows the classifier's).
    pub fn validate(&self) -> Result<(), (String, String)> {
        let bad = |k: &str, r: &str| Err((k.to_string(), r.to_string()));
        let b = &self.boxes;
        if !(b.scale.is_finite() && (0.1..=10.0).contains(&b.scale)) {
            return bad("boxes.scale", "must be 0.1..=10");
        }
        if !(b.pad_px.is_finite() && (-64.0..=256.0).contains(&b.pad_px)) {
            return bad("boxes.pad_px", "must be -64..=256");
        }
        let ct = self.clutter_texture;
        if !(ct.is_finite() && ct >= 0.0) {
            return bad("clutter_texture", "must be a number >= 0");
        }
        let mf = self.clutter_min_fill;
        if !(mf.is_finite() && (0.0..=1.0).contains(&mf)) {
            return bad("clutter_min_fill", "must be 0..=1");
        }
        if self.still_baseline_frames > 60 {
            return bad("still_baseline_frames", "must be 0..=60");
        }
        self.sky_search
            .validate()
            .map_err(|(k, r)| (format!("sky_search.{k}"), r))
    }
}

/// Everything [`CameraTracker`] needs to know.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CameraParams {
    /// The frame-difference detector.
    pub detector: DetectorParams,
    /// The multi-object tracker.
    pub tracker: TrackerParams,
    /// Everything around them.
    pub chain: ChainParams,
}

impl CameraParams {
    /// The seed-001 detector and tracker alone ([`DetectorParams::plain`],
    /// [`TrackerParams::plain`], [`ChainParams::plain`]).
    pub fn plain() -> Self {
        Self {
            detector: DetectorParams::plain(),
            tracker: TrackerParams::plain(),
            chain: ChainParams::plain(),
        }
    }
}

/// A learned check of a sky-search candidate: the probability that the box
/// `[left, top, width, height]` of the frame (the object's box in the check's
/// own convention, given with [`CameraTracker::set_verifier`]) shows a target
/// rather than cloud or clutter; `None` when it could not tell (the check
/// reports its own errors).
pub type Verifier = Box<dyn FnMut(GrayRef<'_>, [f32; 4]) -> Option<f32> + Send>;

/// Do two boxes `(left, top, width, height)` overlap once `a` is grown by `grow`
/// px on every side?
fn overlaps(a: (f32, f32, f32, f32), b: (f32, f32, f32, f32), grow: f32) -> bool {
    a.0 - grow < b.0 + b.2
        && b.0 < a.0 + a.2 + grow
        && a.1 - grow < b.1 + b.3
        && b.1 < a.1 + a.3 + grow
}

/// A place whose sky-search candidate the model rejected is checked again at
/// every this many searches only.
const RECHECK_SEARCHES: u64 = 4;
/// Rejected places remembered at most.
const REJECTED_KEPT: usize = 64;

/// A zoom or roll is compensated (the previous frame warped) once it moves some
/// corner of the frame by more than this beyond the global translation, px.
pub const WARP_PX: f64 = 1.0;

/// A camera whose motion was measured as none on this many frames in a row
/// (two seconds at 30 fps) is taken as still: its motion is then measured on
/// one frame in [`STILL_MEASURE_EVERY`] only, and the first motion measured
/// brings back the measurement on every frame. A fixed camera pays a quarter
/// of the motion estimate; a parked pan/tilt camera that starts to move is
/// differenced uncompensated on at most three frames.
pub const STILL_AFTER_FRAMES: u64 = 60;

/// See [`STILL_AFTER_FRAMES`].
pub const STILL_MEASURE_EVERY: u64 = 4;

/// A frame counts as unmoved for [`STILL_AFTER_FRAMES`] when its translation is
/// none and its zoom and roll move no corner by more than this, px: the
/// similarity fitted between two frames of a fixed camera can move the
/// corners of a large frame by a pixel or so with noise alone (with 1 px
/// here, the 720p H.264 synthetic camera was rarely taken as still).
pub const STILL_WARP_PX: f64 = 3.0;

/// Width of the background ring of [`surround_texture`], px.
const SURROUND_PX: u32 = 8;

/// Frames between two measurements of the camera's grain ([`plain_texture`]).
pub const GRAIN_EVERY_FRAMES: u64 = 30;

/// The difference threshold rises to this many standard deviations of the
/// camera's measured difference noise ([`plain_difference`], as a Gaussian's:
/// σ = mean absolute difference × √(π/2)) when that is above
/// `detector.thresh_min`: one noise pixel in a few million passes it.
pub const NOISE_SIGMAS: f32 = 5.0;

/// Measurements of the difference noise whose median is the noise.
pub const NOISE_KEPT: usize = 5;

/// Is the background ring of `b` textured beyond `limit` (0: never)?
fn textured(curr: GrayRef<'_>, b: &PixelBox, limit: f32) -> bool {
    limit > 0.0 && surround_texture(curr, b, SURROUND_PX) > limit
}

/// Is a detection of the frame difference clutter: its difference pixels fill
/// less than `clutter_min_fill` of its box, or its background ring is textured
/// beyond `texture_limit` ([`ChainParams::clutter_texture`] over the grain)?
fn is_clutter(params: &CameraParams, curr: GrayRef<'_>, d: &Detection, texture_limit: f32) -> bool {
    d.fill() < params.chain.clutter_min_fill || textured(curr, &d.tight, texture_limit)
}

/// Detection and tracking state of one camera.
pub struct CameraTracker {
    params: CameraParams,
    detector: Option<Detector>,
    motion: MotionEstimator,
    tracker: Tracker,
    dets: Vec<Detection>,
    meas: Vec<Measurement>,
    shift: (i32, i32),
    /// The camera motion of the last step when it was more than a translation.
    warp: Option<Similarity>,
    /// The previous frame warped by `warp`.
    warped: Vec<u8>,
    sky: SkySearch,
    verifier: Option<Verifier>,
    /// How the verifier wants an object's box drawn (its training crops').
    verifier_box: BoxConvention,
    /// Candidates of the last search not checked yet, the next last.
    sky_pending: Vec<Measurement>,
    /// Places of candidates the model rejected (box at the last search, seen
    /// again at this one).
    sky_rejected: Vec<((f32, f32, f32, f32), bool)>,
    /// Camera motion since the last search, px.
    sky_moved: (f32, f32),
    sky_searches: u64,
    /// The last `2 * still_baseline_frames` frames (copies, oldest overwritten
    /// first), the number stored, how many of the newest were taken with the
    /// camera still, the detector of the slow-target difference and its output.
    still_frames: Vec<u8>,
    still_stored: u64,
    still_run: u64,
    /// Frames in a row whose motion was measured (or taken) as none, whether
    /// this frame's motion was measured ([`STILL_AFTER_FRAMES`]), and whether
    /// the slow-target difference's baseline was still at its last measure.
    unmoved: u64,
    measured: bool,
    /// How far the last measured zoom and roll moved a corner beyond the
    /// translation, px.
    warp_off: f64,
    baseline_still: bool,
    still_detector: Option<Detector>,
    still_dets: Vec<Detection>,
    /// Detections the slow-target difference added so far.
    pub still_added: u64,
    /// The camera's grain ([`plain_texture`]) at the last measurement, the
    /// frame it was measured at, the texture beyond which a detection is
    /// clutter (0: off) and the blocks' buffer.
    grain: f32,
    grain_at: Option<u64>,
    texture_limit: f32,
    grain_blocks: Vec<f32>,
    /// The difference noise at the last measurement (mean absolute
    /// difference of plain blocks), the frame it was measured at, and the
    /// difference threshold in force (`thresh_min` or [`NOISE_SIGMAS`] of it).
    noise: f32,
    noise_at: Option<u64>,
    thresh: u8,
    /// The last [`NOISE_KEPT`] measurements of the noise (the median of them
    /// is the noise: a pan or an exposure step lifts one, not the sensor).
    noise_seen: [f32; NOISE_KEPT],
    noise_count: usize,
    /// Model checks (sky-search candidates and tentative tracks) made and
    /// accepted so far.
    pub sky_checked: u64,
    /// Of those, the checks that called it a target.
    pub sky_accepted: u64,
}

impl CameraTracker {
    /// Track ids start at `first_id`.
    pub fn new(params: CameraParams, first_id: u64) -> Self {
        Self {
            params,
            detector: None,
            motion: MotionEstimator::default(),
            tracker: Tracker::new(params.tracker, first_id),
            dets: Vec::with_capacity(params.detector.max_detections),
            meas: Vec::with_capacity(params.detector.max_detections),
            shift: (0, 0),
            warp: None,
            warped: Vec::new(),
            sky: SkySearch::new(params.chain.sky_search),
            verifier: None,
            verifier_box: BoxConvention::default(),
            sky_pending: Vec::with_capacity(params.chain.sky_search.max_candidates),
            sky_rejected: Vec::with_capacity(REJECTED_KEPT),
            sky_moved: (0.0, 0.0),
            sky_searches: 0,
            still_frames: Vec::new(),
            still_stored: 0,
            still_run: 0,
            unmoved: 0,
            measured: true,
            warp_off: 0.0,
            baseline_still: false,
            still_detector: None,
            still_dets: Vec::with_capacity(params.detector.max_detections),
            still_added: 0,
            grain: 0.0,
            grain_at: None,
            texture_limit: 0.0,
            grain_blocks: Vec::new(),
            noise: 0.0,
            noise_at: None,
            thresh: params.detector.thresh_min,
            noise_seen: [0.0; NOISE_KEPT],
            noise_count: 0,
            sky_checked: 0,
            sky_accepted: 0,
        }
    }

    /// Turns the sky search on (with `sky.every_frames` > 0): its candidates that
    /// `verifier` accepts start or confirm tracks. `view` is how the verifier
    /// wants an object's box drawn (a model sees crops cut as its training
    /// crops were), whatever boxes `tracker_stage.boxes` reports; a candidate
    /// within a confirmed track's box so drawn is part of that track.
    pub fn set_verifier(&mut self, verifier: Verifier, view: BoxConvention) {
        self.verifier = Some(verifier);
        self.verifier_box = view;
    }

    /// Measures the camera's grain every [`GRAIN_EVERY_FRAMES`] (with
    /// `clutter_texture` on) and sets the clutter texture limit over it.
    fn measure_grain(&mut self, curr: GrayRef<'_>, sequence: u64) {
        let ct = self.params.chain.clutter_texture;
        if ct <= 0.0 {
            return;
        }
        let due = self
            .grain_at
            .is_none_or(|at| sequence.abs_diff(at) >= GRAIN_EVERY_FRAMES);
        if !due {
            return;
        }
        self.grain = plain_texture(curr, &mut self.grain_blocks);
        self.grain_at = Some(sequence);
        self.texture_limit = (ct * ct + self.grain * self.grain).sqrt();
    }

    /// Measures the difference noise every [`GRAIN_EVERY_FRAMES`] (the median
    /// of the last [`NOISE_KEPT`] measurements) and raises
    /// the difference threshold to [`NOISE_SIGMAS`] of it where that is above
    /// `detector.thresh_min`.
    fn measure_noise(&mut self, prev: GrayRef<'_>, curr: GrayRef<'_>, sequence: u64) {
        let due = self
            .noise_at
            .is_none_or(|at| sequence.abs_diff(at) >= GRAIN_EVERY_FRAMES);
        if !due {
            return;
        }
        let now = plain_difference(prev, curr, &mut self.grain_blocks);
        self.noise_seen[self.noise_count % NOISE_KEPT] = now;
        self.noise_count += 1;
        let mut kept = self.noise_seen;
        let kept = &mut kept[..self.noise_count.min(NOISE_KEPT)];
        kept.sort_unstable_by(f32::total_cmp);
        self.noise = kept[kept.len() / 2];
        self.noise_at = Some(sequence);
        let sigma = self.noise * std::f32::consts::FRAC_PI_2.sqrt();
        let d = self.params.detector;
        self.thresh = ((NOISE_SIGMAS * sigma).round().min(255.0) as u8)
            .max(d.thresh_min)
            .min(d.thresh_max);
    }

    /// The difference threshold in force: `detector.thresh_min`, or
    /// [`NOISE_SIGMAS`] of the camera's difference noise where that is higher.
    pub fn thresh(&self) -> u8 {
        self.thresh
    }

    /// The camera's difference noise: the median of the last [`NOISE_KEPT`]
    /// measurements of the mean absolute difference of consecutive frames in
    /// their plainest tenth.
    pub fn noise(&self) -> f32 {
        self.noise
    }

    /// The camera's grain at the last measurement (0 with `clutter_texture`
    /// off): the texture of its plainest tenth, grey levels.
    pub fn grain(&self) -> f32 {
        self.grain
    }

    /// What it was built with.
    pub fn params(&self) -> &CameraParams {
        &self.params
    }

    /// The tracker, with the tracks after the last frame.
    pub fn tracker(&self) -> &Tracker {
        &self.tracker
    }

    /// The detections of the last step.
    pub fn detections(&self) -> &[Detection] {
        &self.dets
    }

    /// The camera motion estimated at the last step, px (the global translation
    /// when it was more than one: see [`CameraTracker::warp`]).
    pub fn shift(&self) -> (i32, i32) {
        self.shift
    }

    /// The zoom and roll of the last step, when they were compensated.
    pub fn warp(&self) -> Option<&Similarity> {
        self.warp.as_ref()
    }

    /// The reported box of a track.
    pub fn report_box(&self, t: &Track) -> (f32, f32, f32, f32) {
        self.params.chain.boxes.apply(t.bbox())
    }

    /// Forgets every track and the sky search's queue and rejected places (a gap
    /// or a change in the frame stream).
    pub fn reset(&mut self) {
        self.tracker.reset();
        self.sky_pending.clear();
        self.sky_rejected.clear();
        self.sky_moved = (0.0, 0.0);
        self.still_run = 0;
        self.unmoved = 0;
    }

    /// Whether the camera's motion was measured on the last frame (always,
    /// unless the camera has been still for [`STILL_AFTER_FRAMES`]).
    pub fn motion_measured(&self) -> bool {
        self.measured
    }

    /// The detections of `curr` against `prev` (the first half of
    /// [`CameraTracker::step`], without tracking): the camera motion between them
    /// when compensation is on, then the frame difference at that offset. Kept
    /// until the next call ([`CameraTracker::detections`], [`CameraTracker::shift`]).
    pub fn detect(
        &mut self,
        prev: GrayRef<'_>,
        curr: GrayRef<'_>,
    ) -> Result<&[Detection], DetectError> {
        self.dets.clear();
        self.shift = (0, 0);
        self.warp = None;
        let det = sized_detector(&mut self.detector, self.params.detector, curr)?;
        det.set_thresh_min(self.thresh);
        let max_shift = i32::try_from(self.params.chain.max_shift_px).unwrap_or(i32::MAX);
        self.measured =
            self.unmoved < STILL_AFTER_FRAMES || self.unmoved.is_multiple_of(STILL_MEASURE_EVERY);
        self.warp_off = 0.0;
        let shift = match (
            self.params.chain.motion_compensation && self.measured,
            self.params.chain.zoom_roll_compensation,
        ) {
            (false, _) => (0, 0),
            (true, false) => self.motion.estimate(prev, curr, max_shift),
            (true, true) => {
                let (m, t) = self.motion.estimate_similarity(prev, curr, max_shift);
                let off = m.deviation_from((t.0 as f64, t.1 as f64), curr.width, curr.height);
                self.warp_off = off;
                if off > WARP_PX && prev.width == curr.width && prev.height == curr.height {
                    warp_into(prev, curr, &m, &mut self.warped);
                    let w = GrayRef::new(&self.warped, curr.width, curr.height, curr.width);
                    det.detect(w, curr, &mut self.dets)?;
                    self.warp = Some(m);
                    self.shift = t;
                    return Ok(&self.dets);
                }
                t
            }
        };
        det.detect_shifted(prev, curr, shift, &mut self.dets)?;
        self.shift = shift;
        Ok(&self.dets)
    }

    /// Processes frame `sequence`. With no previous frame (the first of a stream)
    /// nothing is detected and the tracks only age. A frame of another size than
    /// the last one rebuilds the detector (the caller resets the tracks).
    pub fn step(
        &mut self,
        prev: Option<GrayRef<'_>>,
        curr: GrayRef<'_>,
        sequence: u64,
    ) -> Result<(), DetectError> {
        self.meas.clear();
        self.measure_grain(curr, sequence);
        let Some(prev) = prev else {
            self.dets.clear();
            self.shift = (0, 0);
            self.unmoved = 0;
            sized_detector(&mut self.detector, self.params.detector, curr)?;
            self.remember_still(curr, false);
            return Ok(());
        };
        self.measure_noise(prev, curr, sequence);
        self.detect(prev, curr)?;
        let still = self.shift == (0, 0) && self.warp.is_none();
        let unmoved = self.shift == (0, 0) && self.warp_off <= STILL_WARP_PX;
        self.unmoved = if unmoved { self.unmoved + 1 } else { 0 };
        let thresh = self.thresh;
        if let Some(m) = self.warp {
            self.tracker.warp_all(|x, y| m.apply(x, y), (m.a, m.b));
        } else if self.shift != (0, 0) {
            self.tracker
                .shift_all(self.shift.0 as f64, self.shift.1 as f64);
        }
        for d in &self.dets {
            let b = d.tight;
            self.meas.push(Measurement {
                x: b.x0 as f32,
                y: b.y0 as f32,
                w: b.width() as f32,
                h: b.height() as f32,
                score: d.fill(),
                clutter: is_clutter(&self.params, curr, d, self.texture_limit),
                verified: false,
                head: false,
            });
        }
        if still {
            self.detect_slow(curr)?;
        }
        self.remember_still(curr, still);
        let checked = self.search_sky(curr, sequence)?;
        let (rescue, texture_limit) = (self.params.chain.rescue_search, self.texture_limit);
        let (head_px, head_contrast) = (
            self.params.chain.sky_search.contrail_head_px,
            self.params.chain.sky_search.contrast,
        );
        self.tracker.step_with_rescue(sequence, &self.meas, |t| {
            if !rescue {
                return None;
            }
            let (x, y, bw, bh) = t.bbox();
            if !(x.is_finite() && y.is_finite()) {
                return None;
            }
            let expected = PixelBox {
                x0: x.max(0.0) as u32,
                y0: y.max(0.0) as u32,
                x1: (x + bw).max(0.0).ceil() as u32,
                y1: (y + bh).max(0.0).ceil() as u32,
            };
            let margin = (bw.max(bh) * 0.5).clamp(3.0, 12.0) as u32;
            // Against texture (ground, trees) the search finds the background
            // itself and would hold a track there for good: none is taken.
            // A contrail's head is followed as such: the trail leaves any
            // region around it, so no compact object is found there.
            let found = find_object_near(curr, expected, margin, thresh)
                .map(|b| (b, false))
                .or_else(|| {
                    t.head
                        .then(|| contrail_head_near(curr, &expected, head_px, head_contrast))
                        .flatten()
                        .map(|b| (b, true))
                })
                .filter(|(b, _)| !textured(curr, b, texture_limit));
            found.map(|(b, head)| Measurement {
                x: b.x0 as f32,
                y: b.y0 as f32,
                w: b.width() as f32,
                h: b.height() as f32,
                score: 0.5,
                clutter: false,
                verified: false,
                head,
            })
        });
        if !checked {
            self.check_tentative(curr);
        }
        Ok(())
    }

    /// The slow-target difference (`still_baseline_frames`), once the camera
    /// has been still for the whole baseline (each step's motion, and the motion
    /// from the oldest frame to `curr` measured directly on the frames whose
    /// motion is measured, as a slow drift adds up). Its detections outside
    /// every (dilated) component of the consecutive difference (inside one,
    /// the object is part of that detection already)
    /// and on plain background (not clutter by `clutter_texture` or
    /// `clutter_min_fill`: ground, trees and cloud edges change slowly too)
    /// become measurements that keep tracks going but confirm none by
    /// themselves: a slow drift of cloud or haze behind a gap in the trees looks
    /// the same. A track they hold is confirmed by the model's look
    /// (`check_clutter_hits`) or by clean detections of the consecutive
    /// difference.
    fn detect_slow(&mut self, curr: GrayRef<'_>) -> Result<(), DetectError> {
        let k = self.params.chain.still_baseline_frames as u64;
        let size = curr.width * curr.height;
        if k == 0 || self.still_run < 2 * k || self.still_frames.len() != 2 * k as usize * size {
            return Ok(());
        }
        // Slot `n mod 2k` holds frame n; the frame 2k back is overwritten next.
        let slot = |back: u64| {
            let i = ((self.still_stored - back) % (2 * k)) as usize * size;
            GrayRef::new(
                &self.still_frames[i..i + size],
                curr.width,
                curr.height,
                curr.width,
            )
        };
        let (older, old) = (slot(2 * k), slot(k));
        let max_shift = i32::try_from(self.params.chain.max_shift_px).unwrap_or(i32::MAX);
        if self.params.chain.motion_compensation {
            if self.measured {
                self.baseline_still = self.motion.estimate(older, curr, max_shift) == (0, 0);
            }
            if !self.baseline_still {
                return Ok(());
            }
        }
        let det = sized_detector(&mut self.still_detector, self.params.detector, curr)?;
        det.set_thresh_min(self.thresh);
        det.detect_still(older, old, curr, &mut self.still_dets)?;
        for d in &self.still_dets {
            let b = d.tight;
            let tb = b.ltwh();
            let seen = self.dets.iter().any(|c| overlaps(c.blob.ltwh(), tb, 0.0));
            if seen || self.meas.len() >= self.params.detector.max_detections {
                continue;
            }
            if is_clutter(&self.params, curr, d, self.texture_limit) {
                continue;
            }
            self.meas.push(Measurement {
                x: tb.0,
                y: tb.1,
                w: tb.2,
                h: tb.3,
                score: d.fill(),
                clutter: true,
                verified: false,
                head: false,
            });
            self.still_added += 1;
        }
        Ok(())
    }

    /// Keeps a copy of `curr` for the slow-target difference; `still`: the
    /// camera did not move since the frame before.
    fn remember_still(&mut self, curr: GrayRef<'_>, still: bool) {
        let k = self.params.chain.still_baseline_frames as usize;
        if k == 0 {
            return;
        }
        let size = curr.width * curr.height;
        if self.still_frames.len() != 2 * k * size {
            self.still_frames.clear();
            self.still_frames.resize(2 * k * size, 0);
            self.still_stored = 0;
            self.still_run = 0;
        }
        let i = (self.still_stored % (2 * k as u64)) as usize * size;
        for (y, dst) in self.still_frames[i..i + size]
            .chunks_exact_mut(curr.width)
            .enumerate()
        {
            dst.copy_from_slice(curr.row(y));
        }
        self.still_stored += 1;
        self.still_run = if still { self.still_run + 1 } else { 1 };
    }

    /// The sky search. On every `every_frames`-th frame the candidates of the
    /// frame that no confirmed track already follows are queued, except those
    /// at a place whose candidate the model rejected at the last search (checked
    /// again at every [`RECHECK_SEARCHES`]-th search only: a cloud puff stays
    /// for minutes). One queued candidate is checked per frame, so a frame pays
    /// for at most one inference. An accepted one marks the difference detection
    /// it overlaps as verified or, where the difference saw nothing, becomes a
    /// verified measurement of its own.
    fn search_sky(&mut self, curr: GrayRef<'_>, sequence: u64) -> Result<bool, DetectError> {
        let every = self.params.chain.sky_search.every_frames as u64;
        let Some(verify) = self.verifier.as_mut().filter(|_| every > 0) else {
            return Ok(false);
        };
        self.sky_moved.0 += self.shift.0 as f32;
        self.sky_moved.1 += self.shift.1 as f32;
        let boxes = self.verifier_box;
        // Within a confirmed track's box as the verifier sees it (a part of a
        // large object, or the object a little off the prediction): already
        // followed.
        let tracks = self.tracker.tracks();
        let followed = |m: &Measurement| {
            tracks
                .iter()
                .any(|t| t.id != 0 && overlaps(boxes.apply(t.bbox()), m.bbox(), 4.0))
        };
        if sequence.is_multiple_of(every) {
            // Places rejected last time, moved with the background since.
            let (dx, dy) = std::mem::take(&mut self.sky_moved);
            for (r, _) in self.sky_rejected.iter_mut() {
                (r.0, r.1) = (r.0 + dx, r.1 + dy);
            }
            let recheck = self.sky_searches.is_multiple_of(RECHECK_SEARCHES);
            self.sky_searches += 1;
            self.sky_pending.clear();
            for d in self.sky.candidates(curr)? {
                let b = d.tight;
                let m = Measurement {
                    x: b.x0 as f32,
                    y: b.y0 as f32,
                    w: b.width() as f32,
                    h: b.height() as f32,
                    score: d.fill(),
                    clutter: false,
                    verified: true,
                    head: d.head,
                };
                if followed(&m) {
                    continue;
                }
                let known = self
                    .sky_rejected
                    .iter_mut()
                    .find(|(r, _)| overlaps(*r, m.bbox(), 4.0));
                match known {
                    Some((r, seen)) if !recheck => (*r, *seen) = (m.bbox(), true),
                    _ => self.sky_pending.push(m),
                }
            }
            // A rejected place no candidate came back to is forgotten.
            self.sky_rejected.retain(|(_, seen)| *seen);
            self.sky_rejected.iter_mut().for_each(|(_, s)| *s = false);
            self.sky_pending.reverse();
        }
        let Some(m) = self.sky_pending.pop() else {
            return Ok(false);
        };
        if followed(&m) {
            return Ok(false);
        }
        let (x, y, w, h) = boxes.apply(m.bbox());
        self.sky_checked += 1;
        if verify(curr, [x, y, w, h])
            .is_none_or(|p| p < self.params.chain.sky_search.min_probability)
        {
            if self.sky_rejected.len() < REJECTED_KEPT {
                // Kept in the coordinates of the last search, as the others.
                self.sky_rejected.push((m.bbox(), true));
            }
            return Ok(true);
        }
        self.sky_accepted += 1;
        match self
            .meas
            .iter_mut()
            .find(|o| overlaps(o.bbox(), m.bbox(), 0.0))
        {
            Some(o) => (o.verified, o.clutter, o.head) = (true, false, m.head),
            None => self.meas.push(m),
        }
        Ok(true)
    }

    /// A frame without a sky-search check looks at the tentative track with the
    /// most clean hits (at least `sky.check_tentative_hits`) that no check has
    /// seen yet, else at the one with the most hits of any kind (at least
    /// `sky.check_clutter_hits`): one the model calls a target is confirmed now
    /// instead of after `confirm_hits` (each track is looked at once for each
    /// reason).
    fn check_tentative(&mut self, curr: GrayRef<'_>) {
        let (early, any) = (
            self.params.chain.sky_search.check_tentative_hits,
            self.params.chain.sky_search.check_clutter_hits,
        );
        if (early == 0 && any == 0) || self.params.chain.sky_search.every_frames == 0 {
            return;
        }
        let Some(verify) = self.verifier.as_mut() else {
            return;
        };
        // Those with the clean hits first. A look on hits against texture
        // rejects nothing: the clean look still comes if the track gets clean.
        let clean = |t: &Track| early > 0 && t.clean_hits >= early;
        let best = self
            .tracker
            .tracks()
            .iter()
            .enumerate()
            .filter(|(_, t)| {
                t.id == 0
                    && !t.checked
                    && t.matched.is_some()
                    && (clean(t) || (any > 0 && !t.checked_early && t.hits >= any))
            })
            .max_by_key(|(_, t)| (clean(t), t.clean_hits, t.hits))
            .map(|(i, t)| (i, t.bbox(), clean(t)));
        let Some((i, b, on_clean_hits)) = best else {
            return;
        };
        let (x, y, w, h) = self.verifier_box.apply(b);
        self.sky_checked += 1;
        let p = verify(curr, [x, y, w, h]);
        if on_clean_hits {
            self.tracker.mark_checked(
                i,
                p.is_some_and(|p| p < self.params.chain.sky_search.reject_below),
            );
        } else {
            self.tracker.mark_checked_early(i);
        }
        if p.is_some_and(|p| p >= self.params.chain.sky_search.min_probability) {
            self.sky_accepted += 1;
            self.tracker.confirm(i);
        }
    }
}

/// The head of a contrail around a track's `expected` box (see
/// [`crate::streak`]): the streak's end inside the region `head_px` around the
/// box that the region's border does not cut, against the sky's gradient over the
/// region (a plane fitted to its outermost ring); `None` when `head_px` is 0.
fn contrail_head_near(
    img: GrayRef<'_>,
    expected: &PixelBox,
    head_px: f32,
    contrast: u8,
) -> Option<PixelBox> {
    if head_px <= 0.0 {
        return None;
    }
    // A prediction can leave the frame: the region is clipped to it.
    let (w, h) = (img.width as i64, img.height as i64);
    let region = grow_box(expected, head_px.ceil() as i64, w, h);
    if region.x1 <= region.x0 + 2 || region.y1 <= region.y0 + 2 {
        return None;
    }
    let plane = ring_plane(img, &region)?;
    let off_sky = |x: usize, y: usize, v: u8| {
        let bg = plane.0 + plane.1 * x as f32 + plane.2 * y as f32;
        (v as f32 - bg).abs().min(255.0) as u8
    };
    let cut = Cut {
        inside: region,
        px: 1,
    };
    streak_head(img, region, contrast, head_px, cut, off_sky).map(|(b, _)| b)
}

/// Least-squares plane `a + b·x + c·y` through the outermost ring of pixels of
/// `region` (the sky's gradient around an object); `None` when degenerate.
fn ring_plane(img: GrayRef<'_>, region: &PixelBox) -> Option<(f32, f32, f32)> {
    // Normal equations of [1 x y] over the ring, centred for conditioning.
    let (ox, oy) = (region.x0 as f64, region.y0 as f64);
    let mut m = [[0f64; 3]; 3];
    let mut r = [0f64; 3];
    let mut add = |x: u32, y: u32| {
        let v = img.row(y as usize)[x as usize] as f64;
        let f = [1.0, x as f64 - ox, y as f64 - oy];
        for i in 0..3 {
            for j in 0..3 {
                m[i][j] += f[i] * f[j];
            }
            r[i] += f[i] * v;
        }
    };
    for x in region.x0..region.x1 {
        add(x, region.y0);
        add(x, region.y1 - 1);
    }
    for y in region.y0 + 1..region.y1 - 1 {
        add(region.x0, y);
        add(region.x1 - 1, y);
    }
    let a = nalgebra::Matrix3::from_fn(|i, j| m[i][j]);
    let sol = a.lu().solve(&nalgebra::Vector3::new(r[0], r[1], r[2]))?;
    let (c0, cx, cy) = (sol[0], sol[1], sol[2]);
    Some(((c0 - cx * ox - cy * oy) as f32, cx as f32, cy as f32))
}

#[cfg(test)]
mod tests;
