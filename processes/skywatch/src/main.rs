//! `skywatch`: the launcher's supervisor and the evaluation commands.
//!
//! - `skywatch run CONFIG.toml [--seconds N] [--cameras N]`: starts every stage as
//!   its own process, supervises them, stops them cleanly and writes the run
//!   summary into `runs/<run-id>/` (with `runs/latest` pointing at it).
//! - `skywatch check CONFIG.toml [--unreachable-ok] [--json]`: can this
//!   configuration run here (cameras, model, broker, folders)?
//! - `skywatch eval mot --gt GT.txt --res RES.txt [--json]`
//! - `skywatch eval mtmc --gt GT_DIR --res RES_DIR [--json]` (multi-camera IDF1)
//! - `skywatch eval halmstad --data DIR [--json]`
//!
//! `launch/skywatch` is the script users call; it builds what is missing and runs
//! this binary.

mod albl;
mod bench;
mod check;
mod classeval;
mod evalcmd;
mod matcheval;
mod progress;
mod render;
mod retention;
mod sdnotify;
mod soak;
mod starve;
mod summary;
mod supervisor;

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use skywatch_config::PipelineConfig;
use skywatch_runtime::{init_logging, RunDir};

#[derive(Debug, Parser)]
#[command(
    name = "skywatch",
    about = "skywatch: multi-camera sky surveillance pipeline",
    version
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Run a pipeline configuration.
    Run(RunArgs),
    /// Check that a configuration can run here: the file, the stage binaries,
    /// the runs folder, credentials, every camera's source, the classifier
    /// model and the MQTT broker. Exit code 1 when something failed.
    Check {
        /// Pipeline configuration (TOML).
        config: PathBuf,
        /// Cameras and brokers that do not answer now are reported but do not
        /// fail the check (the pipeline waits for them); for systemd's
        /// ExecStartPre=.
        #[arg(long)]
        unreachable_ok: bool,
        /// The runs folder `run --runs-dir` will be given (default: the
        /// configuration's pipeline.runs_dir).
        #[arg(long)]
        runs_dir: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// Evaluate tracking results.
    #[command(subcommand)]
    Eval(evalcmd::EvalCmd),
    /// Annotated videos (mp4 per camera) and track-path pictures of a finished run.
    Render {
        #[command(flatten)]
        args: render::RenderArgs,
        /// Print what was written as JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Benchmark the pipeline per camera count, or the detection chain.
    Bench(BenchArgs),
    /// Write the snapshots of labelled videos as a classifier training folder
    /// (OUT/<class>/*.png): target crops from the ground truth, cloud crops from
    /// what the motion detector fires on away from the targets.
    Crops {
        /// Folder of videos (*.mp4).
        #[arg(long)]
        videos: PathBuf,
        /// Folder of MOTChallenge ground truth named like the videos.
        #[arg(long)]
        gt: PathBuf,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// all, dev or val (by video number, as in eval halmstad).
        #[arg(long, default_value = "dev")]
        split: String,
        /// A snapshot of each labelled target every this many frames.
        #[arg(long, default_value_t = 4)]
        every: u64,
        /// Cloud/clutter snapshots per video, at most.
        #[arg(long, default_value_t = 60)]
        clutter_per_video: usize,
        /// Only videos whose name contains this.
        #[arg(long)]
        filter: Option<String>,
        /// At most this many videos.
        #[arg(long)]
        limit: Option<usize>,
        /// Configuration for the crop and the clutter detector (default:
        /// launch/configs/halmstad.toml).
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Run the demo for a long time while killing random stages; report restarts,
    /// frames lost and memory over time.
    Soak {
        /// Length of the run, minutes.
        #[arg(long, default_value_t = 30.0)]
        minutes: f64,
        /// Kill a random stage every this many seconds (0 = never).
        #[arg(long, default_value_t = 60.0)]
        kill_every: f64,
        /// Memory growth is measured from this long after each process started, s.
        #[arg(long, default_value_t = 60.0)]
        warmup: f64,
        /// Frame rate of the synthetic cameras: above 30 the run is time-compressed
        /// (60 = two hours of frames in an hour).
        #[arg(long)]
        fps: Option<f64>,
        /// Configuration (default: launch/configs/demo.toml).
        #[arg(long)]
        config: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// Run the demo on a starved box: busy threads at the stages' priority for
    /// a window of the run, optionally under a memory limit (a cgroup; needs
    /// root); report drops, recovery, latency and memory.
    Starve {
        /// Length of the run, s.
        #[arg(long, default_value_t = 40.0)]
        seconds: f64,
        /// The hog starts this long into the run, s.
        #[arg(long, default_value_t = 12.0)]
        hog_at: f64,
        /// and runs this long, s.
        #[arg(long, default_value_t = 15.0)]
        hog_for: f64,
        /// Busy threads (2 = both cores of the reference box).
        #[arg(long, default_value_t = 2)]
        hog_threads: usize,
        /// Niceness of the busy threads (0 = the frame path's own; negative =
        /// higher priority, needs root).
        #[arg(long, default_value_t = 0, allow_hyphen_values = true)]
        hog_nice: i32,
        /// Put the pipeline in a cgroup with this memory limit, MB.
        #[arg(long)]
        memory_mb: Option<u64>,
        /// Configuration (default: launch/configs/demo.toml).
        #[arg(long)]
        config: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
}

#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct BenchArgs {
    #[command(subcommand)]
    what: Option<BenchCmd>,
    /// Camera counts, one run each.
    #[arg(long, default_value = "1,2,4,8")]
    cameras: String,
    /// Seconds per run.
    #[arg(long, default_value_t = 30.0)]
    seconds: f64,
    /// Frame rate of the synthetic cameras.
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    /// Base configuration (default: launch/configs/demo.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Exit with 1 when a run missed the budget or dropped frames.
    #[arg(long)]
    require_budget: bool,
    #[arg(long)]
    json: bool,
}

#[derive(Debug, Subcommand)]
enum BenchCmd {
    /// The detection chain at 1280x720 against the memory floor (and OpenCV).
    Detect {
        /// Also time OpenCV's chain on the same frames and compare the boxes.
        #[arg(long)]
        vs_opencv: bool,
        /// Frame pairs.
        #[arg(long, default_value_t = 30)]
        frames: usize,
        /// D_I.
        #[arg(long, default_value_t = 15)]
        dilate: u32,
        /// Python with OpenCV (default: the project's .venv).
        #[arg(long)]
        python: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// One camera's per-frame chain (motion estimate, detection, tracking) on the
    /// frames of a real video, on one core: with the configured sky search (and
    /// its search frames alone) when it is on, with zoom-and-roll compensation,
    /// with translation-only motion compensation, with the configured
    /// slow-target difference left out and on a camera taken as still (when it
    /// is on), without any, and the two motion estimates alone, in the same run.
    Camera {
        /// Video file (e.g. ../shared/data/halmstad/videos/V_DRONE_001.mp4).
        video: PathBuf,
        /// Detector and tracker settings (default: launch/configs/halmstad.toml).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Passes over the video's frames.
        #[arg(long, default_value_t = 3)]
        passes: usize,
        #[arg(long)]
        json: bool,
    },
}

#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// Pipeline configuration (TOML).
    config: PathBuf,
    /// Run for this many seconds (overrides pipeline.seconds; 0 = until stopped).
    #[arg(long)]
    seconds: Option<f64>,
    /// Number of synthetic cameras (overrides scene.cameras).
    #[arg(long)]
    cameras: Option<usize>,
    /// Folder of the run folders (overrides pipeline.runs_dir).
    #[arg(long)]
    runs_dir: Option<PathBuf>,
    /// Run without the classifier stage (overrides classifier.enabled).
    #[arg(long)]
    no_classifier: bool,
    /// Print the summary as JSON instead of a table.
    #[arg(long)]
    json: bool,
}

#[expect(clippy::too_many_lines, reason = "the dispatch of every command")]
fn main() {
    init_logging();
    supervisor::install_signal_handlers();
    let cli = Cli::parse();
    let result = match cli.cmd {
        Cmd::Run(a) => run(a),
        Cmd::Check {
            config,
            unreachable_ok,
            runs_dir,
            json,
        } => {
            let r = check::check(&config, runs_dir.as_deref());
            if json {
                serde_json::to_string_pretty(&r)
                    .map(|t| println!("{t}"))
                    .map_err(Into::into)
                    .map(|_| check::exit_code(&r, unreachable_ok))
            } else {
                print!("{}", check::render(&r));
                Ok(check::exit_code(&r, unreachable_ok))
            }
        }
        Cmd::Eval(e) => evalcmd::eval(e),
        Cmd::Render { args, json } => render_cmd(&args, json),
        Cmd::Crops {
            videos,
            gt,
            out,
            split,
            every,
            clutter_per_video,
            filter,
            limit,
            config,
        } => crops(
            &videos,
            &gt,
            &out,
            classeval::Sampling {
                split,
                every,
                clutter_per_video,
                filter,
                limit,
            },
            config.as_deref(),
        ),
        Cmd::Soak {
            minutes,
            kill_every,
            warmup,
            fps,
            config,
            json,
        } => soak::run(minutes, kill_every, warmup, fps, config.as_deref(), json),
        Cmd::Starve {
            seconds,
            hog_at,
            hog_for,
            hog_threads,
            hog_nice,
            memory_mb,
            config,
            json,
        } => starve::run(&starve::Options {
            seconds,
            hog_at_s: hog_at,
            hog_for_s: hog_for,
            hog_threads,
            hog_nice,
            memory_mb,
            config,
            json,
        }),
        Cmd::Bench(b) => match b.what {
            Some(BenchCmd::Detect {
                vs_opencv,
                frames,
                dilate,
                python,
                json,
            }) => bench::detect(vs_opencv, frames, dilate, json, python.as_deref()),
            Some(BenchCmd::Camera {
                video,
                config,
                passes,
                json,
            }) => bench::camera(&video, config.as_deref(), passes, json),
            None => bench::pipeline(
                &bench::parse_counts(&b.cameras).unwrap_or_default(),
                b.seconds,
                b.fps,
                b.config.as_deref(),
                b.json,
                b.require_budget,
            ),
        },
    };
    match result {
        Ok(code) => std::process::exit(code),
        Err(e) => {
            eprintln!("skywatch: {e:#}");
            std::process::exit(2);
        }
    }
}

fn crops(
    videos: &std::path::Path,
    gt: &std::path::Path,
    out: &std::path::Path,
    sampling: classeval::Sampling,
    config: Option<&std::path::Path>,
) -> Result<i32> {
    let cfg = evalcmd::halmstad_config(config)?;
    let crops = classeval::extract(&cfg, videos, gt, &sampling, false)?;
    let counts = classeval::write_folder(&crops, out)?;
    println!("{:<10} {:>7}", "class", "crops");
    for (c, n) in &counts {
        println!("{c:<10} {n:>7}");
    }
    println!("written to {}", out.display());
    Ok(0)
}

fn render_cmd(args: &render::RenderArgs, json: bool) -> Result<i32> {
    let done = render::render(args)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&done)?);
        return Ok(0);
    }
    println!("camera  frames  tracks  video / paths");
    for r in &done {
        println!(
            "{:>6}  {:>6}  {:>6}  {} / {}",
            r.camera,
            r.frames,
            r.tracks,
            r.video
                .as_ref()
                .map(|p| p.display().to_string())
                .unwrap_or_else(|| "-".into()),
            r.paths.display()
        );
    }
    Ok(0)
}

/// Folder holding the stage binaries (next to this executable).
pub fn bin_dir() -> Result<PathBuf> {
    let exe = std::env::current_exe().context("locating the skywatch executable")?;
    let dir = exe
        .parent()
        .context("executable has no folder")?
        .to_path_buf();
    for b in skywatch_runtime::STAGE_BINARIES {
        if !dir.join(b).exists() {
            bail!(
                "stage binary {} is missing (build with `cargo build --release` or run ./launch/skywatch)",
                dir.join(b).display()
            );
        }
    }
    Ok(dir)
}

pub use skywatch_runtime::repo_file;

/// A run id: `<name>-<UTC date>-<time>-<pid>`.
pub fn run_id(name: &str) -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0) as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // Civil date from days since 1970-01-01 (proleptic Gregorian).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + if m <= 2 { 1 } else { 0 };
    format!(
        "{name}-{y:04}{m:02}{d:02}-{:02}{:02}{:02}-{}",
        rem / 3600,
        (rem / 60) % 60,
        rem % 60,
        std::process::id()
    )
}

fn run(a: RunArgs) -> Result<i32> {
    let mut cfg = PipelineConfig::load(&a.config)?;
    if let Some(s) = a.seconds {
        cfg.pipeline.seconds = s;
    }
    if let Some(c) = a.cameras {
        cfg.scene.cameras = c;
        if !cfg.camera.is_empty() {
            bail!("--cameras only applies to synthetic configurations without [[camera]] entries");
        }
    }
    if let Some(r) = a.runs_dir {
        cfg.pipeline.runs_dir = r.display().to_string();
    }
    if a.no_classifier {
        cfg.classifier.enabled = false;
    }
    cfg.validate(&a.config.display().to_string())?;
    let runs_dir = cfg.runs_dir();
    let id = run_id(&cfg.pipeline.name);
    let run_dir = runs_dir.join(&id);
    let opts = supervisor::RunOptions {
        run_dir: run_dir.clone(),
        namespace: supervisor::namespace_for(&cfg.pipeline.name),
        bin_dir: bin_dir()?,
        quiet: a.json,
        chaos_kill_every_s: None,
        rss_sample_s: None,
        retention: true,
    };
    if !a.json {
        eprintln!(
            "skywatch: {} camera(s), {} s, run folder {}",
            cfg.cameras().len(),
            cfg.pipeline.seconds,
            run_dir.display()
        );
    }
    let outcome = supervisor::run_pipeline(&cfg, &opts)?;
    supervisor::link_latest(&runs_dir, &run_dir);
    let s = summary::summarise(&cfg, &RunDir::new(&run_dir), &outcome)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&s)?);
    } else {
        print!("{}", summary::render_table(&s));
        println!("summary: {}", run_dir.join("summary.json").display());
    }
    Ok(0)
}
