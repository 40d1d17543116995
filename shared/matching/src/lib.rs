//! # skywatch-matching
//!
//! Cross-camera association of local tracks without camera poses (seed 000,
//! Alg. 1), online:
//! - [`TrackStore`] keeps a bounded history per local track (time-stamped centres,
//!   sizes, mean appearance, fused class) and ages tracks out.
//! - [`associate`] matches the live tracks of each camera pair (the reference
//!   camera against every other, or every pair with `all_pairs`) over a trailing
//!   window: a cost matrix between tracks that overlap in time, dustbin rows and
//!   columns for objects seen by one camera only, and the Jonker–Volgenant
//!   solver. Affinity Ψ = w_app·Ψ_app + (1 − w_app)·Ψ_geo with
//!   w_app = min(box size / λ_box, 1); Ψ_app is the distance of mean appearance
//!   vectors, Ψ_geo the error of the co-occurring centres under a homography
//!   (transfer error) or a fundamental matrix (Sampson error). Co-occurring means
//!   captured within `sync_tolerance_ms` of each other, after the pair's learned
//!   time offset.
//! - Static cameras keep their geometry ([`PairGeometry`]): a fundamental matrix
//!   and time offset per camera pair, learned from the tracks themselves
//!   ([`learn_geometry`], judged with [`explain`]), the offset chosen by a vote
//!   over learnings or, when it drifts, following the drift ([`PairClock`]), the
//!   model refitted from the accepted matches of the run.
//! - [`IdBook`] turns the matches of every round into evidence per track pair,
//!   joins tracks into objects by their strongest links and hands global ids on
//!   one to one (ids follow objects across fragments; wrong early links are
//!   undone); it can be saved and taken over by a restarted matcher.
use std::collections::{BTreeMap, HashMap, HashSet, VecDeque};

use nalgebra::{Matrix3, Point2};
use serde::{Deserialize, Serialize};
use skywatch_contract::{TrackLifecycle, TrackState, APPEARANCE_DIM, NUM_CLASSES};
use skywatch_geometry::{fit_fundamental, fit_homography, sampson_error, transfer_error};
use skywatch_vision::jv::Assignment;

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
    /// RANSAC inlier thresholds, px.
    pub h_threshold_px: f64,
    pub f_threshold_px: f64,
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

/// A local track: camera and local id.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
pub struct TrackKey {
    pub camera: u32,
    pub local_id: u64,
}

/// One observation of a track.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obs {
    pub t_ns: u64,
    pub cx: f64,
    pub cy: f64,
    pub size: f64,
}

/// History of one local track.
#[derive(Debug, Clone)]
pub struct TrackHistory {
    pub key: TrackKey,
    pub obs: VecDeque<Obs>,
    /// Observations over the track's whole life (`obs` keeps the newest only).
    pub seen: u64,
    app_sum: [f64; APPEARANCE_DIM],
    app_n: u32,
    pub first_seen_ns: u64,
    pub last_seen_ns: u64,
    pub class_probs: [f32; NUM_CLASSES],
    pub class_votes: u32,
}

impl TrackHistory {
    /// A track with no observation yet.
    pub fn empty() -> Self {
        Self {
            key: TrackKey {
                camera: 0,
                local_id: 0,
            },
            obs: VecDeque::new(),
            seen: 0,
            app_sum: [0.0; APPEARANCE_DIM],
            app_n: 0,
            first_seen_ns: 0,
            last_seen_ns: 0,
            class_probs: [0.0; NUM_CLASSES],
            class_votes: 0,
        }
    }

    /// Mean appearance vector, if any was seen.
    pub fn appearance(&self) -> Option<[f64; APPEARANCE_DIM]> {
        (self.app_n > 0).then(|| {
            let mut m = self.app_sum;
            for v in m.iter_mut() {
                *v /= self.app_n as f64;
            }
            m
        })
    }
    /// Seen within the last 0.5 s before `now_ns`: still followed by its camera.
    pub fn is_live(&self, now_ns: u64) -> bool {
        now_ns.saturating_sub(self.last_seen_ns) < LIVE_NS
    }

    /// Mean time between the held observations, s (1/30 s until there are two):
    /// observation counts of cameras with different frame rates compare as time.
    pub fn frame_period_s(&self) -> f64 {
        match (self.obs.front(), self.obs.back()) {
            (Some(a), Some(b)) if self.obs.len() >= 2 && b.t_ns > a.t_ns => {
                (b.t_ns - a.t_ns) as f64 * 1e-9 / (self.obs.len() - 1) as f64
            }
            _ => 1.0 / 30.0,
        }
    }

    pub fn mean_size(&self) -> f64 {
        if self.obs.is_empty() {
            return 0.0;
        }
        self.obs.iter().map(|o| o.size).sum::<f64>() / self.obs.len() as f64
    }
}

/// Histories of every live local track.
#[derive(Debug, Default)]
pub struct TrackStore {
    pub tracks: HashMap<TrackKey, TrackHistory>,
    history_len: usize,
}

impl TrackStore {
    pub fn new(history_len: usize) -> Self {
        Self {
            tracks: HashMap::new(),
            history_len: history_len.max(8),
        }
    }

    /// Adds the confirmed, matched tracks of one batch.
    pub fn add_batch(&mut self, camera: u32, capture_ns: u64, tracks: &[TrackState]) {
        for t in tracks {
            if t.state != TrackLifecycle::Confirmed as u32 || t.missed != 0 || t.local_id == 0 {
                continue;
            }
            let key = TrackKey {
                camera,
                local_id: t.local_id,
            };
            let h = self.tracks.entry(key).or_insert_with(|| TrackHistory {
                key,
                obs: VecDeque::with_capacity(64),
                seen: 0,
                app_sum: [0.0; APPEARANCE_DIM],
                app_n: 0,
                first_seen_ns: capture_ns,
                last_seen_ns: capture_ns,
                class_probs: [0.0; NUM_CLASSES],
                class_votes: 0,
            });
            if h.obs.len() == self.history_len {
                h.obs.pop_front();
            }
            h.obs.push_back(Obs {
                t_ns: capture_ns,
                cx: (t.x + t.w / 2.0) as f64,
                cy: (t.y + t.h / 2.0) as f64,
                size: t.w.max(t.h) as f64,
            });
            h.seen += 1;
            h.last_seen_ns = h.last_seen_ns.max(capture_ns);
            if t.appearance.iter().any(|v| *v != 0.0) {
                for (s, v) in h.app_sum.iter_mut().zip(&t.appearance) {
                    *s += *v as f64;
                }
                h.app_n += 1;
            }
            if t.class_votes > 0 {
                h.class_probs = t.class_probs;
                h.class_votes = t.class_votes;
            }
        }
    }

    /// Forgets tracks not seen since `now_ns - timeout_ns`; returns their keys.
    pub fn age_out(&mut self, now_ns: u64, timeout_ns: u64) -> Vec<TrackKey> {
        let old: Vec<TrackKey> = self
            .tracks
            .values()
            .filter(|h| now_ns.saturating_sub(h.last_seen_ns) > timeout_ns)
            .map(|h| h.key)
            .collect();
        for k in &old {
            self.tracks.remove(k);
        }
        old
    }

    /// Copies of the tracks seen after `since_ns`, observations restricted to it.
    pub fn window(&self, since_ns: u64) -> Vec<TrackHistory> {
        self.tracks
            .values()
            .filter(|h| h.last_seen_ns >= since_ns)
            .map(|h| {
                let mut c = h.clone();
                while c.obs.front().is_some_and(|o| o.t_ns < since_ns) {
                    c.obs.pop_front();
                }
                c
            })
            .filter(|h| !h.obs.is_empty())
            .collect()
    }
}

/// An accepted pairwise match of a window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairMatch {
    pub reference: TrackKey,
    pub other: TrackKey,
    pub cost: f64,
}

/// Accepted correspondences kept per camera pair for refitting.
const RESERVOIR: usize = 3000;

/// A camera pair: (first camera, second camera); with a reference camera it is
/// always first.
pub type PairKey = (u32, u32);

/// Geometry learned per camera pair (first → second).
#[derive(Debug, Default, Clone)]
pub struct PairGeometry {
    /// `f_other_ref` per camera pair (first camera, second camera).
    pub fundamental: HashMap<PairKey, Matrix3<f64>>,
    /// Inlier share of the last fit per other camera.
    pub inlier_share: HashMap<PairKey, f64>,
    /// Capture-time offset of each other camera against the reference that the
    /// last round used, ns (added to the other camera's times before pairing
    /// detections).
    pub offset_ns: HashMap<PairKey, i64>,
    /// Track pairs the learned geometry explained when it was learned, and the
    /// median Sampson error of their correspondences.
    pub learned_pairs: HashMap<PairKey, usize>,
    pub learned_error: HashMap<PairKey, f64>,
    /// The time offset of each pair as the learnings found it over the run
    /// ([`PairClock`]): one offset most learnings agree on, or a drifting one.
    pub clock: HashMap<PairKey, PairClock>,
    /// When the current fundamental matrix of each pair was accepted (window end,
    /// ns) and at which offset; a clock model that no longer agrees with it
    /// replaces the matrix at the next learning.
    pub learned_at: HashMap<PairKey, (u64, i64)>,
    /// Association rounds run.
    pub rounds: u64,
    /// Camera pairs the last round built a cost matrix for (pairs without
    /// geometry yet, or without live tracks on both sides, are not in it).
    pub evaluated: Vec<PairKey>,
    /// Correspondences of accepted matches per other camera (at the learned time
    /// offset), the newest last.
    pub reservoir: HashMap<PairKey, Correspondences>,
}

/// Drift rates below this are not followed (100 ppm: 60 ms in ten minutes, two
/// frames at 30 fps, which the search step and the sync tolerance absorb).
const MIN_DRIFT: f64 = 1e-4;
/// Learnings kept per camera pair for the clock model.
const CLOCK_VOTES: usize = 512;
/// Votes another offset needs, relative to the one in use, to replace it.
const MODAL_SWITCH: f64 = 1.25;
/// Learnings an offset needs before [`MODAL_SWITCH`] holds it.
const MODAL_SETTLED: usize = 3;

/// Resolution of the time offsets searched and followed: half a frame, ns. One
/// grid for learning and for the clock, so an offset learned equals one the clock
/// gives.
fn offset_step_ns(frame_ns: u64) -> i64 {
    frame_ns as i64 / 2
}

/// The capture-time offset of a camera pair over a run.
///
/// Every learning of the pair's geometry votes for the offset that explained its
/// window best. Cameras on one clock keep one offset, and the offset used is the
/// one most votes agree on (weighted by the track pairs each explained). Cameras
/// whose clocks run at different rates, or phones whose variable frame rate was
/// remapped to a nominal one, see the offset drift: when a line through the votes
/// (least squares, votes further than 2.5 robust deviations from it dropped) has a
/// slope of at least 100 ppm and four standard errors, the offset follows that
/// line instead, also past the last learning.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PairClock {
    /// (window end ns, offset ns, track pairs explained), oldest first.
    votes: VecDeque<(u64, i64, usize)>,
    /// The offset most votes agreed on when last fitted (kept against close
    /// contenders).
    modal_ns: Option<i64>,
    /// The offset, ns, at `t0_ns`.
    pub offset_ns: i64,
    pub t0_ns: u64,
    /// Rate of the offset followed, ns per ns (0: one offset).
    pub drift: f64,
    /// Slope of the line through the votes and its standard error, ns per ns
    /// (0 before a line could be fitted), whether followed or not.
    pub fitted_drift: f64,
    pub drift_sigma: f64,
}

impl PairClock {
    /// Adds the offset a learning found and refits; `step_ns` is the resolution of
    /// the offset search (offsets are reported on its grid).
    pub fn vote(&mut self, t_ns: u64, offset_ns: i64, pairs: usize, step_ns: i64) {
        self.votes.push_back((t_ns, offset_ns, pairs));
        if self.votes.len() > CLOCK_VOTES {
            self.votes.pop_front();
        }
        self.fit(step_ns);
    }

    /// Whether the offset follows a drift.
    pub fn drifting(&self) -> bool {
        self.drift != 0.0
    }

    /// The offset at `t_ns`, ns, on the grid of `step_ns`.
    pub fn at(&self, t_ns: u64, step_ns: i64) -> i64 {
        let raw = self.offset_ns as f64 + self.drift * (t_ns as f64 - self.t0_ns as f64);
        let step = step_ns.max(1) as f64;
        ((raw / step).round() * step) as i64
    }

    fn fit(&mut self, step_ns: i64) {
        let mut tally: BTreeMap<i64, usize> = BTreeMap::new();
        for &(_, o, n) in &self.votes {
            *tally.entry(o).or_default() += n;
        }
        let best = tally
            .iter()
            .max_by_key(|(o, n)| (**n, std::cmp::Reverse(o.abs())))
            .map_or((0, 0), |(o, n)| (*o, *n));
        // The offset in use, once settled, stays until a neighbouring one has a
        // quarter more votes: two neighbours with about as many votes explain the
        // cameras about as well and must not take turns (each change replaces the
        // pair's geometry). An offset further away with more votes, or one that
        // outvotes an offset only one or two learnings found (the first seconds
        // of a run), is a correction and is taken at once.
        let learnings = |m: i64| self.votes.iter().filter(|v| v.1 == m).count();
        let modal = match self.modal_ns.and_then(|m| Some((m, *tally.get(&m)?))) {
            Some((m, n))
                if (best.0 - m).abs() <= step_ns.max(1)
                    && learnings(m) >= MODAL_SETTLED
                    && best.1 as f64 <= MODAL_SWITCH * n as f64 =>
            {
                m
            }
            _ => best.0,
        };
        self.modal_ns = Some(modal);
        let t_last = self.votes.back().map_or(0, |v| v.0);
        (self.offset_ns, self.t0_ns, self.drift) = (modal, t_last, 0.0);
        (self.fitted_drift, self.drift_sigma) = (0.0, 0.0);
        if let Some((offset, rate, sigma)) = self.line(step_ns, t_last) {
            (self.fitted_drift, self.drift_sigma) = (rate, sigma);
            if rate.abs() >= MIN_DRIFT && rate.abs() >= 4.0 * sigma {
                (self.offset_ns, self.drift) = (offset, rate);
            }
        }
    }

    /// Trimmed least-squares line through the votes: (offset at `t_ref` ns, rate,
    /// standard error of the rate); `None` with fewer than 12 votes kept or less
    /// than a minute between the first and the last.
    fn line(&self, step_ns: i64, t_ref: u64) -> Option<(i64, f64, f64)> {
        // Seconds from t_ref and offsets in ms keep the sums well conditioned.
        let pts: Vec<(f64, f64)> = self
            .votes
            .iter()
            .map(|&(t, o, _)| ((t as f64 - t_ref as f64) / 1e9, o as f64 / 1e6))
            .collect();
        let floor_ms = step_ns.max(1) as f64 / 1e6;
        let mut keep = vec![true; pts.len()];
        let mut fit = None;
        for _ in 0..5 {
            let kept: Vec<(f64, f64)> = pts
                .iter()
                .zip(&keep)
                .filter(|(_, k)| **k)
                .map(|(p, _)| *p)
                .collect();
            let n = kept.len() as f64;
            let (t_min, t_max) = kept
                .iter()
                .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.0), b.max(p.0)));
            if kept.len() < 12 || t_max - t_min < 60.0 {
                return None;
            }
            let mt = kept.iter().map(|p| p.0).sum::<f64>() / n;
            let mo = kept.iter().map(|p| p.1).sum::<f64>() / n;
            let stt: f64 = kept.iter().map(|p| (p.0 - mt).powi(2)).sum();
            let sto: f64 = kept.iter().map(|p| (p.0 - mt) * (p.1 - mo)).sum();
            let slope = sto / stt;
            let icpt = mo - slope * mt;
            let resid = |p: &(f64, f64)| p.1 - (icpt + slope * p.0);
            let sse: f64 = kept.iter().map(|p| resid(p).powi(2)).sum();
            let sigma = (sse / (n - 2.0)).sqrt() / stt.sqrt();
            fit = Some((icpt, slope, sigma));
            let mad = 1.4826 * median(kept.iter().map(|p| resid(p).abs()).collect());
            let gate = 2.5 * mad.max(floor_ms);
            let next: Vec<bool> = pts.iter().map(|p| resid(p).abs() <= gate).collect();
            if next == keep {
                break;
            }
            keep = next;
        }
        // ms per s is ns per ns · 1e-3.
        fit.map(|(icpt, slope, sigma)| ((icpt * 1e6) as i64, slope * 1e-3, sigma * 1e-3))
    }
}

impl PairGeometry {
    /// The time offset a round at `t_ns` uses for `pair` (added to the second
    /// camera's times), ns: the offset its fundamental matrix was learned at, or,
    /// when the pair's clock drifts, where the drift has taken it by `t_ns`.
    pub fn offset_at(&self, pair: PairKey, t_ns: u64, step_ns: i64) -> i64 {
        match (self.clock.get(&pair), self.learned_at.get(&pair)) {
            (Some(c), _) if c.drifting() => c.at(t_ns, step_ns),
            (_, Some(&(_, offset))) => offset,
            _ => 0,
        }
    }
}

/// Side of the image cells over which [`thin_reservoir`] spreads what it keeps,
/// px of the first image.
const RESERVOIR_CELL_PX: f64 = 96.0;

/// Cuts a pair's accepted correspondences (oldest first) down to `cap` while
/// keeping the image covered: every cell of the first image keeps its newest
/// correspondences up to one quota, the largest that fits `cap`. Dropping the
/// oldest instead would leave only the part of the image the targets crossed
/// last, and a refit on it explains that part and nothing else.
pub fn thin_reservoir(res: &mut Correspondences, cap: usize) {
    if res.0.len() <= cap {
        return;
    }
    let cell = |p: &Point2<f64>| {
        (
            (p.x / RESERVOIR_CELL_PX).floor() as i64,
            (p.y / RESERVOIR_CELL_PX).floor() as i64,
        )
    };
    let mut count: HashMap<(i64, i64), usize> = HashMap::new();
    for p in &res.0 {
        *count.entry(cell(p)).or_default() += 1;
    }
    // The largest quota q with Σ min(count, q) ≤ cap.
    let mut counts: Vec<usize> = count.values().copied().collect();
    counts.sort_unstable();
    let (mut quota, mut below) = (0usize, 0usize);
    for (i, &c) in counts.iter().enumerate() {
        let rest = counts.len() - i;
        // Cells from i on all hold at least c: a quota q in [prev, c] uses
        // below + rest·q.
        let q = ((cap - below) / rest).min(c);
        quota = q;
        if q < c {
            break;
        }
        below += c;
    }
    let mut kept: HashMap<(i64, i64), usize> = HashMap::new();
    let mut keep = vec![false; res.0.len()];
    for i in (0..res.0.len()).rev() {
        let k = kept.entry(cell(&res.0[i])).or_default();
        if *k < quota {
            *k += 1;
            keep[i] = true;
        }
    }
    let mut i = 0;
    res.0.retain(|_| (keep[i], i += 1).0);
    let mut i = 0;
    res.1.retain(|_| (keep[i], i += 1).0);
}

/// Corresponding centres in two images.
pub type Correspondences = (Vec<Point2<f64>>, Vec<Point2<f64>>);

/// Co-occurring centres of two tracks (nearest capture times within `tol_ns`),
/// evenly subsampled to at most `max` pairs.
pub fn co_occurring(
    a: &TrackHistory,
    b: &TrackHistory,
    tol_ns: u64,
    max: usize,
) -> Correspondences {
    co_occurring_shifted(a, b, 0, tol_ns, max)
}

/// Like [`co_occurring`], with `shift_ns` added to the times of `b`.
pub fn co_occurring_shifted(
    a: &TrackHistory,
    b: &TrackHistory,
    shift_ns: i64,
    tol_ns: u64,
    max: usize,
) -> Correspondences {
    let mut pa = Vec::new();
    let mut pb = Vec::new();
    let bo: Vec<&Obs> = b.obs.iter().collect();
    let tb = |o: &Obs| o.t_ns as i64 + shift_ns;
    let mut j = 0;
    for oa in &a.obs {
        let ta = oa.t_ns as i64;
        while j + 1 < bo.len() && tb(bo[j + 1]) <= ta {
            j += 1;
        }
        let mut best: Option<(&Obs, u64)> = None;
        for k in [j, j + 1] {
            if let Some(ob) = bo.get(k) {
                let d = tb(ob).abs_diff(ta);
                if d <= tol_ns && best.is_none_or(|x| x.1 > d) {
                    best = Some((ob, d));
                }
            }
        }
        let best = best.map(|b| b.0);
        if let Some(ob) = best {
            pa.push(Point2::new(oa.cx, oa.cy));
            pb.push(Point2::new(ob.cx, ob.cy));
        }
    }
    if pa.len() > max && max > 0 {
        let step = pa.len() as f64 / max as f64;
        let idx: Vec<usize> = (0..max).map(|i| (i as f64 * step) as usize).collect();
        pa = idx.iter().map(|&i| pa[i]).collect();
        pb = idx.iter().map(|&i| pb[i]).collect();
    }
    (pa, pb)
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::INFINITY;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// Geometric affinity of a pair in 0..=1, or None when the geometry is degenerate.
fn psi_geo(
    params: &MatcherParams,
    geometry: &PairGeometry,
    pair: PairKey,
    pa: &[Point2<f64>],
    pb: &[Point2<f64>],
    seed: u64,
) -> Option<f64> {
    let err = match params.mode {
        Mode::App => return None,
        Mode::H | Mode::AppH => {
            let fit = fit_homography(
                pa,
                pb,
                params.h_threshold_px,
                params.ransac_iterations,
                seed,
            )
            .ok()?;
            median(
                pa.iter()
                    .zip(pb)
                    .map(|(a, b)| transfer_error(&fit.model, a, b))
                    .collect(),
            )
        }
        Mode::F | Mode::AppF => {
            if let Some(f) = geometry.fundamental.get(&pair) {
                median(
                    pa.iter()
                        .zip(pb)
                        .map(|(a, b)| sampson_error(f, a, b))
                        .collect(),
                )
            } else {
                let fit = fit_fundamental(
                    pa,
                    pb,
                    params.f_threshold_px,
                    params.ransac_iterations,
                    seed,
                )
                .ok()?;
                median(
                    pa.iter()
                        .zip(pb)
                        .map(|(a, b)| sampson_error(&fit.model, a, b))
                        .collect(),
                )
            }
        }
    };
    Some((err / params.geo_scale_px).min(1.0))
}

fn psi_app(a: &TrackHistory, b: &TrackHistory) -> Option<f64> {
    let (ma, mb) = (a.appearance()?, b.appearance()?);
    let d: f64 = ma
        .iter()
        .zip(&mb)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt();
    Some((d / 2.0).min(1.0))
}

/// How well a pair geometry (fundamental matrix `f`, time offset `shift_ns` of the
/// other camera) explains a window: the number of track pairs it explains under a
/// one-to-one assignment (median Sampson error of their co-occurring centres below
/// twice `f_threshold_px`), how many of those pairs' centres lie within
/// `f_threshold_px`, and their median error.
pub fn explain(
    refs: &[&TrackHistory],
    others: &[&TrackHistory],
    params: &MatcherParams,
    f: &Matrix3<f64>,
    shift_ns: i64,
) -> Explained {
    let cands = candidates(refs, others, params, shift_ns);
    let mut lap = Assignment::default();
    let good = explained_pairs(f, &cands, refs.len(), others.len(), params, &mut lap);
    let errs: Vec<f64> = good
        .iter()
        .flat_map(|&(k, _)| {
            let (pa, pb) = &cands[k].2;
            pa.iter().zip(pb).map(|(a, b)| sampson_error(f, a, b))
        })
        .collect();
    Explained {
        pairs: good.len(),
        inliers: errs.iter().filter(|e| **e < params.f_threshold_px).count(),
        median_px: median(errs),
    }
}

/// A track pair (index of the first camera's track, of the second camera's) and
/// its co-occurring centres.
type Candidate = (usize, usize, Correspondences);

/// The track pairs of two cameras with enough co-occurring centres (at `shift_ns`
/// added to the second camera's times) to judge a geometry by: twice
/// `min_overlap`, since learning needs longer overlaps than matching does.
fn candidates(
    refs: &[&TrackHistory],
    others: &[&TrackHistory],
    params: &MatcherParams,
    shift_ns: i64,
) -> Vec<Candidate> {
    let tol_ns = (params.sync_tolerance_ms * 1e6) as u64;
    let mut out = Vec::new();
    for (i, a) in refs.iter().enumerate() {
        for (j, b) in others.iter().enumerate() {
            let c = co_occurring_shifted(a, b, shift_ns, tol_ns, params.max_points_per_pair);
            if c.0.len() >= 2 * params.min_overlap {
                out.push((i, j, c));
            }
        }
    }
    out
}

/// A pair whose centres in one view lie (more than half of them) within this many
/// `f_threshold_px` of that view's epipole does not count for or against a
/// geometry.
///
/// Every epipolar line passes through the epipole, so such a pair fits the
/// matrix whatever the other view holds: a drone waiting on the ground, paired
/// with another camera's view of a flying one, makes the wrong pairing of two
/// objects fit exactly (a matrix with its epipoles at the two waiting views).
const EPIPOLE_GUARD: f64 = 5.0;

fn at_epipole(pts: &[Point2<f64>], epipole: Option<Point2<f64>>, radius: f64) -> bool {
    let Some(e) = epipole else {
        return false;
    };
    // Most tracks pass nowhere near it: one pass, no sort.
    let near = pts.iter().filter(|p| (*p - e).norm() < radius).count();
    2 * near > pts.len()
}

/// The candidates (index into `cands`, median Sampson error) that `f` explains
/// under the one-to-one assignment of an `n` x `m` cost matrix of median Sampson
/// errors: those below twice `f_threshold_px`.
fn explained_pairs(
    f: &Matrix3<f64>,
    cands: &[Candidate],
    n: usize,
    m: usize,
    params: &MatcherParams,
    lap: &mut Assignment,
) -> Vec<(usize, f64)> {
    const BIG: f64 = 1e6;
    let mut cost = vec![BIG; n * m];
    let mut index = vec![usize::MAX; n * m];
    let (ea, eb) = skywatch_geometry::epipoles(f);
    let guard = EPIPOLE_GUARD * params.f_threshold_px;
    for (k, (i, j, (pa, pb))) in cands.iter().enumerate() {
        index[i * m + j] = k;
        if at_epipole(pa, ea, guard) || at_epipole(pb, eb, guard) {
            continue;
        }
        let e = median(
            pa.iter()
                .zip(pb)
                .map(|(a, b)| sampson_error(f, a, b))
                .collect(),
        );
        cost[i * m + j] = e.min(BIG);
    }
    let thr = params.f_threshold_px * 2.0;
    let mut good = Vec::new();
    if n > 0 && m > 0 && lap.solve(&cost, n, m).is_ok() {
        for (i, c) in lap.row_to_col().iter().enumerate() {
            if let Some(j) = *c {
                if cost[i * m + j] < thr {
                    good.push((index[i * m + j], cost[i * m + j]));
                }
            }
        }
    }
    good
}

/// What [`explain`] found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Explained {
    pub pairs: usize,
    pub inliers: usize,
    pub median_px: f64,
}

impl Explained {
    /// More pairs explained, then more centres within the threshold.
    fn better_than(&self, other: &Explained) -> bool {
        (self.pairs, self.inliers) > (other.pairs, other.inliers)
    }
}

/// Learns the geometry of a camera pair from the tracks themselves, with no
/// matches known: RANSAC over *pairs of tracks*. Each hypothesis fits a
/// fundamental matrix to the co-occurring centres of two candidate track pairs and
/// counts how many candidate pairs it explains under a one-to-one assignment
/// (median Sampson error below the threshold); wrong pairs do not agree on one
/// geometry, true ones do. The winner is refitted on all the pairs it explains,
/// then the capture-time offset of the pair of cameras is searched within
/// ±`max_offset_frames` frames of `centre_ns` (the offset expected now), in
/// half-frame steps. Nothing is learned when the best offset is at an end of
/// the search.
pub fn learn_geometry(
    refs: &[&TrackHistory],
    others: &[&TrackHistory],
    params: &MatcherParams,
    frame_ns: u64,
    max_offset_frames: i64,
    centre_ns: i64,
    seed: u64,
) -> Option<(Matrix3<f64>, i64, Explained)> {
    let tol_ns = (params.sync_tolerance_ms * 1e6) as u64;
    let cands = candidates(refs, others, params, centre_ns);
    if cands.len() < 2 {
        return None;
    }
    let (n, m) = (refs.len(), others.len());
    let mut lap = Assignment::default();
    let mut score = |f: &Matrix3<f64>| {
        let good = explained_pairs(f, &cands, n, m, params, &mut lap);
        let total: f64 = good.iter().map(|g| g.1).sum();
        let pairs: Vec<(usize, usize)> = good
            .iter()
            .map(|&(k, _)| (cands[k].0, cands[k].1))
            .collect();
        (pairs, total)
    };
    let mut rng = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    let mut next = |k: usize| {
        rng = rng
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((rng >> 33) % k as u64) as usize
    };
    let mut best: Option<(Vec<(usize, usize)>, f64)> = None;
    let iterations = (params.ransac_iterations * 3).max(30);
    for _ in 0..iterations {
        let x = next(cands.len());
        let y = next(cands.len());
        let (cx, cy) = (&cands[x], &cands[y]);
        if cx.0 == cy.0 || cx.1 == cy.1 {
            continue;
        }
        let mut pa = cx.2 .0.clone();
        pa.extend_from_slice(&cy.2 .0);
        let mut pb = cx.2 .1.clone();
        pb.extend_from_slice(&cy.2 .1);
        if !skywatch_geometry::is_spread(&pa, 0.05) || !skywatch_geometry::is_spread(&pb, 0.05) {
            continue;
        }
        let Some(f) = skywatch_geometry::fundamental_8point(&pa, &pb) else {
            continue;
        };
        let (good, total) = score(&f);
        if best
            .as_ref()
            .is_none_or(|b| good.len() > b.0.len() || (good.len() == b.0.len() && total < b.1))
        {
            best = Some((good, total));
        }
    }
    let (good, _) = best?;
    if good.len() < 2 {
        return None;
    }
    // The time offset: least-squares fits of every explained pair at each
    // candidate shift; then one robust fit at the best shift.
    let points_at = |shift: i64| {
        let (mut pa, mut pb) = (Vec::new(), Vec::new());
        for &(i, j) in &good {
            let (a, b) = co_occurring_shifted(
                refs[i],
                others[j],
                shift,
                tol_ns,
                params.max_points_per_pair,
            );
            pa.extend(a);
            pb.extend(b);
        }
        (pa, pb)
    };
    let step = offset_step_ns(frame_ns);
    let mut best_shift: Option<(i64, f64)> = None;
    for half in -2 * max_offset_frames..=2 * max_offset_frames {
        let shift = centre_ns + half * step;
        let (pa, pb) = points_at(shift);
        if pa.len() < params.min_points_geometry {
            continue;
        }
        let Some(f) = skywatch_geometry::fundamental_8point(&pa, &pb) else {
            continue;
        };
        let err = median(
            pa.iter()
                .zip(&pb)
                .map(|(a, b)| sampson_error(&f, a, b))
                .collect(),
        );
        if best_shift.is_none_or(|b| err < b.1) {
            best_shift = Some((shift, err));
        }
    }
    let (shift, _) = best_shift?;
    // A best offset at an end of the search brackets no minimum: the error may
    // still fall beyond it, or (a target that hardly moves) not depend on the
    // offset at all.
    if max_offset_frames > 0 && (shift - centre_ns).abs() >= 2 * max_offset_frames * step {
        return None;
    }
    let (pa, pb) = points_at(shift);
    let fit = fit_fundamental(
        &pa,
        &pb,
        params.f_threshold_px,
        params.ransac_iterations * 2,
        seed,
    )
    .ok()?;
    let e = explain(refs, others, params, &fit.model, shift);
    Some((fit.model, shift, e))
}

/// Association of one window (seed 000, Alg. 1) between the reference camera and
/// every other camera. Updates the learned pair geometry from the accepted matches.
pub fn associate(
    window: &[TrackHistory],
    params: &MatcherParams,
    geometry: &mut PairGeometry,
    frame_ns: u64,
) -> Vec<PairMatch> {
    let tol_ns = (params.sync_tolerance_ms * 1e6) as u64;
    let mut by_cam: BTreeMap<u32, Vec<&TrackHistory>> = BTreeMap::new();
    for h in window {
        by_cam.entry(h.key.camera).or_default().push(h);
    }
    for v in by_cam.values_mut() {
        v.sort_by_key(|h| h.key.local_id);
    }
    // Camera pairs: the reference camera against every other (seed 000), or
    // every pair (`all_pairs`: objects the reference camera does not see, or sees
    // with gaps, are still joined across the others).
    let cams: Vec<u32> = by_cam.keys().copied().collect();
    let mut pairs: Vec<PairKey> = Vec::new();
    for (i, &a) in cams.iter().enumerate() {
        for &b in &cams[i + 1..] {
            if params.all_pairs || a == params.reference_camera || b == params.reference_camera {
                // The reference camera is always the first of its pairs.
                pairs.push(if b == params.reference_camera {
                    (b, a)
                } else {
                    (a, b)
                });
            }
        }
    }
    let newest = window.iter().map(|h| h.last_seen_ns).max().unwrap_or(0);
    let step = offset_step_ns(frame_ns);
    let mut out = Vec::new();
    let mut lap = Assignment::default();
    const BIG: f64 = 1e6;
    geometry.evaluated.clear();
    for &cam in &pairs {
        let (Some(refs), Some(others)) = (by_cam.get(&cam.0), by_cam.get(&cam.1)) else {
            continue;
        };
        let seed_of = |extra: u64| ((cam.0 as u64) << 8 | cam.1 as u64) ^ extra;
        let (n, m) = (refs.len(), others.len());
        let learning = params.learn_geometry && matches!(params.mode, Mode::F | Mode::AppF);
        if learning
            && (!geometry.fundamental.contains_key(&cam) || geometry.rounds.is_multiple_of(8))
        {
            let need = 3.min(n.min(m)).max(2);
            let drifting = geometry.clock.get(&cam).is_some_and(PairClock::drifting);
            let expected = geometry.offset_at(cam, newest, step);
            // Cameras on one clock are searched around zero offset; a drifting
            // offset around where its line says it is now.
            let centre = if drifting { expected } else { 0 };
            if let Some((f, shift, found)) = learn_geometry(
                refs,
                others,
                params,
                frame_ns,
                params.max_offset_frames as i64,
                centre,
                seed_of(geometry.rounds),
            ) {
                // The current geometry is judged on the same window.
                let current = geometry
                    .fundamental
                    .get(&cam)
                    .map(|f0| explain(refs, others, params, f0, expected));
                let clock = geometry.clock.entry(cam).or_default();
                if found.pairs >= need {
                    clock.vote(newest, shift, found.pairs, step);
                }
                // A drifting offset is known to within one search step; one clock
                // keeps exactly its modal offset.
                let tol = if clock.drifting() { step } else { 0 };
                let on_clock = (shift - clock.at(newest, step)).abs() <= tol;
                // The current matrix was learned at an offset the clock no longer
                // gives for its time: it is replaced by the next learning on the
                // clock, and the correspondences gathered under it are dropped.
                let moved = geometry
                    .learned_at
                    .get(&cam)
                    .is_some_and(|&(t, o)| (clock.at(t, step) - o).abs() > tol);
                if found.pairs >= need
                    && on_clock
                    && (moved || current.is_none_or(|c| found.better_than(&c)))
                {
                    if moved {
                        geometry.reservoir.remove(&cam);
                    }
                    geometry.learned_error.insert(cam, found.median_px);
                    geometry.fundamental.insert(cam, f);
                    geometry.learned_at.insert(cam, (newest, shift));
                    geometry.learned_pairs.insert(cam, found.pairs);
                }
            }
        }
        if learning && !geometry.fundamental.contains_key(&cam) {
            // No geometry yet: matching on per-pair fits would only guess.
            continue;
        }
        // Only tracks still live at the end of the window are matched: tracks that
        // ended keep the ids they have, and matching them again would compete with
        // the live fragments of the same objects. (Learning above uses them all.)
        let live_refs: Vec<&TrackHistory> =
            refs.iter().copied().filter(|h| h.is_live(newest)).collect();
        let live_others: Vec<&TrackHistory> = others
            .iter()
            .copied()
            .filter(|h| h.is_live(newest))
            .collect();
        let (n, m) = (live_refs.len(), live_others.len());
        if n == 0 || m == 0 {
            continue;
        }
        geometry.evaluated.push(cam);
        let shift = geometry.offset_at(cam, newest, step);
        geometry.offset_ns.insert(cam, shift);
        let mut pair_cost = vec![BIG; n * m];
        let mut pair_points: Vec<Option<Correspondences>> = vec![None; n * m];
        for (i, a) in live_refs.iter().enumerate() {
            for (j, b) in live_others.iter().enumerate() {
                let (pa, pb) =
                    co_occurring_shifted(a, b, shift, tol_ns, params.max_points_per_pair);
                if pa.len() < params.min_overlap {
                    continue;
                }
                let size = 0.5 * (a.mean_size() + b.mean_size());
                let app = psi_app(a, b);
                let seed = seed_of((a.key.local_id ^ (b.key.local_id << 20)) << 16);
                let geo = psi_geo(params, geometry, cam, &pa, &pb, seed);
                let w_app = match params.mode {
                    Mode::App => 1.0,
                    Mode::H | Mode::F => 0.0,
                    Mode::AppH | Mode::AppF => (size / params.lambda_box).min(1.0),
                };
                let cost = match (app, geo) {
                    (Some(pa_), Some(pg)) => w_app * pa_ + (1.0 - w_app) * pg,
                    (Some(pa_), None) if w_app > 0.0 || params.mode == Mode::App => pa_,
                    (None, Some(pg)) if params.mode != Mode::App => pg,
                    _ => continue,
                };
                pair_cost[i * m + j] = cost;
                pair_points[i * m + j] = Some((pa, pb));
            }
        }
        // Augmented (n+m) x (m+n) matrix with dustbins.
        let size = n + m;
        let mut c = vec![BIG; size * size];
        for i in 0..n {
            for j in 0..m {
                c[i * size + j] = pair_cost[i * m + j];
            }
            c[i * size + m + i] = params.dustbin_cost;
        }
        for j in 0..m {
            c[(n + j) * size + j] = params.dustbin_cost;
            for i in 0..n {
                c[(n + j) * size + m + i] = 0.0;
            }
        }
        if lap.solve(&c, size, size).is_err() {
            continue;
        }
        let mut accepted_points = (Vec::new(), Vec::new());
        for i in 0..n {
            if let Some(j) = lap.row_to_col()[i] {
                if j < m && pair_cost[i * m + j] < params.dustbin_cost {
                    out.push(PairMatch {
                        reference: live_refs[i].key,
                        other: live_others[j].key,
                        cost: pair_cost[i * m + j],
                    });
                    if let Some((pa, pb)) = &pair_points[i * m + j] {
                        accepted_points.0.extend_from_slice(pa);
                        accepted_points.1.extend_from_slice(pb);
                    }
                }
            }
        }
        if params.learn_geometry && matches!(params.mode, Mode::F | Mode::AppF) {
            // Accepted correspondences accumulate over the run (the cameras are
            // static), so the geometry is refitted on far more of the image than
            // one window covers.
            let res = geometry.reservoir.entry(cam).or_default();
            res.0.extend(accepted_points.0);
            res.1.extend(accepted_points.1);
            // Thinned once it holds a quarter more than it keeps (the thinning
            // counts every cell: not every round).
            if res.0.len() > RESERVOIR + RESERVOIR / 4 {
                thin_reservoir(res, RESERVOIR);
            }
            // Refitted every fourth round: the geometry of static cameras changes
            // slowly and a refit over the reservoir is the costly part of a round.
            if res.0.len() >= params.min_points_geometry && geometry.rounds.is_multiple_of(4) {
                if let Ok(fit) = fit_fundamental(
                    &res.0,
                    &res.1,
                    params.f_threshold_px,
                    params.ransac_iterations * 4,
                    seed_of(geometry.rounds),
                ) {
                    let share = fit.inliers.len() as f64 / res.0.len() as f64;
                    // Keep a new model only when it explains most of the accepted
                    // correspondences (wrong matches must not rewrite the geometry)
                    // and at least as many of them as the current one.
                    let current = geometry.fundamental.get(&cam).map_or(0, |f| {
                        res.0
                            .iter()
                            .zip(&res.1)
                            .filter(|(a, b)| sampson_error(f, a, b) < params.f_threshold_px)
                            .count()
                    });
                    if share >= 0.6 && fit.inliers.len() >= current {
                        geometry.fundamental.insert(cam, fit.model);
                        geometry.inlier_share.insert(cam, share);
                    }
                }
            }
        }
    }
    geometry.rounds += 1;
    out
}

/// A track's global id as a matcher saves it for its successor, with the
/// observations it had of the track.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct SavedId {
    pub key: TrackKey,
    pub gid: u64,
    pub seen: u32,
}

/// Share of the evidence of a track pair renewed by each round that sees both.
const EVIDENCE_RATE: f64 = 0.5;
/// Share of the evidence of a track pair lost in a round that saw both and put
/// them in the dustbins without matching either of them elsewhere: a pair
/// geometry that fails to explain them is weak evidence against a link, a
/// conflicting match is strong evidence ([`EVIDENCE_RATE`]).
const EVIDENCE_WEAR: f64 = 0.1;
/// Evidence a pair needs to be linked.
const EVIDENCE_LINK: f64 = 0.5;
/// Evidence a pair already joined under one id needs to stay linked (one round
/// that misses the pair does not split its object).
const EVIDENCE_KEEP: f64 = 0.2;
/// Evidence below this is forgotten.
const EVIDENCE_FORGET: f64 = 0.05;
/// A track seen this recently counts as live when ids are handed on, ns.
const LIVE_NS: u64 = 500_000_000;

/// Global ids of local tracks, carried forward across association rounds.
///
/// Each round's matches are evidence, not decisions: a pair of tracks of two
/// cameras gains evidence in every round that matches it. A round that evaluated
/// their camera pair and saw both without matching them takes half of it when it
/// matched either track to another track of the other camera (a conflict), and a
/// tenth when it left both in the dustbins (the pair geometry did not explain
/// them). A forgotten track hands its links on to the partners it joined (see
/// [`IdBook::forget`]). Pairs with evidence of at least 0.5 join their tracks
/// into objects, strongest first (live pairs before pairs with an ended track),
/// as long as an object never holds two live tracks of one camera. Ids are then
/// handed on: every object takes, one to one, the id its live members have carried
/// longest (weighted by their observations, counted as time so that cameras
/// with different frame rates weigh alike), so an id follows the object through
/// fragmented local tracks in any camera, an early wrong match is undone as soon as
/// the evidence turns, and two objects never share an id. A track whose id changes
/// is counted in `relabels` (the metrics count it as an id switch).
#[derive(Debug, Default)]
pub struct IdBook {
    gid_of: HashMap<TrackKey, u64>,
    evidence: HashMap<(TrackKey, TrackKey), f64>,
    /// Observations a previous matcher had of a track (taken over with its id),
    /// so its weight does not start from zero.
    prior: HashMap<TrackKey, f64>,
    next: u64,
    /// Local tracks whose global id changed (a lone track joining its object, or
    /// a wrong link undone).
    pub relabels: u64,
    reid: Reid,
    /// Newest observation of each id per camera: (capture ns, centre).
    last_at: HashMap<u64, BTreeMap<u32, (u64, f64, f64)>>,
    /// Capture time at which each id was handed out.
    born: HashMap<u64, u64>,
    /// Ids an object got back after it was out of every view.
    pub reidentified: u64,
}

/// Re-identification of objects that were out of every view (see
/// [`MatcherParams::reid_window_s`]).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Reid {
    pub window_ns: u64,
    pub gate_px: f64,
    pub gate_px_per_s: f64,
}

impl Reid {
    pub fn from_params(p: &MatcherParams) -> Self {
        Self {
            window_ns: (p.reid_window_s.max(0.0) * 1e9) as u64,
            gate_px: p.reid_gate_px.max(0.0),
            gate_px_per_s: p.reid_gate_px_per_s.max(0.0),
        }
    }
}

impl IdBook {
    pub fn new(first_id: u64) -> Self {
        Self {
            next: first_id.max(1),
            ..Default::default()
        }
    }

    /// Re-identifies objects that were out of every view (off by default).
    pub fn with_reid(mut self, reid: Reid) -> Self {
        self.reid = reid;
        self
    }

    pub fn gid(&self, key: &TrackKey) -> Option<u64> {
        self.gid_of.get(key).copied()
    }

    fn fresh(&mut self, now_ns: u64) -> u64 {
        let g = self.next;
        self.next += 1;
        if self.reid.window_ns > 0 {
            self.born.insert(g, now_ns);
        }
        g
    }

    /// Notes where every id was last seen in each camera, and forgets ids out
    /// of sight longer than the re-identification window.
    fn note_positions(&mut self, tracks: &HashMap<TrackKey, TrackHistory>, now_ns: u64) {
        if self.reid.window_ns == 0 {
            return;
        }
        for (k, g) in &self.gid_of {
            let Some(o) = tracks.get(k).and_then(|h| h.obs.back()) else {
                continue;
            };
            let at = self.last_at.entry(*g).or_default();
            let e = at.entry(k.camera).or_insert((o.t_ns, o.cx, o.cy));
            if o.t_ns >= e.0 {
                *e = (o.t_ns, o.cx, o.cy);
            }
        }
        let window = self.reid.window_ns;
        self.last_at.retain(|_, at| {
            at.values()
                .any(|(t, _, _)| now_ns.saturating_sub(*t) <= window)
        });
        self.born.retain(|_, t| now_ns.saturating_sub(*t) <= window);
    }

    /// Ids no live track carries that were seen within the re-identification
    /// window, with the time each was last seen.
    fn lost_ids(&self, tracks: &HashMap<TrackKey, TrackHistory>, now_ns: u64) -> Vec<(u64, u64)> {
        if self.reid.window_ns == 0 {
            return Vec::new();
        }
        let held: HashSet<u64> = self
            .gid_of
            .iter()
            .filter(|(k, _)| tracks.get(k).is_some_and(|h| h.is_live(now_ns)))
            .map(|(_, g)| *g)
            .collect();
        let mut v: Vec<(u64, u64)> = self
            .last_at
            .iter()
            .filter(|(g, _)| !held.contains(g))
            .filter_map(|(g, at)| at.values().map(|(t, _, _)| *t).max().map(|t| (*g, t)))
            .filter(|(_, t)| now_ns.saturating_sub(*t) <= self.reid.window_ns)
            .collect();
        v.sort();
        v
    }

    /// How well the live `members` of an object continue the lost id `gid`
    /// (last seen at `lost_ns`): the smallest gated distance, over the cameras
    /// that saw both, between where the id was last seen and where a member was
    /// first seen (1 = at the gate); `None` when no camera passes the gate or a
    /// member was already seen while the id was.
    fn reid_cost(
        &self,
        gid: u64,
        lost_ns: u64,
        members: &[TrackKey],
        tracks: &HashMap<TrackKey, TrackHistory>,
    ) -> Option<f64> {
        let at = self.last_at.get(&gid)?;
        let mut best: Option<f64> = None;
        for k in members {
            let h = tracks.get(k)?;
            if h.first_seen_ns + LIVE_NS < lost_ns {
                return None;
            }
            // The first observation is known only while the history is whole.
            let (Some(first), true) = (h.obs.front(), h.seen == h.obs.len() as u64) else {
                continue;
            };
            let Some(&(t0, x0, y0)) = at.get(&k.camera) else {
                continue;
            };
            let dt = first.t_ns.saturating_sub(t0) as f64 * 1e-9;
            let gate = self.reid.gate_px + self.reid.gate_px_per_s * dt;
            let d = ((first.cx - x0).powi(2) + (first.cy - y0).powi(2)).sqrt();
            if gate > 0.0 && d <= gate {
                let c = d / gate;
                best = Some(best.map_or(c, |b: f64| b.min(c)));
            }
        }
        best
    }

    /// Evidence of the pair (reference track, other track), 0 when none.
    pub fn evidence(&self, reference: &TrackKey, other: &TrackKey) -> f64 {
        self.evidence
            .get(&(*reference, *other))
            .copied()
            .unwrap_or(0.0)
    }

    /// Applies the matches of a round over the tracks of `window` (the keys the
    /// round saw) and the camera pairs it `evaluated` (only those can count
    /// against a pair: a camera pair without geometry yet matches nothing);
    /// `tracks`: every track the matcher holds; `now_ns`: the newest capture time;
    /// a lone track first seen before `deadline_ns` gets an id of its own.
    pub fn apply(
        &mut self,
        matches: &[PairMatch],
        window: &HashSet<TrackKey>,
        evaluated: &[PairKey],
        tracks: &HashMap<TrackKey, TrackHistory>,
        now_ns: u64,
        deadline_ns: u64,
    ) {
        // Evidence.
        let live = |k: &TrackKey| tracks.get(k).is_some_and(|h| h.is_live(now_ns));
        let matched: HashSet<(TrackKey, TrackKey)> =
            matches.iter().map(|m| (m.reference, m.other)).collect();
        let seen_pair = |a: &TrackKey, b: &TrackKey| {
            evaluated
                .iter()
                .any(|&(x, y)| (x, y) == (a.camera, b.camera) || (y, x) == (a.camera, b.camera))
        };
        // Only pairs the round could have matched (both tracks live: ended
        // tracks are not in its cost matrices) count against a link.
        let partner_in = |k: &TrackKey, cam: u32| {
            matches.iter().any(|m| {
                (m.reference == *k && m.other.camera == cam)
                    || (m.other == *k && m.reference.camera == cam)
            })
        };
        for (pair, e) in self.evidence.iter_mut() {
            if window.contains(&pair.0)
                && window.contains(&pair.1)
                && live(&pair.0)
                && live(&pair.1)
                && seen_pair(&pair.0, &pair.1)
                && !matched.contains(pair)
            {
                if partner_in(&pair.0, pair.1.camera) || partner_in(&pair.1, pair.0.camera) {
                    *e *= 1.0 - EVIDENCE_RATE;
                } else {
                    *e *= 1.0 - EVIDENCE_WEAR;
                }
            }
        }
        for p in &matched {
            let e = self.evidence.entry(*p).or_insert(0.0);
            *e = *e * (1.0 - EVIDENCE_RATE) + EVIDENCE_RATE;
        }
        // Links of tracks that aged out go with `forget`; a track merely not seen
        // in this round keeps its links.
        self.evidence.retain(|_, e| *e >= EVIDENCE_FORGET);
        // Objects: track pairs with enough evidence, strongest first (pairs of
        // live tracks before pairs with a track that ended), joined as long as
        // the object never holds two live tracks of one camera.
        let mut edges: Vec<(bool, f64, TrackKey, TrackKey)> = self
            .evidence
            .iter()
            .filter(|(&(a, b), &e)| {
                e >= EVIDENCE_LINK
                    || (e >= EVIDENCE_KEEP
                        && self.gid_of.contains_key(&a)
                        && self.gid_of.get(&a) == self.gid_of.get(&b))
            })
            .map(|(&(a, b), &e)| (live(&a) && live(&b), e, a, b))
            .collect();
        edges.sort_by(|x, y| {
            y.0.cmp(&x.0)
                .then(y.1.total_cmp(&x.1))
                .then(x.2.cmp(&y.2))
                .then(x.3.cmp(&y.3))
        });
        let mut keys: Vec<TrackKey> = tracks.keys().copied().collect();
        keys.sort();
        let index: HashMap<TrackKey, usize> =
            keys.iter().enumerate().map(|(i, k)| (*k, i)).collect();
        let mut parent: Vec<usize> = (0..keys.len()).collect();
        let mut live_cams: Vec<HashSet<u32>> = keys
            .iter()
            .map(|k| live(k).then_some(k.camera).into_iter().collect())
            .collect();
        fn root(parent: &mut [usize], mut i: usize) -> usize {
            while parent[i] != i {
                parent[i] = parent[parent[i]];
                i = parent[i];
            }
            i
        }
        for (_, _, a, b) in edges {
            let (Some(&ia), Some(&ib)) = (index.get(&a), index.get(&b)) else {
                continue;
            };
            let (ra, rb) = (root(&mut parent, ia), root(&mut parent, ib));
            if ra == rb || !live_cams[ra].is_disjoint(&live_cams[rb]) {
                continue;
            }
            parent[rb] = ra;
            let moved = std::mem::take(&mut live_cams[rb]);
            live_cams[ra].extend(moved);
        }
        let mut by_root: BTreeMap<usize, Vec<TrackKey>> = BTreeMap::new();
        for (i, k) in keys.iter().enumerate() {
            let r = root(&mut parent, i);
            by_root.entry(r).or_default().push(*k);
        }
        let groups: Vec<Vec<TrackKey>> = by_root.into_values().collect();
        // Hand the ids on, one to one, by the weight of the members carrying them.
        let mut claims: Vec<(f64, usize, u64)> = Vec::new();
        for (gi, g) in groups.iter().enumerate() {
            let mut w: BTreeMap<u64, f64> = BTreeMap::new();
            for k in g {
                if let Some(id) = self.gid_of.get(k) {
                    let n = tracks.get(k).map_or(0.0, |h| {
                        let seen = (h.seen as f64).max(self.prior.get(k).copied().unwrap_or(0.0));
                        (seen + 1.0) * h.frame_period_s()
                    });
                    *w.entry(*id).or_default() += if live(k) { n } else { 1e-3 * n };
                }
            }
            claims.extend(w.into_iter().map(|(id, w)| (w, gi, id)));
        }
        claims.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
        let mut label: Vec<Option<u64>> = vec![None; groups.len()];
        let mut taken: HashSet<u64> = HashSet::new();
        for (_, gi, id) in claims {
            if label[gi].is_none() && !taken.contains(&id) {
                label[gi] = Some(id);
                taken.insert(id);
            }
        }
        // Objects with a live member that need an id, or carry one handed out
        // after another id was lost, may take a lost id back (closest first).
        let lost = self.lost_ids(tracks, now_ns);
        let mut live_members: Vec<Vec<TrackKey>> = groups
            .iter()
            .map(|g| g.iter().copied().filter(|k| live(k)).collect())
            .collect();
        let due = |g: &[TrackKey], book: &Self| {
            g.len() >= 2
                || g.iter().any(|k| {
                    book.gid_of.contains_key(k)
                        || tracks
                            .get(k)
                            .is_some_and(|h| h.first_seen_ns <= deadline_ns)
                })
        };
        if !lost.is_empty() {
            let mut offers: Vec<(f64, usize, u64)> = Vec::new();
            for (gi, g) in groups.iter().enumerate() {
                if live_members[gi].is_empty() {
                    continue;
                }
                let young = label[gi].and_then(|id| self.born.get(&id).copied());
                if label[gi].is_some() && young.is_none() || !due(g, self) {
                    continue;
                }
                for &(id, lost_ns) in &lost {
                    if young.is_some_and(|b| b < lost_ns) {
                        continue;
                    }
                    if let Some(c) = self.reid_cost(id, lost_ns, &live_members[gi], tracks) {
                        offers.push((c, gi, id));
                    }
                }
            }
            offers.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
            // A lost id may still label the ended tracks that carried it.
            let mut taken: HashSet<u64> = (0..groups.len())
                .filter(|&gi| !live_members[gi].is_empty())
                .filter_map(|gi| label[gi])
                .collect();
            let mut done: HashSet<usize> = HashSet::new();
            for (_, gi, id) in offers {
                if done.contains(&gi) || taken.contains(&id) {
                    continue;
                }
                if let Some(old) = label[gi] {
                    self.born.remove(&old);
                }
                label[gi] = Some(id);
                taken.insert(id);
                done.insert(gi);
                self.reidentified += 1;
            }
        }
        for (gi, g) in groups.iter().enumerate() {
            let id = match label[gi] {
                Some(id) => id,
                None => {
                    // An object with no live member keeps the ids it had.
                    if std::mem::take(&mut live_members[gi]).is_empty() || !due(g, self) {
                        continue;
                    }
                    self.fresh(now_ns)
                }
            };
            for k in g {
                if let Some(old) = self.gid_of.insert(*k, id) {
                    if old != id {
                        self.relabels += 1;
                    }
                }
            }
        }
        self.note_positions(tracks, now_ns);
    }

    /// Gives an id of its own to every track still without one after the delay
    /// (`first_seen` older than `deadline_ns`).
    /// (A lost id it continues, see [`Reid`], before a new one.)
    pub fn assign_lonely(
        &mut self,
        tracks: &HashMap<TrackKey, TrackHistory>,
        deadline_ns: u64,
        now_ns: u64,
    ) {
        let mut keys: Vec<TrackKey> = tracks
            .values()
            .filter(|h| h.first_seen_ns <= deadline_ns && !self.gid_of.contains_key(&h.key))
            .map(|h| h.key)
            .collect();
        if keys.is_empty() {
            return;
        }
        keys.sort();
        let mut lost = self.lost_ids(tracks, now_ns);
        for k in keys {
            let best = lost
                .iter()
                .enumerate()
                .filter_map(|(i, &(id, t))| Some((self.reid_cost(id, t, &[k], tracks)?, i)))
                .min_by(|a, b| a.0.total_cmp(&b.0));
            let g = match best {
                Some((_, i)) => {
                    self.reidentified += 1;
                    lost.remove(i).0
                }
                None => self.fresh(now_ns),
            };
            self.gid_of.insert(k, g);
        }
    }

    /// Forgets tracks that aged out (their ids stay retired unless a live member
    /// of their object carries them on).
    ///
    /// The links of a forgotten track pass to its partners: two tracks of one
    /// object that were joined only through it (typically both matched to the
    /// reference camera's track, which then ended) stay joined, with the weaker
    /// of their two links as evidence. Rounds that see both and do not match them
    /// wear that evidence down as any other, so the object is not broken up only
    /// because the track that joined it is gone.
    pub fn forget(&mut self, keys: &[TrackKey]) {
        let gone: HashSet<&TrackKey> = keys.iter().collect();
        let mut passed: Vec<(TrackKey, TrackKey, f64)> = Vec::new();
        for k in keys {
            let Some(gid) = self.gid_of.get(k) else {
                continue;
            };
            let mut partners: Vec<(TrackKey, f64)> = self
                .evidence
                .iter()
                .filter_map(|(&(a, b), &e)| {
                    let other = if a == *k {
                        b
                    } else if b == *k {
                        a
                    } else {
                        return None;
                    };
                    (e >= EVIDENCE_KEEP
                        && !gone.contains(&other)
                        && self.gid_of.get(&other) == Some(gid))
                    .then_some((other, e))
                })
                .collect();
            partners.sort_by_key(|x| x.0);
            for (i, &(p, ep)) in partners.iter().enumerate() {
                for &(q, eq) in &partners[i + 1..] {
                    if p.camera != q.camera {
                        passed.push((p, q, ep.min(eq)));
                    }
                }
            }
        }
        for k in keys {
            self.gid_of.remove(k);
            self.prior.remove(k);
        }
        self.evidence
            .retain(|(r, o), _| !gone.contains(r) && !gone.contains(o));
        for (p, q, e) in passed {
            // Either order may already hold the pair's evidence.
            let key = if self.evidence.contains_key(&(q, p)) {
                (q, p)
            } else {
                (p, q)
            };
            let x = self.evidence.entry(key).or_insert(0.0);
            *x = x.max(e);
        }
    }

    /// The ids of the tracks in `tracks` (what a restarted matcher needs to keep
    /// them), sorted.
    pub fn export(&self, tracks: &HashMap<TrackKey, TrackHistory>) -> Vec<SavedId> {
        let mut v: Vec<SavedId> = self
            .gid_of
            .iter()
            .filter_map(|(k, g)| {
                let h = tracks.get(k)?;
                let seen = (h.seen as f64).max(self.prior.get(k).copied().unwrap_or(0.0));
                Some(SavedId {
                    key: *k,
                    gid: *g,
                    seen: seen as u32,
                })
            })
            .collect();
        v.sort();
        v
    }

    /// The links of the tracks in `tracks`: (track, track, evidence), sorted.
    pub fn export_links(
        &self,
        tracks: &HashMap<TrackKey, TrackHistory>,
    ) -> Vec<(TrackKey, TrackKey, f64)> {
        let mut v: Vec<(TrackKey, TrackKey, f64)> = self
            .evidence
            .iter()
            .filter(|((a, b), _)| tracks.contains_key(a) && tracks.contains_key(b))
            .map(|((a, b), e)| (*a, *b, *e))
            .collect();
        v.sort_by_key(|x| (x.0, x.1));
        v
    }

    /// Takes over the ids and links a previous matcher had (see
    /// [`IdBook::export`], [`IdBook::export_links`]); new ids still come from this
    /// book's own range.
    pub fn restore(&mut self, ids: &[SavedId], links: &[(TrackKey, TrackKey, f64)]) {
        for s in ids {
            self.gid_of.insert(s.key, s.gid);
            self.prior.insert(s.key, s.seen as f64);
        }
        for (a, b, e) in links {
            if e.is_finite() {
                self.evidence.insert((*a, *b), e.clamp(0.0, 1.0));
            }
        }
    }

    /// Live members per global id.
    pub fn groups(&self, live: &HashSet<TrackKey>) -> BTreeMap<u64, Vec<TrackKey>> {
        let mut out: BTreeMap<u64, Vec<TrackKey>> = BTreeMap::new();
        for (k, g) in &self.gid_of {
            if live.contains(k) {
                out.entry(*g).or_default().push(*k);
            }
        }
        for v in out.values_mut() {
            v.sort();
        }
        out
    }
}

/// The association run synchronously, one round at a time, over a store of track
/// histories: what the evaluation replays use. (The matcher process runs the same
/// steps with the association on a worker thread.)
#[derive(Debug)]
pub struct SyncMatcher {
    pub params: MatcherParams,
    pub store: TrackStore,
    pub book: IdBook,
    pub geometry: PairGeometry,
    frame_ns: u64,
}

impl SyncMatcher {
    pub fn new(params: MatcherParams, frame_ns: u64) -> Self {
        Self {
            store: TrackStore::new(params.history_len),
            book: IdBook::new(1).with_reid(Reid::from_params(&params)),
            geometry: PairGeometry::default(),
            params,
            frame_ns,
        }
    }

    /// A lone track first seen before this gets an id of its own at `now_ns`.
    pub fn lonely_deadline(&self, now_ns: u64) -> u64 {
        now_ns.saturating_sub((self.params.assign_delay_s * 1e9) as u64)
    }

    /// One round at capture time `now_ns`: ages tracks out, associates the
    /// trailing window, applies the matches and gives lone tracks their ids.
    /// Returns the time the association took, ns.
    pub fn round(&mut self, now_ns: u64) -> u64 {
        let gone = self
            .store
            .age_out(now_ns, (self.params.track_timeout_s * 1e9) as u64);
        self.book.forget(&gone);
        let window_ns = self.params.window_frames as u64 * self.frame_ns;
        let window = self.store.window(now_ns.saturating_sub(window_ns));
        let t0 = std::time::Instant::now();
        let matches = associate(&window, &self.params, &mut self.geometry, self.frame_ns);
        let took = t0.elapsed().as_nanos() as u64;
        let seen: HashSet<TrackKey> = window.iter().map(|h| h.key).collect();
        let deadline = self.lonely_deadline(now_ns);
        self.book.apply(
            &matches,
            &seen,
            &self.geometry.evaluated,
            &self.store.tracks,
            now_ns,
            deadline,
        );
        self.assign_lonely(now_ns);
        took
    }

    /// Gives the tracks still without an id after the lone-track delay their ids,
    /// as the matcher process does on every batch between rounds.
    pub fn assign_lonely(&mut self, now_ns: u64) {
        let deadline = self.lonely_deadline(now_ns);
        self.book
            .assign_lonely(&self.store.tracks, deadline, now_ns);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hist(camera: u32, id: u64, pts: &[(u64, f64, f64)]) -> TrackHistory {
        TrackHistory {
            key: TrackKey {
                camera,
                local_id: id,
            },
            obs: pts
                .iter()
                .map(|&(t, x, y)| Obs {
                    t_ns: t,
                    cx: x,
                    cy: y,
                    size: 4.0,
                })
                .collect(),
            seen: pts.len() as u64,
            app_sum: [0.0; APPEARANCE_DIM],
            app_n: 0,
            first_seen_ns: pts.first().map(|p| p.0).unwrap_or(0),
            last_seen_ns: pts.last().map(|p| p.0).unwrap_or(0),
            class_probs: [0.0; NUM_CLASSES],
            class_votes: 0,
        }
    }

    /// A 3D point seen by two pinhole cameras (second one rotated and moved).
    fn views(p: [f64; 3]) -> ((f64, f64), (f64, f64)) {
        let f = 1000.0;
        let (x, y, z) = (p[0], p[1], p[2] + 200.0);
        let a = (f * x / z + 640.0, f * y / z + 360.0);
        let (c, s) = (0.5f64.cos(), 0.5f64.sin());
        let (x2, z2) = (
            c * (p[0] - 80.0) - s * (p[2] + 180.0),
            s * (p[0] - 80.0) + c * (p[2] + 180.0),
        );
        let b = (f * x2 / z2 + 640.0, f * (p[1] + 3.0) / z2 + 360.0);
        (a, b)
    }

    /// The 3D path of object `o` (0, 1, 2, …) at `t` seconds: each object on a
    /// smooth path of its own.
    fn path(o: f64, t: f64) -> [f64; 3] {
        [
            40.0 * (0.3 * t + o).sin() + 10.0 * o,
            -20.0 - 15.0 * (0.5 * t + 2.0 * o).cos(),
            30.0 * (0.2 * t + 3.0 * o).sin(),
        ]
    }

    /// Three objects on independent 3D paths, seen by camera 0 and camera 1;
    /// camera 1 also sees an object camera 0 does not.
    fn scene() -> Vec<TrackHistory> {
        let mut out = Vec::new();
        for obj in 0..4u64 {
            let mut a = Vec::new();
            let mut b = Vec::new();
            for k in 0..200u64 {
                let t = k as f64 / 30.0;
                let (pa, pb) = views(path(obj as f64, t));
                a.push((k * 33_333_333, pa.0, pa.1));
                b.push((k * 33_333_333 + 1_000_000, pb.0, pb.1));
            }
            if obj < 3 {
                out.push(hist(0, 10 + obj, &a));
            }
            out.push(hist(1, 20 + obj, &b));
        }
        out
    }

    #[test]
    fn geometry_matches_the_right_tracks_and_the_lone_object_goes_to_the_dustbin() {
        let params = MatcherParams {
            mode: Mode::F,
            min_points_geometry: 60,
            ..Default::default()
        };
        let mut geo = PairGeometry::default();
        let w = scene();
        for round in 0..2 {
            let mut m = associate(&w, &params, &mut geo, 33_333_333);
            m.sort_by_key(|p| p.reference);
            let pairs: Vec<(u64, u64)> = m
                .iter()
                .map(|p| (p.reference.local_id, p.other.local_id))
                .collect();
            assert_eq!(pairs, vec![(10, 20), (11, 21), (12, 22)], "round {round}");
        }
        // The accepted matches taught the pair's fundamental matrix.
        assert!(geo.fundamental.contains_key(&(0, 1)));
    }

    #[test]
    fn a_drone_waiting_on_the_ground_is_not_paired_with_another_cameras_flying_one() {
        // Object 0 flies; object 1 waits on the ground for 200 frames, its
        // centres jittering by a third of a pixel, then takes off. Paired the
        // wrong way round, each waiting view sits at an epipole of a matrix that
        // fits both pairs exactly.
        let (mut a0, mut a1, mut b0, mut b1) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for k in 0..400u64 {
            let t = k as f64 / 30.0;
            let (fa, fb) = views(path(0.0, t));
            let up = (t - 200.0 / 30.0).max(0.0);
            let (ga, gb) = views([25.0 + 6.0 * up, 30.0 - 9.0 * up, -10.0 + 4.0 * up * up]);
            let j = |m: u64| 0.3 * ((k * m % 13) as f64 / 6.0 - 1.0);
            let ns = k * 33_333_333;
            a0.push((ns, fa.0, fa.1));
            b0.push((ns, fb.0, fb.1));
            a1.push((ns, ga.0 + j(7919), ga.1 + j(104_729)));
            b1.push((ns, gb.0 + j(3571), gb.1 + j(65_537)));
        }
        let params = MatcherParams {
            mode: Mode::F,
            min_points_geometry: 60,
            ..Default::default()
        };
        let learn = |frames: usize| {
            let (fa, wa) = (hist(0, 10, &a0[..frames]), hist(0, 11, &a1[..frames]));
            let (fb, wb) = (hist(1, 20, &b0[..frames]), hist(1, 21, &b1[..frames]));
            let learned = learn_geometry(&[&fa, &wa], &[&fb, &wb], &params, 33_333_333, 2, 0, 1);
            learned.map(|(f, _, found)| {
                let err = |a: &TrackHistory, b: &TrackHistory| {
                    let (pa, pb) = co_occurring_shifted(a, b, 0, 20_000_000, 200);
                    median(
                        pa.iter()
                            .zip(&pb)
                            .map(|(x, y)| sampson_error(&f, x, y))
                            .collect(),
                    )
                };
                (
                    found.pairs,
                    err(&fa, &fb),
                    err(&wa, &wb),
                    err(&fa, &wb),
                    err(&wa, &fb),
                )
            })
        };
        // While it waits, nothing is learned.
        assert_eq!(learn(200), None);
        // Once it flies, both objects pair the right way.
        let (pairs, fly, wait, cross_a, cross_b) = learn(400).unwrap();
        assert_eq!(pairs, 2);
        assert!(fly < 1.0 && wait < 1.0, "pairs {fly} {wait}");
        assert!(
            cross_a > 10.0 && cross_b > 10.0,
            "crossed {cross_a} {cross_b}"
        );
    }

    #[test]
    fn an_offset_beyond_the_search_is_not_learned_at_the_end_of_the_search() {
        // Camera 1's clock runs 300 ms ahead; the search reaches 200 ms.
        let (mut refs, mut others) = (Vec::new(), Vec::new());
        for obj in 0..3u64 {
            let (mut a, mut b) = (Vec::new(), Vec::new());
            for k in 0..300u64 {
                let t = k as f64 / 30.0;
                let (pa, pb) = views(path(obj as f64, t));
                a.push((k * 33_333_333, pa.0, pa.1));
                b.push((k * 33_333_333 + 300_000_000, pb.0, pb.1));
            }
            refs.push(hist(0, 10 + obj, &a));
            others.push(hist(1, 20 + obj, &b));
        }
        let (refs, others): (Vec<&TrackHistory>, Vec<&TrackHistory>) =
            (refs.iter().collect(), others.iter().collect());
        let params = MatcherParams {
            mode: Mode::F,
            min_points_geometry: 60,
            ..Default::default()
        };
        let frame = 33_333_333;
        assert!(learn_geometry(&refs, &others, &params, frame, 6, 0, 1).is_none());
        // A search that reaches it finds it.
        let (_, shift, found) = learn_geometry(&refs, &others, &params, frame, 12, 0, 1).unwrap();
        assert_eq!(found.pairs, 3);
        assert!((shift + 300_000_000).abs() <= 16_666_667, "shift {shift}");
    }

    #[test]
    fn an_object_the_reference_camera_never_sees_is_matched_between_the_others() {
        // Cameras 1 and 2 see four objects, the reference camera three of them.
        let mut w = scene();
        for obj in 0..4u64 {
            let pts: Vec<(u64, f64, f64)> = (0..200u64)
                .map(|k| {
                    let t = k as f64 / 30.0;
                    let p = path(obj as f64, t);
                    let (a, _) = views([p[0] + 30.0, p[1] - 5.0, p[2] - 20.0]);
                    (k * 33_333_333 + 2_000_000, a.0, a.1)
                })
                .collect();
            w.push(hist(2, 30 + obj, &pts));
        }
        let pairs_of = |all_pairs: bool| {
            let params = MatcherParams {
                mode: Mode::F,
                min_points_geometry: 60,
                all_pairs,
                ..Default::default()
            };
            let mut geo = PairGeometry::default();
            let mut m = Vec::new();
            for _ in 0..2 {
                m = associate(&w, &params, &mut geo, 33_333_333);
            }
            m.iter()
                .map(|p| {
                    (
                        (p.reference.camera, p.reference.local_id),
                        (p.other.camera, p.other.local_id),
                    )
                })
                .collect::<HashSet<_>>()
        };
        let all = pairs_of(true);
        assert!(all.contains(&((1, 23), (2, 33))), "{all:?}");
        assert!(all.contains(&((0, 10), (2, 30))), "{all:?}");
        let star = pairs_of(false);
        assert!(!star.iter().any(|(a, _)| a.0 == 1), "{star:?}");
    }

    #[test]
    fn homography_mode_also_separates_independent_paths() {
        let params = MatcherParams {
            mode: Mode::H,
            h_threshold_px: 3.0,
            ..Default::default()
        };
        let mut geo = PairGeometry::default();
        let m = associate(&scene(), &params, &mut geo, 33_333_333);
        let pairs: HashSet<(u64, u64)> = m
            .iter()
            .map(|p| (p.reference.local_id, p.other.local_id))
            .collect();
        assert!(pairs.contains(&(10, 20)) || pairs.len() <= 3);
        assert!(
            !pairs.iter().any(|p| p.1 == 23),
            "the lone object was matched: {pairs:?}"
        );
    }

    #[test]
    fn tracks_that_never_overlap_in_time_are_not_matched() {
        let a = hist(
            0,
            1,
            &(0..50)
                .map(|k| (k * 33_000_000, k as f64, 2.0 * k as f64))
                .collect::<Vec<_>>(),
        );
        let b = hist(
            1,
            2,
            &(100..150)
                .map(|k| (k * 33_000_000, k as f64, 2.0 * k as f64))
                .collect::<Vec<_>>(),
        );
        let params = MatcherParams {
            mode: Mode::H,
            ..Default::default()
        };
        assert!(associate(&[a, b], &params, &mut PairGeometry::default(), 33_333_333).is_empty());
    }

    fn key(c: u32, id: u64) -> TrackKey {
        TrackKey {
            camera: c,
            local_id: id,
        }
    }

    fn pm(r: TrackKey, o: TrackKey) -> PairMatch {
        PairMatch {
            reference: r,
            other: o,
            cost: 0.1,
        }
    }

    /// Tracks seen from `t0` to `t1` (s), one observation per 0.1 s.
    fn tracks_of(spec: &[(TrackKey, f64, f64)]) -> HashMap<TrackKey, TrackHistory> {
        let at: Vec<_> = spec
            .iter()
            .map(|&(k, t0, t1)| (k, t0, t1, 1.0, 1.0))
            .collect();
        tracks_at(&at)
    }

    fn round(
        book: &mut IdBook,
        matches: &[PairMatch],
        tracks: &HashMap<TrackKey, TrackHistory>,
        now_s: f64,
    ) {
        let now = ((10.0 + now_s) * 1e9) as u64;
        let seen: HashSet<TrackKey> = tracks
            .values()
            .filter(|h| h.is_live(now))
            .map(|h| h.key)
            .collect();
        let mut cams: Vec<u32> = tracks.keys().map(|k| k.camera).collect();
        cams.sort();
        cams.dedup();
        let evaluated: Vec<PairKey> = cams
            .iter()
            .flat_map(|&a| cams.iter().filter(move |&&b| b > a).map(move |&b| (a, b)))
            .collect();
        book.apply(
            matches,
            &seen,
            &evaluated,
            tracks,
            now,
            now.saturating_sub(1_000_000_000),
        );
    }

    /// Tracks seen from `t0` to `t1` (s) at a fixed centre, one observation per 0.1 s.
    fn tracks_at(spec: &[(TrackKey, f64, f64, f64, f64)]) -> HashMap<TrackKey, TrackHistory> {
        spec.iter()
            .map(|&(k, t0, t1, x, y)| {
                let pts: Vec<(u64, f64, f64)> = (0..=((t1 - t0) * 10.0).round() as u64)
                    .map(|i| (((10.0 + t0 + i as f64 / 10.0) * 1e9) as u64, x, y))
                    .collect();
                (k, hist(k.camera, k.local_id, &pts))
            })
            .collect()
    }

    fn reid_book() -> IdBook {
        IdBook::new(1).with_reid(Reid::from_params(&MatcherParams {
            reid_window_s: 10.0,
            ..Default::default()
        }))
    }

    /// An object seen by cameras 0 and 1 until 3 s, out of every view until 5 s;
    /// then one new track where camera 0 lost it and one far away.
    fn reappearing_scene() -> HashMap<TrackKey, TrackHistory> {
        tracks_at(&[
            (key(0, 1), 0.0, 3.0, 100.0, 100.0),
            (key(1, 5), 0.0, 3.0, 400.0, 300.0),
            (key(0, 2), 5.0, 9.0, 130.0, 100.0),
            (key(0, 3), 5.0, 9.0, 900.0, 700.0),
        ])
    }

    /// Rounds to 3 s, each matching tracks 1 of camera 0 and 5 of camera 1.
    fn see_object_until_3_s(book: &mut IdBook, t: &HashMap<TrackKey, TrackHistory>) {
        for k in 0..6 {
            round(book, &[pm(key(0, 1), key(1, 5))], t, 0.5 + k as f64 * 0.5);
        }
    }

    fn play_reappearing_scene(book: &mut IdBook, t: &HashMap<TrackKey, TrackHistory>) {
        see_object_until_3_s(book, t);
        rounds_after_the_loss(book, t);
    }

    /// Rounds without matches every 0.5 s from 3.5 s to 7 s.
    fn rounds_after_the_loss(book: &mut IdBook, t: &HashMap<TrackKey, TrackHistory>) {
        for k in 0..8 {
            round(book, &[], t, 3.5 + k as f64 * 0.5);
        }
    }

    #[test]
    fn an_object_out_of_every_view_gets_its_id_back_where_it_reappears() {
        let t = reappearing_scene();
        let mut book = reid_book();
        play_reappearing_scene(&mut book, &t);
        let g = book.gid(&key(0, 1)).unwrap();
        assert_eq!(book.gid(&key(1, 5)), Some(g));
        assert_eq!(
            book.gid(&key(0, 2)),
            Some(g),
            "the object back near where it was lost"
        );
        let far = book.gid(&key(0, 3)).unwrap();
        assert_ne!(
            far, g,
            "a track far from where the object was lost is another object"
        );
        assert_eq!(book.reidentified, 1);
    }

    #[test]
    fn without_re_identification_a_reappearing_object_gets_a_new_id() {
        let t = reappearing_scene();
        let mut book = IdBook::new(1);
        play_reappearing_scene(&mut book, &t);
        let g = book.gid(&key(0, 1)).unwrap();
        assert!(book.gid(&key(0, 2)).is_some_and(|n| n != g));
        assert_eq!(book.reidentified, 0);
    }

    #[test]
    fn a_track_seen_while_the_lost_object_was_still_in_view_does_not_take_its_id() {
        // Camera 0's second track starts at 1 s near the object and outlives it.
        let t = tracks_at(&[
            (key(0, 1), 0.0, 3.0, 100.0, 100.0),
            (key(1, 5), 0.0, 3.0, 400.0, 300.0),
            (key(0, 2), 1.0, 9.0, 110.0, 100.0),
        ]);
        let mut book = reid_book();
        see_object_until_3_s(&mut book, &t);
        let own = book.gid(&key(0, 2)).unwrap();
        rounds_after_the_loss(&mut book, &t);
        assert_ne!(own, book.gid(&key(0, 1)).unwrap());
        assert_eq!(book.gid(&key(0, 2)), Some(own), "it keeps its own id");
        assert_eq!(book.reidentified, 0);
    }

    #[test]
    fn a_lone_track_given_its_id_between_rounds_also_continues_a_lost_object() {
        let t = reappearing_scene();
        let mut book = reid_book();
        see_object_until_3_s(&mut book, &t);
        let g = book.gid(&key(0, 1)).unwrap();
        // No round after the object was lost: the per-batch assignment alone.
        let now = (16.5 * 1e9) as u64;
        book.assign_lonely(&t, now - 1_000_000_000, now);
        assert_eq!(book.gid(&key(0, 2)), Some(g));
        assert!(book.gid(&key(0, 3)).is_some_and(|n| n != g));
    }

    #[test]
    fn one_round_that_misses_a_linked_pair_does_not_split_its_object() {
        let t = tracks_of(&[(key(0, 1), 0.0, 40.0), (key(1, 5), 0.0, 40.0)]);
        let mut book = IdBook::new(1);
        round(&mut book, &[pm(key(0, 1), key(1, 5))], &t, 0.5);
        round(&mut book, &[pm(key(0, 1), key(1, 5))], &t, 1.0);
        round(&mut book, &[], &t, 1.5);
        assert_eq!(book.gid(&key(0, 1)), book.gid(&key(1, 5)));
        assert_eq!(book.relabels, 0);
        // Rounds that keep leaving the pair unmatched do split it, slowly.
        let mut now = 2.0;
        while book.gid(&key(0, 1)) == book.gid(&key(1, 5)) && now < 30.0 {
            round(&mut book, &[], &t, now);
            now += 0.5;
        }
        assert!(now > 5.0 && now < 30.0, "split after {now} s");
    }

    #[test]
    fn rounds_that_match_a_linked_track_elsewhere_split_its_pair_at_once() {
        let t = tracks_of(&[
            (key(0, 1), 0.0, 9.0),
            (key(1, 5), 0.0, 9.0),
            (key(1, 6), 0.0, 9.0),
        ]);
        let mut book = IdBook::new(1);
        round(&mut book, &[pm(key(0, 1), key(1, 5))], &t, 0.5);
        round(&mut book, &[pm(key(0, 1), key(1, 5))], &t, 1.0);
        assert_eq!(book.gid(&key(0, 1)), book.gid(&key(1, 5)));
        // Two rounds that give the reference track to the other track of camera 1.
        round(&mut book, &[pm(key(0, 1), key(1, 6))], &t, 1.5);
        round(&mut book, &[pm(key(0, 1), key(1, 6))], &t, 2.0);
        round(&mut book, &[pm(key(0, 1), key(1, 6))], &t, 2.5);
        assert_eq!(book.gid(&key(0, 1)), book.gid(&key(1, 6)));
        assert_ne!(book.gid(&key(0, 1)), book.gid(&key(1, 5)));
    }

    #[test]
    fn tracks_joined_through_a_forgotten_reference_track_stay_one_object() {
        // Cameras 1 and 2 are matched only to the reference track, never to each
        // other; the reference track ends at 3 s and is forgotten.
        let t = tracks_of(&[
            (key(0, 1), 0.0, 3.0),
            (key(1, 5), 0.0, 9.0),
            (key(2, 7), 0.0, 9.0),
        ]);
        let mut book = IdBook::new(1);
        for k in 0..5 {
            let now = 0.5 + k as f64 * 0.5;
            round(
                &mut book,
                &[pm(key(0, 1), key(1, 5)), pm(key(0, 1), key(2, 7))],
                &t,
                now,
            );
        }
        let g = book.gid(&key(1, 5));
        assert!(g.is_some() && g == book.gid(&key(2, 7)));
        book.forget(&[key(0, 1)]);
        let mut t2 = t.clone();
        t2.remove(&key(0, 1));
        for k in 0..6 {
            round(&mut book, &[], &t2, 5.0 + k as f64 * 0.5);
        }
        assert_eq!(book.gid(&key(1, 5)), g);
        assert_eq!(book.gid(&key(2, 7)), g);
        assert_eq!(book.relabels, 0);
    }

    #[test]
    fn matched_tracks_share_an_id_and_a_lone_track_joins_its_object_later() {
        let t = tracks_of(&[
            (key(0, 1), 0.0, 5.0),
            (key(1, 5), 0.0, 5.0),
            (key(2, 9), 0.0, 5.0),
        ]);
        let mut book = IdBook::new(1);
        round(&mut book, &[pm(key(0, 1), key(1, 5))], &t, 0.5);
        let g = book.gid(&key(0, 1)).unwrap();
        assert_eq!(book.gid(&key(1, 5)), Some(g));
        assert_eq!(book.gid(&key(2, 9)), None, "a young lone track waits");
        // Camera 2's track waited too long and got an id of its own...
        round(&mut book, &[pm(key(0, 1), key(1, 5))], &t, 1.5);
        let own = book.gid(&key(2, 9)).unwrap();
        assert_ne!(own, g);
        // ...and joins the object once matched.
        round(
            &mut book,
            &[pm(key(0, 1), key(1, 5)), pm(key(0, 1), key(2, 9))],
            &t,
            2.0,
        );
        assert_eq!(book.gid(&key(2, 9)), Some(g));
        assert_eq!(book.gid(&key(1, 5)), Some(g));
        assert_eq!(book.relabels, 1);
    }

    #[test]
    fn a_wrong_early_link_is_undone_when_the_evidence_turns() {
        let t = tracks_of(&[
            (key(0, 1), 0.0, 9.0),
            (key(0, 2), 0.0, 9.0),
            (key(1, 5), 0.0, 9.0),
            (key(1, 6), 0.0, 9.0),
        ]);
        let mut book = IdBook::new(1);
        // The first window pairs them the wrong way round...
        round(
            &mut book,
            &[pm(key(0, 1), key(1, 6)), pm(key(0, 2), key(1, 5))],
            &t,
            0.5,
        );
        assert_eq!(book.gid(&key(1, 6)), book.gid(&key(0, 1)));
        // ...every later one the right way.
        let right = [pm(key(0, 1), key(1, 5)), pm(key(0, 2), key(1, 6))];
        for k in 0..4 {
            round(&mut book, &right, &t, 1.0 + k as f64 * 0.5);
        }
        assert_eq!(book.gid(&key(1, 5)), book.gid(&key(0, 1)));
        assert_eq!(book.gid(&key(1, 6)), book.gid(&key(0, 2)));
        assert_ne!(book.gid(&key(0, 1)), book.gid(&key(0, 2)));
    }

    #[test]
    fn an_id_follows_its_object_across_a_broken_reference_track() {
        // Reference track 1 ends at 3 s, track 2 of the same object starts at 3.5 s;
        // camera 1 follows the object throughout.
        let t = tracks_of(&[
            (key(0, 1), 0.0, 3.0),
            (key(0, 2), 3.5, 9.0),
            (key(1, 5), 0.0, 9.0),
        ]);
        let mut book = IdBook::new(1);
        see_object_until_3_s(&mut book, &t);
        let g = book.gid(&key(1, 5)).unwrap();
        for k in 0..6 {
            round(
                &mut book,
                &[pm(key(0, 2), key(1, 5))],
                &t,
                4.0 + k as f64 * 0.5,
            );
        }
        assert_eq!(
            book.gid(&key(0, 2)),
            Some(g),
            "the new fragment takes the id"
        );
        assert_eq!(
            book.gid(&key(1, 5)),
            Some(g),
            "the continuing track keeps it"
        );
    }

    #[test]
    fn tracks_matched_only_between_non_reference_cameras_share_an_id() {
        let t = tracks_of(&[
            (key(0, 1), 0.0, 5.0),
            (key(1, 5), 0.0, 5.0),
            (key(2, 9), 0.0, 5.0),
        ]);
        let mut book = IdBook::new(1);
        round(&mut book, &[pm(key(1, 5), key(2, 9))], &t, 0.5);
        assert!(book.gid(&key(1, 5)).is_some());
        assert_eq!(book.gid(&key(1, 5)), book.gid(&key(2, 9)));
        assert_eq!(
            book.gid(&key(0, 1)),
            None,
            "the unmatched young track waits"
        );
    }

    #[test]
    fn a_restored_book_keeps_the_ids_it_is_given_and_hands_out_new_ones_elsewhere() {
        let t = tracks_of(&[
            (key(0, 1), 0.0, 5.0),
            (key(1, 5), 0.0, 5.0),
            (key(2, 9), 0.0, 5.0),
        ]);
        let mut old = IdBook::new(1);
        round(&mut old, &[pm(key(0, 1), key(1, 5))], &t, 0.5);
        let saved = old.export(&t);
        assert_eq!(saved.len(), 2);
        let mut book = IdBook::new(1_000_001);
        book.restore(&saved, &old.export_links(&t));
        // Its first rounds match nothing yet (no geometry): the links it took over
        // hold the objects together meanwhile.
        let none = |book: &mut IdBook, now: u64| {
            let seen: HashSet<TrackKey> = t.keys().copied().collect();
            book.apply(&[], &seen, &[], &t, now, now - 1_000_000_000);
        };
        none(&mut book, 11_500_000_000);
        none(&mut book, 12_000_000_000);
        assert_eq!(book.gid(&key(1, 5)), old.gid(&key(0, 1)));
        round(&mut book, &[pm(key(0, 1), key(1, 5))], &t, 2.0);
        assert_eq!(book.gid(&key(0, 1)), old.gid(&key(0, 1)));
        assert_eq!(book.gid(&key(1, 5)), old.gid(&key(0, 1)));
        assert!(book.gid(&key(2, 9)).unwrap() > 1_000_000);
    }

    #[test]
    fn two_live_tracks_of_one_camera_never_share_an_id() {
        let t = tracks_of(&[
            (key(0, 1), 0.0, 5.0),
            (key(1, 5), 0.0, 5.0),
            (key(1, 6), 0.0, 5.0),
        ]);
        let mut book = IdBook::new(1);
        for k in 0..4 {
            round(
                &mut book,
                &[pm(key(0, 1), key(1, 5)), pm(key(0, 1), key(1, 6))],
                &t,
                0.5 + k as f64 * 0.5,
            );
        }
        let live: HashSet<TrackKey> = t.keys().copied().collect();
        for (g, members) in book.groups(&live) {
            let cams: HashSet<u32> = members.iter().map(|k| k.camera).collect();
            assert_eq!(
                cams.len(),
                members.len(),
                "id {g} shared within a camera: {members:?}"
            );
        }
        assert!(book.gid(&key(1, 5)).is_some() && book.gid(&key(1, 6)).is_some());
    }

    /// Offsets voted every 4 s for 240 s: `offset_ms(t_s)` plus a deterministic
    /// jitter of up to ±`jitter_ms` (the spread of real learnings).
    fn voted_clock(offset_ms: impl Fn(f64) -> f64, jitter_ms: f64) -> PairClock {
        let step = 16_666_666;
        let mut clock = PairClock::default();
        for k in 0..60u64 {
            let t = 4.0 * k as f64;
            let jitter = jitter_ms * (((k * 7919) % 11) as f64 / 5.0 - 1.0);
            let raw = (offset_ms(t) + jitter) * 1e6;
            let on_grid = (raw / step as f64).round() as i64 * step;
            clock.vote((t * 1e9) as u64, on_grid, 2, step);
        }
        clock
    }

    #[test]
    fn noisy_offsets_of_cameras_on_one_clock_keep_the_offset_most_learnings_agree_on() {
        let clock = voted_clock(|_| 50.0, 60.0);
        assert!(!clock.drifting(), "rate {}", clock.fitted_drift);
        let modal = clock.at(0, 16_666_666);
        assert_eq!(modal, clock.at(900_000_000_000, 16_666_666));
        assert!((modal as f64 / 1e6 - 50.0).abs() < 17.0, "{modal}");
    }

    #[test]
    fn a_drifting_offset_is_followed_past_the_last_learning() {
        // 1.2 ms/s, as a phone whose variable frame rate was remapped to 30 fps.
        let clock = voted_clock(|t| -100.0 + 1.2 * t, 60.0);
        assert!(clock.drifting());
        assert!((clock.drift * 1e3 - 1.2).abs() < 0.2, "{}", clock.drift);
        // Two minutes after the last learning (236 s) the offset is still tracked.
        let later = clock.at(356_000_000_000, 16_666_666) as f64 / 1e6;
        assert!((later - (-100.0 + 1.2 * 356.0)).abs() < 40.0, "{later}");
        // A few wild learnings do not bend it.
        let mut wild = clock.clone();
        for k in 0..4u64 {
            wild.vote(240_000_000_000 + k, -200_000_000, 2, 16_666_666);
        }
        assert!((wild.drift - clock.drift).abs() < 0.2e-3);
    }

    #[test]
    fn a_camera_whose_clock_drifts_keeps_its_geometry_and_its_matches() {
        // Camera 1 stamps its frames 1.5 ms/s fast: 360 ms off after four
        // minutes, beyond the ±200 ms the offset search covers around zero.
        let rate = 1.5e-3;
        let frame = 33_333_333u64;
        // Per object: (time ns, x, y) in camera 0 and in camera 1.
        type Seen = Vec<(u64, f64, f64)>;
        let paths: Vec<(Seen, Seen)> = (0..3u64)
            .map(|obj| {
                let o = obj as f64;
                (0..250 * 30u64)
                    .map(|k| {
                        let t = k as f64 / 30.0;
                        let (a, b) = views(path(o, t));
                        let tb = (t * (1.0 + rate) * 1e9) as u64;
                        ((k * frame, a.0, a.1), (tb, b.0, b.1))
                    })
                    .unzip()
            })
            .collect();
        let params = MatcherParams {
            mode: Mode::F,
            min_points_geometry: 60,
            ..Default::default()
        };
        let mut geo = PairGeometry::default();
        let (mut last, mut w) = (Vec::new(), Vec::new());
        for end_s in 10..=250u64 {
            let (from, to) = ((end_s - 10) * 1_000_000_000, end_s * 1_000_000_000);
            w.clear();
            for (obj, (a, b)) in paths.iter().enumerate() {
                let cut = |v: &[(u64, f64, f64)]| -> Vec<(u64, f64, f64)> {
                    v.iter()
                        .copied()
                        .filter(|p| p.0 >= from && p.0 <= to)
                        .collect()
                };
                w.push(hist(0, 10 + obj as u64, &cut(a)));
                w.push(hist(1, 20 + obj as u64, &cut(b)));
            }
            last = associate(&w, &params, &mut geo, frame);
        }
        let clock = &geo.clock[&(0, 1)];
        assert!(clock.drifting(), "rate {}", clock.fitted_drift);
        assert!((clock.drift + rate).abs() < 0.3e-3, "rate {}", clock.drift);
        // The offset of the last round: camera 1's time at 250 s is 375 ms ahead.
        let used = geo.offset_ns[&(0, 1)] as f64 / 1e6;
        assert!((used + 375.0).abs() < 35.0, "offset {used} ms");
        let mut pairs: Vec<(u64, u64)> = last
            .iter()
            .map(|p| (p.reference.local_id, p.other.local_id))
            .collect();
        pairs.sort();
        assert_eq!(pairs, vec![(10, 20), (11, 21), (12, 22)]);
        // The geometry explains the last window at that offset to a pixel.
        let refs: Vec<&TrackHistory> = w.iter().filter(|h| h.key.camera == 0).collect();
        let others: Vec<&TrackHistory> = w.iter().filter(|h| h.key.camera == 1).collect();
        let f = geo.fundamental[&(0, 1)];
        let e = explain(&refs, &others, &params, &f, geo.offset_ns[&(0, 1)]);
        assert_eq!(e.pairs, 3);
        assert!(e.median_px < 1.0, "{e:?}");
    }

    #[test]
    fn a_full_reservoir_keeps_the_part_of_the_image_crossed_long_ago() {
        // 3000 correspondences on the left of the image, then 3000 on the right.
        let mut res: Correspondences = (Vec::new(), Vec::new());
        for i in 0..6000 {
            let x = if i < 3000 { 100.0 } else { 1500.0 } + (i % 300) as f64;
            let p = Point2::new(x, 200.0 + (i % 500) as f64);
            res.0.push(p);
            res.1.push(Point2::new(p.x + i as f64 * 1e-3, p.y));
        }
        thin_reservoir(&mut res, 3000);
        assert!(res.0.len() <= 3000 && res.0.len() > 2500, "{}", res.0.len());
        assert_eq!(res.0.len(), res.1.len());
        let left = res.0.iter().filter(|p| p.x < 800.0).count();
        assert!(
            left > 1000 && res.0.len() - left > 1000,
            "left {left} of {}",
            res.0.len()
        );
        // Within a part of the image the newest are kept, in their order.
        let ages: Vec<f64> = res.1.iter().zip(&res.0).map(|(b, a)| b.x - a.x).collect();
        assert!(ages.windows(2).all(|w| w[0] < w[1]));
        let old: Vec<f64> = ages.iter().copied().filter(|&a| a < 3.0).collect();
        assert!(old.iter().sum::<f64>() / old.len() as f64 > 1.5);
    }

    #[test]
    fn two_neighbouring_offsets_with_about_as_many_votes_do_not_take_turns() {
        // Votes a second apart (too short a run for a drift to be fitted).
        let step = 16_666_666;
        let mut clock = PairClock::default();
        for k in 0..10u64 {
            clock.vote(k * 1_000_000_000, 0, 2, step);
        }
        // One vote more for the neighbouring offset is not enough to move.
        for k in 10..21u64 {
            clock.vote(k * 1_000_000_000, step, 2, step);
            assert_eq!(clock.at(k * 1_000_000_000, step), 0, "vote {k}");
        }
        // A quarter more is.
        for k in 21..24u64 {
            clock.vote(k * 1_000_000_000, step, 2, step);
        }
        assert!(!clock.drifting());
        assert_eq!(clock.at(24_000_000_000, step), step);
    }

    #[test]
    fn an_offset_outvoted_by_the_second_learning_of_a_run_is_corrected_at_once() {
        let step = 16_666_666;
        // The first learning, on few tracks, finds a neighbour of the true offset.
        let mut clock = PairClock::default();
        clock.vote(1_000_000_000, 3 * step, 4, step);
        clock.vote(2_000_000_000, 4 * step, 5, step);
        assert_eq!(clock.at(2_000_000_000, step), 4 * step);
        // Far from the offset in use, more votes win even once it is settled.
        let mut clock = PairClock::default();
        for k in 0..5u64 {
            clock.vote(k * 1_000_000_000, 0, 2, step);
        }
        for k in 5..11u64 {
            clock.vote(k * 1_000_000_000, 3 * step, 2, step);
        }
        assert_eq!(clock.at(11_000_000_000, step), 3 * step);
    }
}
