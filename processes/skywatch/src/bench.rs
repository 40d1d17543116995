//! `skywatch bench`: the real pipeline (synthetic cameras, every stage its own
//! process) once per camera count, with latency percentiles from the stages'
//! histograms, drops, CPU time and peak RSS per process, written to
//! `runs/bench-<id>/bench.json` and plotted into `bench.svg`.
//!
//! `skywatch bench detect [--vs-opencv]`: the detection chain on rendered frames,
//! against the memory-bandwidth floor measured in the same run and, with
//! `--vs-opencv`, against OpenCV's chain on the same frames (a venv with
//! `opencv-python-headless` that the launcher installs).

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde::Serialize;
use skywatch_config::PipelineConfig;
use skywatch_runtime::stats::Percentiles;
use skywatch_runtime::LatencyHistogram;
use skywatch_runtime::RunDir;
use skywatch_sim::{CameraRenderer, Scene, SceneConfig};
use skywatch_vision::{Detector, DetectorParams, GrayRef, PixelBox};

use crate::supervisor;

#[derive(Debug, Serialize)]
struct ProcessUsage {
    name: String,
    cpu_s: f64,
    cpu_pct_of_one_core: f64,
    peak_rss_mb: f64,
    restarts: u32,
}

#[derive(Debug, Serialize)]
struct BenchRun {
    cameras: usize,
    seconds: f64,
    fps: f64,
    budget_ms: f64,
    budget_ok: bool,
    /// Which figure the budget is checked on.
    budget_metric: &'static str,
    latency_ms: BTreeMap<String, Percentiles>,
    latency_corrected: Vec<String>,
    frames_dropped: Vec<u64>,
    frames_published: Vec<u64>,
    frame_bytes_copied_per_frame_capture: f64,
    frame_bytes_copied_per_frame_tracker: f64,
    processes: Vec<ProcessUsage>,
    total_cpu_pct_of_machine: f64,
    mean_idf1: Option<f64>,
    mct_idf1: Option<f64>,
    run_dir: String,
}

/// Runs the pipeline benchmark; returns the process exit code.
#[expect(
    clippy::too_many_lines,
    reason = "one benchmark: runs per camera count, then the table and the budget check"
)]
pub fn pipeline(
    cameras: &[usize],
    seconds: f64,
    fps: f64,
    config: Option<&Path>,
    json: bool,
    require_budget: bool,
) -> Result<i32> {
    if cameras.is_empty() || cameras.iter().any(|&c| c == 0 || c > 16) {
        bail!("--cameras: a list of counts in 1..=16");
    }
    let base = match config {
        Some(p) => PipelineConfig::load(p)?,
        None => {
            let demo = crate::repo_file("launch/configs/demo.toml");
            match demo {
                Some(p) => PipelineConfig::load(&p)?,
                None => PipelineConfig::default(),
            }
        }
    };
    let bench_dir = base.runs_dir().join(crate::run_id("bench"));
    std::fs::create_dir_all(&bench_dir)?;
    let bin_dir = crate::bin_dir()?;
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1) as f64;
    let bar = crate::progress::bar(
        cameras.len(),
        "{bar:40} {pos}/{len} runs  {elapsed}  {msg}",
        json,
    );
    let mut runs = Vec::new();
    for &n in cameras {
        if supervisor::stop_requested() {
            break;
        }
        bar.set_message(format!("{n} cameras"));
        let mut cfg = base.clone();
        cfg.camera.clear();
        cfg.scene.cameras = n;
        cfg.scene.fps = fps;
        cfg.pipeline.seconds = seconds;
        cfg.pipeline.name = format!("bench{n}");
        cfg.validate("bench")?;
        let run_dir = bench_dir.join(format!("cams{n}"));
        let opts = supervisor::RunOptions {
            run_dir: run_dir.clone(),
            namespace: supervisor::namespace_for("bench"),
            bin_dir: bin_dir.clone(),
            quiet: true,
            chaos_kill_every_s: None,
            rss_sample_s: None,
            retention: false,
        };
        let outcome = supervisor::run_pipeline(&cfg, &opts)?;
        let s = crate::summary::summarise(&cfg, &RunDir::new(&run_dir), &outcome)?;
        let frames: u64 = s
            .cameras
            .iter()
            .map(|c| c.frames_processed)
            .sum::<u64>()
            .max(1);
        let procs: Vec<ProcessUsage> = outcome
            .stages
            .iter()
            .map(|st| ProcessUsage {
                name: st.name.clone(),
                cpu_s: st.cpu_s,
                cpu_pct_of_one_core: 100.0 * st.cpu_s / outcome.elapsed_s.max(1e-9),
                peak_rss_mb: st.peak_rss_kb as f64 / 1024.0,
                restarts: st.restarts,
            })
            .collect();
        let total_cpu: f64 = procs.iter().map(|p| p.cpu_s).sum();
        // The budget is capture time → the last stage's output: global tracks
        // when the matcher runs, tracks otherwise.
        let (metric, p) = match s.latency_ms.get("end_to_end") {
            Some(p) => ("end_to_end", Some(p)),
            None => ("capture_to_tracks", s.latency_ms.get("capture_to_tracks")),
        };
        runs.push(BenchRun {
            cameras: n,
            seconds,
            fps,
            budget_ms: cfg.pipeline.budget_ms,
            budget_ok: p.is_some_and(|p| p.count > 0 && p.p99 <= cfg.pipeline.budget_ms),
            budget_metric: metric,
            latency_ms: s.latency_ms.clone(),
            latency_corrected: s.latency_corrected.clone(),
            frames_dropped: s.cameras.iter().map(|c| c.frames_dropped).collect(),
            frames_published: s.cameras.iter().map(|c| c.frames_published).collect(),
            frame_bytes_copied_per_frame_capture: s
                .cameras
                .iter()
                .map(|c| c.frame_bytes_copied_capture)
                .sum::<u64>() as f64
                / frames as f64,
            frame_bytes_copied_per_frame_tracker: s
                .cameras
                .iter()
                .map(|c| c.frame_bytes_copied_tracker)
                .sum::<u64>() as f64
                / frames as f64,
            processes: procs,
            total_cpu_pct_of_machine: 100.0 * total_cpu / (outcome.elapsed_s.max(1e-9) * cores),
            mean_idf1: s.mean_idf1,
            mct_idf1: s.mct.as_ref().map(|m| m.idf1),
            run_dir: run_dir.display().to_string(),
        });
        bar.inc(1);
    }
    bar.finish_and_clear();
    let text = serde_json::to_string_pretty(&runs)?;
    std::fs::write(bench_dir.join("bench.json"), &text)?;
    std::fs::write(bench_dir.join("bench.svg"), plot(&runs))?;
    if json {
        println!("{text}");
    } else {
        print_runs(&runs, cores);
        println!(
            "bench: {}  plot: {}",
            bench_dir.join("bench.json").display(),
            bench_dir.join("bench.svg").display()
        );
    }
    let all_ok = runs
        .iter()
        .all(|r| r.budget_ok && r.frames_dropped.iter().all(|d| *d == 0));
    Ok(if require_budget && !all_ok { 1 } else { 0 })
}

fn print_runs(runs: &[BenchRun], cores: f64) {
    println!("cams  stage                 p50 ms   p90 ms   p99 ms  p99.9 ms   max ms    count");
    for r in runs {
        for (k, p) in &r.latency_ms {
            println!(
                "{:>4}  {:<20} {:>7.3}  {:>7.3}  {:>7.3}  {:>8.3}  {:>7.3}  {:>7}{}",
                r.cameras,
                k,
                p.p50,
                p.p90,
                p.p99,
                p.p999,
                p.max,
                p.count,
                if r.latency_corrected.contains(k) {
                    "  CO-corrected"
                } else {
                    ""
                }
            );
        }
    }
    println!();
    println!("cams  budget      metric              drops/camera          CPU % of {cores:.0} cores  copied B/frame (capture, tracker)  IDF1   MCT IDF1");
    for r in runs {
        println!(
            "{:>4}  {:<10}  {:<18}  {:<20}  {:>17.1}  {:>10.0} {:>10.0}  {:>13}  {:>5}",
            r.cameras,
            if r.budget_ok { "held" } else { "MISSED" },
            r.budget_metric,
            format!("{:?}", r.frames_dropped),
            r.total_cpu_pct_of_machine,
            r.frame_bytes_copied_per_frame_capture,
            r.frame_bytes_copied_per_frame_tracker,
            r.mean_idf1.map(|v| format!("{v:.3}")).unwrap_or("-".into()),
            r.mct_idf1.map(|v| format!("{v:.3}")).unwrap_or("-".into()),
        );
    }
    println!();
    println!("cams  process        CPU s  % of 1 core  peak RSS MB  restarts");
    for r in runs {
        for p in &r.processes {
            println!(
                "{:>4}  {:<12} {:>7.2}  {:>11.1}  {:>11.1}  {:>8}",
                r.cameras, p.name, p.cpu_s, p.cpu_pct_of_one_core, p.peak_rss_mb, p.restarts
            );
        }
    }
}

/// Two panels as SVG: end-to-end latency percentile curves per camera count, and
/// p99 latency and total CPU share against the number of cameras.
#[expect(
    clippy::too_many_lines,
    reason = "one SVG plot written out axis by axis"
)]
fn plot(runs: &[BenchRun]) -> String {
    let (w, h) = (900.0, 380.0);
    let mut svg = format!(
        "<svg xmlns='http://www.w3.org/2000/svg' width='{w}' height='{h}' font-family='sans-serif' font-size='12'>\n<rect width='100%' height='100%' fill='white'/>\n"
    );
    let colors = [
        "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b",
    ];
    let metric = |r: &BenchRun| {
        r.latency_ms
            .get(r.budget_metric)
            .copied()
            .unwrap_or_default()
    };
    // Panel 1: percentile curves.
    let (x0, y0, pw, ph) = (60.0, 40.0, 360.0, 280.0);
    let ymax = runs
        .iter()
        .map(|r| metric(r).max)
        .fold(1.0f64, f64::max)
        .max(runs.first().map(|r| r.budget_ms).unwrap_or(33.0))
        * 1.1;
    let labels = ["p50", "p90", "p99", "p99.9", "max"];
    svg.push_str(&format!(
        "<text x='{}' y='20'>latency (capture to last output), ms</text>\n",
        x0
    ));
    svg.push_str(&format!(
        "<rect x='{x0}' y='{y0}' width='{pw}' height='{ph}' fill='none' stroke='#333'/>\n"
    ));
    for (i, l) in labels.iter().enumerate() {
        let x = x0 + pw * i as f64 / 4.0;
        svg.push_str(&format!(
            "<text x='{}' y='{}' text-anchor='middle'>{l}</text>\n",
            x,
            y0 + ph + 16.0
        ));
    }
    for k in 0..=4 {
        let v = ymax * k as f64 / 4.0;
        let y = y0 + ph - ph * k as f64 / 4.0;
        svg.push_str(&format!(
            "<text x='{}' y='{}' text-anchor='end'>{v:.1}</text>\n",
            x0 - 4.0,
            y + 4.0
        ));
    }
    if let Some(b) = runs.first().map(|r| r.budget_ms) {
        let y = y0 + ph - ph * b / ymax;
        svg.push_str(&format!(
            "<line x1='{x0}' y1='{y}' x2='{}' y2='{y}' stroke='red' stroke-dasharray='4'/><text x='{}' y='{}' fill='red'>budget {b} ms</text>\n",
            x0 + pw,
            x0 + 4.0,
            y - 4.0
        ));
    }
    for (ri, r) in runs.iter().enumerate() {
        let p = metric(r);
        let vals = [p.p50, p.p90, p.p99, p.p999, p.max];
        let pts: Vec<String> = vals
            .iter()
            .enumerate()
            .map(|(i, v)| {
                format!(
                    "{:.1},{:.1}",
                    x0 + pw * i as f64 / 4.0,
                    y0 + ph - ph * v / ymax
                )
            })
            .collect();
        let c = colors[ri % colors.len()];
        svg.push_str(&format!(
            "<polyline points='{}' fill='none' stroke='{c}' stroke-width='2'/>\n<text x='{}' y='{}' fill='{c}'>{} cameras</text>\n",
            pts.join(" "),
            x0 + 8.0,
            y0 + 16.0 + 14.0 * ri as f64,
            r.cameras
        ));
    }
    // Panel 2: scaling.
    let (x1, pw2) = (500.0, 340.0);
    let nmax = runs.iter().map(|r| r.cameras).max().unwrap_or(1) as f64;
    let p99max = runs.iter().map(|r| metric(r).p99).fold(1.0f64, f64::max) * 1.1;
    svg.push_str(&format!(
        "<text x='{x1}' y='20'>p99 latency (ms, blue) and CPU % of machine (orange) by cameras</text>\n<rect x='{x1}' y='{y0}' width='{pw2}' height='{ph}' fill='none' stroke='#333'/>\n"
    ));
    let mut lat = Vec::new();
    let mut cpu = Vec::new();
    for r in runs {
        let x = x1 + pw2 * r.cameras as f64 / nmax;
        lat.push(format!(
            "{:.1},{:.1}",
            x,
            y0 + ph - ph * metric(r).p99 / p99max
        ));
        cpu.push(format!(
            "{:.1},{:.1}",
            x,
            y0 + ph - ph * r.total_cpu_pct_of_machine / 100.0
        ));
        svg.push_str(&format!(
            "<text x='{x}' y='{}' text-anchor='middle'>{}</text>\n",
            y0 + ph + 16.0,
            r.cameras
        ));
    }
    svg.push_str(&format!(
        "<polyline points='{}' fill='none' stroke='#1f77b4' stroke-width='2'/>\n<polyline points='{}' fill='none' stroke='#ff7f0e' stroke-width='2'/>\n",
        lat.join(" "),
        cpu.join(" ")
    ));
    svg.push_str(&format!(
        "<text x='{}' y='{}' text-anchor='end'>{p99max:.1} ms / 100 %</text>\n",
        x1 - 4.0,
        y0 + 4.0
    ));
    svg.push_str("</svg>\n");
    svg
}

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
            .or_else(|| crate::repo_file(".venv/bin/python"))
            .context("no Python with OpenCV: run ./launch/skywatch bench detect --vs-opencv (it installs .venv)")?;
        let script = crate::repo_file("launch/tools/opencv_detect.py")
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

#[derive(Debug, Serialize)]
struct ChainTiming {
    name: String,
    mean_ms: f64,
    #[serde(flatten)]
    percentiles: Percentiles,
}

fn chain_timing(name: &str, h: &LatencyHistogram) -> ChainTiming {
    ChainTiming {
        name: name.to_string(),
        mean_ms: h.histogram().mean() / 1000.0,
        percentiles: Percentiles::of(h.histogram()),
    }
}

/// `skywatch bench camera VIDEO`: the tracker stage's per-frame chain
/// ([`skywatch_vision::CameraTracker`]) over the decoded frames of a video, timed
/// per frame on this thread: with the configured sky search (and its search frames
/// alone) when it is on, with zoom-and-roll compensation, with translation-only
/// motion compensation, with the configured slow-target difference left out and
/// on a camera taken as still (when it is on), without any, and the two motion
/// estimates alone.
#[expect(
    clippy::too_many_lines,
    reason = "one benchmark: each stage of the moving-camera chain timed over the same frames, then the report"
)]
pub fn camera(video: &Path, config: Option<&Path>, passes: usize, json: bool) -> Result<i32> {
    use skywatch_media::video::GrayVideo;
    use skywatch_vision::motion::MotionEstimator;
    use skywatch_vision::CameraTracker;
    let cfg = crate::evalcmd::halmstad_config(config)?;
    let path = video.display().to_string();
    let mut v = GrayVideo::open(&cfg.capture.ffmpeg, &cfg.capture.ffprobe, &path)?;
    let (w, h) = (v.width, v.height);
    let mut frames = Vec::new();
    loop {
        let mut f = vec![0u8; w * h];
        if !v.next_frame(&mut f)? {
            break;
        }
        frames.push(f);
    }
    if frames.len() < 2 {
        bail!("{path}: fewer than two frames");
    }
    let passes = passes.max(1);
    let mut with = cfg.camera_params();
    with.chain.motion_compensation = true;
    // The chain without compensation leaves out the slow-target difference too
    // (it would run on every frame, as for a camera known to be still: its own
    // variant below).
    let without = skywatch_vision::CameraParams {
        chain: skywatch_vision::ChainParams {
            motion_compensation: false,
            still_baseline_frames: 0,
            ..with.chain
        },
        ..with
    };
    fn gray(f: &[u8], w: usize, h: usize) -> GrayRef<'_> {
        GrayRef::new(f, w, h, w)
    }
    let mut results = Vec::new();
    // The configured sky search (every N-th frame, candidates checked by the
    // classifier's model) on top of motion compensation, its search frames
    // alone, then the chain without it.
    let every = cfg.tracker_stage.chain.sky_search.every_frames as u64;
    let sky = every > 0;
    let mut checks = 0;
    let translation = skywatch_vision::CameraParams {
        chain: skywatch_vision::ChainParams {
            zoom_roll_compensation: false,
            ..with.chain
        },
        ..with
    };
    let zoom_roll = skywatch_vision::CameraParams {
        chain: skywatch_vision::ChainParams {
            zoom_roll_compensation: true,
            ..with.chain
        },
        ..with
    };
    let mut variants = vec![
        ("with zoom and roll compensation", zoom_roll, false),
        ("with motion compensation (translation)", translation, false),
    ];
    if sky {
        variants.insert(0, ("with sky search", with, true));
    }
    if with.chain.still_baseline_frames > 0 {
        variants.push((
            "with zoom and roll, without the slow-target difference",
            skywatch_vision::CameraParams {
                chain: skywatch_vision::ChainParams {
                    still_baseline_frames: 0,
                    ..zoom_roll.chain
                },
                ..zoom_roll
            },
            false,
        ));
        variants.push((
            "still camera: no compensation, slow-target difference on every frame",
            skywatch_vision::CameraParams {
                chain: skywatch_vision::ChainParams {
                    still_baseline_frames: with.chain.still_baseline_frames,
                    ..without.chain
                },
                ..without
            },
            false,
        ));
    }
    variants.push(("without", without, false));
    for (name, params, verified) in variants {
        let mut hist = LatencyHistogram::new(name);
        let mut search_hist = LatencyHistogram::new("sky search frames");
        let mut checked = 0;
        for _ in 0..passes {
            let mut cam = CameraTracker::new(params, 1);
            if verified {
                if let Some(v) = skywatch_stage::sky_verifier(&cfg)? {
                    cam.set_verifier(v);
                }
            }
            for (i, pair) in frames.windows(2).enumerate() {
                let seq = i as u64 + 1;
                let t = Instant::now();
                cam.step(Some(gray(&pair[0], w, h)), gray(&pair[1], w, h), seq)?;
                let ns = t.elapsed().as_nanos() as u64;
                hist.record_ns(ns);
                if verified && seq.is_multiple_of(every) {
                    search_hist.record_ns(ns);
                }
            }
            checked += cam.sky_checked;
        }
        results.push(chain_timing(name, &hist));
        if verified {
            results.push(chain_timing(
                &format!("  search frames (1/{every})"),
                &search_hist,
            ));
            checks = checked;
        }
    }
    let mut est = MotionEstimator::default();
    let max_shift = i32::try_from(with.chain.max_shift_px).unwrap_or(i32::MAX);
    // The two motion estimates alone, over every consecutive pair.
    for (name, similarity) in [
        ("motion estimate alone", false),
        ("zoom and roll estimate alone", true),
    ] {
        let mut hist = LatencyHistogram::new(name);
        for _ in 0..passes {
            for pair in frames.windows(2) {
                let (p, c) = (gray(&pair[0], w, h), gray(&pair[1], w, h));
                let t = Instant::now();
                if similarity {
                    std::hint::black_box(est.estimate_similarity(p, c, max_shift));
                } else {
                    std::hint::black_box(est.estimate(p, c, max_shift));
                }
                hist.record_ns(t.elapsed().as_nanos() as u64);
            }
        }
        results.push(chain_timing(name, &hist));
    }
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "video": path, "width": w, "height": h, "frames": frames.len(),
                "passes": passes, "timings": results, "sky_search_checks": checks,
            }))?
        );
        return Ok(0);
    }
    println!(
        "{path}: {w}x{h}, {} frames x {passes} passes, one thread",
        frames.len()
    );
    // The label column as wide as the longest label.
    let label = results
        .iter()
        .map(|r| r.name.chars().count())
        .max()
        .unwrap_or(0)
        .max("per frame (ms)".len());
    println!(
        "{:<label$} {:>8} {:>8} {:>8} {:>8}",
        "per frame (ms)", "mean", "p50", "p99", "max"
    );
    for r in &results {
        println!(
            "{:<label$} {:>8.3} {:>8.3} {:>8.3} {:>8.3}",
            r.name, r.mean_ms, r.percentiles.p50, r.percentiles.p99, r.percentiles.max
        );
    }
    if sky {
        println!("sky search: {checks} model checks (candidates and tentative tracks) over {passes} passes");
    }
    let mean_of = |name: &str| {
        results
            .iter()
            .find(|r| r.name == name)
            .map_or(f64::NAN, |r| r.mean_ms)
    };
    let without = mean_of("without").max(1e-9);
    println!(
        "motion compensation costs {:.2}x the chain without it (translation), {:.2}x with zoom and roll",
        mean_of("with motion compensation (translation)") / without,
        mean_of("with zoom and roll compensation") / without
    );
    Ok(0)
}

/// Parses `1,2,4,8`.
pub fn parse_counts(s: &str) -> Result<Vec<usize>> {
    s.split(',')
        .map(|p| {
            p.trim()
                .parse::<usize>()
                .with_context(|| format!("--cameras: {p:?} is not a number"))
        })
        .collect()
}
