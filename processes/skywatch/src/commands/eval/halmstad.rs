//! `eval halmstad`: the real capture and tracker (or their per-frame code in
//! process) over each labelled video, scored per class and pooled.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::Serialize;
use skywatch_config::{CameraConfig, Pace, PipelineConfig, SourceKind};
use skywatch_eval::{pack_frame, pack_id, read_mot, MotRow};
use skywatch_runtime::RunDir;

use super::folds::Counts;
use super::{figures, print_figures_header, print_figures_row, Figures};
use crate::datasets::halmstad::{class_of, halmstad_videos};
use crate::supervisor;

#[derive(Debug, Serialize)]
pub struct VideoResult {
    pub video: String,
    pub class: String,
    frames: u64,
    /// The last frame the ground truth labels.
    labelled_frames: u64,
    frames_dropped: u64,
    /// What the frames said of the camera (in process only).
    #[serde(skip_serializing_if = "InputNotes::is_empty")]
    input: InputNotes,
    #[serde(flatten)]
    pub figures: Figures,
}

/// What a video's frames said of the camera: black and frozen stretches, and
/// a change of the stream's format (its frames scaled to the first size).
#[derive(Debug, Clone, Default, Serialize)]
pub struct InputNotes {
    #[serde(flatten)]
    pub stretches: skywatch_vision::input::Stretches,
    /// The new format and the frame near which it was noticed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub format_change: Option<String>,
}

impl InputNotes {
    fn is_empty(&self) -> bool {
        self.stretches.is_empty() && self.format_change.is_none()
    }

    /// "black frames …; frozen frames …; the stream changed to …".
    fn describe(&self) -> String {
        let mut parts = Vec::new();
        let s = self.stretches.describe();
        if !s.is_empty() {
            parts.push(s);
        }
        if let Some(c) = &self.format_change {
            parts.push(c.clone());
        }
        parts.join("; ")
    }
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
    /// Cross-validation folds (0: none).
    pub folds: usize,
    /// `KEY=V1,V2,…` values to choose between on the training folds.
    pub tries: &'a [String],
    /// Set each detection and tracking value that differs from its default
    /// back, one at a time, and prune on the training folds.
    pub ablate: bool,
    /// Fit the labels' box convention on the training folds and score each
    /// held-out fold with it.
    pub fit_boxes: bool,
}

/// The tracks of one video as a pipeline run gives them.
#[derive(Debug, Default)]
pub struct VideoTracks {
    /// Frames tracked.
    pub frames: u64,
    /// Frames dropped (pipeline runs).
    pub dropped: u64,
    /// The confirmed tracks seen in each frame.
    pub rows: Vec<MotRow>,
    /// What the frames said of the camera (in process).
    pub input: InputNotes,
}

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
    Ok(VideoTracks {
        frames: cam.frames_processed,
        dropped: cam.frames_dropped,
        rows: res,
        input: InputNotes::default(),
    })
}

/// One video through the tracker stage's per-frame code ([`CameraTracker`]) in
/// this process: every frame in order, confirmed tracks seen in the frame as
/// results (what the monitor writes from the tracker's batches).
pub fn replay_tracks(cfg: &PipelineConfig, video: &Path) -> Result<VideoTracks> {
    replay(cfg, video, |_, _, _, _| Ok(()))
}

/// What [`replay`] shows its per-frame hook: the video's frame rate.
pub struct ReplayInfo {
    /// Frames per second as the video says.
    pub fps: f64,
}

/// [`replay_tracks`] with `after(sequence, frame, camera, info)` called after
/// each frame has been tracked (`frame`: the gray frame just stepped, its
/// sequence number from 0). Black and frozen frames and a change of the
/// stream's format are noted on the way; tracking goes on through them.
pub fn replay(
    cfg: &PipelineConfig,
    video: &Path,
    mut after: impl FnMut(
        u64,
        skywatch_vision::GrayRef<'_>,
        &skywatch_vision::CameraTracker,
        &ReplayInfo,
    ) -> Result<()>,
) -> Result<VideoTracks> {
    use skywatch_media::video::{GrayPairs, GrayVideo};
    use skywatch_vision::input::frame_kind;
    use skywatch_vision::CameraTracker;
    let path = video.display().to_string();
    let mut frames = GrayPairs::new(GrayVideo::open(
        &cfg.capture.ffmpeg,
        &cfg.capture.ffprobe,
        &path,
    )?);
    let info = ReplayInfo {
        fps: frames.video.fps,
    };
    let mut cam = CameraTracker::new(cfg.camera_params(), 1);
    if let Some((v, view)) = skywatch_stage::sky_verifier(cfg)? {
        cam.set_verifier(v, view);
    }
    let mut rows = Vec::new();
    let mut input = InputNotes::default();
    let mut seq = 0u64;
    while let Some((prev, curr)) = frames.next_pair()? {
        input.stretches.push(seq + 1, frame_kind(prev, curr));
        cam.step(prev, curr, seq)
            .with_context(|| format!("{path}: frame {seq}"))?;
        after(seq, curr, &cam, &info).with_context(|| format!("{path}: frame {seq}"))?;
        push_seen_tracks(&cam, seq, &mut rows);
        seq += 1;
        if input.format_change.is_none() {
            if let Some(f) = frames.video.format_change() {
                input.format_change = Some(format!(
                    "the stream changed to {f} near frame {seq}; its frames are scaled to {}x{}",
                    frames.video.width, frames.video.height
                ));
            }
        }
    }
    Ok(VideoTracks {
        frames: seq,
        dropped: 0,
        rows,
        input,
    })
}

/// The confirmed tracks `cam` saw in frame `sequence` (0-based), as the
/// monitor writes them from the tracker's batch: MOT rows of frame `sequence + 1`.
pub fn push_seen_tracks(
    cam: &skywatch_vision::CameraTracker,
    sequence: u64,
    rows: &mut Vec<MotRow>,
) {
    for t in cam.tracker().tracks() {
        if t.phase != skywatch_vision::Phase::Confirmed || t.missed != 0 {
            continue;
        }
        let (x, y, bw, bh) = cam.report_box(t);
        rows.push(MotRow {
            frame: sequence + 1,
            id: t.id,
            x: x as f64,
            y: y as f64,
            w: bw as f64,
            h: bh as f64,
            conf: t.score as f64,
            class: -1,
        });
    }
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

/// A video that could not be read or run: said with the reason, and scored
/// with no tracks (every labelled box missed), so the other videos go on.
fn unreadable(stem: &str, e: &anyhow::Error) -> VideoTracks {
    eprintln!("skywatch: {stem}: {e:#}; scored as missed");
    VideoTracks::default()
}

/// `f` of every item, one worker thread per core, results in the order of
/// `items`; `None` when a stop was asked for before every item was done.
pub fn parallel_map<T: Sync, R: Send>(
    items: &[T],
    bar: &indicatif::ProgressBar,
    f: impl Fn(&T) -> R + Sync,
) -> Result<Vec<Option<R>>> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::sync::Mutex;
    let next = AtomicUsize::new(0);
    let out: Mutex<Vec<Option<R>>> = Mutex::new((0..items.len()).map(|_| None).collect());
    let workers = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        .min(items.len());
    std::thread::scope(|s| {
        for _ in 0..workers {
            s.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                if i >= items.len() || supervisor::stop_requested() {
                    break;
                }
                let r = f(&items[i]);
                if let Ok(mut o) = out.lock() {
                    o[i] = Some(r);
                }
                bar.inc(1);
            });
        }
    });
    out.into_inner()
        .map_err(|_| anyhow::anyhow!("a worker thread panicked"))
}

/// [`replay_tracks`] of every video in parallel; results in the order of
/// `videos`.
fn replay_all(
    cfg: &PipelineConfig,
    videos: &[(String, PathBuf, PathBuf)],
    bar: &indicatif::ProgressBar,
) -> Result<Vec<VideoTracks>> {
    let out = parallel_map(videos, bar, |(_, video, _)| replay_tracks(cfg, video))?;
    let mut all = Vec::with_capacity(videos.len());
    for (r, (stem, _, _)) in out.into_iter().zip(videos) {
        match r {
            Some(Ok(t)) => all.push(t),
            Some(Err(e)) => all.push(unreadable(stem, &e)),
            None => bail!("interrupted before {stem}"),
        }
    }
    Ok(all)
}

/// The tracks of every selected video under `cfg`, through the real processes
/// or in process; results are left in `<dir>/<video>/mot/cam0.txt` either way.
fn track_all(
    cfg: &PipelineConfig,
    selected: &[(String, PathBuf, PathBuf)],
    in_process: bool,
    dir: &Path,
    bar: &indicatif::ProgressBar,
) -> Result<Vec<VideoTracks>> {
    if in_process {
        bar.set_message("in process");
        let all = replay_all(cfg, selected, bar)?;
        for ((stem, _, _), t) in selected.iter().zip(&all) {
            write_results(&RunDir::new(dir.join(stem)).mot(0), &t.rows)?;
        }
        return Ok(all);
    }
    let bin_dir = crate::paths::bin_dir()?;
    let mut all = Vec::new();
    for (stem, video, gt_path) in selected {
        if supervisor::stop_requested() {
            break;
        }
        bar.set_message(stem.clone());
        match pipeline_tracks(cfg, video, gt_path, &dir.join(stem), &bin_dir) {
            Ok(t) => all.push(t),
            Err(e) => all.push(unreadable(stem, &e)),
        }
        bar.inc(1);
    }
    Ok(all)
}

/// The ground truth of every selected video, read once for every candidate.
fn read_gts(selected: &[(String, PathBuf, PathBuf)]) -> Result<Vec<Vec<MotRow>>> {
    selected
        .iter()
        .map(|(_, _, gt_path)| Ok(read_mot(gt_path, true)?))
        .collect()
}

/// Each video's figures.
fn score_all(
    selected: &[(String, PathBuf, PathBuf)],
    gts: &[Vec<MotRow>],
    tracks: &[VideoTracks],
) -> Vec<VideoResult> {
    selected
        .iter()
        .zip(gts)
        .zip(tracks)
        .map(|(((stem, _, _), gt), t)| VideoResult {
            video: stem.clone(),
            class: class_of(stem),
            frames: t.frames,
            labelled_frames: gt.iter().map(|r| r.frame).max().unwrap_or(0),
            frames_dropped: t.dropped,
            input: t.input.clone(),
            figures: figures(gt, &t.rows, 0.5),
        })
        .collect()
}

/// Says which videos ended before their labels do (a truncated or damaged
/// file): those frames are scored as missed; and which had black or frozen
/// stretches or changed their format.
fn warn_short(results: &[VideoResult]) {
    for r in results.iter().filter(|r| !r.input.is_empty()) {
        eprintln!(
            "skywatch: {}: {}; tracking went on through them",
            r.video,
            r.input.describe()
        );
    }
    for r in results.iter().filter(|r| r.frames < r.labelled_frames) {
        eprintln!(
            "skywatch: {}: {} frames decoded, the ground truth labels frames up to {}: \
             frames {}-{} are scored as missed",
            r.video,
            r.frames,
            r.labelled_frames,
            r.frames + 1,
            r.labelled_frames
        );
    }
}

/// The figures per class and over all videos (`all`), pooled from the rows of
/// every video: (videos, figures, false tracks per video).
fn pool(
    selected: &[(String, PathBuf, PathBuf)],
    gts: &[Vec<MotRow>],
    tracks: &[VideoTracks],
    results: &[VideoResult],
) -> BTreeMap<String, (usize, Figures, f64)> {
    let mut pooled_gt: BTreeMap<String, Vec<MotRow>> = BTreeMap::new();
    let mut pooled_res: BTreeMap<String, Vec<MotRow>> = BTreeMap::new();
    for (i, (((stem, _, _), gt), t)) in selected.iter().zip(gts).zip(tracks).enumerate() {
        let res = &t.rows;
        let pack = |r: &MotRow| MotRow {
            frame: pack_frame(i as u32, r.frame),
            id: pack_id(i as u32, r.id),
            ..*r
        };
        for key in [class_of(stem), "all".to_string()] {
            pooled_gt
                .entry(key.clone())
                .or_default()
                .extend(gt.iter().map(pack));
            pooled_res
                .entry(key)
                .or_default()
                .extend(res.iter().map(pack));
        }
    }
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
    pooled
}

/// Candidate configurations of `--try KEY=V1,V2,…` (several: every
/// combination), the first value of each key first: (label, configuration).
fn candidates(base: &PipelineConfig, tries: &[String]) -> Result<Vec<Candidate>> {
    let mut out = vec![(String::new(), base.clone())];
    for t in tries {
        let (key, values) = t
            .split_once('=')
            .with_context(|| format!("--try {t}: expected KEY=V1,V2,..."))?;
        let values: Vec<&str> = values.split(',').map(str::trim).collect();
        if values.len() < 2 {
            bail!("--try {t}: give at least two values to choose between");
        }
        let mut next = Vec::new();
        for (label, cfg) in &out {
            for v in &values {
                let origin = format!("--try {key}={v}");
                let c = cfg.with_value(key.trim(), v, &origin)?;
                let sep = if label.is_empty() { "" } else { " " };
                next.push((format!("{label}{sep}{}={v}", key.trim()), c));
            }
        }
        out = next;
    }
    Ok(out)
}

/// A value the configuration changes: (key, value, default), as TOML text.
type Changed = (String, String, String);
/// A labelled candidate configuration.
type Candidate = (String, PipelineConfig);

/// The sections an ablation sets back: what the per-camera chain reads.
const ABLATED_SECTIONS: [&str; 3] = ["detector", "tracker", "tracker_stage"];

/// The configuration as given, then one candidate per value of
/// [`ABLATED_SECTIONS`] that differs from its default, with that value set
/// back; and those values: (key, value, default).
fn ablation_candidates(base: &PipelineConfig) -> Result<(Vec<Candidate>, Vec<Changed>)> {
    let mut keys = Vec::new();
    let mut out = vec![(String::new(), base.clone())];
    for (key, value, default) in base.changed_keys(&ABLATED_SECTIONS) {
        let origin = format!("--ablate {key} = {default}");
        match base.with_value(&key, &default, &origin) {
            Ok(cfg) => {
                out.push((format!("{key} = {default} (was {value})"), cfg));
                keys.push((key, value, default));
            }
            // A value others depend on cannot be set back alone: it stays.
            Err(e) => eprintln!("skywatch: {e}; {key} is kept, not ablated"),
        }
    }
    if keys.is_empty() {
        bail!("--ablate: the configuration sets no detector, tracker or tracker_stage value beyond the defaults that can be set back alone");
    }
    Ok((out, keys))
}

/// Prunes on the training folds of each held-out fold (a value stays when it
/// earns its place there), runs each fold's pruned configuration and scores
/// it on its held-out fold.
#[expect(
    clippy::too_many_arguments,
    reason = "the ablation's inputs: what was run, how it was scored, where the pruned runs go"
)]
fn prune(
    base: &PipelineConfig,
    keys: &[Changed],
    by_candidate: &[Vec<Counts>],
    classes: &[String],
    cv: &super::folds::CvReport,
    selected: &[(String, PathBuf, PathBuf)],
    gts: &[Vec<MotRow>],
    run: &HalmstadRun<'_>,
    eval_dir: &Path,
) -> Result<super::folds::AblationReport> {
    use super::folds::{earns_place, KeyCv};
    let k = cv.folds;
    let folds: Vec<usize> = cv.assignment.iter().map(|(_, f)| *f).collect();
    let kept_per_fold: Vec<Vec<String>> = (0..k)
        .map(|held| {
            keys.iter()
                .enumerate()
                .filter(|(i, _)| earns_place(by_candidate, i + 1, &folds, k, Some(held)).0)
                .map(|(_, (key, _, _))| key.clone())
                .collect()
        })
        .collect();
    let key_cv = keys
        .iter()
        .enumerate()
        .map(|(i, (key, value, default))| {
            let (_, gain, gain_sd) = earns_place(by_candidate, i + 1, &folds, k, None);
            KeyCv {
                key: key.clone(),
                value: value.clone(),
                default: default.clone(),
                gain,
                gain_sd,
                kept_in_folds: kept_per_fold.iter().filter(|f| f.contains(key)).count(),
            }
        })
        .collect();
    // Each distinct pruned configuration runs once.
    let mut runs: Vec<(Vec<String>, Vec<Counts>)> = Vec::new();
    let mut held_out = vec![Counts::default(); selected.len()];
    for (held, kept) in kept_per_fold.iter().enumerate() {
        let at = match runs.iter().position(|(k, _)| k == kept) {
            Some(at) => at,
            None => {
                let mut cfg = base.clone();
                for (key, _, default) in keys.iter().filter(|(key, _, _)| !kept.contains(key)) {
                    // A value another kept value needs stays.
                    match cfg.with_value(key, default, &format!("--ablate {key} = {default}")) {
                        Ok(c) => cfg = c,
                        Err(e) => eprintln!("skywatch: {e}; {key} is kept in fold {held}"),
                    }
                }
                let bar = crate::progress::bar(
                    selected.len(),
                    "{bar:40} {pos}/{len} videos  {msg}",
                    run.json,
                );
                bar.set_message(format!("pruned configuration of fold {held}"));
                let dir = eval_dir.join(format!("pruned-{}", runs.len()));
                let tracks = track_all(&cfg, selected, run.in_process, &dir, &bar)?;
                bar.finish_and_clear();
                let counts = score_all(selected, gts, &tracks)
                    .iter()
                    .map(|r| Counts::of(&r.figures))
                    .collect();
                runs.push((kept.clone(), counts));
                runs.len() - 1
            }
        };
        for (v, &f) in folds.iter().enumerate() {
            if f == held {
                held_out[v] = runs[at].1[v];
            }
        }
    }
    Ok(super::folds::AblationReport {
        keys: key_cv,
        kept_per_fold,
        pruned: cv.groups(classes, &held_out),
    })
}

/// Every candidate over every video: the tracks of the first (the
/// configuration as given, pooled by the caller) and every candidate's
/// per-video figures.
fn run_candidates(
    cands: &[Candidate],
    selected: &[(String, PathBuf, PathBuf)],
    gts: &[Vec<MotRow>],
    run: &HalmstadRun<'_>,
    eval_dir: &Path,
) -> Result<(Vec<VideoTracks>, Vec<Vec<VideoResult>>)> {
    let bar = crate::progress::bar(
        selected.len() * cands.len(),
        "{bar:40} {pos}/{len} videos  {elapsed} (eta {eta})  {msg}",
        run.json,
    );
    let mut given_tracks = Vec::new();
    let mut scored = Vec::new();
    for (i, (label, cfg)) in cands.iter().enumerate() {
        let dir = if cands.len() == 1 {
            eval_dir.to_path_buf()
        } else {
            bar.println(format!("candidate {i}: {label}"));
            eval_dir.join(format!("candidate-{i}"))
        };
        let mut tracks = track_all(cfg, selected, run.in_process, &dir, &bar)?;
        if run.fit_boxes {
            fit_boxes_by_fold(selected, gts, &mut tracks, run.folds, &bar);
        }
        let results = score_all(selected, gts, &tracks);
        if i == 0 {
            warn_short(&results);
            given_tracks = tracks;
        }
        scored.push(results);
    }
    bar.finish_and_clear();
    Ok((given_tracks, scored))
}

/// Each fold's tracks redrawn in the box convention fitted on the other
/// folds' tracks and labels (the folds of the cross-validation); the fits are
/// said on stderr.
fn fit_boxes_by_fold(
    selected: &[(String, PathBuf, PathBuf)],
    gts: &[Vec<MotRow>],
    tracks: &mut [VideoTracks],
    folds: usize,
    bar: &indicatif::ProgressBar,
) {
    let stems: Vec<String> = selected.iter().map(|(s, _, _)| s.clone()).collect();
    let classes: Vec<String> = stems.iter().map(|s| class_of(s)).collect();
    let fold = super::folds::assign_folds(&stems, &classes, folds);
    let fits: Vec<_> = (0..folds)
        .map(|k| {
            super::boxfit::fit(
                (0..tracks.len())
                    .filter(|&v| fold[v] != k)
                    .map(|v| (&gts[v][..], &tracks[v].rows[..])),
            )
        })
        .collect();
    for (k, c) in fits.iter().enumerate() {
        match c {
            Some(c) => bar.suspend(|| {
                eprintln!(
                    "fold {k}: box convention fitted on the other folds: scale {:.3}, pad_px {:.1}",
                    c.scale, c.pad_px
                )
            }),
            None => bar.suspend(|| {
                eprintln!(
                    "fold {k}: too few tracked labels on the other folds to fit a box convention; boxes as reported"
                )
            }),
        }
    }
    // On every video at once: the convention of a model's crops trained on them.
    if let Some(c) =
        super::boxfit::fit((0..tracks.len()).map(|v| (&gts[v][..], &tracks[v].rows[..])))
    {
        bar.suspend(|| {
            eprintln!(
                "all {} videos: box convention scale {:.3}, pad_px {:.1}",
                tracks.len(),
                c.scale,
                c.pad_px
            )
        });
    }
    for (v, t) in tracks.iter_mut().enumerate() {
        if let Some(c) = &fits[fold[v]] {
            super::boxfit::apply(c, &mut t.rows);
        }
    }
}

/// Whether the labels' box convention is fitted on the training folds: when
/// asked (`--fit-boxes`, which needs folds and no configured boxes), and
/// whenever there are folds and the configuration does not state the
/// convention (a fact of the ground truth, estimated from it).
fn fit_boxes(base: &PipelineConfig, run: &HalmstadRun<'_>) -> Result<bool> {
    let boxes_unset = base.tracker_stage.chain.boxes == skywatch_vision::BoxConvention::default();
    if run.fit_boxes {
        if run.folds < 2 {
            bail!("--fit-boxes fits on the training folds: give --folds 2 or more");
        }
        if !boxes_unset {
            bail!(
                "--fit-boxes fits the box convention itself: leave tracker_stage.boxes at its default (scale 1, pad_px 0) in the configuration"
            );
        }
    }
    if boxes_unset && run.folds < 2 && !run.json {
        eprintln!(
            "skywatch: boxes as reported (the configuration sets no tracker_stage.boxes, and without --folds there are no training folds to fit the labels' convention on): the Halmstad labels draw their boxes larger than the objects, so overlaps will be low"
        );
    }
    Ok(boxes_unset && run.folds >= 2)
}

pub fn halmstad(data: &Path, config: Option<&Path>, mut run: HalmstadRun<'_>) -> Result<i32> {
    let selected = halmstad_videos(data, run.filter, run.split, run.limit)?;
    let base = match config {
        Some(p) => PipelineConfig::load(p)?,
        None => PipelineConfig::default(),
    };
    let (cands, ablated) = if run.ablate {
        if !run.tries.is_empty() {
            bail!("--ablate and --try: one at a time");
        }
        ablation_candidates(&base)?
    } else {
        (candidates(&base, run.tries)?, Vec::new())
    };
    run.fit_boxes = fit_boxes(&base, &run)?;
    if run.folds == 1 || (cands.len() > 1 && run.folds < 2) {
        bail!(
            "--folds {}: cross-validation needs at least 2 folds (--try and --ablate need --folds)",
            run.folds
        );
    }
    let eval_dir = run.runs_dir.join(crate::paths::run_id("eval-halmstad"));
    std::fs::create_dir_all(&eval_dir)
        .with_context(|| format!("creating {}", eval_dir.display()))?;
    let gts = read_gts(&selected)?;
    let (given_tracks, scored) = run_candidates(&cands, &selected, &gts, &run, &eval_dir)?;
    let results = &scored[0];
    let pooled = pool(&selected, &gts, &given_tracks, results);
    let classes: Vec<String> = results.iter().map(|r| r.class.clone()).collect();
    let by_candidate: Vec<Vec<Counts>> = scored
        .iter()
        .map(|r| r.iter().map(|v| Counts::of(&v.figures)).collect())
        .collect();
    let cv = if run.folds >= 2 {
        let n = if run.ablate { 1 } else { cands.len() };
        let labels: Vec<String> = cands.iter().take(n).map(|(l, _)| l.clone()).collect();
        let stems: Vec<String> = results.iter().map(|r| r.video.clone()).collect();
        Some(super::folds::CvReport::new(
            labels,
            stems,
            classes.clone(),
            &by_candidate[..n],
            run.folds,
        ))
    } else {
        None
    };
    let ablation = match &cv {
        Some(cv) if run.ablate => Some(prune(
            &base,
            &ablated,
            &by_candidate,
            &classes,
            cv,
            &selected,
            &gts,
            &run,
            &eval_dir,
        )?),
        _ => None,
    };
    let report = Report {
        data: data.display().to_string(),
        split: run.split,
        videos: results,
        pooled: pooled_json(&pooled),
        cross_validation: cv.as_ref(),
        ablation: ablation.as_ref(),
        run_folder: eval_dir.display().to_string(),
    };
    let text = serde_json::to_string_pretty(&report)?;
    std::fs::write(eval_dir.join("report.json"), &text)?;
    if run.json {
        println!("{text}");
        return Ok(0);
    }
    if cands.len() == 1 {
        print_pooled(&pooled, results, run.per_video, run.split);
    }
    if let Some(cv) = &cv {
        cv.print();
    }
    if let Some(a) = &ablation {
        a.print(run.folds);
    }
    println!("report: {}", eval_dir.join("report.json").display());
    Ok(0)
}

#[derive(Serialize)]
struct Report<'a> {
    data: String,
    split: &'a str,
    videos: &'a [VideoResult],
    pooled: BTreeMap<String, serde_json::Value>,
    #[serde(skip_serializing_if = "Option::is_none")]
    cross_validation: Option<&'a super::folds::CvReport>,
    #[serde(skip_serializing_if = "Option::is_none")]
    ablation: Option<&'a super::folds::AblationReport>,
    run_folder: String,
}

fn pooled_json(
    pooled: &BTreeMap<String, (usize, Figures, f64)>,
) -> BTreeMap<String, serde_json::Value> {
    pooled
        .iter()
        .map(|(k, (n, f, fpv))| {
            let mut v = serde_json::to_value(f).unwrap_or_default();
            if let Some(o) = v.as_object_mut() {
                o.insert("videos".into(), (*n).into());
                o.insert("false_tracks_per_video".into(), (*fpv).into());
            }
            (k.clone(), v)
        })
        .collect()
}

fn print_pooled(
    pooled: &BTreeMap<String, (usize, Figures, f64)>,
    results: &[VideoResult],
    per_video: bool,
    split: &str,
) {
    print_figures_header();
    if per_video {
        for r in results {
            print_figures_row(&r.video, &r.figures);
        }
        println!();
    }
    for (k, (n, f, _)) in pooled {
        print_figures_row(&format!("{k} ({n} videos)"), f);
    }
    if let Some((n, _, fpv)) = pooled.get("all") {
        println!("false tracks per video: {fpv:.2} over {n} videos (split {split})");
    }
    let dropped: u64 = results.iter().map(|r| r.frames_dropped).sum();
    println!("frames dropped: {dropped} (lossless runs)");
}
