//! Labelled snapshot crops: cut from labelled videos as the tracker would, or
//! read from an image folder.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use skywatch_classify::{class_of_mot, copy_crop, crop_rect};
use skywatch_config::PipelineConfig;
use skywatch_contract::{ObjectClass, MAX_SNAPSHOT_DIM};
use skywatch_eval::{read_mot, MotRow};
use skywatch_media::video::{GrayPairs, GrayVideo};
use skywatch_vision::{CameraTracker, Detection};

use crate::datasets::halmstad::in_split;
use crate::progress::bar as progress;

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

/// The videos of a folder in the split, with their ground truth:
/// (stem, video, gt), by name.
pub fn videos(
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
