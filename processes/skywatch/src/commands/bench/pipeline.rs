//! `bench`: the real pipeline per camera count; latency, drops, copies, CPU.
use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{bail, Context, Result};
use serde::Serialize;
use skywatch_runtime::stats::Percentiles;
use skywatch_runtime::RunDir;

use crate::supervisor;

#[derive(Debug, Serialize)]
struct ProcessUsage {
    name: String,
    cpu_s: f64,
    cpu_pct_of_one_core: f64,
    /// CPU of the process's children (a video camera's ffmpeg decoder).
    children_cpu_s: f64,
    peak_rss_mb: f64,
    restarts: u32,
}

#[derive(Debug, Serialize)]
struct BenchRun {
    cameras: usize,
    /// `sim` (frames rendered in the capture) or `h264 WxH @ bitrate`.
    source: String,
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
    /// Every process and its children.
    total_cpu_pct_of_machine: f64,
    /// The cameras' decoders alone (0 for the synthetic source).
    decoder_cpu_pct_of_machine: f64,
    mean_idf1: Option<f64>,
    mct_idf1: Option<f64>,
    run_dir: String,
}

/// Where the benchmark's cameras come from.
#[derive(Debug, Clone)]
pub enum Source {
    /// Frames rendered by the capture process itself.
    Sim,
    /// The scene encoded per camera into H.264 files, read by the `video`
    /// source (ffmpeg) at their own pace; `seconds` and `fps` come from the run.
    /// The strings are each camera's `input_args` (decoder options).
    H264(super::h264::Encoding, Vec<String>),
}

impl Source {
    fn describe(&self) -> String {
        match self {
            Source::Sim => "sim".into(),
            Source::H264(e, args) => format!(
                "h264 {}x{} @ {:.1} Mbit/s, GOP {}{}",
                e.width,
                e.height,
                e.bitrate as f64 / 1e6,
                e.gop,
                if args.is_empty() {
                    String::new()
                } else {
                    format!(", decoder {}", args.join(" "))
                }
            ),
        }
    }
}

/// The cameras of a run with `n` H.264 cameras of `base`'s scene: encoded
/// (or taken from the cache) and read at their own pace.
fn h264_cameras(
    base: &skywatch_config::PipelineConfig,
    n: usize,
    enc: super::h264::Encoding,
    decoder_args: &[String],
) -> Result<Vec<skywatch_config::CameraConfig>> {
    let cache = base.runs_dir().join("bench-cache").join("h264");
    let streams = super::h264::encode_cameras(&base.scene, n, enc, &base.capture.ffmpeg, &cache)?;
    Ok(streams
        .into_iter()
        .enumerate()
        .map(|(i, s)| skywatch_config::CameraConfig {
            id: i as u32,
            source: skywatch_config::SourceKind::Video,
            path: Some(s.video.display().to_string()),
            pace: skywatch_config::Pace::Source,
            gt: Some(s.gt.display().to_string()),
            fps: enc.fps,
            input_args: decoder_args.to_vec(),
            ..skywatch_config::CameraConfig::default()
        })
        .collect())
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
    source: Source,
    config: Option<&Path>,
    json: bool,
    require_budget: bool,
) -> Result<i32> {
    if cameras.is_empty() || cameras.iter().any(|&c| c == 0 || c > 16) {
        bail!("--cameras: a list of counts in 1..=16");
    }
    let base = crate::paths::config_or(config, "launch/configs/demo.toml")?;
    let bench_dir = base.runs_dir().join(crate::paths::run_id("bench"));
    std::fs::create_dir_all(&bench_dir)?;
    let bin_dir = crate::paths::bin_dir()?;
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
        if let Source::H264(enc, args) = &source {
            bar.set_message(format!("{n} cameras: encoding"));
            // A little longer than the run: the run's length decides its end.
            let enc = super::h264::Encoding {
                fps,
                seconds: seconds + 2.0,
                ..*enc
            };
            cfg.camera = h264_cameras(&base, n, enc, args)?;
            bar.set_message(format!("{n} cameras"));
        }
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
                children_cpu_s: st.children_cpu_s,
                peak_rss_mb: st.peak_rss_kb as f64 / 1024.0,
                restarts: st.restarts,
            })
            .collect();
        let total_cpu: f64 = procs.iter().map(|p| p.cpu_s + p.children_cpu_s).sum();
        let decoder_cpu: f64 = procs
            .iter()
            .filter(|p| p.name.starts_with("capture"))
            .map(|p| p.children_cpu_s)
            .sum();
        // The budget is capture time → the last stage's output: global tracks
        // when the matcher runs, tracks otherwise.
        let (metric, p) = match s.latency_ms.get("end_to_end") {
            Some(p) => ("end_to_end", Some(p)),
            None => ("capture_to_tracks", s.latency_ms.get("capture_to_tracks")),
        };
        runs.push(BenchRun {
            cameras: n,
            source: source.describe(),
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
            decoder_cpu_pct_of_machine: 100.0 * decoder_cpu / (outcome.elapsed_s.max(1e-9) * cores),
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
    for r in runs.iter().filter(|r| r.source != "sim") {
        println!(
            "{:>4}  cameras: {}; decoders {:.1} % of the machine (in the CPU % above)",
            r.cameras, r.source, r.decoder_cpu_pct_of_machine
        );
    }
    println!();
    println!("cams  process        CPU s  % of 1 core  children CPU s  peak RSS MB  restarts");
    for r in runs {
        for p in &r.processes {
            println!(
                "{:>4}  {:<12} {:>7.2}  {:>11.1}  {:>14.2}  {:>11.1}  {:>8}",
                r.cameras,
                p.name,
                p.cpu_s,
                p.cpu_pct_of_one_core,
                p.children_cpu_s,
                p.peak_rss_mb,
                p.restarts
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
