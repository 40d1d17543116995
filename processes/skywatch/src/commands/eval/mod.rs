//! `skywatch eval ...`: metrics of result files, and the Halmstad evaluation that
//! runs the real capture (video source) and tracker processes over each video.
pub mod albl;
pub mod boxfit;
pub mod classifier;
pub mod folds;
pub mod halmstad;
pub mod matcher;
pub mod mtmc;
pub mod scene;
pub mod track_classes;

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Subcommand;
use serde::Serialize;
use skywatch_eval::{
    mot_metrics, read_mot, track_metrics, MotMetrics, MotRow, TrackMetrics, TrackThresholds,
};

#[derive(Debug, Subcommand)]
pub enum EvalCmd {
    /// MOTChallenge metrics of one result file against ground truth.
    Mot {
        /// Ground truth (frame,id,x,y,w,h,conf,class,vis).
        #[arg(long)]
        gt: PathBuf,
        /// Results (frame,id,x,y,w,h,conf,...).
        #[arg(long)]
        res: PathBuf,
        /// IoU threshold of CLEAR and ID metrics.
        #[arg(long, default_value_t = 0.5)]
        iou: f64,
        #[arg(long)]
        json: bool,
    },
    /// Multi-camera identity metrics of per-camera MOTChallenge files whose ids are
    /// global (one object has the same id in every camera): GT/<name>.txt against
    /// RES/<name>.txt, all cameras evaluated as one sequence (e.g. a run's gt/ and
    /// mot_global/ folders).
    Mtmc {
        /// Folder of ground-truth files, one per camera (*.txt).
        #[arg(long)]
        gt: PathBuf,
        /// Folder of result files named like the ground truth.
        #[arg(long)]
        res: PathBuf,
        /// IoU threshold of CLEAR and ID metrics.
        #[arg(long, default_value_t = 0.5)]
        iou: f64,
        #[arg(long)]
        json: bool,
    },
    /// Replay the track batches a run recorded (pipeline.record_tracks; the demo
    /// does) through the cross-camera association in every mode and score the
    /// global ids (multi-camera IDF1) against the run's ground truth.
    Matcher {
        /// Run folder (e.g. runs/latest).
        #[arg(long)]
        run: PathBuf,
        /// Modes: all, or a comma-separated list of app, h, f, app_h, app_f.
        #[arg(long, default_value = "all")]
        modes: String,
        /// Match every pair of cameras, not only the reference camera against the
        /// others (overrides matcher.all_pairs of the run).
        #[arg(long)]
        all_pairs: Option<bool>,
        /// Also write each mode's global-id results to OUT/<mode>/cam<N>.txt
        /// (MOTChallenge, for `eval mtmc` or a look).
        #[arg(long)]
        write: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// Replay the labelled drone of an ALBL-style multi-camera folder (K copies
    /// shifted in time) through the tracker and the cross-camera association.
    Albl {
        /// Folder like albl/dataset3 (detections/, cameras.txt, sync.txt,
        /// ../calibration; README.md's alpha tables, when present, time the
        /// held-out correspondences more precisely than sync.txt's rounding).
        #[arg(long)]
        data: PathBuf,
        /// Copies of the flight flown at once.
        #[arg(long, default_value_t = 3)]
        copies: usize,
        /// Time shift between copies, s.
        #[arg(long, default_value_t = 20.0)]
        shift_s: f64,
        /// Pipeline configuration for tracker and matcher settings.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Association geometry: f (fundamental matrix learned over the run) or h
        /// (homography fitted per track pair). The labels carry no appearance.
        #[arg(long, default_value = "f", value_parser = ["f", "h"])]
        mode: String,
        #[arg(long)]
        json: bool,
    },
    /// Classify target and clutter snapshots of labelled videos (or a folder of
    /// images) with the Rust classification code of the classifier stage; per-class
    /// recall, precision, F1, macro F1 and the confusion matrix. With --tracks:
    /// the class the system reports for each labelled track (tracker, snapshot
    /// policy, model, calibration and fusion in process), the drone alert per
    /// track and the calibration, by video folds.
    Classifier {
        /// Folder of videos (*.mp4), with --gt.
        #[arg(long, requires = "gt", conflicts_with = "images")]
        videos: Option<PathBuf>,
        /// Folder of MOTChallenge ground truth named like the videos.
        #[arg(long)]
        gt: Option<PathBuf>,
        /// Folder of class sub-folders (aircraft/ drone/ bird/ cloud/), or any
        /// folder with --label.
        #[arg(long)]
        images: Option<PathBuf>,
        /// Class of every image under --images (e.g. cloud).
        #[arg(long)]
        label: Option<String>,
        /// Videos: all, dev or val (by video number, as in eval halmstad).
        #[arg(long, default_value = "val")]
        split: String,
        /// Videos: a snapshot of each labelled target every this many frames.
        #[arg(long, default_value_t = 10)]
        every: u64,
        /// Videos: cloud/clutter snapshots per video, at most.
        #[arg(long, default_value_t = 20)]
        clutter_per_video: usize,
        /// Only videos whose name contains this.
        #[arg(long)]
        filter: Option<String>,
        /// Model (default: classifier.model of the configuration).
        #[arg(long)]
        model: Option<PathBuf>,
        /// Configuration for the snapshot crop, the clutter detector and the
        /// classifier (default: launch/configs/halmstad.toml).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Videos: score each labelled track by the class the system reports for
        /// it (needs --videos and --gt).
        #[arg(long, requires = "videos")]
        tracks: bool,
        /// With --tracks: video folds for fitting and judging the calibration.
        #[arg(long, default_value_t = 5, requires = "tracks")]
        folds: usize,
        /// With --tracks: the split whose tracks (videos named by --filter too)
        /// the motion model learns from: dev (when --split is val), val (when
        /// --split is dev) or none.
        #[arg(long, default_value = "dev", requires = "tracks")]
        motion_from: String,
        /// With --tracks: write the calibration fitted on every selected video
        /// (with the motion model) to this file; the trackers read
        /// `<model stem>.calibration.json` beside the model.
        #[arg(long, requires = "tracks")]
        write_calibration: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// Render every camera of the synthetic scene in process and track it with
    /// the tracker stage's per-frame code, for each scene seed; single-camera
    /// figures per camera, their mean (the demo's mean IDF1) and pooled. The
    /// demo is seed 7.
    Scene {
        /// Configuration (default: the built-in defaults, scene included).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Scene seeds: 7, 1-6 or 1,3,8-12.
        #[arg(long, default_value = "7")]
        seeds: String,
        /// Seconds of each scene (default: pipeline.seconds of the configuration).
        #[arg(long)]
        seconds: Option<f64>,
        /// KEY=VALUE over the configuration (repeatable), e.g. detector.thresh_min=20.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
        /// Write each camera's truth and tracks as MOTChallenge files
        /// (DIR/seed<S>/gt/cam<N>.txt and DIR/seed<S>/mot/cam<N>.txt).
        #[arg(long, value_name = "DIR")]
        write: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// Run capture + tracker over every video of a Halmstad-style folder
    /// (videos/*.mp4 + gt/*.txt) and report per class and overall.
    Halmstad {
        /// Folder with videos/ and gt/.
        #[arg(long)]
        data: PathBuf,
        /// Pipeline configuration for detector and tracker settings (the camera
        /// list is replaced by each video). Default: the built-in defaults,
        /// the same for every camera; launch/configs/halmstad.toml adds the
        /// labels' box convention (fitted on the training folds instead when
        /// --folds is given and the configuration sets no boxes).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Only videos whose name contains this (e.g. DRONE).
        #[arg(long)]
        filter: Option<String>,
        /// Split of the videos by number: all, dev (numbers not divisible by 4) or
        /// val (divisible by 4).
        #[arg(long, default_value = "all")]
        split: String,
        /// At most this many videos (after filter and split).
        #[arg(long)]
        limit: Option<usize>,
        /// Folder of the run folders.
        #[arg(long, default_value = "runs")]
        runs_dir: PathBuf,
        /// Print one row per video.
        #[arg(long)]
        per_video: bool,
        /// Replay each video through the tracker stage's detection and tracking
        /// code in this process (one video per core, no capture/tracker processes
        /// or shared memory): the same tracks, several times faster. Without it
        /// every video runs through the real capture and tracker processes.
        #[arg(long)]
        in_process: bool,
        /// Cross-validate over K folds of the selected videos (by video,
        /// stratified by class, the same assignment at every commit): each
        /// fold's figures, their mean ± standard deviation, the worst fold and
        /// a bootstrap interval over videos, per class and pooled. 0: no folds.
        #[arg(long, default_value_t = 0)]
        folds: usize,
        /// KEY=V1,V2,... (repeatable: every combination): run each value over
        /// every video and score each fold with the value chosen on the other
        /// folds. The first value is kept unless another beats it on the
        /// training folds by more than one standard deviation: list the
        /// simplest first. Needs --folds.
        #[arg(long = "try", value_name = "KEY=V1,V2,...")]
        tries: Vec<String>,
        /// Set each detector, tracker and tracker_stage value the
        /// configuration changes back to its default, one at a time; a value
        /// stays where it beats its default on the training folds by more than
        /// one standard deviation. Reports what each value earns and the
        /// held-out figures of each fold's pruned configuration. Needs --folds.
        #[arg(long)]
        ablate: bool,
        /// Fit the box convention of the labels (how much larger than the
        /// object each box is drawn: tracker_stage.boxes scale and pad_px) on
        /// the training folds' tracks and labels, and score each held-out
        /// fold with its fit. Needs --folds and tracker_stage.boxes at its
        /// default; with --folds and no tracker_stage.boxes in the
        /// configuration this is what happens anyway.
        #[arg(long)]
        fit_boxes: bool,
        #[arg(long)]
        json: bool,
    },
}

#[derive(Debug, Serialize)]
pub struct Figures {
    #[serde(flatten)]
    pub mot: MotMetrics,
    #[serde(flatten)]
    pub tracks: TrackMetrics,
}

pub fn figures(gt: &[MotRow], res: &[MotRow], iou: f64) -> Figures {
    Figures {
        mot: mot_metrics(gt, res, iou),
        tracks: track_metrics(gt, res, TrackThresholds::default()),
    }
}

impl EvalCmd {
    pub fn run(self) -> Result<i32> {
        eval(self)
    }
}

#[expect(
    clippy::too_many_lines,
    reason = "the dispatch of every eval subcommand to its module"
)]
fn eval(cmd: EvalCmd) -> Result<i32> {
    match cmd {
        EvalCmd::Classifier {
            videos,
            gt,
            split,
            filter,
            model,
            config,
            tracks: true,
            folds,
            motion_from,
            write_calibration,
            json,
            ..
        } => {
            let cfg = crate::datasets::halmstad::halmstad_config(config.as_deref())?;
            let (Some(videos), Some(gt)) = (videos, gt) else {
                anyhow::bail!("--tracks needs --videos DIR and --gt DIR");
            };
            track_classes::eval_track_classes(
                &cfg,
                &track_classes::TrackClassRun {
                    videos: &videos,
                    gt: &gt,
                    split: &split,
                    filter: filter.as_deref(),
                    model: model.as_deref(),
                    folds,
                    motion_from: (motion_from != "none").then_some(motion_from.as_str()),
                    write_calibration: write_calibration.as_deref(),
                    json,
                },
            )
        }
        EvalCmd::Classifier {
            videos,
            gt,
            images,
            label,
            split,
            every,
            clutter_per_video,
            filter,
            model,
            config,
            json,
            ..
        } => classifier::eval_classifier(
            videos,
            gt,
            images,
            label,
            crate::datasets::crops::Sampling {
                split,
                every,
                clutter_per_video,
                filter,
                limit: None,
            },
            model,
            config,
            json,
        ),
        EvalCmd::Mot { gt, res, iou, json } => {
            let g = read_mot(&gt, true)?;
            let r = read_mot(&res, false)?;
            let f = figures(&g, &r, iou);
            if json {
                println!("{}", serde_json::to_string_pretty(&f)?);
            } else {
                print_figures_header();
                print_figures_row(&gt.display().to_string(), &f);
            }
            Ok(0)
        }
        EvalCmd::Mtmc { gt, res, iou, json } => {
            let r = mtmc::mtmc(&gt, &res, iou)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                mtmc::print_mtmc(&r);
            }
            Ok(0)
        }
        EvalCmd::Matcher {
            run,
            modes,
            all_pairs,
            write,
            json,
        } => {
            let modes = parse_modes(&modes)?;
            let r = matcher::run(&run, &modes, all_pairs, write.as_deref(), json)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                matcher::print(&r);
            }
            Ok(0)
        }
        EvalCmd::Albl {
            data,
            copies,
            shift_s,
            config,
            mode,
            json,
        } => {
            // One of the names `--modes` of `eval matcher` takes (clap allows f, h).
            let mode = skywatch_matching::Mode::ALL
                .into_iter()
                .find(|m| m.name() == mode)
                .with_context(|| format!("--mode: '{mode}' is not f or h"))?;
            let r = albl::run(&data, copies, shift_s, config.as_deref(), mode, json)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                albl::print(&r);
            }
            Ok(0)
        }
        EvalCmd::Scene {
            config,
            seeds,
            seconds,
            sets,
            write,
            json,
        } => scene::scene(
            config.as_deref(),
            scene::SceneRun {
                seeds: &scene::parse_seeds(&seeds)?,
                seconds,
                sets: &sets,
                write: write.as_deref(),
                json,
            },
        ),
        EvalCmd::Halmstad {
            data,
            config,
            filter,
            split,
            limit,
            runs_dir,
            per_video,
            in_process,
            folds,
            tries,
            ablate,
            fit_boxes,
            json,
        } => halmstad::halmstad(
            &data,
            config.as_deref(),
            halmstad::HalmstadRun {
                filter: filter.as_deref(),
                split: &split,
                limit,
                runs_dir: &runs_dir,
                per_video,
                in_process,
                json,
                folds,
                tries: &tries,
                ablate,
                fit_boxes,
            },
        ),
    }
}

fn parse_modes(text: &str) -> Result<Vec<skywatch_matching::Mode>> {
    use skywatch_matching::Mode;
    if text == "all" {
        return Ok(Mode::ALL.to_vec());
    }
    text.split(',')
        .map(|m| {
            Mode::ALL
                .into_iter()
                .find(|x| x.name() == m.trim())
                .with_context(|| {
                    format!("--modes: '{m}' is not one of all, app, h, f, app_h, app_f")
                })
        })
        .collect()
}

pub fn print_figures_header() {
    println!(
        "{:<22} {:>6} {:>6} {:>6} {:>6} {:>6} {:>5} {:>6} {:>6} | {:>4} {:>6} {:>5} {:>5} {:>6} {:>5} {:>5} {:>6}",
        "", "IDF1", "IDP", "IDR", "MOTA", "MOTP", "IDSW", "FP", "FN", "GT", "TP%", "TF", "CT", "TME", "TC", "TCM", "false"
    );
}

pub fn print_figures_row(name: &str, f: &Figures) {
    let m = &f.mot;
    let t = &f.tracks;
    println!(
        "{:<22} {:>6.3} {:>6.3} {:>6.3} {:>6.3} {:>6.3} {:>5} {:>6} {:>6} | {:>4} {:>6.1} {:>5.2} {:>5.2} {:>6.1} {:>5.2} {:>5.2} {:>6}",
        name, m.idf1, m.idp, m.idr, m.mota, m.motp, m.idsw, m.fp, m.fn_, t.gt_tracks,
        t.tp_tracks_pct, t.tf, t.ct, t.tme, t.tc, t.tcm, t.false_tracks
    );
}
