//! The run summary: counters, merged latency histograms, accuracy against ground
//! truth, written to `summary.json` and printed as a table.

use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result};
use serde::Serialize;
use skywatch_config::{PipelineConfig, SourceKind};
use skywatch_eval::{
    mot::{read_mot, write_gt_line},
    mot_metrics, track_metrics, MotRow, TrackThresholds,
};
use skywatch_runtime::names::{counter, histogram};
use skywatch_runtime::stats::{merge_histograms, read_stats, Percentiles};
use skywatch_runtime::RunDir;
use skywatch_sim::Scene;

use crate::supervisor::RunOutcome;

#[derive(Debug, Clone, Serialize, Default)]
pub struct CameraSummary {
    pub id: u32,
    pub source: String,
    pub frames_published: u64,
    /// Frames lost anywhere between the source and the tracker (capture drops plus
    /// sequence gaps the tracker saw).
    pub frames_dropped: u64,
    pub frames_processed: u64,
    pub bad_frames: u64,
    pub frame_bytes_copied_capture: u64,
    pub frame_bytes_copied_tracker: u64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub idf1: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub idp: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub idr: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mota: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub motp: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub idsw: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fp: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[serde(rename = "fn")]
    pub fn_: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tp_tracks_pct: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tf: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ct: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tme: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tc: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tcm: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gt_tracks: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub system_tracks: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub false_tracks: Option<u64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ProcessSummary {
    pub name: String,
    pub pid: u32,
    pub pids: Vec<u32>,
    pub restarts: u32,
    /// CPU seconds of the last instance (user + system).
    pub cpu_s: f64,
    /// Peak resident memory of the last instance, kB.
    pub peak_rss_kb: u64,
    /// CPU seconds of the last instance's child processes (a video source's
    /// ffmpeg decoder).
    pub children_cpu_s: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub failed: Option<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub run_id: String,
    pub run_dir: String,
    pub elapsed_s: f64,
    pub budget_ms: f64,
    /// capture → tracks p99 within the budget.
    pub budget_ok: bool,
    pub cameras: Vec<CameraSummary>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mean_idf1: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mean_mota: Option<f64>,
    pub latency_ms: BTreeMap<String, Percentiles>,
    /// Latency figures recorded with coordinated-omission correction (a stall
    /// counts for every frame interval it covered).
    pub latency_corrected: Vec<String>,
    /// Multi-camera identity metrics (all cameras together, global ids).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mct: Option<MctSummary>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub classification: Option<ClassificationSummary>,
    pub processes: Vec<ProcessSummary>,
    pub stale_nodes_after: usize,
    /// Number of this run in its runs folder; its global ids start at
    /// `global_id_base`.
    pub run_number: u64,
    pub global_id_base: u64,
    /// What the stages could not write (a full disk), over all their instances.
    pub not_written: NotWritten,
    /// Earlier runs that were cut off (a power cut) and repaired at this start.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub recovered_runs: Vec<String>,
    /// What retention removed from the runs folder during this run.
    pub retention: RetentionSummary,
    /// Times the wall clock was set during the run (NTP, a clock without a
    /// real-time clock); capture times are monotonic and unaffected.
    pub wall_clock_jumps: u64,
}

/// Counters of writes that failed, summed over every stage instance.
#[derive(Debug, Clone, Serialize, Default, PartialEq)]
pub struct NotWritten {
    /// Files (counters, histograms, state, result lines) whose write failed;
    /// counters and histograms are written again on the next tick.
    pub file_writes_failed: u64,
    /// Result, record and event lines dropped because they could not be
    /// written while a stage held as many as it may.
    pub file_lines_lost: u64,
    /// Log bytes that could not be written.
    pub log_bytes_lost: u64,
    /// Counter and histogram snapshots a busy disk made a stage skip.
    pub stats_writes_skipped: u64,
}

impl NotWritten {
    pub fn any(&self) -> bool {
        self.file_writes_failed + self.file_lines_lost + self.log_bytes_lost > 0
    }
}

/// What retention removed.
#[derive(Debug, Clone, Serialize, Default, PartialEq)]
pub struct RetentionSummary {
    pub runs_removed: u64,
    pub files_removed: u64,
    pub bytes_removed: u64,
    /// Bytes under the runs folder after the last sweep.
    pub bytes_left: u64,
}

/// What the classifier said.
#[derive(Debug, Clone, Serialize, Default)]
pub struct ClassificationSummary {
    pub snapshots_sent: u64,
    pub snapshots_classified: u64,
    pub alerts: u64,
    /// Local tracks with a fused class that overlap a ground-truth object (IoU ≥
    /// 0.5 in most of their frames), and how many of them have its class.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tracks_vs_truth: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub class_accuracy_vs_truth: Option<f64>,
    /// Fused class per global track (from `classes.json`).
    pub global_tracks: Vec<serde_json::Value>,
    /// What to keep in mind when reading these figures.
    pub note: String,
}

/// The fused classes of a run: every track's last line in `classes.jsonl` (ended
/// tracks), then the live ones of `classes.json`, as `{"local": [...], "global": [...]}`.
fn read_classes(root: &Path) -> serde_json::Value {
    let mut local: BTreeMap<(u64, u64), serde_json::Value> = BTreeMap::new();
    let mut global: BTreeMap<u64, serde_json::Value> = BTreeMap::new();
    let mut take = |v: serde_json::Value| {
        if let (Some(c), Some(id)) = (v["camera"].as_u64(), v["local_id"].as_u64()) {
            local.insert((c, id), v);
        } else if let Some(g) = v["global_id"].as_u64() {
            global.insert(g, v);
        }
    };
    if let Ok(text) = std::fs::read_to_string(root.join("classes.jsonl")) {
        for line in text.lines() {
            if let Ok(v) = serde_json::from_str::<serde_json::Value>(line) {
                take(v);
            }
        }
    }
    if let Some(live) = std::fs::read_to_string(root.join("classes.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
    {
        for key in ["local", "global"] {
            for v in live[key].as_array().cloned().unwrap_or_default() {
                take(v);
            }
        }
    }
    serde_json::json!({
        "local": local.into_values().collect::<Vec<_>>(),
        "global": global.into_values().collect::<Vec<_>>(),
    })
}

/// For each result id, the ground-truth id it overlaps (IoU ≥ 0.5) most often.
pub(crate) fn majority_truth(gt: &[MotRow], res: &[MotRow]) -> HashMap<u64, u64> {
    let mut by_frame: HashMap<u64, Vec<&MotRow>> = HashMap::new();
    for g in gt {
        by_frame.entry(g.frame).or_default().push(g);
    }
    let mut votes: HashMap<u64, HashMap<u64, u32>> = HashMap::new();
    for r in res {
        let Some(gs) = by_frame.get(&r.frame) else {
            continue;
        };
        if let Some(g) = gs
            .iter()
            .map(|g| (skywatch_eval::iou(g, r), g))
            .filter(|(i, _)| *i >= 0.5)
            .max_by(|a, b| a.0.total_cmp(&b.0))
        {
            *votes.entry(r.id).or_default().entry(g.1.id).or_default() += 1;
        }
    }
    votes
        .into_iter()
        .filter_map(|(id, v)| v.into_iter().max_by_key(|(_, n)| *n).map(|(g, _)| (id, g)))
        .collect()
}

#[derive(Debug, Clone, Serialize)]
pub struct MctSummary {
    pub idf1: f64,
    pub idp: f64,
    pub idr: f64,
    pub idsw: u64,
    pub mota: f64,
    pub cameras: usize,
}

fn sum_key(stats: &[serde_json::Value], key: &str) -> u64 {
    stats
        .iter()
        .filter_map(|v| v.get("counters")?.get(key)?.as_u64())
        .sum()
}

/// Frame range [first, last] (0-based sequences) the trackers of a camera saw.
fn tracker_range(stats: &[serde_json::Value]) -> Option<(u64, u64)> {
    let mut range: Option<(u64, u64)> = None;
    for v in stats {
        let c = v.get("counters")?;
        if c.get(counter::HAS_FRAMES).and_then(|x| x.as_u64()) != Some(1) {
            continue;
        }
        let f = c.get(counter::FIRST_SEQUENCE)?.as_u64()?;
        let l = c.get(counter::LAST_SEQUENCE)?.as_u64()?;
        range = Some(match range {
            None => (f, l),
            Some((a, b)) => (a.min(f), b.max(l)),
        });
    }
    range
}

/// A synthetic truth box of frame `frame` (0-based) as a MOT ground-truth row
/// (1-based frame).
pub(crate) fn truth_row(frame: u64, b: &skywatch_sim::TruthBox) -> MotRow {
    MotRow {
        frame: frame + 1,
        id: b.id as u64,
        x: b.x,
        y: b.y,
        w: b.w,
        h: b.h,
        conf: 1.0,
        class: b.kind.mot_class() as i64,
    }
}

/// Writes the ground truth of synthetic camera `cam` for frames `range` (1-based
/// frame numbers in the file) and returns it.
/// Writes the ground truth of camera `cam`'s frames `range` (inclusive) of the
/// synthetic scene in MOT form (1-based frames); the rows written.
pub fn write_sim_gt(
    scene: &Scene,
    cam: u32,
    range: (u64, u64),
    path: &Path,
) -> Result<Vec<MotRow>> {
    let mut rows = Vec::new();
    let mut f = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("writing {}", path.display()))?,
    );
    for frame in range.0..=range.1 {
        for b in scene.truth(cam as usize, frame) {
            let row = truth_row(frame, &b);
            write_gt_line(&mut f, &row)?;
            rows.push(row);
        }
    }
    f.flush()?;
    Ok(rows)
}

/// Writes the 3D truth of the synthetic scene (camera-0 time line).
fn write_truth3d(scene: &Scene, range: (u64, u64), path: &Path) -> Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(f, "time_s,id,class,x_m,y_m,z_m")?;
    for frame in range.0..=range.1 {
        let t = scene.time_of(0, frame);
        for tg in &scene.targets {
            if let Some((p, id)) = tg.state(t) {
                writeln!(
                    f,
                    "{t:.4},{id},{},{:.3},{:.3},{:.3}",
                    tg.kind.name(),
                    p.x,
                    p.y,
                    p.z
                )?;
            }
        }
    }
    f.flush()?;
    Ok(())
}

/// Builds the summary of a finished run and writes `summary.json`.
#[expect(
    clippy::too_many_lines,
    reason = "every figure of the summary read from the run folder in one place, so the summary and the files cannot disagree"
)]
pub fn summarise(cfg: &PipelineConfig, run_dir: &RunDir, outcome: &RunOutcome) -> Result<Summary> {
    let stats_dir = run_dir.stats_dir();
    let scene = Scene::new(&cfg.scene).ok();
    let mut cameras = Vec::new();
    let mut sim_range_all: Option<(u64, u64)> = None;
    let mut mct_gt: Vec<MotRow> = Vec::new();
    let mut mct_res: Vec<MotRow> = Vec::new();
    let mut mct_cams = 0usize;
    let global_dir = run_dir.root.join("mot_global");
    let classes = read_classes(&run_dir.root);
    let mut class_checked = 0u64;
    let mut class_right = 0u64;
    for cam in cfg.cameras() {
        let cap = read_stats(&stats_dir, &format!("capture-{}", cam.id));
        let trk = read_stats(&stats_dir, &format!("tracker-{}", cam.id));
        let mut cs = CameraSummary {
            id: cam.id,
            source: match cam.source {
                SourceKind::Sim => "sim".to_string(),
                SourceKind::Video => format!(
                    "video:{}",
                    skywatch_config::secrets::redact(cam.path.as_deref().unwrap_or_default())
                ),
                SourceKind::Images => format!("images:{}", cam.path.clone().unwrap_or_default()),
            },
            frames_published: sum_key(&cap, counter::FRAMES_PUBLISHED),
            frames_dropped: sum_key(&cap, counter::FRAMES_DROPPED)
                + sum_key(&trk, counter::FRAMES_MISSED),
            frames_processed: sum_key(&trk, counter::FRAMES),
            bad_frames: sum_key(&trk, counter::BAD_FRAMES),
            frame_bytes_copied_capture: sum_key(&cap, counter::FRAME_BYTES_COPIED),
            frame_bytes_copied_tracker: sum_key(&trk, counter::FRAME_BYTES_COPIED),
            ..Default::default()
        };
        let range = tracker_range(&trk);
        let gt: Option<Vec<MotRow>> = match (&cam.source, &cam.gt, &scene, range) {
            (SourceKind::Sim, _, Some(scene), Some(range)) => {
                sim_range_all = Some(match sim_range_all {
                    None => range,
                    Some((a, b)) => (a.min(range.0), b.max(range.1)),
                });
                let gt = write_sim_gt(scene, cam.id, range, &run_dir.gt(cam.id))?;
                // Written in one go at the end (megabytes for a long run): the
                // runs folder is brought back under the retention cap at once.
                if let Some((policy, runs)) = &outcome.keep {
                    crate::retention::Retention::new(policy, runs, &run_dir.root)
                        .sweep(std::time::SystemTime::now());
                }
                Some(gt)
            }
            (_, Some(path), _, _) => Some(read_mot(Path::new(path), true)?),
            _ => None,
        };
        if let Some(gt) = gt {
            let global_file = global_dir.join(format!("cam{}.txt", cam.id));
            if global_file.exists() {
                let gres = read_mot(&global_file, false).unwrap_or_default();
                let pack = |r: &MotRow| MotRow {
                    frame: skywatch_eval::pack_frame(cam.id, r.frame),
                    ..*r
                };
                mct_gt.extend(gt.iter().map(pack));
                mct_res.extend(gres.iter().map(pack));
                mct_cams += 1;
            }
            let res = read_mot(&run_dir.mot(cam.id), false).unwrap_or_default();
            if let Some(local) = classes["local"].as_array() {
                let truth = majority_truth(&gt, &res);
                let gt_class: HashMap<u64, i64> = gt.iter().map(|g| (g.id, g.class)).collect();
                for l in local
                    .iter()
                    .filter(|l| l["camera"].as_u64() == Some(cam.id as u64))
                {
                    let Some(id) = l["local_id"].as_u64() else {
                        continue;
                    };
                    let want = truth
                        .get(&id)
                        .and_then(|g| gt_class.get(g))
                        .and_then(|c| skywatch_classify::class_of_mot(*c));
                    if let Some(want) = want {
                        class_checked += 1;
                        class_right += (l["class"].as_str() == Some(want.name())) as u64;
                    }
                }
            }
            let m = mot_metrics(&gt, &res, 0.5);
            let t = track_metrics(&gt, &res, TrackThresholds::default());
            cs.idf1 = Some(m.idf1);
            cs.idp = Some(m.idp);
            cs.idr = Some(m.idr);
            cs.mota = Some(m.mota);
            cs.motp = Some(m.motp);
            cs.idsw = Some(m.idsw);
            cs.fp = Some(m.fp);
            cs.fn_ = Some(m.fn_);
            cs.tp_tracks_pct = Some(t.tp_tracks_pct);
            cs.tf = Some(t.tf);
            cs.ct = Some(t.ct);
            cs.tme = Some(t.tme);
            cs.tc = Some(t.tc);
            cs.tcm = Some(t.tcm);
            cs.gt_tracks = Some(t.gt_tracks);
            cs.system_tracks = Some(t.system_tracks);
            cs.false_tracks = Some(t.false_tracks);
        }
        cameras.push(cs);
    }
    if let (Some(scene), Some(range)) = (&scene, sim_range_all) {
        write_truth3d(scene, range, &run_dir.root.join("gt").join("truth3d.csv"))?;
    }
    let hist_dir = run_dir.hist_dir();
    let mut latency_ms = BTreeMap::new();
    for (key, prefix, metric) in [
        (
            "capture_to_tracks",
            "tracker-",
            histogram::CAPTURE_TO_TRACKS,
        ),
        (
            "tracker_processing",
            "tracker-",
            histogram::TRACKER_PROCESSING,
        ),
        ("detect", "tracker-", histogram::DETECT),
        (
            "capture_to_monitor",
            "monitor",
            histogram::CAPTURE_TO_MONITOR,
        ),
        ("capture_write", "capture-", histogram::CAPTURE_WRITE),
        ("end_to_end", "matcher", histogram::CAPTURE_TO_GLOBAL),
        (
            "matcher_processing",
            "matcher",
            histogram::MATCHER_PROCESSING,
        ),
        ("association", "matcher", histogram::ASSOCIATION),
        ("classifier", "classifier", histogram::CLASSIFIER),
        (
            "snapshot_to_class",
            "classifier",
            histogram::SNAPSHOT_TO_CLASS,
        ),
    ] {
        if let (Some(h), _) = merge_histograms(&hist_dir, prefix, metric) {
            latency_ms.insert(key.to_string(), Percentiles::of(&h));
        }
    }
    let budget_ms = cfg.pipeline.budget_ms;
    let budget_ok = latency_ms
        .get(histogram::CAPTURE_TO_TRACKS)
        .is_some_and(|p| p.count > 0 && p.p99 <= budget_ms);
    let with_gt: Vec<&CameraSummary> = cameras.iter().filter(|c| c.idf1.is_some()).collect();
    let mean = |f: fn(&CameraSummary) -> Option<f64>| {
        (!with_gt.is_empty())
            .then(|| with_gt.iter().filter_map(|c| f(c)).sum::<f64>() / with_gt.len() as f64)
    };
    let mct = (mct_cams >= 2).then(|| {
        let m = mot_metrics(&mct_gt, &mct_res, 0.5);
        MctSummary {
            idf1: m.idf1,
            idp: m.idp,
            idr: m.idr,
            idsw: m.idsw,
            mota: m.mota,
            cameras: mct_cams,
        }
    });
    let classification = cfg.classifier.enabled.then(|| {
        let trk: u64 = cfg
            .cameras()
            .iter()
            .map(|c| {
                sum_key(
                    &read_stats(&stats_dir, &format!("tracker-{}", c.id)),
                    "snapshots_sent",
                )
            })
            .sum();
        let cls = read_stats(&stats_dir, "classifier");
        let mon = read_stats(&stats_dir, "monitor");
        let synthetic = cfg.cameras().iter().any(|c| c.source == SourceKind::Sim);
        ClassificationSummary {
            snapshots_sent: trk,
            snapshots_classified: sum_key(&cls, counter::SNAPSHOTS_CLASSIFIED),
            alerts: sum_key(&mon, counter::ALERTS),
            tracks_vs_truth: (class_checked > 0).then_some(class_checked),
            class_accuracy_vs_truth: (class_checked > 0)
                .then(|| class_right as f64 / class_checked as f64),
            global_tracks: classes["global"].as_array().cloned().unwrap_or_default(),
            note: if synthetic {
                "synthetic scene: targets are rendered shapes of a few pixels on a drawn sky, \
                 not real aircraft, drones or birds; the model was trained on real footage, \
                 so the classes here measure the plumbing, not the classifier"
                    .into()
            } else {
                String::new()
            },
        }
    });
    let summary = Summary {
        classification,
        mct,
        run_id: run_dir
            .root
            .file_name()
            .map(|n| n.to_string_lossy().to_string())
            .unwrap_or_default(),
        run_dir: run_dir.root.display().to_string(),
        elapsed_s: outcome.elapsed_s,
        budget_ms,
        budget_ok,
        mean_idf1: mean(|c| c.idf1),
        mean_mota: mean(|c| c.mota),
        cameras,
        latency_ms,
        latency_corrected: vec![
            "capture_to_tracks".into(),
            "capture_to_monitor".into(),
            "end_to_end".into(),
        ],
        processes: outcome
            .stages
            .iter()
            .map(|s| ProcessSummary {
                name: s.name.clone(),
                pid: s.pids.last().copied().unwrap_or(0),
                pids: s.pids.clone(),
                restarts: s.restarts,
                cpu_s: s.cpu_s,
                peak_rss_kb: s.peak_rss_kb,
                children_cpu_s: s.children_cpu_s,
                failed: s.failed.clone(),
            })
            .collect(),
        stale_nodes_after: outcome.stale_nodes_after,
        run_number: outcome.run_number,
        global_id_base: run_dir.global_id_base(),
        not_written: {
            let all = skywatch_runtime::stats::sum_counters(&run_dir.stats_dir(), "");
            let n = |k: &str| all.get(k).copied().unwrap_or(0);
            NotWritten {
                file_writes_failed: n(counter::FILE_WRITES_FAILED),
                file_lines_lost: n(counter::FILE_LINES_LOST),
                log_bytes_lost: n(counter::LOG_BYTES_LOST),
                stats_writes_skipped: n(counter::STATS_WRITES_SKIPPED),
            }
        },
        recovered_runs: outcome.recovered.runs.clone(),
        retention: RetentionSummary {
            runs_removed: outcome.retention.runs_removed,
            files_removed: outcome.retention.files_removed,
            bytes_removed: outcome.retention.bytes_removed,
            bytes_left: outcome.retention.total_bytes,
        },
        wall_clock_jumps: outcome.wall_jumps,
    };
    let text = serde_json::to_string_pretty(&summary)?;
    // On a full disk the summary is still printed; the file follows when it can.
    if let Err(e) = skywatch_runtime::write_atomic(&run_dir.summary(), text.as_bytes()) {
        tracing::warn!("cannot write {}: {e}", run_dir.summary().display());
    }
    // Counters and histograms that went to memory while the disk was full.
    for d in [run_dir.stats_dir(), run_dir.hist_dir()] {
        skywatch_runtime::files::unspill(&d);
    }
    Ok(summary)
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map(|x| format!("{x:.digits$}"))
        .unwrap_or_else(|| "-".into())
}

/// The summary as a readable table.
#[expect(
    clippy::too_many_lines,
    reason = "the summary table written row by row"
)]
pub fn render_table(s: &Summary) -> String {
    let mut out = String::new();
    out.push_str(&format!("run {}  ({:.1} s)\n", s.run_dir, s.elapsed_s));
    out.push_str(
        "cam  published  dropped  processed   IDF1   MOTA  IDSW  GT-tracks TP%    TF    CT    TME    TC   TCM  false\n",
    );
    for c in &s.cameras {
        out.push_str(&format!(
            "{:>3}  {:>9}  {:>7}  {:>9}  {:>5}  {:>5}  {:>4}  {:>9}  {:>5}  {:>4}  {:>4}  {:>5}  {:>4}  {:>4}  {:>5}\n",
            c.id,
            c.frames_published,
            c.frames_dropped,
            c.frames_processed,
            opt(c.idf1, 3),
            opt(c.mota, 3),
            c.idsw.map(|v| v.to_string()).unwrap_or("-".into()),
            c.gt_tracks.map(|v| v.to_string()).unwrap_or("-".into()),
            opt(c.tp_tracks_pct, 0),
            opt(c.tf, 2),
            opt(c.ct, 2),
            opt(c.tme, 1),
            opt(c.tc, 2),
            opt(c.tcm, 2),
            c.false_tracks.map(|v| v.to_string()).unwrap_or("-".into()),
        ));
    }
    if let Some(m) = s.mean_idf1 {
        out.push_str(&format!(
            "mean IDF1 {m:.3}   mean MOTA {}\n",
            opt(s.mean_mota, 3)
        ));
    }
    if let Some(m) = &s.mct {
        out.push_str(&format!(
            "multi-camera ({} cameras, global ids): IDF1 {:.3}  IDP {:.3}  IDR {:.3}  IDSW {}  MOTA {:.3}\n",
            m.cameras, m.idf1, m.idp, m.idr, m.idsw, m.mota
        ));
    }
    if let Some(c) = &s.classification {
        out.push_str(&format!(
            "classifier: {} snapshots sent, {} classified, {} alerts{}\n",
            c.snapshots_sent,
            c.snapshots_classified,
            c.alerts,
            match (c.class_accuracy_vs_truth, c.tracks_vs_truth) {
                (Some(a), Some(n)) => format!(
                    "; fused class right for {:.0}% of {n} tracks matched to truth",
                    a * 100.0
                ),
                _ => String::new(),
            }
        ));
        let shown: Vec<String> = c
            .global_tracks
            .iter()
            .take(12)
            .map(|g| {
                format!(
                    "g{} {} {:.2} ({} votes)",
                    g["global_id"],
                    g["class"].as_str().unwrap_or("?"),
                    g["prob"].as_f64().unwrap_or(0.0),
                    g["votes"]
                )
            })
            .collect();
        if !shown.is_empty() {
            out.push_str(&format!("global classes: {}\n", shown.join(", ")));
        }
        if !c.note.is_empty() {
            out.push_str(&format!("note: {}\n", c.note));
        }
    }
    out.push_str("latency (ms)            p50      p90      p99    p99.9      max    count\n");
    for (k, p) in &s.latency_ms {
        out.push_str(&format!(
            "{:<20} {:>7.3}  {:>7.3}  {:>7.3}  {:>7.3}  {:>7.3}  {:>7}{}\n",
            k,
            p.p50,
            p.p90,
            p.p99,
            p.p999,
            p.max,
            p.count,
            if s.latency_corrected.contains(k) {
                "  (CO-corrected)"
            } else {
                ""
            }
        ));
    }
    out.push_str(&format!(
        "budget {:.1} ms (capture->tracks p99): {}\n",
        s.budget_ms,
        if s.budget_ok { "held" } else { "MISSED" }
    ));
    let restarts: Vec<String> = s
        .processes
        .iter()
        .filter(|p| p.restarts > 0 || p.failed.is_some())
        .map(|p| match &p.failed {
            Some(f) => format!("{}: failed ({f})", p.name),
            None => format!("{}: {} restarts", p.name, p.restarts),
        })
        .collect();
    out.push_str(&format!(
        "processes {}; {}; stale iceoryx2 nodes after stop: {}\n",
        s.processes.len(),
        if restarts.is_empty() {
            "no restarts".to_string()
        } else {
            restarts.join(", ")
        },
        s.stale_nodes_after
    ));
    let nw = &s.not_written;
    if nw.any() {
        out.push_str(&format!(
            "not written (disk full or not writable): {} file writes failed, {} result/event lines lost, {} log bytes lost\n",
            nw.file_writes_failed, nw.file_lines_lost, nw.log_bytes_lost
        ));
    }
    let r = &s.retention;
    if r.runs_removed + r.files_removed > 0 {
        out.push_str(&format!(
            "retention: removed {} runs and {} rotated files ({:.1} MB); {:.1} MB left in the runs folder\n",
            r.runs_removed,
            r.files_removed,
            r.bytes_removed as f64 / 1e6,
            r.bytes_left as f64 / 1e6
        ));
    }
    if !s.recovered_runs.is_empty() {
        out.push_str(&format!(
            "recovered cut-off runs: {}\n",
            s.recovered_runs.join(", ")
        ));
    }
    if s.wall_clock_jumps > 0 {
        out.push_str(&format!(
            "wall clock jumped {} times during the run (capture times are monotonic; see events.jsonl)\n",
            s.wall_clock_jumps
        ));
    }
    out
}
