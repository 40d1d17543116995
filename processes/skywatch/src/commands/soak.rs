//! `skywatch soak --minutes N`: the 4-camera demo for N minutes with a random stage
//! killed every `--kill-every` seconds. Reports restarts, frames lost per kill, the
//! RSS of every process over time (`rss.csv`, plotted into `rss.svg`), whether
//! memory stayed flat after warm-up, and the shared-memory files left afterwards.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::Serialize;
use skywatch_runtime::RunDir;

use crate::supervisor;

/// RSS samples: stage → pid → [(time s, kB)].
type Series = BTreeMap<String, BTreeMap<u32, Vec<(f64, u64)>>>;
/// Open file descriptors and threads: stage → pid → [(time s, fds, threads)].
type Handles = BTreeMap<String, BTreeMap<u32, Vec<(f64, i64, i64)>>>;

#[derive(Debug, Serialize)]
struct StageMemory {
    stage: String,
    instances: usize,
    /// Largest growth of one instance's RSS from its value after warm-up to its
    /// last sample, percent (instances that lived long enough to warm up).
    max_growth_pct: Option<f64>,
    first_kb: u64,
    last_kb: u64,
    /// Largest change of one instance's open file descriptors and threads
    /// from warm-up to its last sample.
    max_fd_growth: Option<i64>,
    max_thread_growth: Option<i64>,
}

#[derive(Debug, Serialize)]
struct SoakReport {
    minutes: f64,
    kill_every_s: f64,
    kills: usize,
    restarts: u32,
    frames_published: u64,
    frames_dropped: u64,
    frames_lost_per_kill: f64,
    memory: Vec<StageMemory>,
    memory_flat: bool,
    /// No instance opened more file descriptors or threads after warm-up.
    fds_and_threads_constant: bool,
    stale_shm_files_after: usize,
    stale_nodes_after: usize,
    run_dir: String,
}

/// Shared-memory files modified since `since` that are still there.
fn shm_files_since(since: std::time::SystemTime) -> usize {
    std::fs::read_dir("/dev/shm")
        .map(|rd| {
            rd.flatten()
                .filter(|e| {
                    let n = e.file_name().to_string_lossy().to_string();
                    n.starts_with("iox2_")
                        && !n.contains("global_mgmt")
                        && e.metadata()
                            .and_then(|m| m.modified())
                            .is_ok_and(|t| t >= since)
                })
                .count()
        })
        .unwrap_or(0)
}

#[expect(
    clippy::too_many_lines,
    reason = "one soak: run, kill schedule and the sampling of every stage's resources"
)]
pub fn run(
    minutes: f64,
    kill_every_s: f64,
    warmup_s: f64,
    fps: Option<f64>,
    config: Option<&Path>,
    json: bool,
) -> Result<i32> {
    let mut cfg = crate::paths::config_or(config, "launch/configs/demo.toml")?;
    cfg.pipeline.seconds = minutes * 60.0;
    if let Some(f) = fps {
        cfg.scene.fps = f;
        for c in &mut cfg.camera {
            c.fps = f;
        }
    }
    cfg.pipeline.name = "soak".into();
    // Half an hour of recorded track batches is ~200 MB nobody replays.
    cfg.pipeline.record_tracks = false;
    cfg.validate("soak")?;
    let run_dir = cfg.runs_dir().join(crate::paths::run_id("soak"));
    let started = std::time::SystemTime::now();
    let opts = supervisor::RunOptions {
        run_dir: run_dir.clone(),
        namespace: supervisor::namespace_for("soak"),
        bin_dir: crate::paths::bin_dir()?,
        quiet: json,
        chaos_kill_every_s: (kill_every_s > 0.0).then_some(kill_every_s),
        rss_sample_s: Some(5.0),
        retention: true,
    };
    let outcome = supervisor::run_pipeline(&cfg, &opts)?;
    let s = crate::summary::summarise(&cfg, &RunDir::new(&run_dir), &outcome)?;
    let events = std::fs::read_to_string(RunDir::new(&run_dir).events()).unwrap_or_default();
    let kills = events
        .lines()
        .filter(|l| l.contains("\"chaos_kill\""))
        .count();
    let rss = std::fs::read_to_string(run_dir.join("rss.csv")).context("reading rss.csv")?;
    let mut series: Series = BTreeMap::new();
    let mut handles: Handles = BTreeMap::new();
    for line in rss.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() < 4 {
            continue;
        }
        if let (Some(Ok(t)), Some(Ok(pid)), Some(Ok(fds)), Some(Ok(th))) = (
            f.first().map(|x| x.parse::<f64>()),
            f.get(2).map(|x| x.parse::<u32>()),
            f.get(4).map(|x| x.parse::<i64>()),
            f.get(5).map(|x| x.parse::<i64>()),
        ) {
            handles
                .entry(f[1].to_string())
                .or_default()
                .entry(pid)
                .or_default()
                .push((t, fds, th));
        }
        let (Ok(t), Ok(pid), Ok(kb)) = (
            f[0].parse::<f64>(),
            f[2].parse::<u32>(),
            f[3].parse::<u64>(),
        ) else {
            continue;
        };
        series
            .entry(f[1].to_string())
            .or_default()
            .entry(pid)
            .or_default()
            .push((t, kb));
    }
    let mut memory = Vec::new();
    for (stage, per_pid) in &series {
        let mut growth: Option<f64> = None;
        for pts in per_pid.values() {
            let t0 = pts.first().map(|p| p.0).unwrap_or(0.0);
            let warm = pts.iter().find(|p| p.0 - t0 >= warmup_s);
            if let (Some(w), Some(last)) = (warm, pts.last()) {
                if last.0 - w.0 >= warmup_s {
                    let g = 100.0 * (last.1 as f64 - w.1 as f64) / w.1.max(1) as f64;
                    growth = Some(growth.map_or(g, |x: f64| x.max(g)));
                }
            }
        }
        let all: Vec<&(f64, u64)> = per_pid.values().flatten().collect();
        let (mut fd_growth, mut thread_growth): (Option<i64>, Option<i64>) = (None, None);
        for pts in handles.get(stage).map(|m| m.values()).into_iter().flatten() {
            let t0 = pts.first().map(|p| p.0).unwrap_or(0.0);
            let warm = pts.iter().find(|p| p.0 - t0 >= warmup_s);
            if let (Some(w), Some(last)) = (warm, pts.last()) {
                if last.0 - w.0 >= warmup_s {
                    fd_growth = Some(fd_growth.map_or(last.1 - w.1, |g| g.max(last.1 - w.1)));
                    thread_growth =
                        Some(thread_growth.map_or(last.2 - w.2, |g| g.max(last.2 - w.2)));
                }
            }
        }
        memory.push(StageMemory {
            stage: stage.clone(),
            instances: per_pid.len(),
            max_growth_pct: growth,
            first_kb: all.first().map(|p| p.1).unwrap_or(0),
            last_kb: all.last().map(|p| p.1).unwrap_or(0),
            max_fd_growth: fd_growth,
            max_thread_growth: thread_growth,
        });
    }
    std::fs::write(run_dir.join("rss.svg"), plot(&series))?;
    let frames_published: u64 = s.cameras.iter().map(|c| c.frames_published).sum();
    let frames_dropped: u64 = s.cameras.iter().map(|c| c.frames_dropped).sum();
    let report = SoakReport {
        minutes,
        kill_every_s,
        kills,
        restarts: s.processes.iter().map(|p| p.restarts).sum(),
        frames_published,
        frames_dropped,
        frames_lost_per_kill: frames_dropped as f64 / kills.max(1) as f64,
        memory_flat: memory
            .iter()
            .all(|m| m.max_growth_pct.is_none_or(|g| g <= 5.0)),
        fds_and_threads_constant: memory.iter().all(|m| {
            m.max_fd_growth.is_none_or(|g| g <= 0) && m.max_thread_growth.is_none_or(|g| g <= 0)
        }),
        memory,
        stale_shm_files_after: shm_files_since(started),
        stale_nodes_after: s.stale_nodes_after,
        run_dir: run_dir.display().to_string(),
    };
    let text = serde_json::to_string_pretty(&report)?;
    std::fs::write(run_dir.join("soak.json"), &text)?;
    if json {
        println!("{text}");
    } else {
        println!(
            "soak {:.1} min, a stage killed every {:.0} s: {} kills, {} restarts",
            minutes, kill_every_s, report.kills, report.restarts
        );
        println!(
            "frames published {}, lost {} ({:.1} per kill)",
            report.frames_published, report.frames_dropped, report.frames_lost_per_kill
        );
        println!("stage          instances  RSS first MB  last MB  max growth after warm-up  fds  threads");
        for m in &report.memory {
            let opt = |v: Option<i64>| v.map(|g| format!("{g:+}")).unwrap_or("-".into());
            println!(
                "{:<14} {:>9}  {:>12.1}  {:>7.1}  {:<24}  {:>3}  {:>7}",
                m.stage,
                m.instances,
                m.first_kb as f64 / 1024.0,
                m.last_kb as f64 / 1024.0,
                m.max_growth_pct
                    .map(|g| format!("{g:.1} %"))
                    .unwrap_or("- (too short-lived)".into()),
                opt(m.max_fd_growth),
                opt(m.max_thread_growth)
            );
        }
        println!(
            "memory flat (<= 5 % growth): {}; file descriptors and threads constant: {}; stale shm files after: {}; stale nodes: {}",
            report.memory_flat,
            report.fds_and_threads_constant,
            report.stale_shm_files_after,
            report.stale_nodes_after
        );
        println!(
            "report: {}  plot: {}",
            run_dir.join("soak.json").display(),
            run_dir.join("rss.svg").display()
        );
    }
    Ok(0)
}

/// RSS over time, one line per process instance, coloured by stage kind.
fn plot(series: &Series) -> String {
    let (w, h, x0, y0, pw, ph) = (900.0, 420.0, 70.0, 40.0, 780.0, 320.0);
    let tmax = series
        .values()
        .flat_map(|m| m.values().flatten())
        .map(|p| p.0)
        .fold(1.0f64, f64::max);
    let kbmax = series
        .values()
        .flat_map(|m| m.values().flatten())
        .map(|p| p.1)
        .max()
        .unwrap_or(1) as f64
        * 1.1;
    let mut svg = format!(
        "<svg xmlns='http://www.w3.org/2000/svg' width='{w}' height='{h}' font-family='sans-serif' font-size='12'>\n<rect width='100%' height='100%' fill='white'/>\n<text x='{x0}' y='20'>RSS per process (MB) over time (s); each restart is a new line</text>\n<rect x='{x0}' y='{y0}' width='{pw}' height='{ph}' fill='none' stroke='#333'/>\n<text x='{}' y='{}' text-anchor='end'>{:.0}</text>\n<text x='{}' y='{}' text-anchor='end'>{:.0} s</text>\n",
        x0 - 4.0,
        y0 + 10.0,
        kbmax / 1024.0,
        x0 + pw,
        y0 + ph + 16.0,
        tmax
    );
    let color = |stage: &str| match stage.split('-').next().unwrap_or("") {
        "capture" => "#1f77b4",
        "tracker" => "#2ca02c",
        "matcher" => "#d62728",
        "monitor" => "#9467bd",
        _ => "#7f7f7f",
    };
    for (stage, per_pid) in series {
        for pts in per_pid.values() {
            let p: Vec<String> = pts
                .iter()
                .map(|(t, kb)| {
                    format!(
                        "{:.1},{:.1}",
                        x0 + pw * t / tmax,
                        y0 + ph - ph * *kb as f64 / kbmax
                    )
                })
                .collect();
            svg.push_str(&format!(
                "<polyline points='{}' fill='none' stroke='{}' stroke-width='1.5'/>\n",
                p.join(" "),
                color(stage)
            ));
        }
    }
    for (i, (k, c)) in [
        ("capture", "#1f77b4"),
        ("tracker", "#2ca02c"),
        ("matcher", "#d62728"),
        ("monitor", "#9467bd"),
    ]
    .iter()
    .enumerate()
    {
        svg.push_str(&format!(
            "<text x='{}' y='{}' fill='{c}'>{k}</text>\n",
            x0 + 10.0 + 80.0 * i as f64,
            y0 + 16.0
        ));
    }
    svg.push_str("</svg>\n");
    svg
}

// The command line of `soak`; its help text is the doc of `Cmd` in main.rs.
#[derive(Debug, clap::Args)]
pub struct SoakArgs {
    /// Length of the run, minutes.
    #[arg(long, default_value_t = 30.0)]
    pub minutes: f64,
    /// Kill a random stage every this many seconds (0 = never).
    #[arg(long, default_value_t = 60.0)]
    pub kill_every: f64,
    /// Memory growth is measured from this long after each process started, s.
    #[arg(long, default_value_t = 60.0)]
    pub warmup: f64,
    /// Frame rate of the synthetic cameras: above 30 the run is time-compressed
    /// (60 = two hours of frames in an hour).
    #[arg(long)]
    pub fps: Option<f64>,
    /// Configuration (default: launch/configs/demo.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[arg(long)]
    pub json: bool,
}

impl SoakArgs {
    pub fn run(self) -> Result<i32> {
        run(
            self.minutes,
            self.kill_every,
            self.warmup,
            self.fps,
            self.config.as_deref(),
            self.json,
        )
    }
}
