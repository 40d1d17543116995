//! One camera's detection and tracking, frame after frame: the global motion of a
//! panning camera (when enabled), the frame-difference detector against the
//! (shifted) previous frame, the multi-object tracker, and the local search that
//! keeps still targets on their track. The tracker stage runs exactly this per
//! frame, and so does the in-process replay of `eval halmstad`, so both give the
//! same tracks for the same frames.
//!
//! Every buffer lives in the [`CameraTracker`]; [`CameraTracker::step`] allocates
//! nothing once the first frame has sized the detector.

use serde::{Deserialize, Serialize};

use crate::detector::{
    find_object_near, surround_texture, DetectError, Detection, Detector, DetectorParams,
};
use crate::motion::MotionEstimator;
use crate::tracker::{Measurement, Track, Tracker, TrackerParams};
use crate::{GrayRef, PixelBox};

/// How reported boxes relate to the object's own extent: `w' = scale·w + pad`
/// (the same for the height), about the same centre. The object's extent is what
/// the tracker follows; a labelling convention with a margin around objects (most
/// hand-drawn ground truth) is met by a scale above 1 or a positive pad.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BoxConvention {
    pub scale: f32,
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

/// Everything [`CameraTracker`] needs to know.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CameraParams {
    pub detector: DetectorParams,
    pub tracker: TrackerParams,
    /// Estimate and compensate the camera's global motion before differencing.
    pub motion_compensation: bool,
    /// Largest frame-to-frame camera motion searched, px.
    pub max_shift_px: u32,
    /// Search the current frame around the prediction of a confirmed track that
    /// no detection matched.
    pub rescue_search: bool,
    /// Boxes as reported (published and written as results).
    pub boxes: BoxConvention,
    /// A detection whose background texture ([`surround_texture`] within 8 px)
    /// exceeds this is clutter: it can keep a track going but not confirm a new
    /// one (0: off, every detection counts).
    pub clutter_texture: f32,
    /// A detection whose difference pixels fill less than this share of its box
    /// is clutter too: the scattered edges of a cloud or of textured ground that
    /// a pan or compression noise moves, not a compact object (0: off).
    pub clutter_min_fill: f32,
}

/// Width of the background ring of [`surround_texture`], px.
const SURROUND_PX: u32 = 8;

/// The detector in `slot`, (re)built for frames of `curr`'s size.
fn sized_detector<'a>(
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

/// Detection and tracking state of one camera.
pub struct CameraTracker {
    params: CameraParams,
    detector: Option<Detector>,
    motion: MotionEstimator,
    tracker: Tracker,
    dets: Vec<Detection>,
    meas: Vec<Measurement>,
    shift: (i32, i32),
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
        }
    }

    pub fn params(&self) -> &CameraParams {
        &self.params
    }

    pub fn tracker(&self) -> &Tracker {
        &self.tracker
    }

    /// The detections of the last step.
    pub fn detections(&self) -> &[Detection] {
        &self.dets
    }

    /// The camera motion estimated at the last step, px.
    pub fn shift(&self) -> (i32, i32) {
        self.shift
    }

    /// The reported box of a track.
    pub fn report_box(&self, t: &Track) -> (f32, f32, f32, f32) {
        self.params.boxes.apply(t.bbox())
    }

    /// Forgets every track (a gap or a change in the frame stream).
    pub fn reset(&mut self) {
        self.tracker.reset();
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
        let det = sized_detector(&mut self.detector, self.params.detector, curr)?;
        let shift = if self.params.motion_compensation {
            let max_shift = i32::try_from(self.params.max_shift_px).unwrap_or(i32::MAX);
            self.motion.estimate(prev, curr, max_shift)
        } else {
            (0, 0)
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
        let Some(prev) = prev else {
            self.dets.clear();
            self.shift = (0, 0);
            sized_detector(&mut self.detector, self.params.detector, curr)?;
            return Ok(());
        };
        self.detect(prev, curr)?;
        let thresh = self.params.detector.thresh_min;
        if self.shift != (0, 0) {
            self.tracker
                .shift_all(self.shift.0 as f64, self.shift.1 as f64);
        }
        let (clutter_texture, min_fill) =
            (self.params.clutter_texture, self.params.clutter_min_fill);
        for d in &self.dets {
            let b = d.tight;
            let fill = d.fill();
            self.meas.push(Measurement {
                x: b.x0 as f32,
                y: b.y0 as f32,
                w: b.width() as f32,
                h: b.height() as f32,
                score: fill,
                clutter: fill < min_fill
                    || (clutter_texture > 0.0
                        && surround_texture(curr, &b, SURROUND_PX) > clutter_texture),
            });
        }
        let rescue = self.params.rescue_search;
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
            find_object_near(curr, expected, margin, thresh).map(|b| Measurement {
                x: b.x0 as f32,
                y: b.y0 as f32,
                w: b.width() as f32,
                h: b.height() as f32,
                score: 0.5,
                clutter: false,
            })
        });
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 30 frames of 160x120 sky (grey 100) with `draw` painting frame `f` dark.
    fn run_frames(params: CameraParams, draw: impl Fn(&mut [u8], u64)) -> CameraTracker {
        let (w, h) = (160, 120);
        let mut cam = CameraTracker::new(params, 1);
        let mut prev: Option<Vec<u8>> = None;
        for f in 0..30u64 {
            let mut img = vec![100u8; w * h];
            draw(&mut img, f);
            let curr = GrayRef::new(&img, w, h, w);
            cam.step(prev.as_deref().map(|p| GrayRef::new(p, w, h, w)), curr, f)
                .unwrap();
            prev = Some(img);
        }
        cam
    }

    fn specks(img: &mut [u8], f: u64) {
        for j in 0..7 {
            for i in 0..7 {
                img[(30 + 6 * j) * 160 + 40 + 2 * f as usize + 6 * i] = 20;
            }
        }
    }

    #[test]
    fn scattered_difference_pixels_never_confirm_a_track_under_clutter_min_fill() {
        let mut params = CameraParams {
            clutter_min_fill: 0.1,
            ..Default::default()
        };
        params.detector.thresh_min = 20;
        params.detector.dilate_iterations = 4;
        params.tracker.confirm_hits = 5;
        // Isolated dots 6 px apart over a 36-px square, drifting 2 px a frame (the
        // specks of a cloud edge): they fill about 5 % of their box.
        let speckle = run_frames(params, specks);
        assert!(speckle.detections().iter().all(|d| d.fill() < 0.1));
        assert!(!speckle.detections().is_empty());
        assert!(speckle.tracker().tracks().iter().all(|t| t.id == 0));
        // A compact 6-px object on the same path is confirmed.
        let compact = run_frames(params, |img, f| {
            for y in 50..56 {
                for x in 40 + 2 * f as usize..46 + 2 * f as usize {
                    img[y * 160 + x] = 20;
                }
            }
        });
        assert!(compact.tracker().tracks().iter().any(|t| t.id != 0));
        // Without the condition the specks confirm a track too.
        params.clutter_min_fill = 0.0;
        let speckle = run_frames(params, specks);
        assert!(speckle.tracker().tracks().iter().any(|t| t.id != 0));
    }

    #[test]
    fn a_box_convention_grows_the_box_about_its_centre() {
        let c = BoxConvention {
            scale: 1.5,
            pad_px: 4.0,
        };
        let (x, y, w, h) = c.apply((10.0, 20.0, 8.0, 4.0));
        assert_eq!((w, h), (16.0, 10.0));
        assert_eq!((x + w / 2.0, y + h / 2.0), (14.0, 22.0));
        assert_eq!(
            BoxConvention::default().apply((1.0, 2.0, 3.0, 4.0)),
            (1.0, 2.0, 3.0, 4.0)
        );
    }
}
