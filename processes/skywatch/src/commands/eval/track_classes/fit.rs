//! Fitting on training videos: the calibration (snapshot and track
//! temperatures, pooling, motion fusion weights), the motion model's penalty,
//! and the folds that judge them.

use skywatch_classify::calibrate::{fit_temperature, fit_track, golden_min, TrackPool};
use skywatch_classify::motion::{self, MotionCues, MotionModel};
use skywatch_classify::{AlertRule, Calibration, ClassBelief};
use skywatch_contract::{ObjectClass, NUM_CLASSES};

use super::score::{score_video, TrackClassCounts};
use super::{Snap, VideoReplay};
use crate::commands::eval::folds::assign_folds;
use crate::datasets::halmstad::class_of;

/// A followed track of a replay: its snapshots, its motion at its end and its
/// true class.
pub struct Followed<'a> {
    pub snaps: &'a [Snap],
    pub end: MotionCues,
    pub class: usize,
}

/// The followed tracks of `videos` that have snapshots.
pub fn followed<'a>(videos: &[&'a VideoReplay]) -> Vec<Followed<'a>> {
    let mut out = Vec::new();
    for v in videos {
        for (g, h, _) in &v.pairs {
            let (Some(c), Some(snaps)) = (v.gt_class.get(g), v.snaps.get(h)) else {
                continue;
            };
            out.push(Followed {
                snaps,
                end: v.cues.get(h).copied().unwrap_or_default(),
                class: *c as usize,
            });
        }
    }
    out
}

/// The motion of every system track of `videos` followed for at least
/// `min_frames` frames, with its class: the ground truth's for a followed
/// track, cloud (clutter) for a false track.
pub fn motion_samples(
    videos: &[VideoReplay],
    min_frames: u32,
) -> Vec<([f32; motion::FEATURES], usize)> {
    let mut out = Vec::new();
    for v in videos {
        for (h, cues) in &v.cues {
            // Only tracks confirmed at some frame (the rows) count.
            if !v.first_frame.contains_key(h) || cues.frames() < min_frames {
                continue;
            }
            let class = match v.pairs.iter().find(|p| p.1 == *h) {
                Some((g, _, _)) => match v.gt_class.get(g) {
                    Some(c) => *c,
                    None => continue,
                },
                None => ObjectClass::Cloud,
            };
            out.push((cues.features(), class as usize));
        }
    }
    out
}

/// The calibration fitted on `videos`: the snapshot temperature on their
/// snapshots, then for each way of pooling the track temperature on their
/// tracks' final beliefs (the pooling with the smaller loss is taken), then,
/// with a motion model, the weight of its fusion (0 when motion does not help
/// on these tracks).
pub fn fit(videos: &[&VideoReplay], motion: Option<&MotionModel>) -> (Calibration, usize) {
    let tracks = followed(videos);
    let snapshots: Vec<([f32; NUM_CLASSES], usize)> = tracks
        .iter()
        .flat_map(|t| t.snaps.iter().map(move |s| (s.probs, t.class)))
        .collect();
    let temperature = fit_temperature(&snapshots);
    let snap = Calibration::with_temperature(temperature);
    let beliefs: Vec<(ClassBelief, usize)> = tracks
        .iter()
        .map(|t| {
            let mut b = ClassBelief::default();
            for s in t.snaps {
                b.add(&snap.applied(s.probs));
            }
            (b, t.class)
        })
        .collect();
    let (mut best, mut best_loss) = (Calibration::default(), f64::INFINITY);
    for pool in [TrackPool::Mean, TrackPool::Log] {
        let (t, loss) = fit_track(&beliefs, pool);
        if loss < best_loss {
            best_loss = loss;
            best = Calibration {
                temperature,
                track_pool: pool,
                track_temperature: t,
                motion: None,
                fitted_on: String::new(),
            };
        }
    }
    if let Some(m) = motion {
        let looks: Vec<[f32; NUM_CLASSES]> =
            beliefs.iter().map(|(b, _)| best.track_probs(b)).collect();
        let loss = |a: f64, w: f64| {
            let mw = MotionModel {
                fusion_weight: w as f32,
                look_weight: a as f32,
                ..m.clone()
            };
            let sum: f64 = tracks
                .iter()
                .zip(&looks)
                .map(|(t, look)| {
                    let p = mw.fuse(look, &t.end);
                    -(p[t.class] as f64).max(1e-7).ln()
                })
                .sum();
            sum / tracks.len().max(1) as f64
        };
        // Both weights by turns (each loss is unimodal in one weight).
        let (mut a, mut w) = (1.0, 1.0);
        for _ in 0..4 {
            w = golden_min(0.0, 4.0, |w| loss(a, w));
            a = golden_min(0.05, 4.0, |a| loss(a, w));
        }
        // The look alone unless motion lowers the loss.
        let (a, w) = if loss(a, w) < loss(1.0, 0.0) {
            (a, w)
        } else {
            (1.0, 0.0)
        };
        best.motion = Some(MotionModel {
            fusion_weight: w as f32,
            look_weight: a as f32,
            ..m.clone()
        });
    }
    (best, snapshots.len())
}

/// Each fold's videos scored with the calibration fitted on the other folds:
/// the pooled counts, and per fold the calibration and the track macro F1
/// and ECE.
pub struct FoldRun {
    pub counts: TrackClassCounts,
    pub calibrations: Vec<Calibration>,
    pub track_macro_f1: Vec<f64>,
    pub track_ece: Vec<f64>,
}

pub fn cross_validate(
    replays: &[VideoReplay],
    folds: &[usize],
    k: usize,
    motion: Option<&MotionModel>,
    (rule, unknown_below, alert_class): (&AlertRule, f32, usize),
) -> FoldRun {
    let mut run = FoldRun {
        counts: TrackClassCounts::default(),
        calibrations: Vec::new(),
        track_macro_f1: Vec::new(),
        track_ece: Vec::new(),
    };
    for f in 0..k {
        let train: Vec<&VideoReplay> = replays
            .iter()
            .zip(folds)
            .filter(|(_, g)| **g != f)
            .map(|(v, _)| v)
            .collect();
        let (cal, _) = fit(&train, motion);
        let mut fold = TrackClassCounts::default();
        for (v, _) in replays.iter().zip(folds).filter(|(_, g)| **g == f) {
            fold.add(&score_video(v, &cal, rule, unknown_below));
        }
        let fig = fold.figures(alert_class);
        run.track_macro_f1.push(fig.track_macro_f1);
        run.track_ece.push(fig.track_ece);
        run.counts.add(&fold);
        run.calibrations.push(cal);
    }
    run
}

/// Fewest frames of a track whose motion is learnt from or fused.
pub const MOTION_MIN_FRAMES: u32 = 10;
/// L2 penalties of the motion regression (on standardised features) that
/// [`choose_motion_l2`] chooses between.
pub const MOTION_L2: [f64; 4] = [1e-3, 1e-2, 1e-1, 1.0];

/// The L2 penalty of least held-out loss over 5 folds of the videos the
/// motion model learns from (the smaller penalty on a tie).
pub fn choose_motion_l2(learn: &[VideoReplay]) -> f64 {
    let stems: Vec<String> = learn.iter().map(|v| v.stem.clone()).collect();
    let classes: Vec<String> = stems.iter().map(|s| class_of(s)).collect();
    let k = 5.min(learn.len()).max(2);
    let folds = assign_folds(&stems, &classes, k);
    let per_video: Vec<_> = learn
        .iter()
        .map(|v| motion_samples(std::slice::from_ref(v), MOTION_MIN_FRAMES))
        .collect();
    let mut best = (MOTION_L2[0], f64::INFINITY);
    for l2 in MOTION_L2 {
        let (mut loss, mut n) = (0.0, 0usize);
        for f in 0..k {
            let pick = |held: bool| -> Vec<_> {
                per_video
                    .iter()
                    .zip(&folds)
                    .filter(|(_, g)| (**g == f) == held)
                    .flat_map(|(s, _)| s.iter().copied())
                    .collect()
            };
            let Some(m) = MotionModel::fit(&pick(false), l2) else {
                continue;
            };
            for (x, c) in pick(true) {
                loss -= (m.probs(&x)[c] as f64).max(1e-7).ln();
                n += 1;
            }
        }
        let mean = loss / n.max(1) as f64;
        if mean < best.1 - 1e-9 {
            best = (l2, mean);
        }
    }
    best.0
}
