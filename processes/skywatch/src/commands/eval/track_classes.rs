//! `eval classifier --tracks`: the class the system reports for each labelled
//! track, scored the way an operator meets it.
//!
//! Each video runs through the tracker stage's per-frame code in process (as
//! `eval halmstad --in-process`) with the tracker's snapshot policy: a track
//! that is due gets its snapshot cropped as the tracker crops it, classified by
//! the model at batch 1, tempered by the calibration and fused into the track's
//! belief, which the policy reads back as the pipeline does (certain classes
//! are looked at less often). Each ground-truth track is paired with the
//! system track that covers it longest (the IDF1 correspondence at IoU 0.5) and
//! gets the class that track reports at its end (`unknown` below
//! `classifier.unknown_below`); the drone alert is the `[alerts]` rule over the
//! same belief, snapshot by snapshot. A system track paired with no ground
//! truth is a false track: an alert on it is a false alarm.
//!
//! Calibration is fitted and judged by video folds: the temperature of each fold
//! is fitted on the snapshots of the other folds' videos and every figure of a
//! fold's videos is computed with it. The snapshots of a replay are taken once
//! (with the model's current calibration steering the policy) and re-fused for
//! each temperature.
use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{bail, Context, Result};
use serde::Serialize;
use skywatch_classify::calibrate::{
    confidence_pair, expected_calibration_error, fit_temperature, fit_track, golden_min, TrackPool,
};
use skywatch_classify::motion::{self, MotionCues, MotionModel};
use skywatch_classify::{
    class_of_mot, copy_crop, crop_rect, AlertRule, Calibration, ClassBelief, SnapshotScheduler,
};
use skywatch_config::PipelineConfig;
use skywatch_contract::{ObjectClass, NUM_CLASSES};
use skywatch_eval::{identity_pairs, read_mot, MotRow};

use super::folds::{assign_folds, mean_sd};
use super::halmstad::{parallel_map, replay};
use crate::datasets::halmstad::class_of;
use crate::progress::bar as progress;

/// One snapshot of a system track: its frame (1-based), the model's
/// probabilities before calibration, and the track's motion up to then.
#[derive(Debug, Clone, Copy)]
struct Snap {
    frame: u64,
    probs: [f32; NUM_CLASSES],
    cues: MotionCues,
}

/// Every system track's snapshots, by track id.
type TrackSnaps = BTreeMap<u64, Vec<Snap>>;

/// Every system track's motion at its end, by track id.
type TrackCues = BTreeMap<u64, MotionCues>;

/// One video's replay: its tracks' rows, every track's snapshots and motion.
struct VideoReplay {
    stem: String,
    fps: f64,
    rows: Vec<MotRow>,
    snaps: TrackSnaps,
    cues: TrackCues,
    gt: Vec<MotRow>,
}

/// What [`replay_video`] gives: frame rate, rows, snapshots, motion.
type Replayed = (f64, Vec<MotRow>, TrackSnaps, TrackCues);

/// Replays one video with the snapshot policy and the model.
fn replay_video(cfg: &PipelineConfig, model: Option<&Path>, video: &Path) -> Result<Replayed> {
    let mut cls = skywatch_stage::load_classifier(cfg, model)?;
    let pol = &cfg.snapshots;
    let mut schedule = SnapshotScheduler::new(4 * skywatch_contract::MAX_TRACKS);
    let mut beliefs: BTreeMap<u64, ClassBelief> = BTreeMap::new();
    let mut snaps = TrackSnaps::new();
    let mut cues = TrackCues::new();
    let side = pol.max_side as usize;
    let mut crop = vec![0u8; side * side];
    let mut probs = Vec::with_capacity(1);
    let mut fps = 0.0;
    let (_, rows) = replay(cfg, video, |seq, frame, cam, info| {
        fps = info.fps;
        let now_ns = (seq as f64 * 1e9 / info.fps.max(1.0)) as u64;
        let tracks = cam.tracker().tracks();
        beliefs.retain(|id, _| tracks.iter().any(|t| t.id == *id));
        schedule.retain(|id| tracks.iter().any(|t| t.id == id));
        for t in tracks.iter().filter(|t| t.missed == 0) {
            cues.entry(t.id).or_default().update(seq, t.bbox());
        }
        for t in tracks {
            let view = skywatch_stage::track_view(t);
            let (x, y, w, h) = (view.x, view.y, view.w, view.h);
            let belief = beliefs.get(&t.id).copied().unwrap_or_default();
            if !schedule.due(pol, &view, &belief, now_ns) {
                continue;
            }
            let dims = (frame.width as u32, frame.height as u32);
            let Some(rect) = crop_rect([x, y, w, h], dims, pol.margin, pol.min_side) else {
                continue;
            };
            let Some((cw, ch)) = copy_crop(
                frame.data,
                dims.0,
                dims.1,
                frame.stride,
                rect,
                pol.max_side,
                &mut crop,
            ) else {
                continue;
            };
            cls.classify(&[(&crop[..(cw * ch) as usize], cw, ch)], &mut probs)?;
            let raw = probs.first().copied().context("the model gave no output")?;
            if raw.iter().sum::<f32>() <= 0.0 {
                continue; // not finite: no class, as the classifier stage skips it
            }
            beliefs.entry(t.id).or_default().add(&raw);
            snaps.entry(t.id).or_default().push(Snap {
                frame: seq + 1,
                probs: raw,
                cues: cues.get(&t.id).copied().unwrap_or_default(),
            });
        }
        Ok(())
    })?;
    Ok((fps, rows, snaps, cues))
}

/// What the class of a track is compared with: the four classes and `unknown`.
const REPORTED: usize = NUM_CLASSES + 1;

/// Additive counts of one or more videos under one temperature.
#[derive(Debug, Clone, Default, Serialize)]
pub struct TrackClassCounts {
    /// Ground-truth tracks per true class.
    pub gt_tracks: [u64; NUM_CLASSES],
    /// Of those, tracks the system followed (paired with a system track).
    pub tracked: [u64; NUM_CLASSES],
    /// Followed tracks: [truth][reported], reported `unknown` last (also a
    /// followed track that got no snapshot).
    pub confusion: [[u64; REPORTED]; NUM_CLASSES],
    /// Per snapshot of a followed track: [truth][the snapshot's best class].
    pub crop_confusion: [[u64; NUM_CLASSES]; NUM_CLASSES],
    /// Drone tracks whose system track raised the alert.
    pub alerts_on_drones: u64,
    /// Alerts raised on followed tracks of another class.
    pub alerts_on_other_targets: u64,
    /// Alerts raised on false tracks.
    pub alerts_on_false_tracks: u64,
    /// System tracks paired with no ground truth.
    pub false_tracks: u64,
    /// Of those, reported as a target class (aircraft, drone or bird).
    pub false_tracks_called_target: u64,
    /// Seconds from a followed track's first confirmed frame to the first
    /// snapshot after which its reported class is right.
    pub seconds_to_class: Vec<f64>,
    /// (confidence, right) of every snapshot of a followed track.
    pub crop_pairs: Vec<(f32, bool)>,
    /// (confidence, right) of every followed track's final class.
    pub track_pairs: Vec<(f32, bool)>,
}

impl TrackClassCounts {
    fn add(&mut self, o: &TrackClassCounts) {
        for c in 0..NUM_CLASSES {
            self.gt_tracks[c] += o.gt_tracks[c];
            self.tracked[c] += o.tracked[c];
            for r in 0..REPORTED {
                self.confusion[c][r] += o.confusion[c][r];
            }
            for r in 0..NUM_CLASSES {
                self.crop_confusion[c][r] += o.crop_confusion[c][r];
            }
        }
        self.alerts_on_drones += o.alerts_on_drones;
        self.alerts_on_other_targets += o.alerts_on_other_targets;
        self.alerts_on_false_tracks += o.alerts_on_false_tracks;
        self.false_tracks += o.false_tracks;
        self.false_tracks_called_target += o.false_tracks_called_target;
        self.seconds_to_class.extend_from_slice(&o.seconds_to_class);
        self.crop_pairs.extend_from_slice(&o.crop_pairs);
        self.track_pairs.extend_from_slice(&o.track_pairs);
    }
}

/// How a system track's snapshots fuse, snapshot after snapshot.
struct Fused {
    /// The belief as told after the last snapshot.
    last: ClassBelief,
    /// The first snapshot's frame after which the reported class is `truth`.
    right_from: Option<u64>,
    /// Whether the alert rule fired after some snapshot.
    alerted: bool,
}

fn fuse(
    (snaps, end): (&[Snap], Option<&MotionCues>),
    cal: &Calibration,
    rule: &AlertRule,
    unknown_below: f32,
    truth: Option<ObjectClass>,
) -> Fused {
    let mut b = ClassBelief::default();
    let mut right_from = None;
    let mut alerted = false;
    for s in snaps {
        b.add(&cal.applied(s.probs));
        let told = cal.track_belief(&b, Some(&s.cues));
        alerted |= rule.fires(&told);
        if right_from.is_none()
            && truth.is_some()
            && told.reported(unknown_below).map(|r| r.0) == truth
        {
            right_from = Some(s.frame);
        }
    }
    Fused {
        last: cal.track_belief(&b, end),
        right_from,
        alerted,
    }
}

/// The counts of one video under calibration `cal`.
fn score_video(
    v: &VideoReplay,
    cal: &Calibration,
    rule: &AlertRule,
    unknown_below: f32,
) -> TrackClassCounts {
    let mut out = TrackClassCounts::default();
    let none: Vec<Snap> = Vec::new();
    let mut gt_class: BTreeMap<u64, ObjectClass> = BTreeMap::new();
    for r in &v.gt {
        if let Some(c) = class_of_mot(r.class) {
            gt_class.entry(r.id).or_insert(c);
        }
    }
    let mut first_frame: BTreeMap<u64, u64> = BTreeMap::new();
    for r in &v.rows {
        let f = first_frame.entry(r.id).or_insert(r.frame);
        *f = (*f).min(r.frame);
    }
    let pairs = identity_pairs(&v.gt, &v.rows, 0.5);
    for c in gt_class.values() {
        out.gt_tracks[*c as usize] += 1;
    }
    let rule_class = rule.class.as_str();
    for (g, h, _) in &pairs {
        let Some(&truth) = gt_class.get(g) else {
            continue;
        };
        let t = truth as usize;
        out.tracked[t] += 1;
        let snaps = v.snaps.get(h).unwrap_or(&none);
        let f = fuse(
            (snaps, v.cues.get(h)),
            cal,
            rule,
            unknown_below,
            Some(truth),
        );
        let reported = f.last.reported(unknown_below).map(|r| r.0 as usize);
        out.confusion[t][reported.unwrap_or(NUM_CLASSES)] += 1;
        if let Some((best, p)) = f.last.best() {
            out.track_pairs.push((p, best == truth));
        }
        if let (Some(at), Some(start)) = (f.right_from, first_frame.get(h)) {
            out.seconds_to_class
                .push(at.saturating_sub(*start) as f64 / v.fps.max(1.0));
        }
        if f.alerted {
            if truth.name() == rule_class {
                out.alerts_on_drones += 1;
            } else {
                out.alerts_on_other_targets += 1;
            }
        }
        for s in snaps {
            let p = cal.applied(s.probs);
            let pair = confidence_pair(&p, t);
            out.crop_pairs.push(pair);
            let best = (0..NUM_CLASSES)
                .max_by(|a, b| p[*a].total_cmp(&p[*b]))
                .unwrap_or(0);
            out.crop_confusion[t][best] += 1;
        }
    }
    let paired: std::collections::BTreeSet<u64> = pairs.iter().map(|p| p.1).collect();
    for h in first_frame.keys().filter(|h| !paired.contains(h)) {
        out.false_tracks += 1;
        let snaps = v.snaps.get(h).unwrap_or(&none);
        let f = fuse((snaps, v.cues.get(h)), cal, rule, unknown_below, None);
        if f.alerted {
            out.alerts_on_false_tracks += 1;
        }
        if f.last
            .reported(unknown_below)
            .is_some_and(|(c, _)| c != ObjectClass::Cloud)
        {
            out.false_tracks_called_target += 1;
        }
    }
    out
}

/// Precision, recall and F1 of one class of a confusion matrix.
#[derive(Debug, Clone, Serialize)]
pub struct ClassFigures {
    pub class: &'static str,
    /// Ground-truth tracks (snapshots, for the per-crop figures) of the class.
    pub support: u64,
    pub precision: Option<f64>,
    pub recall: Option<f64>,
    pub f1: f64,
}

fn ratio(a: u64, b: u64) -> Option<f64> {
    (b > 0).then(|| a as f64 / b as f64)
}

/// Per class figures of the classes with support, and their macro F1.
fn class_figures(
    rows: &[[u64; NUM_CLASSES]; NUM_CLASSES],
    extra: &[u64; NUM_CLASSES],
) -> (Vec<ClassFigures>, f64) {
    let mut out = Vec::new();
    for c in ObjectClass::ALL {
        let i = c as usize;
        let support = rows[i].iter().sum::<u64>() + extra[i];
        if support == 0 {
            continue;
        }
        let tp = rows[i][i];
        let predicted: u64 = rows.iter().map(|r| r[i]).sum();
        let precision = ratio(tp, predicted);
        let recall = ratio(tp, support);
        let f1 = match (precision, recall) {
            (Some(p), Some(r)) if p + r > 0.0 => 2.0 * p * r / (p + r),
            _ => 0.0,
        };
        out.push(ClassFigures {
            class: c.name(),
            support,
            precision,
            recall,
            f1,
        });
    }
    let macro_f1 = if out.is_empty() {
        0.0
    } else {
        out.iter().map(|f| f.f1).sum::<f64>() / out.len() as f64
    };
    (out, macro_f1)
}

/// The figures of pooled counts.
#[derive(Debug, Clone, Serialize)]
pub struct TrackClassFigures {
    pub gt_tracks: u64,
    pub tracked: u64,
    /// Followed tracks: [truth][reported], `unknown` last.
    pub confusion: [[u64; REPORTED]; NUM_CLASSES],
    /// Per track (followed tracks; a track reported `unknown` counts as a miss
    /// of its class).
    pub per_track: Vec<ClassFigures>,
    pub track_macro_f1: f64,
    /// Share of followed tracks reported `unknown`.
    pub unknown_share: f64,
    /// Per snapshot of a followed track (the snapshot's own best class).
    pub per_crop: Vec<ClassFigures>,
    pub crop_macro_f1: f64,
    pub snapshots: usize,
    /// Median and 90th percentile of the seconds from confirmation to the
    /// right class, over the followed tracks that got it.
    pub seconds_to_class_p50: Option<f64>,
    pub seconds_to_class_p90: Option<f64>,
    /// Followed tracks whose reported class was never right.
    pub never_right: u64,
    /// Drone alert: alerted drone tracks / all alerts, and / all drone tracks.
    pub alert_precision: Option<f64>,
    pub alert_recall: Option<f64>,
    pub alerts_on_other_targets: u64,
    pub alerts_on_false_tracks: u64,
    pub false_tracks: u64,
    pub false_tracks_called_target: u64,
    /// Expected calibration error (10 bins) of the snapshots' and of the
    /// tracks' final probabilities.
    pub crop_ece: f64,
    pub track_ece: f64,
}

fn quantile(v: &[f64], q: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    Some(s[((q * (s.len() - 1) as f64).round() as usize).min(s.len() - 1)])
}

impl TrackClassCounts {
    /// The figures of these counts (`drone`: the alerting class's index).
    pub fn figures(&self, alert_class: usize) -> TrackClassFigures {
        let mut track_rows = [[0u64; NUM_CLASSES]; NUM_CLASSES];
        let mut unknown = [0u64; NUM_CLASSES];
        for c in 0..NUM_CLASSES {
            track_rows[c].copy_from_slice(&self.confusion[c][..NUM_CLASSES]);
            unknown[c] = self.confusion[c][NUM_CLASSES];
        }
        let (per_track, track_macro_f1) = class_figures(&track_rows, &unknown);
        let (per_crop, crop_macro_f1) = class_figures(&self.crop_confusion, &[0; NUM_CLASSES]);
        let tracked: u64 = self.tracked.iter().sum();
        let right: u64 = self.seconds_to_class.len() as u64;
        let alerts =
            self.alerts_on_drones + self.alerts_on_other_targets + self.alerts_on_false_tracks;
        TrackClassFigures {
            gt_tracks: self.gt_tracks.iter().sum(),
            tracked,
            confusion: self.confusion,
            per_track,
            track_macro_f1,
            unknown_share: ratio(unknown.iter().sum(), tracked).unwrap_or(0.0),
            per_crop,
            crop_macro_f1,
            snapshots: self.crop_pairs.len(),
            seconds_to_class_p50: quantile(&self.seconds_to_class, 0.5),
            seconds_to_class_p90: quantile(&self.seconds_to_class, 0.9),
            never_right: tracked.saturating_sub(right),
            alert_precision: ratio(self.alerts_on_drones, alerts),
            alert_recall: ratio(self.alerts_on_drones, self.gt_tracks[alert_class]),
            alerts_on_other_targets: self.alerts_on_other_targets,
            alerts_on_false_tracks: self.alerts_on_false_tracks,
            false_tracks: self.false_tracks,
            false_tracks_called_target: self.false_tracks_called_target,
            crop_ece: expected_calibration_error(&self.crop_pairs, 10),
            track_ece: expected_calibration_error(&self.track_pairs, 10),
        }
    }
}

/// The report of `eval classifier --tracks`.
#[derive(Debug, Serialize)]
pub struct TrackClassReport {
    pub videos: usize,
    pub folds: usize,
    pub unknown_below: f32,
    pub alert_rule: AlertRule,
    /// The calibration beside the model, if any.
    pub model_calibration: Option<Calibration>,
    /// Every video with the model's calibration (when it has one: fitted on
    /// some of these videos, so not a held-out figure).
    pub with_model_calibration: Option<TrackClassFigures>,
    /// Every video with temperature 1 and the best class always reported (no
    /// `unknown`).
    pub best_class_only: TrackClassFigures,
    /// Every video with temperature 1 (the model's probabilities as they are).
    pub uncalibrated: TrackClassFigures,
    /// Each fold's videos with the temperature fitted on the other folds.
    pub cross_validated: TrackClassFigures,
    /// The calibration of each fold, fitted on the other folds.
    pub fold_calibrations: Vec<Calibration>,
    /// The per-track macro F1 and the track ECE of each fold (cross-validated).
    pub fold_track_macro_f1: Vec<f64>,
    pub fold_track_ece: Vec<f64>,
    /// The calibration fitted on every video, with motion when there is a
    /// motion model (what `--write-calibration` writes).
    pub calibration_all: Calibration,
    /// The same folds with motion fused (when a motion model was learnt).
    pub motion: Option<MotionCv>,
}

/// Cross-validated figures with motion fused.
#[derive(Debug, Serialize)]
pub struct MotionCv {
    /// Videos and tracks the motion model learnt from.
    pub videos: usize,
    pub tracks: usize,
    /// The regression's L2 penalty, chosen by folds of those videos.
    pub l2: f64,
    pub figures: TrackClassFigures,
    pub fold_calibrations: Vec<Calibration>,
    pub fold_track_macro_f1: Vec<f64>,
}

/// A followed track of a replay: its snapshots, its motion at its end and its
/// true class.
struct Followed<'a> {
    snaps: &'a [Snap],
    end: MotionCues,
    class: usize,
}

/// The true class of each ground-truth id of a replay.
fn gt_classes(v: &VideoReplay) -> BTreeMap<u64, ObjectClass> {
    let mut gt_class = BTreeMap::new();
    for r in &v.gt {
        if let Some(c) = class_of_mot(r.class) {
            gt_class.entry(r.id).or_insert(c);
        }
    }
    gt_class
}

/// The followed tracks of `videos` that have snapshots.
fn followed<'a>(videos: &[&'a VideoReplay]) -> Vec<Followed<'a>> {
    let mut out = Vec::new();
    for v in videos {
        let gt_class = gt_classes(v);
        for (g, h, _) in identity_pairs(&v.gt, &v.rows, 0.5) {
            let (Some(c), Some(snaps)) = (gt_class.get(&g), v.snaps.get(&h)) else {
                continue;
            };
            out.push(Followed {
                snaps,
                end: v.cues.get(&h).copied().unwrap_or_default(),
                class: *c as usize,
            });
        }
    }
    out
}

/// The motion of every system track of `videos` followed for at least
/// `min_frames` frames, with its class: the ground truth's for a followed
/// track, cloud (clutter) for a false track.
fn motion_samples(
    videos: &[VideoReplay],
    min_frames: u32,
) -> Vec<([f32; motion::FEATURES], usize)> {
    let mut out = Vec::new();
    for v in videos {
        let gt_class = gt_classes(v);
        let pairs = identity_pairs(&v.gt, &v.rows, 0.5);
        for (h, cues) in &v.cues {
            let seen = v.rows.iter().any(|r| r.id == *h);
            if !seen || cues.frames() < min_frames {
                continue;
            }
            let class = match pairs.iter().find(|p| p.1 == *h) {
                Some((g, _, _)) => match gt_class.get(g) {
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
fn fit(videos: &[&VideoReplay], motion: Option<&MotionModel>) -> (Calibration, usize) {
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
struct FoldRun {
    counts: TrackClassCounts,
    calibrations: Vec<Calibration>,
    track_macro_f1: Vec<f64>,
    track_ece: Vec<f64>,
}

fn cross_validate(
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

/// How `eval classifier --tracks` runs.
pub struct TrackClassRun<'a> {
    pub videos: &'a Path,
    pub gt: &'a Path,
    pub split: &'a str,
    pub filter: Option<&'a str>,
    pub model: Option<&'a Path>,
    pub folds: usize,
    /// The split whose tracks the motion model learns from (none: no motion).
    pub motion_from: Option<&'a str>,
    pub write_calibration: Option<&'a Path>,
    pub json: bool,
}

/// Replays the videos of `split` (with the run's filter); a video that cannot
/// be read is said and kept with no tracks (its labelled tracks count as not
/// followed).
fn replay_split(
    cfg: &PipelineConfig,
    run: &TrackClassRun,
    split: &str,
) -> Result<Vec<VideoReplay>> {
    let selected = crate::datasets::crops::videos(
        run.videos,
        run.gt,
        &crate::datasets::crops::Sampling {
            split: split.to_string(),
            every: 1,
            clutter_per_video: 0,
            filter: run.filter.map(str::to_string),
            limit: None,
        },
    )?;
    let bar = progress(
        selected.len(),
        &format!("{{bar:30}} {{pos}}/{{len}} videos ({split}) [{{elapsed}}]"),
        run.json,
    );
    let out = parallel_map(&selected, &bar, |(_, video, _)| {
        replay_video(cfg, run.model, video)
    })?;
    bar.finish_and_clear();
    let mut replays = Vec::new();
    for (r, (stem, _, gt_path)) in out.into_iter().zip(&selected) {
        let gt = read_mot(gt_path, true)?;
        let (fps, rows, snaps, cues) = match r {
            Some(Ok(r)) => r,
            Some(Err(e)) => {
                eprintln!("skywatch: {stem}: {e:#}; its tracks are scored as not followed");
                (30.0, Vec::new(), TrackSnaps::new(), TrackCues::new())
            }
            None => bail!("interrupted before {stem}"),
        };
        replays.push(VideoReplay {
            stem: stem.clone(),
            fps,
            rows,
            snaps,
            cues,
            gt,
        });
    }
    Ok(replays)
}

/// Fewest frames of a track whose motion is learnt from or fused.
const MOTION_MIN_FRAMES: u32 = 10;
/// L2 penalties of the motion regression (on standardised features) that
/// [`choose_motion_l2`] chooses between.
const MOTION_L2: [f64; 4] = [1e-3, 1e-2, 1e-1, 1.0];

/// The L2 penalty of least held-out loss over 5 folds of the videos the
/// motion model learns from (the smaller penalty on a tie).
fn choose_motion_l2(learn: &[VideoReplay]) -> f64 {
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

pub fn eval_track_classes(cfg: &PipelineConfig, run: &TrackClassRun) -> Result<i32> {
    if let Some(m) = run.motion_from {
        let disjoint = matches!((run.split, m), ("dev", "val") | ("val", "dev"));
        if !disjoint {
            bail!(
                "--motion-from {m} with --split {}: the motion model must learn from other \
                 videos than those it is judged on (val and dev, or --motion-from none)",
                run.split
            );
        }
    }
    let (default_model, _) = skywatch_stage::model_files(cfg);
    let model_path = run.model.map_or(default_model, Path::to_path_buf);
    let shipped = Calibration::load_beside(&model_path)?;
    let replays = replay_split(cfg, run, run.split)?;
    let motion = match run.motion_from {
        Some(split) => {
            let learn = replay_split(cfg, run, split)?;
            let samples = motion_samples(&learn, MOTION_MIN_FRAMES);
            let l2 = choose_motion_l2(&learn);
            let model = MotionModel::fit(&samples, l2).map(|mut m| {
                m.min_frames = MOTION_MIN_FRAMES;
                m
            });
            if model.is_none() {
                eprintln!("skywatch: the {split} videos give fewer than two classes of tracks: no motion model");
            }
            model.map(|m| (m, learn.len(), samples.len(), l2))
        }
        None => None,
    };
    let mut report = evaluate(cfg, &replays, run.folds, shipped, motion);
    let (_, snapshots) = fit(&replays.iter().collect::<Vec<_>>(), None);
    report.calibration_all.fitted_on = format!(
        "{snapshots} snapshots of {} videos (split {}){}, skywatch eval classifier --tracks",
        replays.len(),
        run.split,
        report
            .motion
            .as_ref()
            .map(|m| format!(
                "; motion learnt from {} tracks of {} videos (split {})",
                m.tracks,
                m.videos,
                run.motion_from.unwrap_or("-")
            ))
            .unwrap_or_default()
    );
    if let Some(path) = run.write_calibration {
        report
            .calibration_all
            .save(path)
            .with_context(|| format!("writing {}", path.display()))?;
        if !run.json {
            println!("calibration written to {}", path.display());
        }
    }
    if run.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", render(&report));
    }
    Ok(0)
}

/// Scores the replays uncalibrated and by folds, with the look alone and, with
/// a motion model (model, videos and tracks it learnt from), with motion.
fn evaluate(
    cfg: &PipelineConfig,
    replays: &[VideoReplay],
    k: usize,
    shipped: Option<Calibration>,
    motion: Option<(MotionModel, usize, usize, f64)>,
) -> TrackClassReport {
    let rule = cfg.alerts.clone();
    let unknown_below = cfg.classifier.unknown_below;
    let alert_class = ObjectClass::ALL
        .into_iter()
        .find(|c| c.name() == rule.class)
        .unwrap_or(ObjectClass::Drone) as usize;
    let k = k.clamp(2, replays.len().max(2));
    let stems: Vec<String> = replays.iter().map(|v| v.stem.clone()).collect();
    let classes: Vec<String> = stems.iter().map(|s| class_of(s)).collect();
    let folds = assign_folds(&stems, &classes, k);
    let one = Calibration::default();
    let score_all = |cal: &Calibration, unknown_below: f32| {
        let mut c = TrackClassCounts::default();
        for v in replays {
            c.add(&score_video(v, cal, &rule, unknown_below));
        }
        c.figures(alert_class)
    };
    let best_class_only = score_all(&one, 0.0);
    let uncalibrated = score_all(&one, unknown_below);
    let with_model_calibration = shipped.as_ref().map(|c| score_all(c, unknown_below));
    let how = (&rule, unknown_below, alert_class);
    let look = cross_validate(replays, &folds, k, None, how);
    let with_motion = motion.as_ref().map(|(m, videos, tracks, l2)| {
        let cv = cross_validate(replays, &folds, k, Some(m), how);
        MotionCv {
            videos: *videos,
            tracks: *tracks,
            l2: *l2,
            figures: cv.counts.figures(alert_class),
            fold_calibrations: cv.calibrations,
            fold_track_macro_f1: cv.track_macro_f1,
        }
    });
    let all: Vec<&VideoReplay> = replays.iter().collect();
    TrackClassReport {
        videos: replays.len(),
        folds: k,
        unknown_below,
        alert_rule: rule,
        model_calibration: shipped,
        with_model_calibration,
        best_class_only,
        uncalibrated,
        cross_validated: look.counts.figures(alert_class),
        fold_calibrations: look.calibrations,
        fold_track_macro_f1: look.track_macro_f1,
        fold_track_ece: look.track_ece,
        calibration_all: fit(&all, motion.as_ref().map(|m| &m.0)).0,
        motion: with_motion,
    }
}

fn render(r: &TrackClassReport) -> String {
    let f3 = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.3}"));
    let mut s = format!(
        "{} videos, {} folds by video; unknown below {}, alert: {} at {} over {} snapshots\n",
        r.videos,
        r.folds,
        r.unknown_below,
        r.alert_rule.class,
        r.alert_rule.min_prob,
        r.alert_rule.min_votes
    );
    for (title, fig) in [
        (
            "uncalibrated, best class always (no unknown)",
            &r.best_class_only,
        ),
        ("uncalibrated (temperature 1)", &r.uncalibrated),
        ("cross-validated calibration", &r.cross_validated),
    ] {
        s.push_str(&render_figures(title, fig));
    }
    if let Some(m) = &r.motion {
        s.push_str(&render_figures(
            &format!(
                "cross-validated calibration with motion (learnt from {} tracks of {} videos, L2 {})",
                m.tracks, m.videos, m.l2
            ),
            &m.figures,
        ));
        let (mm, msd) = mean_sd(&m.fold_track_macro_f1);
        s.push_str(&format!(
            "per fold with motion: track macro F1 {mm:.3} ± {msd:.3}; fusion weights {}\n",
            m.fold_calibrations
                .iter()
                .map(|c| format!("{:.2}", c.motion.as_ref().map_or(0.0, |x| x.fusion_weight)))
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    let (m, sd) = mean_sd(&r.fold_track_macro_f1);
    let worst = r
        .fold_track_macro_f1
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    let (em, esd) = mean_sd(&r.fold_track_ece);
    s.push_str(&format!(
        "\nper fold: track macro F1 {m:.3} ± {sd:.3} (worst {worst:.3}), track ECE {em:.3} ± {esd:.3}\n",
    ));
    for (i, c) in r.fold_calibrations.iter().enumerate() {
        s.push_str(&format!("  fold {i}: {}\n", describe(c)));
    }
    s.push_str(&format!(
        "fitted on every video: {}\n",
        describe(&r.calibration_all)
    ));
    if let (Some(c), Some(f)) = (&r.model_calibration, &r.with_model_calibration) {
        s.push_str(&format!(
            "the model's own calibration ({}; {}): track macro F1 {:.3}, drone alert precision {}, recall {}, track ECE {:.3} (not held out when fitted on these videos)\n",
            describe(c),
            c.fitted_on,
            f.track_macro_f1,
            f3(f.alert_precision),
            f3(f.alert_recall),
            f.track_ece
        ));
    }
    s
}

/// One block of the report: the per-class table and the figures of `fig`.
fn render_figures(title: &str, fig: &TrackClassFigures) -> String {
    let f3 = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.3}"));
    let mut s = String::new();
    s.push_str(&format!(
        "\n{title}: {} of {} ground-truth tracks followed, {} snapshots\n",
        fig.tracked, fig.gt_tracks, fig.snapshots
    ));
    s.push_str(&format!(
        "{:<10} {:>8} {:>9} {:>9} {:>6}   {:>9} {:>9} {:>6}   reported as {}\n",
        "class",
        "tracks",
        "precision",
        "recall",
        "F1",
        "crops",
        "precision",
        "F1",
        ObjectClass::ALL
            .iter()
            .map(|c| c.name())
            .chain(["unknown"])
            .collect::<Vec<_>>()
            .join(" / ")
    ));
    for t in &fig.per_track {
        let c = fig.per_crop.iter().find(|c| c.class == t.class);
        let row = ObjectClass::ALL
            .iter()
            .find(|k| k.name() == t.class)
            .map_or([0; REPORTED], |k| fig.confusion[*k as usize]);
        s.push_str(&format!(
            "{:<10} {:>8} {:>9} {:>9} {:>6.3}   {:>9} {:>9} {:>6}   {}\n",
            t.class,
            t.support,
            f3(t.precision),
            f3(t.recall),
            t.f1,
            c.map_or(0, |c| c.support),
            f3(c.and_then(|c| c.precision)),
            f3(c.map(|c| c.f1)),
            row.map(|v| v.to_string()).join(" / "),
        ));
    }
    s.push_str(&format!(
        "macro F1 per track {:.3} (unknown {:.1} %), per snapshot {:.3}\n",
        fig.track_macro_f1,
        100.0 * fig.unknown_share,
        fig.crop_macro_f1
    ));
    s.push_str(&format!(
        "seconds from confirmation to the right class: p50 {}, p90 {}; never right {}\n",
        f3(fig.seconds_to_class_p50),
        f3(fig.seconds_to_class_p90),
        fig.never_right
    ));
    s.push_str(&format!(
        "drone alert per track: precision {}, recall {} ({} on other targets, {} on false tracks)\n",
        f3(fig.alert_precision),
        f3(fig.alert_recall),
        fig.alerts_on_other_targets,
        fig.alerts_on_false_tracks
    ));
    s.push_str(&format!(
        "false tracks {} ({} reported as a target); ECE per snapshot {:.3}, per track {:.3}\n",
        fig.false_tracks, fig.false_tracks_called_target, fig.crop_ece, fig.track_ece
    ));
    s
}

fn describe(c: &Calibration) -> String {
    format!(
        "snapshot temperature {:.3}, track pool {:?}, track temperature {:.3}{}",
        c.temperature,
        c.track_pool,
        c.track_temperature,
        c.motion
            .as_ref()
            .map(|m| format!(
                ", motion weight {:.2}, look weight {:.2}",
                m.fusion_weight, m.look_weight
            ))
            .unwrap_or_default()
    )
}
