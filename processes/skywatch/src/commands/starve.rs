//! `skywatch starve`: the demo on a starved box. A CPU hog (busy threads at the
//! stages' own priority) runs for a window in the middle of the run, and the
//! whole pipeline can be put under a memory limit (a cgroup, as the systemd
//! unit's `MemoryMax=` does). Reports frames dropped before, during and after
//! the hog, how long after it ended the drops stopped, the latency, the peak
//! memory per camera and whether the kernel killed anything for memory.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use serde::Serialize;
use skywatch_runtime::{stats::sum_counters, RunDir};

use crate::supervisor;

#[derive(Debug, Clone)]
pub struct Options {
    pub seconds: f64,
    pub hog_at_s: f64,
    pub hog_for_s: f64,
    pub hog_threads: usize,
    pub hog_nice: i32,
    pub memory_mb: Option<u64>,
    pub config: Option<PathBuf>,
    pub json: bool,
}

#[derive(Debug, Serialize)]
struct Report {
    cameras: usize,
    hog_threads: usize,
    hog_nice: i32,
    hog_window_s: (f64, f64),
    frames_published: u64,
    dropped_before_hog: u64,
    dropped_during_hog: u64,
    dropped_after_hog: u64,
    /// From the hog's end to the end of the last half second with a drop.
    recovery_s: Option<f64>,
    capture_to_tracks_p99_ms: f64,
    end_to_end_p99_ms: f64,
    restarts: u32,
    peak_rss_mb_total: f64,
    peak_rss_mb_per_camera: f64,
    memory_limit_mb: Option<u64>,
    oom_kills: Option<u64>,
    run_dir: String,
}

/// A memory cgroup holding this process (and so every stage it starts).
struct MemoryLimit {
    dir: PathBuf,
    v2: bool,
}

impl MemoryLimit {
    fn enter(mb: u64) -> Result<Self> {
        let name = format!("skywatch-starve-{}", std::process::id());
        let (dir, v2) = if Path::new("/sys/fs/cgroup/cgroup.controllers").exists() {
            (Path::new("/sys/fs/cgroup").join(&name), true)
        } else {
            (Path::new("/sys/fs/cgroup/memory").join(&name), false)
        };
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("creating the cgroup {} (needs root)", dir.display()))?;
        let bytes = (mb * 1024 * 1024).to_string();
        let limit = if v2 {
            "memory.max"
        } else {
            "memory.limit_in_bytes"
        };
        std::fs::write(dir.join(limit), &bytes)
            .with_context(|| format!("setting {}/{limit}", dir.display()))?;
        std::fs::write(dir.join("cgroup.procs"), std::process::id().to_string())
            .with_context(|| format!("entering {}", dir.display()))?;
        Ok(Self { dir, v2 })
    }

    fn oom_kills(&self) -> u64 {
        let file = if self.v2 {
            "memory.events"
        } else {
            "memory.oom_control"
        };
        std::fs::read_to_string(self.dir.join(file))
            .unwrap_or_default()
            .lines()
            .find_map(|l| l.strip_prefix("oom_kill ")?.trim().parse().ok())
            .unwrap_or(0)
    }

    fn leave(&self) {
        let parent = self.dir.parent().unwrap_or(Path::new("/sys/fs/cgroup"));
        let _ = std::fs::write(parent.join("cgroup.procs"), std::process::id().to_string());
        let _ = std::fs::remove_dir(&self.dir);
    }
}

/// Busy threads at niceness `nice` until `stop`.
fn hog(threads: usize, nice: i32, stop: Arc<AtomicBool>) -> Vec<std::thread::JoinHandle<()>> {
    (0..threads)
        .map(|_| {
            let stop = stop.clone();
            std::thread::spawn(move || {
                // SAFETY: setpriority on the calling thread (tid 0 = self).
                unsafe {
                    libc::setpriority(libc::PRIO_PROCESS, 0, nice);
                }
                let mut x = 1u64;
                while !stop.load(Ordering::Relaxed) {
                    for _ in 0..10_000 {
                        x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
                    }
                    std::hint::black_box(x);
                }
            })
        })
        .collect()
}

#[expect(
    clippy::too_many_lines,
    reason = "one experiment: hog, memory limit, run and the report"
)]
pub fn run(o: &Options) -> Result<i32> {
    let mut cfg = crate::paths::config_or(o.config.as_deref(), "launch/configs/demo.toml")?;
    if o.hog_at_s + o.hog_for_s >= o.seconds {
        bail!("the hog window must end before the run does (--seconds)");
    }
    cfg.pipeline.seconds = o.seconds;
    cfg.pipeline.name = "starve".into();
    cfg.pipeline.record_tracks = false;
    cfg.validate("starve")?;
    let cameras = cfg.cameras().len();
    let limit = match o.memory_mb {
        Some(mb) => Some(MemoryLimit::enter(mb)?),
        None => None,
    };
    let run_dir = cfg.runs_dir().join(crate::paths::run_id("starve"));
    let opts = supervisor::RunOptions {
        run_dir: run_dir.clone(),
        namespace: supervisor::namespace_for("starve"),
        bin_dir: crate::paths::bin_dir()?,
        quiet: o.json,
        chaos_kill_every_s: None,
        rss_sample_s: None,
        retention: false,
    };
    // The sampler reads the captures' drop counters every half second; the
    // hog runs in its window of the same clock.
    let done = Arc::new(AtomicBool::new(false));
    let sampler = {
        let (done, stats_dir, o) = (done.clone(), RunDir::new(&run_dir).stats_dir(), o.clone());
        std::thread::spawn(move || {
            let t0 = Instant::now();
            let stop_hog = Arc::new(AtomicBool::new(false));
            let mut hogs = Vec::new();
            let mut samples: Vec<(f64, u64)> = Vec::new();
            while !done.load(Ordering::Relaxed) {
                let t = t0.elapsed().as_secs_f64();
                if hogs.is_empty() && t >= o.hog_at_s && t < o.hog_at_s + o.hog_for_s {
                    hogs = hog(o.hog_threads, o.hog_nice, stop_hog.clone());
                }
                if !hogs.is_empty() && t >= o.hog_at_s + o.hog_for_s {
                    stop_hog.store(true, Ordering::Relaxed);
                    for h in hogs.drain(..) {
                        let _ = h.join();
                    }
                }
                let dropped = sum_counters(&stats_dir, "capture")
                    .get("frames_dropped")
                    .copied()
                    .unwrap_or(0);
                samples.push((t, dropped));
                std::thread::sleep(Duration::from_millis(500));
            }
            stop_hog.store(true, Ordering::Relaxed);
            for h in hogs {
                let _ = h.join();
            }
            samples
        })
    };
    let outcome = supervisor::run_pipeline(&cfg, &opts);
    done.store(true, Ordering::Relaxed);
    let samples = sampler.join().unwrap_or_default();
    let oom_kills = limit.as_ref().map(|l| l.oom_kills());
    if let Some(l) = &limit {
        l.leave();
    }
    let outcome = outcome?;
    let s = crate::summary::summarise(&cfg, &RunDir::new(&run_dir), &outcome)?;
    // The supervisor starts the stages a few seconds into the sampler's clock;
    // the windows below are on the sampler's clock, as the hog's.
    let (h0, h1) = (o.hog_at_s, o.hog_at_s + o.hog_for_s);
    let at = |t: f64| {
        samples
            .iter()
            .rev()
            .find(|(ts, _)| *ts <= t)
            .map(|(_, d)| *d)
            .unwrap_or(0)
    };
    let last = samples.last().map(|(_, d)| *d).unwrap_or(0);
    let last_drop = samples
        .windows(2)
        .filter(|w| w[1].1 > w[0].1 && w[1].0 > h1)
        .map(|w| w[1].0)
        .fold(None, |m: Option<f64>, t| Some(m.map_or(t, |m| m.max(t))));
    let published: u64 = s.cameras.iter().map(|c| c.frames_published).sum();
    let p99 = |k: &str| s.latency_ms.get(k).map(|p| p.p99).unwrap_or(0.0);
    let rss_kb: u64 = s.processes.iter().map(|p| p.peak_rss_kb).sum();
    let report = Report {
        cameras,
        hog_threads: o.hog_threads,
        hog_nice: o.hog_nice,
        hog_window_s: (h0, h1),
        frames_published: published,
        dropped_before_hog: at(h0),
        dropped_during_hog: at(h1) - at(h0),
        dropped_after_hog: last - at(h1),
        recovery_s: last_drop.map(|t| t - h1),
        capture_to_tracks_p99_ms: p99("capture_to_tracks"),
        end_to_end_p99_ms: p99("end_to_end"),
        restarts: s.processes.iter().map(|p| p.restarts).sum(),
        peak_rss_mb_total: rss_kb as f64 / 1024.0,
        peak_rss_mb_per_camera: rss_kb as f64 / 1024.0 / cameras.max(1) as f64,
        memory_limit_mb: o.memory_mb,
        oom_kills,
        run_dir: run_dir.display().to_string(),
    };
    if o.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "starved box: {} cameras, {} busy threads at nice {} from {:.0} s to {:.0} s{}",
            cameras,
            o.hog_threads,
            o.hog_nice,
            h0,
            h1,
            o.memory_mb
                .map(|m| format!(", memory limit {m} MB"))
                .unwrap_or_default()
        );
        println!(
            "frames published {}; dropped before the hog {}, during {}, after {}",
            published,
            report.dropped_before_hog,
            report.dropped_during_hog,
            report.dropped_after_hog
        );
        println!(
            "drops stopped {} after the hog ended",
            report
                .recovery_s
                .map(|r| format!("{r:.1} s"))
                .unwrap_or_else(|| "at once (none after it)".into())
        );
        println!(
            "capture->tracks p99 {:.1} ms, end-to-end p99 {:.1} ms; restarts {}",
            report.capture_to_tracks_p99_ms, report.end_to_end_p99_ms, report.restarts
        );
        println!(
            "peak memory {:.0} MB ({:.0} MB per camera){}",
            report.peak_rss_mb_total,
            report.peak_rss_mb_per_camera,
            oom_kills
                .map(|k| format!("; OOM kills {k}"))
                .unwrap_or_default()
        );
        println!("run folder {}", report.run_dir);
    }
    Ok(0)
}

// The command line of `starve`; its help text is the doc of `Cmd` in main.rs.
#[derive(Debug, clap::Args)]
pub struct StarveArgs {
    /// Length of the run, s.
    #[arg(long, default_value_t = 40.0)]
    pub seconds: f64,
    /// The hog starts this long into the run, s.
    #[arg(long, default_value_t = 12.0)]
    pub hog_at: f64,
    /// and runs this long, s.
    #[arg(long, default_value_t = 15.0)]
    pub hog_for: f64,
    /// Busy threads (2 = both cores of the reference box).
    #[arg(long, default_value_t = 2)]
    pub hog_threads: usize,
    /// Niceness of the busy threads (0 = the frame path's own; negative =
    /// higher priority, needs root).
    #[arg(long, default_value_t = 0, allow_hyphen_values = true)]
    pub hog_nice: i32,
    /// Put the pipeline in a cgroup with this memory limit, MB.
    #[arg(long)]
    pub memory_mb: Option<u64>,
    /// Configuration (default: launch/configs/demo.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[arg(long)]
    pub json: bool,
}

impl StarveArgs {
    pub fn run(self) -> Result<i32> {
        run(&Options {
            seconds: self.seconds,
            hog_at_s: self.hog_at,
            hog_for_s: self.hog_for,
            hog_threads: self.hog_threads,
            hog_nice: self.hog_nice,
            memory_mb: self.memory_mb,
            config: self.config,
            json: self.json,
        })
    }
}
