//! `eval halmstad`: the real capture and tracker (or their per-frame code in
//! process) over each labelled video, scored per class and pooled.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::Serialize;
use skywatch_config::{CameraConfig, Pace, PipelineConfig, SourceKind};
use skywatch_eval::{pack_frame, pack_id, read_mot, MotRow};
use skywatch_runtime::RunDir;

use super::{figures, print_figures_header, print_figures_row, Figures};
use crate::datasets::halmstad::{class_of, halmstad_videos};
use crate::supervisor;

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
pub struct HalmstadRun<'a> {
    pub filter: Option<&'a str>,
    pub split: &'a str,
    pub limit: Option<usize>,
    pub runs_dir: &'a Path,
    pub per_video: bool,
    pub in_process: bool,
    pub json: bool,
}

/// The tracks of one video as a pipeline run gives them: (frames, dropped, rows).
pub type VideoTracks = (u64, u64, Vec<MotRow>);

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
pub fn halmstad(data: &Path, config: Option<&Path>, run: HalmstadRun<'_>) -> Result<i32> {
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
    let eval_dir = runs_dir.join(crate::paths::run_id("eval-halmstad"));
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
        let bin_dir = crate::paths::bin_dir()?;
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
