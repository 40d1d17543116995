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
    confidence_pair, expected_calibration_error, fit_temperature, fit_track, TrackPool,
};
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

/// One snapshot of a system track: its frame (1-based) and the model's
/// probabilities before calibration.
#[derive(Debug, Clone, Copy)]
struct Snap {
    frame: u64,
    probs: [f32; NUM_CLASSES],
}

/// Every system track's snapshots, by track id.
type TrackSnaps = BTreeMap<u64, Vec<Snap>>;

/// One video's replay: its tracks' rows and every track's snapshots.
struct VideoReplay {
    stem: String,
    fps: f64,
    rows: Vec<MotRow>,
    snaps: TrackSnaps,
    gt: Vec<MotRow>,
}

/// Replays one video with the snapshot policy and the model.
fn replay_video(
    cfg: &PipelineConfig,
    model: Option<&Path>,
    video: &Path,
) -> Result<(f64, Vec<MotRow>, TrackSnaps)> {
    let mut cls = skywatch_stage::load_classifier(cfg, model)?;
    let pol = &cfg.snapshots;
    let mut schedule = SnapshotScheduler::new(4 * skywatch_contract::MAX_TRACKS);
    let mut beliefs: BTreeMap<u64, ClassBelief> = BTreeMap::new();
    let mut snaps = TrackSnaps::new();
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
            });
        }
        Ok(())
    })?;
    Ok((fps, rows, snaps))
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
    snaps: &[Snap],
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
        let told = cal.track_belief(&b);
        alerted |= rule.fires(&told);
        if right_from.is_none()
            && truth.is_some()
            && told.reported(unknown_below).map(|r| r.0) == truth
        {
            right_from = Some(s.frame);
        }
    }
    Fused {
        last: cal.track_belief(&b),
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
        let f = fuse(snaps, cal, rule, unknown_below, Some(truth));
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
        let f = fuse(snaps, cal, rule, unknown_below, None);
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
    /// The calibration fitted on every video (what `--write-calibration`
    /// writes).
    pub calibration_all: Calibration,
}

/// The snapshots (their probabilities) of each followed track of `videos` with
/// its true class.
fn followed(videos: &[&VideoReplay]) -> Vec<(Vec<[f32; NUM_CLASSES]>, usize)> {
    let mut out = Vec::new();
    for v in videos {
        let mut gt_class: BTreeMap<u64, ObjectClass> = BTreeMap::new();
        for r in &v.gt {
            if let Some(c) = class_of_mot(r.class) {
                gt_class.entry(r.id).or_insert(c);
            }
        }
        for (g, h, _) in identity_pairs(&v.gt, &v.rows, 0.5) {
            let (Some(c), Some(snaps)) = (gt_class.get(&g), v.snaps.get(&h)) else {
                continue;
            };
            out.push((snaps.iter().map(|s| s.probs).collect(), *c as usize));
        }
    }
    out
}

/// The calibration fitted on `videos`: the snapshot temperature on their
/// snapshots, then for each way of pooling the track temperature on their
/// tracks' final beliefs; the pooling with the smaller loss is taken.
fn fit(videos: &[&VideoReplay]) -> (Calibration, usize) {
    let tracks = followed(videos);
    let snapshots: Vec<([f32; NUM_CLASSES], usize)> = tracks
        .iter()
        .flat_map(|(s, c)| s.iter().map(move |p| (*p, *c)))
        .collect();
    let temperature = fit_temperature(&snapshots);
    let snap = Calibration::with_temperature(temperature);
    let beliefs: Vec<(ClassBelief, usize)> = tracks
        .iter()
        .map(|(s, c)| {
            let mut b = ClassBelief::default();
            for p in s {
                b.add(&snap.applied(*p));
            }
            (b, *c)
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
                fitted_on: String::new(),
            };
        }
    }
    (best, snapshots.len())
}

/// How `eval classifier --tracks` runs.
pub struct TrackClassRun<'a> {
    pub videos: &'a Path,
    pub gt: &'a Path,
    pub split: &'a str,
    pub filter: Option<&'a str>,
    pub model: Option<&'a Path>,
    pub folds: usize,
    pub write_calibration: Option<&'a Path>,
    pub json: bool,
}

pub fn eval_track_classes(cfg: &PipelineConfig, run: &TrackClassRun) -> Result<i32> {
    let selected = crate::datasets::crops::videos(
        run.videos,
        run.gt,
        &crate::datasets::crops::Sampling {
            split: run.split.to_string(),
            every: 1,
            clutter_per_video: 0,
            filter: run.filter.map(str::to_string),
            limit: None,
        },
    )?;
    let (default_model, _) = skywatch_stage::model_files(cfg);
    let model_path = run.model.map_or(default_model, Path::to_path_buf);
    let shipped = Calibration::load_beside(&model_path)?;
    let bar = progress(
        selected.len(),
        "{bar:30} {pos}/{len} videos [{elapsed}]",
        run.json,
    );
    let out = parallel_map(&selected, &bar, |(_, video, _)| {
        replay_video(cfg, run.model, video)
    })?;
    bar.finish_and_clear();
    let mut replays = Vec::new();
    for (r, (stem, _, gt_path)) in out.into_iter().zip(&selected) {
        let gt = read_mot(gt_path, true)?;
        match r {
            Some(Ok((fps, rows, snaps))) => replays.push(VideoReplay {
                stem: stem.clone(),
                fps,
                rows,
                snaps,
                gt,
            }),
            Some(Err(e)) => {
                eprintln!("skywatch: {stem}: {e:#}; its tracks are scored as not followed");
                replays.push(VideoReplay {
                    stem: stem.clone(),
                    fps: 30.0,
                    rows: Vec::new(),
                    snaps: BTreeMap::new(),
                    gt,
                });
            }
            None => bail!("interrupted before {stem}"),
        }
    }
    let mut report = evaluate(cfg, &replays, run.folds, shipped);
    let (_, snapshots) = fit(&replays.iter().collect::<Vec<_>>());
    report.calibration_all.fitted_on = format!(
        "{snapshots} snapshots of {} videos (split {}), skywatch eval classifier --tracks",
        replays.len(),
        run.split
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

/// Scores the replays uncalibrated and by folds.
fn evaluate(
    cfg: &PipelineConfig,
    replays: &[VideoReplay],
    k: usize,
    shipped: Option<Calibration>,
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
    let mut cv = TrackClassCounts::default();
    let mut cals = Vec::new();
    let mut fold_f1 = Vec::new();
    let mut fold_ece = Vec::new();
    for f in 0..k {
        let train: Vec<&VideoReplay> = replays
            .iter()
            .zip(&folds)
            .filter(|(_, g)| **g != f)
            .map(|(v, _)| v)
            .collect();
        let (cal, _) = fit(&train);
        let mut fold = TrackClassCounts::default();
        for (v, _) in replays.iter().zip(&folds).filter(|(_, g)| **g == f) {
            fold.add(&score_video(v, &cal, &rule, unknown_below));
        }
        let fig = fold.figures(alert_class);
        fold_f1.push(fig.track_macro_f1);
        fold_ece.push(fig.track_ece);
        cv.add(&fold);
        cals.push(cal);
    }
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
        cross_validated: cv.figures(alert_class),
        fold_calibrations: cals,
        fold_track_macro_f1: fold_f1,
        fold_track_ece: fold_ece,
        calibration_all: fit(&all).0,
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
        "snapshot temperature {:.3}, track pool {:?}, track temperature {:.3}",
        c.temperature, c.track_pool, c.track_temperature
    )
}
