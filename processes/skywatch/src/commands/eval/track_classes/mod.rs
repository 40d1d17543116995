//! `eval classifier --tracks`: the class the system reports for each labelled
//! track, scored the way an operator meets it.
//!
//! Each video runs through the tracker stage's per-frame code in process (as
//! `eval halmstad --in-process`) with the tracker's snapshot policy: a track
//! that is due gets its snapshot cropped as the tracker crops it and
//! classified by the model at batch 1; the policy reads back the fusion of the
//! model's own probabilities, as the tracker does (certain classes are looked
//! at less often), so the snapshots taken do not depend on the calibration.
//! Each ground-truth track is paired with the system track that covers it
//! longest (the IDF1 correspondence at IoU 0.5) and gets the class that track
//! reports at its end through the calibration and the motion fusion
//! (`unknown` below `classifier.unknown_below`); the drone alert is the
//! `[alerts]` rule over the same class, snapshot by snapshot. A system track
//! paired with no ground truth is a false track: an alert on it is a false
//! alarm.
//!
//! Calibration is fitted and judged by video folds: each fold's calibration is
//! fitted on the other folds' videos and every figure of a fold's videos is
//! computed with it. The snapshots of a replay are taken once and re-fused for
//! each calibration. The motion model learns from another split's videos.
mod fit;
mod score;

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{bail, Context, Result};
use serde::Serialize;
use skywatch_classify::motion::{MotionCues, MotionModel};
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
use fit::{choose_motion_l2, cross_validate, fit, motion_samples, MOTION_MIN_FRAMES};
use score::{render_figures, score_video, TrackClassCounts, TrackClassFigures};

/// One snapshot of a system track: its frame (1-based), the model's
/// probabilities before calibration, and the track's motion up to then.
#[derive(Debug, Clone, Copy)]
pub struct Snap {
    pub frame: u64,
    pub probs: [f32; NUM_CLASSES],
    pub cues: MotionCues,
}

/// Every system track's snapshots, by track id.
type TrackSnaps = BTreeMap<u64, Vec<Snap>>;

/// Every system track's motion at its end, by track id.
type TrackCues = BTreeMap<u64, MotionCues>;

/// One video's replay: its tracks' rows, every track's snapshots and motion.
pub struct VideoReplay {
    pub stem: String,
    pub fps: f64,
    pub snaps: TrackSnaps,
    pub cues: TrackCues,
    /// The true class of each ground-truth id.
    pub gt_class: BTreeMap<u64, ObjectClass>,
    /// The first frame each system track is seen in.
    pub first_frame: BTreeMap<u64, u64>,
    /// (ground-truth id, system track, frames) of the IDF1 correspondence.
    pub pairs: Vec<(u64, u64, u64)>,
}

impl VideoReplay {
    /// A replay's tracks against its ground truth, paired once for every
    /// calibration and fold that scores them.
    fn new(
        stem: String,
        fps: f64,
        (rows, snaps, cues): (Vec<MotRow>, TrackSnaps, TrackCues),
        gt: &[MotRow],
    ) -> Self {
        let mut gt_class = BTreeMap::new();
        for r in gt {
            if let Some(c) = class_of_mot(r.class) {
                gt_class.entry(r.id).or_insert(c);
            }
        }
        let mut first_frame: BTreeMap<u64, u64> = BTreeMap::new();
        for r in &rows {
            let f = first_frame.entry(r.id).or_insert(r.frame);
            *f = (*f).min(r.frame);
        }
        Self {
            stem,
            fps,
            pairs: identity_pairs(gt, &rows, 0.5),
            snaps,
            cues,
            gt_class,
            first_frame,
        }
    }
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
    let tracked = replay(cfg, video, |seq, frame, cam, info| {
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
    Ok((fps, tracked.rows, snaps, cues))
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
    /// The snapshots that calibration was fitted on.
    pub calibration_snapshots: usize,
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
        replays.push(VideoReplay::new(
            stem.clone(),
            fps,
            (rows, snaps, cues),
            &gt,
        ));
    }
    Ok(replays)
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
    let snapshots = report.calibration_snapshots;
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
    let (calibration_all, calibration_snapshots) = fit(&all, motion.as_ref().map(|m| &m.0));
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
        calibration_all,
        calibration_snapshots,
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
