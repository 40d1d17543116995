//! `skywatch eval ...`: metrics of result files, and the Halmstad evaluation that
//! runs the real capture (video source) and tracker processes over each video.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Subcommand;
use serde::Serialize;
use skywatch_config::{CameraConfig, Pace, PipelineConfig, SourceKind};
use skywatch_eval::{
    mot_metrics, pack_frame, pack_id, read_mot, track_metrics, MotMetrics, MotRow, TrackMetrics,
    TrackThresholds,
};
use skywatch_runtime::RunDir;

use crate::supervisor;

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
    /// recall, precision, F1, macro F1 and the confusion matrix.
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
        /// list is replaced by each video). Default: the built-in seed-001
        /// settings; launch/configs/halmstad.toml holds the ones tuned for these
        /// pan/tilt videos.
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
        #[arg(long)]
        json: bool,
    },
}

#[derive(Debug, Serialize)]
struct Figures {
    #[serde(flatten)]
    mot: MotMetrics,
    #[serde(flatten)]
    tracks: TrackMetrics,
}

fn figures(gt: &[MotRow], res: &[MotRow], iou: f64) -> Figures {
    Figures {
        mot: mot_metrics(gt, res, iou),
        tracks: track_metrics(gt, res, TrackThresholds::default()),
    }
}

/// The configuration of a Halmstad-style command (its own default).
pub fn halmstad_config(config: Option<&Path>) -> Result<PipelineConfig> {
    match config {
        Some(p) => Ok(PipelineConfig::load(p)?),
        None => match crate::repo_file("launch/configs/halmstad.toml") {
            Some(p) => Ok(PipelineConfig::load(&p)?),
            None => Ok(PipelineConfig::default()),
        },
    }
}

#[allow(clippy::too_many_arguments)]
fn eval_classifier(
    videos: Option<PathBuf>,
    gt: Option<PathBuf>,
    images: Option<PathBuf>,
    label: Option<String>,
    sampling: crate::classeval::Sampling,
    model: Option<PathBuf>,
    config: Option<PathBuf>,
    json: bool,
) -> Result<i32> {
    use crate::classeval;
    let cfg = halmstad_config(config.as_deref())?;
    let mut cls = classeval::load_classifier(&cfg, model.as_deref())?;
    let (crops, title) = match (videos, images) {
        (Some(v), None) => {
            let gt = gt.context("--videos needs --gt")?;
            let c = classeval::extract(&cfg, &v, &gt, &sampling, json)?;
            (c, format!("{} (split {})", v.display(), sampling.split))
        }
        (None, Some(dir)) => {
            let label = match label.as_deref() {
                None => None,
                Some(l) => Some(
                    skywatch_contract::ObjectClass::ALL
                        .into_iter()
                        .find(|c| c.name() == l)
                        .with_context(|| {
                            format!("--label {l}: not a class (aircraft, drone, bird, cloud)")
                        })?,
                ),
            };
            (
                classeval::read_images(&dir, label)?,
                dir.display().to_string(),
            )
        }
        _ => bail!("give --videos DIR --gt DIR, or --images DIR"),
    };
    let r = classeval::classify_all(&mut cls, &crops, json)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        print!("{}", classeval::render(&r, &title));
    }
    Ok(0)
}

#[expect(
    clippy::too_many_lines,
    reason = "the dispatch of every eval subcommand"
)]
pub fn eval(cmd: EvalCmd) -> Result<i32> {
    match cmd {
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
        } => eval_classifier(
            videos,
            gt,
            images,
            label,
            crate::classeval::Sampling {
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
            let r = mtmc(&gt, &res, iou)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                print_mtmc(&r);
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
            let r = crate::matcheval::run(&run, &modes, all_pairs, write.as_deref(), json)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                crate::matcheval::print(&r);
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
            let r = crate::albl::run(&data, copies, shift_s, config.as_deref(), mode, json)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                crate::albl::print(&r);
            }
            Ok(0)
        }
        EvalCmd::Halmstad {
            data,
            config,
            filter,
            split,
            limit,
            runs_dir,
            per_video,
            in_process,
            json,
        } => halmstad(
            &data,
            config.as_deref(),
            HalmstadRun {
                filter: filter.as_deref(),
                split: &split,
                limit,
                runs_dir: &runs_dir,
                per_video,
                in_process,
                json,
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

/// Result of `eval mtmc`: the figures over all cameras together and per camera.
#[derive(Debug, Serialize)]
pub struct MtmcReport {
    pub cameras: Vec<MtmcCamera>,
    pub overall: MotMetrics,
}

#[derive(Debug, Serialize)]
pub struct MtmcCamera {
    pub name: String,
    /// False when the result file is missing (every ground-truth box is missed).
    pub has_result: bool,
    #[serde(flatten)]
    pub metrics: MotMetrics,
}

/// Multi-camera metrics of GT_DIR/<name>.txt against RES_DIR/<name>.txt: frames of
/// camera k are packed with k, ids are kept (global), so an object that keeps
/// one id across cameras is one identity and a switch between cameras counts.
pub fn mtmc(gt_dir: &Path, res_dir: &Path, iou: f64) -> Result<MtmcReport> {
    if !res_dir.is_dir() {
        bail!("result folder {} does not exist", res_dir.display());
    }
    let mut names: Vec<String> = std::fs::read_dir(gt_dir)
        .with_context(|| format!("reading ground-truth folder {}", gt_dir.display()))?
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "txt"))
        .filter_map(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
        .collect();
    names.sort();
    if names.is_empty() {
        bail!("no ground-truth files (*.txt) in {}", gt_dir.display());
    }
    let (mut all_gt, mut all_res) = (Vec::new(), Vec::new());
    let mut cameras = Vec::new();
    for (k, name) in names.iter().enumerate() {
        let gt = read_mot(&gt_dir.join(name), true)?;
        let res_path = res_dir.join(name);
        let has_result = res_path.exists();
        let res = if has_result {
            read_mot(&res_path, false)?
        } else {
            Vec::new()
        };
        let pack = |r: &MotRow| MotRow {
            frame: pack_frame(k as u32, r.frame),
            ..*r
        };
        all_gt.extend(gt.iter().map(pack));
        all_res.extend(res.iter().map(pack));
        cameras.push(MtmcCamera {
            name: name.clone(),
            has_result,
            metrics: mot_metrics(&gt, &res, iou),
        });
    }
    Ok(MtmcReport {
        overall: mot_metrics(&all_gt, &all_res, iou),
        cameras,
    })
}

fn print_mtmc(r: &MtmcReport) {
    println!(
        "{:<22} {:>6} {:>6} {:>6} {:>5} {:>6} {:>7} {:>7}",
        "camera", "IDF1", "IDP", "IDR", "IDSW", "MOTA", "GT", "results"
    );
    let row = |name: &str, m: &MotMetrics| {
        println!(
            "{:<22} {:>6.3} {:>6.3} {:>6.3} {:>5} {:>6.3} {:>7} {:>7}",
            name, m.idf1, m.idp, m.idr, m.idsw, m.mota, m.num_gt, m.num_hyp
        )
    };
    for c in &r.cameras {
        let name = if c.has_result {
            c.name.clone()
        } else {
            format!("{} (no result)", c.name)
        };
        row(&name, &c.metrics);
    }
    row("all cameras (global)", &r.overall);
}

fn print_figures_header() {
    println!(
        "{:<22} {:>6} {:>6} {:>6} {:>6} {:>6} {:>5} {:>6} {:>6} | {:>4} {:>6} {:>5} {:>5} {:>6} {:>5} {:>5} {:>6}",
        "", "IDF1", "IDP", "IDR", "MOTA", "MOTP", "IDSW", "FP", "FN", "GT", "TP%", "TF", "CT", "TME", "TC", "TCM", "false"
    );
}

fn print_figures_row(name: &str, f: &Figures) {
    let m = &f.mot;
    let t = &f.tracks;
    println!(
        "{:<22} {:>6.3} {:>6.3} {:>6.3} {:>6.3} {:>6.3} {:>5} {:>6} {:>6} | {:>4} {:>6.1} {:>5.2} {:>5.2} {:>6.1} {:>5.2} {:>5.2} {:>6}",
        name, m.idf1, m.idp, m.idr, m.mota, m.motp, m.idsw, m.fp, m.fn_, t.gt_tracks,
        t.tp_tracks_pct, t.tf, t.ct, t.tme, t.tc, t.tcm, t.false_tracks
    );
}

/// Video number of `V_<CLASS>_<NNN>`.
fn video_number(stem: &str) -> Option<u32> {
    stem.rsplit('_').next()?.parse().ok()
}

/// Split membership by video number.
pub fn in_split(stem: &str, split: &str) -> Result<bool> {
    let n = video_number(stem).unwrap_or(0);
    Ok(match split {
        "all" => true,
        "dev" => !n.is_multiple_of(4),
        "val" => n.is_multiple_of(4),
        other => bail!("--split {other}: expected all, dev or val"),
    })
}

fn class_of(stem: &str) -> String {
    stem.split('_')
        .nth(1)
        .unwrap_or("UNKNOWN")
        .to_ascii_lowercase()
}

#[derive(Debug, Serialize)]
struct VideoResult {
    video: String,
    class: String,
    frames: u64,
    frames_dropped: u64,
    #[serde(flatten)]
    figures: Figures,
}

/// How `eval halmstad` runs.
struct HalmstadRun<'a> {
    filter: Option<&'a str>,
    split: &'a str,
    limit: Option<usize>,
    runs_dir: &'a Path,
    per_video: bool,
    in_process: bool,
    json: bool,
}

/// The videos of a Halmstad-style folder in the selection: (stem, video, gt).
fn halmstad_videos(
    data: &Path,
    filter: Option<&str>,
    split: &str,
    limit: Option<usize>,
) -> Result<Vec<(String, PathBuf, PathBuf)>> {
    let videos_dir = data.join("videos");
    let gt_dir = data.join("gt");
    let mut videos: Vec<PathBuf> = std::fs::read_dir(&videos_dir)
        .with_context(|| format!("{}: cannot read videos folder", videos_dir.display()))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().and_then(|e| e.to_str()) == Some("mp4"))
        .collect();
    videos.sort();
    let mut selected = Vec::new();
    for v in videos {
        let stem = v
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or("")
            .to_string();
        if filter.is_some_and(|f| !stem.contains(f)) || !in_split(&stem, split)? {
            continue;
        }
        let gt = gt_dir.join(format!("{stem}.txt"));
        if !gt.is_file() {
            eprintln!(
                "skywatch: {}: no ground truth {}, skipped",
                v.display(),
                gt.display()
            );
            continue;
        }
        selected.push((stem, v, gt));
    }
    if let Some(l) = limit {
        selected.truncate(l);
    }
    if selected.is_empty() {
        bail!("{}: no video with ground truth selected", data.display());
    }
    Ok(selected)
}

/// The tracks of one video as a pipeline run gives them: (frames, dropped, rows).
type VideoTracks = (u64, u64, Vec<MotRow>);

/// One video through the real capture and tracker processes.
fn pipeline_tracks(
    base: &PipelineConfig,
    video: &Path,
    gt: &Path,
    run_dir: &Path,
    bin_dir: &Path,
) -> Result<VideoTracks> {
    let mut cfg = base.clone();
    cfg.pipeline.name = "halmstad".into();
    cfg.pipeline.seconds = 0.0;
    cfg.pipeline.lossless = true;
    cfg.pipeline.max_frames = 0;
    cfg.camera = vec![CameraConfig {
        id: 0,
        source: SourceKind::Video,
        path: Some(video.display().to_string()),
        pace: Pace::Fast,
        gt: Some(gt.display().to_string()),
        ..CameraConfig::default()
    }];
    cfg.validate("halmstad evaluation")?;
    let opts = supervisor::RunOptions {
        run_dir: run_dir.to_path_buf(),
        namespace: supervisor::namespace_for("eval"),
        bin_dir: bin_dir.to_path_buf(),
        quiet: true,
        chaos_kill_every_s: None,
        rss_sample_s: None,
        retention: false,
    };
    let outcome = supervisor::run_pipeline(&cfg, &opts)?;
    let s = crate::summary::summarise(&cfg, &RunDir::new(run_dir), &outcome)?;
    let res = read_mot(&RunDir::new(run_dir).mot(0), false).unwrap_or_default();
    let cam = &s.cameras[0];
    Ok((cam.frames_processed, cam.frames_dropped, res))
}

/// One video through the tracker stage's per-frame code ([`CameraTracker`]) in
/// this process: every frame in order, confirmed tracks seen in the frame as
/// results (what the monitor writes from the tracker's batches).
pub fn replay_tracks(cfg: &PipelineConfig, video: &Path) -> Result<VideoTracks> {
    use skywatch_media::video::{GrayPairs, GrayVideo};
    use skywatch_vision::{CameraTracker, Phase};
    let path = video.display().to_string();
    let mut frames = GrayPairs::new(GrayVideo::open(
        &cfg.capture.ffmpeg,
        &cfg.capture.ffprobe,
        &path,
    )?);
    let mut cam = CameraTracker::new(cfg.camera_params(), 1);
    if let Some(v) = skywatch_stage::sky_verifier(cfg)? {
        cam.set_verifier(v);
    }
    let mut rows = Vec::new();
    let mut seq = 0u64;
    while let Some((prev, curr)) = frames.next_pair()? {
        cam.step(prev, curr, seq)
            .with_context(|| format!("{path}: frame {seq}"))?;
        for t in cam.tracker().tracks() {
            if t.phase != Phase::Confirmed || t.missed != 0 {
                continue;
            }
            let (x, y, bw, bh) = cam.report_box(t);
            rows.push(MotRow {
                frame: seq + 1,
                id: t.id,
                x: x as f64,
                y: y as f64,
                w: bw as f64,
                h: bh as f64,
                conf: t.score as f64,
                class: -1,
            });
        }
        seq += 1;
    }
    Ok((seq, 0, rows))
}

fn write_results(path: &Path, rows: &[MotRow]) -> Result<()> {
    use std::io::Write;
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let f = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut w = std::io::BufWriter::new(f);
    for r in rows {
        skywatch_eval::mot::write_result_line(&mut w, r)?;
    }
    w.flush()
        .with_context(|| format!("writing {}", path.display()))
}

/// [`replay_tracks`] of every video, one worker thread per core; results in the
/// order of `videos`.
fn replay_all(
    cfg: &PipelineConfig,
    videos: &[(String, PathBuf, PathBuf)],
    bar: &indicatif::ProgressBar,
) -> Result<Vec<VideoTracks>> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::sync::Mutex;
    let next = AtomicUsize::new(0);
    let out: Mutex<Vec<Option<Result<VideoTracks>>>> =
        Mutex::new((0..videos.len()).map(|_| None).collect());
    let workers = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        .min(videos.len());
    std::thread::scope(|s| {
        for _ in 0..workers {
            s.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                if i >= videos.len() || supervisor::stop_requested() {
                    break;
                }
                let r = replay_tracks(cfg, &videos[i].1);
                if let Ok(mut o) = out.lock() {
                    o[i] = Some(r);
                }
                bar.inc(1);
            });
        }
    });
    let out = out
        .into_inner()
        .map_err(|_| anyhow::anyhow!("a replay worker panicked"))?;
    let mut all = Vec::with_capacity(videos.len());
    for (r, (stem, _, _)) in out.into_iter().zip(videos) {
        match r {
            Some(r) => all.push(r.with_context(|| format!("replaying {stem}"))?),
            None => bail!("interrupted before {stem}"),
        }
    }
    Ok(all)
}

#[expect(
    clippy::too_many_lines,
    reason = "one evaluation: the pipeline run per video, then per-class and pooled scoring"
)]
fn halmstad(data: &Path, config: Option<&Path>, run: HalmstadRun<'_>) -> Result<i32> {
    let HalmstadRun {
        filter,
        split,
        limit,
        runs_dir,
        per_video,
        in_process,
        json,
    } = run;
    let selected = halmstad_videos(data, filter, split, limit)?;
    let base = match config {
        Some(p) => PipelineConfig::load(p)?,
        None => PipelineConfig::default(),
    };
    let eval_dir = runs_dir.join(crate::run_id("eval-halmstad"));
    std::fs::create_dir_all(&eval_dir)
        .with_context(|| format!("creating {}", eval_dir.display()))?;
    let bar = crate::progress::bar(
        selected.len(),
        "{bar:40} {pos}/{len} videos  {elapsed} (eta {eta})  {msg}",
        json,
    );
    let tracks: Vec<VideoTracks> = if in_process {
        bar.set_message("in process");
        let all = replay_all(&base, &selected, &bar)?;
        // The results as a pipeline run leaves them: <eval>/<video>/mot/cam0.txt.
        for ((stem, _, _), (_, _, rows)) in selected.iter().zip(&all) {
            let path = RunDir::new(eval_dir.join(stem)).mot(0);
            write_results(&path, rows)?;
        }
        all
    } else {
        let bin_dir = crate::bin_dir()?;
        let mut all = Vec::new();
        for (stem, video, gt_path) in &selected {
            if supervisor::stop_requested() {
                break;
            }
            bar.set_message(stem.clone());
            all.push(pipeline_tracks(
                &base,
                video,
                gt_path,
                &eval_dir.join(stem),
                &bin_dir,
            )?);
            bar.inc(1);
        }
        all
    };
    let mut results = Vec::new();
    let mut pooled_gt: BTreeMap<String, Vec<MotRow>> = BTreeMap::new();
    let mut pooled_res: BTreeMap<String, Vec<MotRow>> = BTreeMap::new();
    for (i, ((stem, _, gt_path), (frames, dropped, res))) in
        selected.iter().zip(&tracks).enumerate()
    {
        let gt = read_mot(gt_path, true)?;
        let class = class_of(stem);
        for key in [class.clone(), "all".to_string()] {
            pooled_gt
                .entry(key.clone())
                .or_default()
                .extend(gt.iter().map(|r| MotRow {
                    frame: pack_frame(i as u32, r.frame),
                    id: pack_id(i as u32, r.id),
                    ..*r
                }));
            pooled_res
                .entry(key)
                .or_default()
                .extend(res.iter().map(|r| MotRow {
                    frame: pack_frame(i as u32, r.frame),
                    id: pack_id(i as u32, r.id),
                    ..*r
                }));
        }
        results.push(VideoResult {
            video: stem.clone(),
            class,
            frames: *frames,
            frames_dropped: *dropped,
            figures: figures(&gt, res, 0.5),
        });
    }
    bar.finish_and_clear();
    let mut pooled = BTreeMap::new();
    for (k, gt) in &pooled_gt {
        let res = pooled_res.get(k).map(Vec::as_slice).unwrap_or(&[]);
        let videos = results
            .iter()
            .filter(|r| k == "all" || &r.class == k)
            .count();
        let f = figures(gt, res, 0.5);
        let false_per_video = f.tracks.false_tracks as f64 / videos.max(1) as f64;
        pooled.insert(k.clone(), (videos, f, false_per_video));
    }
    #[derive(Serialize)]
    struct Report<'a> {
        data: String,
        split: &'a str,
        videos: &'a [VideoResult],
        pooled: BTreeMap<String, serde_json::Value>,
        run_folder: String,
    }
    let report = Report {
        data: data.display().to_string(),
        split,
        videos: &results,
        pooled: pooled
            .iter()
            .map(|(k, (n, f, fpv))| {
                let mut v = serde_json::to_value(f).unwrap_or_default();
                if let Some(o) = v.as_object_mut() {
                    o.insert("videos".into(), (*n).into());
                    o.insert("false_tracks_per_video".into(), (*fpv).into());
                }
                (k.clone(), v)
            })
            .collect(),
        run_folder: eval_dir.display().to_string(),
    };
    let text = serde_json::to_string_pretty(&report)?;
    std::fs::write(eval_dir.join("report.json"), &text)?;
    if json {
        println!("{text}");
        return Ok(0);
    }
    print_figures_header();
    if per_video {
        for r in &results {
            print_figures_row(&r.video, &r.figures);
        }
        println!();
    }
    for (k, (n, f, fpv)) in &pooled {
        print_figures_row(&format!("{k} ({n} videos)"), f);
        let _ = fpv;
    }
    if let Some((n, _, fpv)) = pooled.get("all") {
        println!("false tracks per video: {fpv:.2} over {n} videos (split {split})");
    }
    let dropped: u64 = results.iter().map(|r| r.frames_dropped).sum();
    println!("frames dropped: {dropped} (lossless runs)");
    println!("report: {}", eval_dir.join("report.json").display());
    Ok(0)
}
