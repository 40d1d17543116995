//! Snapshots of labelled videos for the classifier: `skywatch crops` writes them
//! as a training folder, `skywatch eval classifier` runs them through the same
//! Rust classification code as the classifier process.
//!
//! Target crops: every `every`-th frame, each ground-truth box, cropped exactly as
//! the tracker crops a snapshot ([`skywatch_classify::crop_rect`] +
//! [`skywatch_classify::copy_crop`] with the configured `[snapshots]` policy).
//! Cloud crops: what the motion detector fires on away from every labelled target
//! (clouds, sky clutter, tree edges), same crop, at most `clutter_per_video`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::Serialize;
use skywatch_classify::onnx::OnnxClassifier;
use skywatch_classify::{class_of_mot, copy_crop, crop_rect};
use skywatch_config::PipelineConfig;
use skywatch_contract::{ObjectClass, MAX_SNAPSHOT_DIM, NUM_CLASSES};
use skywatch_eval::{read_mot, MotRow};
use skywatch_media::video::{GrayPairs, GrayVideo};
use skywatch_vision::{CameraTracker, Detection};

use crate::evalcmd::in_split;

/// One labelled crop.
pub struct Crop {
    pub video: String,
    pub frame: u64,
    pub class: ObjectClass,
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<u8>,
}

/// How crops are sampled from videos.
#[derive(Debug, Clone)]
pub struct Sampling {
    pub split: String,
    pub every: u64,
    pub clutter_per_video: usize,
    pub filter: Option<String>,
    pub limit: Option<usize>,
}

/// The videos of a folder in the split, with their ground truth.
fn videos(
    videos_dir: &Path,
    gt_dir: &Path,
    s: &Sampling,
) -> Result<Vec<(String, PathBuf, PathBuf)>> {
    let mut out = Vec::new();
    let entries = std::fs::read_dir(videos_dir)
        .with_context(|| format!("{}: cannot read the video folder", videos_dir.display()))?;
    for e in entries.flatten() {
        let p = e.path();
        if p.extension().and_then(|x| x.to_str()) != Some("mp4") {
            continue;
        }
        let stem = p
            .file_stem()
            .and_then(|x| x.to_str())
            .unwrap_or_default()
            .to_string();
        if s.filter.as_deref().is_some_and(|f| !stem.contains(f)) || !in_split(&stem, &s.split)? {
            continue;
        }
        let gt = gt_dir.join(format!("{stem}.txt"));
        if gt.is_file() {
            out.push((stem, p, gt));
        }
    }
    out.sort();
    if let Some(l) = s.limit {
        out.truncate(l);
    }
    if out.is_empty() {
        bail!(
            "no videos with ground truth in {} (split {})",
            videos_dir.display(),
            s.split
        );
    }
    Ok(out)
}

fn near_any(b: (f32, f32, f32, f32), gts: &[&MotRow]) -> bool {
    let (cx, cy) = (b.0 + b.2 * 0.5, b.1 + b.3 * 0.5);
    gts.iter().any(|g| {
        let (gx, gy) = ((g.x + g.w * 0.5) as f32, (g.y + g.h * 0.5) as f32);
        let reach = (g.w.max(g.h) as f32) * 1.5 + b.2.max(b.3) + 24.0;
        (cx - gx).abs() < reach && (cy - gy).abs() < reach
    })
}

/// Extracts the crops of one video.
fn video_crops(
    cfg: &PipelineConfig,
    stem: &str,
    video: &Path,
    gt: &Path,
    s: &Sampling,
    out: &mut Vec<Crop>,
) -> Result<()> {
    let rows = read_mot(gt, false).with_context(|| format!("{}", gt.display()))?;
    let mut by_frame: BTreeMap<u64, Vec<&MotRow>> = BTreeMap::new();
    for r in &rows {
        by_frame.entry(r.frame).or_default().push(r);
    }
    let path = video.display().to_string();
    let mut frames = GrayPairs::new(GrayVideo::open(
        &cfg.capture.ffmpeg,
        &cfg.capture.ffprobe,
        &path,
    )?);
    let (w, h) = (frames.video.width, frames.video.height);
    // The tracker stage's detection (motion compensation when configured).
    let mut cam = CameraTracker::new(cfg.camera_params(), 1);
    let mut dets: Vec<Detection> = Vec::new();
    let pol = &cfg.snapshots;
    let mut buf = vec![0u8; (MAX_SNAPSHOT_DIM * MAX_SNAPSHOT_DIM) as usize];
    let mut frame = 0u64;
    let mut clutter = 0usize;
    let push =
        |out: &mut Vec<Crop>, buf: &mut [u8], img: &[u8], b: (f32, f32, f32, f32), class, frame| {
            let Some(rect) = crop_rect(
                [b.0, b.1, b.2, b.3],
                (w as u32, h as u32),
                pol.margin,
                pol.min_side,
            ) else {
                return false;
            };
            let Some((cw, ch)) = copy_crop(img, w as u32, h as u32, w, rect, pol.max_side, buf)
            else {
                return false;
            };
            out.push(Crop {
                video: stem.to_string(),
                frame,
                class,
                width: cw,
                height: ch,
                pixels: buf[..(cw * ch) as usize].to_vec(),
            });
            true
        };
    while let Some((prev, curr)) = frames.next_pair()? {
        frame += 1;
        let labelled = by_frame.get(&frame).map(|v| v.as_slice()).unwrap_or(&[]);
        let sampled = frame.is_multiple_of(s.every.max(1));
        if sampled {
            for g in labelled {
                if let Some(class) = class_of_mot(g.class) {
                    let b = (g.x as f32, g.y as f32, g.w as f32, g.h as f32);
                    push(out, &mut buf, curr.data, b, class, frame);
                }
            }
        }
        if let (true, Some(p)) = (sampled && clutter < s.clutter_per_video, prev) {
            dets.clear();
            dets.extend_from_slice(cam.detect(p, curr)?);
            // The largest detections away from every label: the clutter the
            // tracker would otherwise send to the classifier.
            dets.sort_by_key(|d| std::cmp::Reverse(d.pixels));
            let mut taken = 0;
            for d in &dets {
                let t = d.tight;
                let b = t.ltwh();
                if near_any(b, labelled) || t.width() < 2 || t.height() < 2 {
                    continue;
                }
                if push(out, &mut buf, curr.data, b, ObjectClass::Cloud, frame) {
                    clutter += 1;
                    taken += 1;
                }
                if taken == 2 || clutter >= s.clutter_per_video {
                    break;
                }
            }
        }
    }
    Ok(())
}

use crate::progress::bar as progress;

/// The crops of every video of the split, with a progress bar.
pub fn extract(
    cfg: &PipelineConfig,
    videos_dir: &Path,
    gt_dir: &Path,
    s: &Sampling,
    quiet: bool,
) -> Result<Vec<Crop>> {
    let list = videos(videos_dir, gt_dir, s)?;
    let bar = progress(
        list.len(),
        "{bar:30} {pos}/{len} videos {msg} [{elapsed}]",
        quiet,
    );
    let mut out = Vec::new();
    for (stem, video, gt) in &list {
        bar.set_message(stem.clone());
        video_crops(cfg, stem, video, gt, s, &mut out).with_context(|| stem.clone())?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(out)
}

/// Writes crops as PNG files into `out/<class>/<video>_f<frame>_<n>.png`.
pub fn write_folder(crops: &[Crop], out: &Path) -> Result<BTreeMap<&'static str, usize>> {
    let mut counts = BTreeMap::new();
    for c in ObjectClass::ALL {
        std::fs::create_dir_all(out.join(c.name()))
            .with_context(|| format!("{}: cannot create", out.display()))?;
    }
    for (i, c) in crops.iter().enumerate() {
        let name = format!("{}_f{:05}_{i}.png", c.video, c.frame);
        let path = out.join(c.class.name()).join(name);
        image::save_buffer(
            &path,
            &c.pixels,
            c.width,
            c.height,
            image::ExtendedColorType::L8,
        )
        .with_context(|| format!("{}: cannot write", path.display()))?;
        *counts.entry(c.class.name()).or_insert(0) += 1;
    }
    Ok(counts)
}

/// Loads a folder of class sub-folders (`aircraft/`, `drone/`, `bird/`, `cloud/`),
/// or, with `label`, every image below `dir` as that class. Images are read as
/// gray and limited to the largest snapshot side.
pub fn read_images(dir: &Path, label: Option<ObjectClass>) -> Result<Vec<Crop>> {
    let mut files: Vec<(PathBuf, ObjectClass)> = Vec::new();
    let mut stack = vec![(dir.to_path_buf(), label)];
    while let Some((d, class)) = stack.pop() {
        let entries =
            std::fs::read_dir(&d).with_context(|| format!("{}: cannot read", d.display()))?;
        for e in entries.flatten() {
            let p = e.path();
            let name = p
                .file_name()
                .and_then(|n| n.to_str())
                .unwrap_or_default()
                .to_lowercase();
            if p.is_dir() {
                let sub = class.or_else(|| ObjectClass::ALL.into_iter().find(|c| c.name() == name));
                if sub.is_some() || class.is_some() {
                    stack.push((p, sub));
                }
            } else if let Some(c) = class {
                if name.ends_with(".png") || name.ends_with(".jpg") || name.ends_with(".jpeg") {
                    files.push((p, c));
                }
            }
        }
    }
    files.sort_by(|a, b| a.0.cmp(&b.0));
    if files.is_empty() {
        bail!(
            "{}: no images (expected sub-folders named aircraft, drone, bird, cloud, or --label)",
            dir.display()
        );
    }
    let mut out = Vec::with_capacity(files.len());
    for (p, class) in files {
        let img = match image::open(&p) {
            Ok(i) => i,
            Err(e) => {
                tracing::warn!("{}: skipped: {e}", p.display());
                continue;
            }
        };
        let max = MAX_SNAPSHOT_DIM;
        let img = if img.width() > max || img.height() > max {
            img.resize(max, max, image::imageops::FilterType::Triangle)
        } else {
            img
        };
        let g = img.to_luma8();
        out.push(Crop {
            video: p.display().to_string(),
            frame: 0,
            class,
            width: g.width(),
            height: g.height(),
            pixels: g.into_raw(),
        });
    }
    Ok(out)
}

/// Confusion matrix and per-class figures.
#[derive(Debug, Serialize)]
pub struct ClassReport {
    pub classes: Vec<&'static str>,
    /// confusion[truth][predicted]
    pub confusion: [[u64; NUM_CLASSES]; NUM_CLASSES],
    pub recall: Vec<Option<f64>>,
    pub precision: Vec<Option<f64>>,
    pub f1: Vec<Option<f64>>,
    /// Mean F1 over the classes present in the truth.
    pub macro_f1: f64,
    pub accuracy: f64,
    pub crops: usize,
    pub inference_ms_p50: f64,
    pub inference_ms_p99: f64,
}

pub fn report(truth: &[ObjectClass], pred: &[ObjectClass], per_crop_ns: &mut [u64]) -> ClassReport {
    let mut m = [[0u64; NUM_CLASSES]; NUM_CLASSES];
    for (t, p) in truth.iter().zip(pred) {
        m[*t as usize][*p as usize] += 1;
    }
    let mut recall = Vec::new();
    let mut precision = Vec::new();
    let mut f1 = Vec::new();
    let mut f1s = Vec::new();
    for (c, row) in m.iter().enumerate() {
        let tp = row[c] as f64;
        let actual: u64 = row.iter().sum();
        let predicted: u64 = m.iter().map(|r| r[c]).sum();
        let r = (actual > 0).then(|| tp / actual as f64);
        let p = (predicted > 0).then(|| tp / predicted as f64);
        let f = match (r, p) {
            (Some(r), Some(p)) if r + p > 0.0 => Some(2.0 * r * p / (r + p)),
            (Some(_), _) => Some(0.0),
            _ => None,
        };
        if actual > 0 {
            f1s.push(f.unwrap_or(0.0));
        }
        recall.push(r);
        precision.push(p);
        f1.push(f);
    }
    let correct: u64 = (0..NUM_CLASSES).map(|c| m[c][c]).sum();
    per_crop_ns.sort_unstable();
    let q = |f: f64| -> f64 {
        if per_crop_ns.is_empty() {
            return 0.0;
        }
        let i = ((per_crop_ns.len() as f64 * f).ceil() as usize).clamp(1, per_crop_ns.len()) - 1;
        per_crop_ns[i] as f64 / 1e6
    };
    ClassReport {
        classes: ObjectClass::ALL.iter().map(|c| c.name()).collect(),
        confusion: m,
        recall,
        precision,
        f1,
        macro_f1: if f1s.is_empty() {
            0.0
        } else {
            f1s.iter().sum::<f64>() / f1s.len() as f64
        },
        accuracy: if truth.is_empty() {
            0.0
        } else {
            correct as f64 / truth.len() as f64
        },
        crops: truth.len(),
        inference_ms_p50: q(0.5),
        inference_ms_p99: q(0.99),
    }
}

/// Classifies every crop one at a time (the per-snapshot latency of the stage
/// at batch 1) and reports.
pub fn classify_all(cls: &mut OnnxClassifier, crops: &[Crop], quiet: bool) -> Result<ClassReport> {
    let bar = progress(crops.len(), "{bar:30} {pos}/{len} crops [{elapsed}]", quiet);
    let mut probs = Vec::with_capacity(1);
    let mut pred = Vec::with_capacity(crops.len());
    let mut ns = Vec::with_capacity(crops.len());
    for c in crops {
        let t0 = std::time::Instant::now();
        cls.classify(&[(&c.pixels, c.width, c.height)], &mut probs)?;
        ns.push(t0.elapsed().as_nanos() as u64);
        let p = probs.first().context("no output")?;
        let best = (0..NUM_CLASSES)
            .max_by(|a, b| p[*a].total_cmp(&p[*b]))
            .and_then(ObjectClass::from_index)
            .context("no class")?;
        pred.push(best);
        bar.inc(1);
    }
    bar.finish_and_clear();
    let truth: Vec<ObjectClass> = crops.iter().map(|c| c.class).collect();
    Ok(report(&truth, &pred, &mut ns))
}

pub fn render(r: &ClassReport, title: &str) -> String {
    let mut s = format!("{title}: {} crops\n", r.crops);
    s.push_str(&format!(
        "{:<10} {:>8} {:>9} {:>6}   confusion (rows truth, columns predicted: {})\n",
        "class",
        "recall",
        "precision",
        "F1",
        r.classes.join(" / ")
    ));
    let f = |v: Option<f64>| v.map(|x| format!("{x:.3}")).unwrap_or_else(|| "-".into());
    for c in 0..NUM_CLASSES {
        s.push_str(&format!(
            "{:<10} {:>8} {:>9} {:>6}   {}\n",
            r.classes[c],
            f(r.recall[c]),
            f(r.precision[c]),
            f(r.f1[c]),
            r.confusion[c]
                .iter()
                .map(|v| format!("{v:>6}"))
                .collect::<Vec<_>>()
                .join(" ")
        ));
    }
    s.push_str(&format!(
        "macro F1 {:.3}, accuracy {:.3}; inference per crop p50 {:.2} ms, p99 {:.2} ms\n",
        r.macro_f1, r.accuracy, r.inference_ms_p50, r.inference_ms_p99
    ));
    s
}

/// Resolves the configured model and library paths.
pub fn load_classifier(cfg: &PipelineConfig, model: Option<&Path>) -> Result<OnnxClassifier> {
    let c = &cfg.classifier;
    let model = match model {
        Some(m) => m.to_path_buf(),
        None => skywatch_runtime::resolve_file(&c.model),
    };
    let lib = skywatch_runtime::resolve_file(&c.onnxruntime);
    Ok(OnnxClassifier::load(&lib, &model, c.threads, c.max_batch)?)
}
