//! What the association is tuned by: the affinity used, windows, thresholds and
//! cadences ([`MatcherParams`]).
use serde::{Deserialize, Serialize};

/// Which affinity the association uses (the columns of seed 000's Table 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Appearance only.
    App,
    /// Homography transfer error only.
    H,
    /// Fundamental-matrix (Sampson) error only.
    F,
    /// Appearance + homography.
    AppH,
    /// Appearance + fundamental matrix.
    AppF,
}

impl Mode {
    /// Every mode, in the column order of seed 000's Table 1.
    pub const ALL: [Mode; 5] = [Mode::App, Mode::H, Mode::F, Mode::AppH, Mode::AppF];

    /// The configuration name (`app`, `h`, `f`, `app_h`, `app_f`).
    pub fn name(self) -> &'static str {
        match self {
            Mode::App => "app",
            Mode::H => "h",
            Mode::F => "f",
            Mode::AppH => "app_h",
            Mode::AppF => "app_f",
        }
    }
}

/// Matcher parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MatcherParams {
    /// Camera every other camera is matched against.
    pub reference_camera: u32,
    /// Also match every pair of non-reference cameras.
    pub all_pairs: bool,
    /// Which affinity the association uses.
    pub mode: Mode,
    /// Length of the trailing window, frames.
    pub window_frames: u32,
    /// Re-run the association every this many frames.
    pub every_frames: u32,
    /// Box size (pixels, larger side) at which appearance gets full weight.
    pub lambda_box: f64,
    /// Cost of leaving a track unmatched (dustbin); pairs must cost less.
    pub dustbin_cost: f64,
    /// Co-occurring detections a pair needs.
    pub min_overlap: usize,
    /// Detections of two cameras co-occur when captured this close, ms.
    pub sync_tolerance_ms: f64,
    /// Geometric error at which Ψ_geo saturates at 1, px.
    pub geo_scale_px: f64,
    /// RANSAC inlier threshold of homographies (transfer error), px.
    pub h_threshold_px: f64,
    /// RANSAC inlier threshold of fundamental matrices (Sampson error), px.
    pub f_threshold_px: f64,
    /// RANSAC samples per fit.
    pub ransac_iterations: usize,
    /// Correspondences used per pair at most (evenly subsampled).
    pub max_points_per_pair: usize,
    /// Learn one fundamental matrix per camera pair from accepted matches (F modes).
    pub learn_geometry: bool,
    /// Correspondences needed to fit a pair's geometry.
    pub min_points_geometry: usize,
    /// A confirmed track unmatched this long gets an id of its own, s.
    pub assign_delay_s: f64,
    /// Tracks not seen for this long are forgotten, s.
    pub track_timeout_s: f64,
    /// Observations kept per track.
    pub history_len: usize,
    /// Largest time offset between cameras searched when learning geometry, frames.
    pub max_offset_frames: u32,
    /// An object that was out of every view for at most this long gets its id
    /// back when it reappears close to where a camera last saw it, s (0: off).
    pub reid_window_s: f64,
    /// Distance from that last position a reappearing object may have, px, plus
    /// `reid_gate_px_per_s` for every second it was away.
    pub reid_gate_px: f64,
    /// See `reid_gate_px`, px per second.
    pub reid_gate_px_per_s: f64,
}

impl Default for MatcherParams {
    fn default() -> Self {
        Self {
            reference_camera: 0,
            all_pairs: true,
            // The best of the five modes measured on the default demo.
            mode: Mode::AppF,
            window_frames: 300,
            every_frames: 15,
            lambda_box: 60.0,
            dustbin_cost: 0.5,
            min_overlap: 12,
            sync_tolerance_ms: 20.0,
            geo_scale_px: 10.0,
            h_threshold_px: 6.0,
            f_threshold_px: 3.0,
            ransac_iterations: 120,
            max_points_per_pair: 60,
            learn_geometry: true,
            min_points_geometry: 80,
            assign_delay_s: 1.0,
            track_timeout_s: 2.0,
            history_len: 600,
            max_offset_frames: 6,
            // Off: in a scene where objects leave for good and new ones enter
            // (the demo), a newcomer near an exit would take a gone object's id.
            reid_window_s: 0.0,
            reid_gate_px: 60.0,
            reid_gate_px_per_s: 60.0,
        }
    }
}

impl MatcherParams {
    /// The first value out of range: its key within `[matcher]` and why.
    pub fn validate(&self) -> Result<(), (String, String)> {
        let bad = |k: &str, r: &str| Err((k.to_string(), r.to_string()));
        for (key, v) in [
            ("lambda_box", self.lambda_box),
            ("dustbin_cost", self.dustbin_cost),
            ("sync_tolerance_ms", self.sync_tolerance_ms),
            ("geo_scale_px", self.geo_scale_px),
            ("h_threshold_px", self.h_threshold_px),
            ("f_threshold_px", self.f_threshold_px),
            ("assign_delay_s", self.assign_delay_s),
            ("track_timeout_s", self.track_timeout_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(key, "must be a number > 0");
            }
        }
        for (key, v) in [
            ("reid_window_s", self.reid_window_s),
            ("reid_gate_px", self.reid_gate_px),
            ("reid_gate_px_per_s", self.reid_gate_px_per_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(key, "must be a number >= 0");
            }
        }
        if self.window_frames < 10
            || self.every_frames == 0
            || self.every_frames > self.window_frames
        {
            return bad(
                "window_frames",
                "window_frames must be >= 10 and every_frames in 1..=window_frames",
            );
        }
        if self.min_overlap < 4
            || self.ransac_iterations == 0
            || self.max_points_per_pair < self.min_overlap
        {
            return bad(
                "min_overlap",
                "min_overlap >= 4, ransac_iterations >= 1, max_points_per_pair >= min_overlap",
            );
        }
        if self.history_len < self.window_frames as usize {
            return bad("history_len", "must be >= matcher.window_frames");
        }
        Ok(())
    }
}
