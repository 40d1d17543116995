//! `bench detect`: the detection chain against the memory floor and OpenCV.
use std::path::Path;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde::Serialize;
use skywatch_sim::{CameraRenderer, Scene, SceneConfig};
use skywatch_vision::{Detector, DetectorParams, GrayRef, PixelBox};

#[derive(Debug, Serialize)]
struct DetectReport {
    width: usize,
    height: usize,
    frames: usize,
    dilate_iterations: u32,
    skywatch_ms: f64,
    memory_floor_ms: f64,
    ratio_to_floor: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    opencv: Option<serde_json::Value>,
    #[serde(skip_serializing_if = "Option::is_none")]
    same_boxes: Option<bool>,
}

/// Time of two cold frame reads and one write per frame: the memory floor of the
/// threshold step, over buffers larger than the caches.
fn memory_floor_ms(frame_bytes: usize) -> f64 {
    let sets = 24; // 24 x 3 x 0.9 MB: far beyond the last-level cache.
    let mut bufs: Vec<(Vec<u8>, Vec<u8>, Vec<u8>)> = (0..sets)
        .map(|i| {
            (
                vec![i as u8; frame_bytes],
                vec![(i * 7) as u8; frame_bytes],
                vec![0u8; frame_bytes],
            )
        })
        .collect();
    let rounds = 8;
    let t0 = Instant::now();
    let mut acc = 0u64;
    for _ in 0..rounds {
        for (a, b, o) in bufs.iter_mut() {
            for ((x, y), z) in a.iter().zip(b.iter()).zip(o.iter_mut()) {
                *z = x ^ y;
            }
            acc = acc.wrapping_add(o[frame_bytes / 2] as u64);
        }
    }
    std::hint::black_box(acc);
    t0.elapsed().as_secs_f64() * 1e3 / (rounds * sets) as f64
}

fn rendered_pairs(w: u32, h: u32, n: usize) -> Vec<(Vec<u8>, Vec<u8>)> {
    let scene = Scene::new(&SceneConfig {
        cameras: 1,
        width: w,
        height: h,
        ..Default::default()
    })
    .expect("default scene is valid");
    let r = CameraRenderer::new(&scene, 0).expect("camera 0 exists");
    (0..n)
        .map(|k| {
            let mut a = vec![0u8; (w * h) as usize];
            let mut b = a.clone();
            r.render(200 + 10 * k as u64, &mut a, w as usize);
            r.render(201 + 10 * k as u64, &mut b, w as usize);
            (a, b)
        })
        .collect()
}

/// `bench detect`.
#[expect(
    clippy::too_many_lines,
    reason = "one benchmark: each variant timed in the same process against the same frames, then the report"
)]
pub fn detect(
    vs_opencv: bool,
    frames: usize,
    di: u32,
    json: bool,
    python: Option<&Path>,
) -> Result<i32> {
    let (w, h) = (1280usize, 720usize);
    let pairs = rendered_pairs(w as u32, h as u32, frames.max(1));
    let params = DetectorParams {
        dilate_iterations: di,
        refine_boxes: false,
        ..Default::default()
    };
    let mut det = Detector::new(params, w, h)?;
    let mut out = Vec::new();
    let mut boxes: Vec<Vec<PixelBox>> = Vec::new();
    for (a, b) in &pairs {
        det.detect(GrayRef::new(a, w, h, w), GrayRef::new(b, w, h, w), &mut out)?;
        let mut bx: Vec<PixelBox> = out.iter().map(|d| d.blob).collect();
        bx.sort();
        boxes.push(bx);
    }
    let reps = 20;
    let bar = crate::progress::bar(
        reps,
        "detection chain {bar:40} {pos}/{len} repetitions",
        json,
    );
    let t0 = Instant::now();
    for _ in 0..reps {
        for (a, b) in &pairs {
            det.detect(GrayRef::new(a, w, h, w), GrayRef::new(b, w, h, w), &mut out)?;
        }
        bar.inc(1);
    }
    let ours = t0.elapsed().as_secs_f64() * 1e3 / (reps * pairs.len()) as f64;
    bar.finish_and_clear();
    let floor = memory_floor_ms(w * h);
    let mut report = DetectReport {
        width: w,
        height: h,
        frames: pairs.len(),
        dilate_iterations: di,
        skywatch_ms: ours,
        memory_floor_ms: floor,
        ratio_to_floor: ours / floor,
        opencv: None,
        same_boxes: None,
    };
    if vs_opencv {
        let python = python
            .map(Path::to_path_buf)
            .or_else(|| crate::paths::repo_file(".venv/bin/python"))
            .context("no Python with OpenCV: run ./launch/skywatch bench detect --vs-opencv (it installs .venv)")?;
        let script = crate::paths::repo_file("launch/tools/opencv_detect.py")
            .context("launch/tools/opencv_detect.py is missing")?;
        let dir = std::env::temp_dir().join(format!("skywatch-bench-{}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        let raw = dir.join("frames.raw");
        let mut bytes = Vec::with_capacity(pairs.len() * 2 * w * h);
        for (a, b) in &pairs {
            bytes.extend_from_slice(a);
            bytes.extend_from_slice(b);
        }
        std::fs::write(&raw, &bytes)?;
        let out = std::process::Command::new(&python)
            .arg(&script)
            .args(["--frames", &raw.display().to_string()])
            .args(["--width", &w.to_string(), "--height", &h.to_string()])
            .args([
                "--pairs",
                &pairs.len().to_string(),
                "--dilate",
                &di.to_string(),
            ])
            .args([
                "--thresh-min",
                "30",
                "--thresh-max",
                "255",
                "--reps",
                &reps.to_string(),
            ])
            .output()
            .with_context(|| format!("running {}", python.display()))?;
        let _ = std::fs::remove_dir_all(&dir);
        if !out.status.success() {
            bail!(
                "OpenCV benchmark failed: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        let v: serde_json::Value =
            serde_json::from_slice(&out.stdout).context("OpenCV benchmark output")?;
        let cv_boxes = v["boxes"].as_array().cloned().unwrap_or_default();
        let mut same = cv_boxes.len() == boxes.len();
        for (ours, theirs) in boxes.iter().zip(&cv_boxes) {
            let mut t: Vec<PixelBox> = theirs
                .as_array()
                .map(|a| {
                    a.iter()
                        .filter_map(|b| {
                            let b = b.as_array()?;
                            let g = |i: usize| b.get(i).and_then(|x| x.as_u64()).map(|x| x as u32);
                            let (x, y, bw, bh) = (g(0)?, g(1)?, g(2)?, g(3)?);
                            Some(PixelBox {
                                x0: x,
                                y0: y,
                                x1: x + bw,
                                y1: y + bh,
                            })
                        })
                        .collect()
                })
                .unwrap_or_default();
            t.sort();
            same &= *ours == t;
        }
        report.same_boxes = Some(same);
        let mut v = v;
        if let Some(o) = v.as_object_mut() {
            o.remove("boxes");
        }
        report.opencv = Some(v);
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "detection chain {}x{}, D_I={}, {} frame pairs x {} repetitions, one thread",
            w, h, di, report.frames, reps
        );
        println!(
            "  skywatch                        {:>8.3} ms/frame",
            report.skywatch_ms
        );
        println!(
            "  memory floor (2 reads + 1 write) {:>7.3} ms/frame   skywatch = {:.1}x the floor",
            report.memory_floor_ms, report.ratio_to_floor
        );
        if let Some(cv) = &report.opencv {
            for (k, label) in [
                ("chain_ms", "OpenCV absdiff+threshold+dilate+connectedComponentsWithStats"),
                ("contours_ms", "OpenCV fastest variant (dilate once with a (2*D_I+1) square, findContours+boundingRect)"),
            ] {
                if let Some(t) = cv[k].as_f64() {
                    println!("  {label}: {t:.3} ms/frame   ratio {:.1}x", t / report.skywatch_ms);
                }
            }
            println!(
                "  same boxes as OpenCV's connected components: {}",
                report.same_boxes.unwrap_or(false)
            );
            if let Some(vsn) = cv["opencv_version"].as_str() {
                println!("  OpenCV {vsn}");
            }
        }
    }
    Ok(0)
}
