//! `skywatch bench`: the real pipeline (synthetic cameras, every stage its own
//! process) once per camera count, with latency percentiles from the stages'
//! histograms, drops, CPU time and peak RSS per process, written to
//! `runs/bench-<id>/bench.json` and plotted into `bench.svg`.
//!
//! `skywatch bench detect [--vs-opencv]`: the detection chain on rendered frames,
//! against the memory-bandwidth floor measured in the same run and, with
//! `--vs-opencv`, against OpenCV's chain on the same frames (a venv with
//! `opencv-python-headless` that the launcher installs).
pub mod camera;
pub mod detect;
pub mod h264;
pub mod pipeline;

use std::path::PathBuf;

use anyhow::Result;
use clap::Subcommand;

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
    /// Where the cameras' frames come from: sim (rendered in the capture) or
    /// h264 (the scene encoded once per camera, cached under
    /// <runs>/bench-cache, decoded by the video source's ffmpeg at the
    /// stream's pace; the decoders' CPU is counted).
    #[arg(long, default_value = "sim")]
    source: String,
    /// Frame size of the H.264 streams.
    #[arg(long, default_value = "1280x720")]
    size: String,
    /// Bitrate of the H.264 streams (constant, as a camera's).
    #[arg(long, default_value = "4M")]
    bitrate: String,
    /// Key-frame interval of the H.264 streams, seconds.
    #[arg(long, default_value_t = 1.0)]
    gop_s: f64,
    /// Decoder options of the H.264 cameras, as a camera's `input_args` (e.g.
    /// "-threads 1", "-skip_loop_filter all"), split at spaces.
    #[arg(long, default_value = "", allow_hyphen_values = true)]
    decoder_args: String,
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

impl BenchArgs {
    /// The camera source `--source`, `--size`, `--bitrate` and `--gop-s` name.
    fn source(&self) -> Result<pipeline::Source> {
        match self.source.as_str() {
            "sim" => Ok(pipeline::Source::Sim),
            "h264" => {
                let (width, height) = h264::parse_size(&self.size)?;
                if !(self.gop_s > 0.0 && self.gop_s <= 10.0) {
                    anyhow::bail!("--gop-s {}: in (0, 10]", self.gop_s);
                }
                Ok(pipeline::Source::H264(
                    h264::Encoding {
                        width,
                        height,
                        fps: self.fps,
                        seconds: self.seconds,
                        bitrate: h264::parse_bitrate(&self.bitrate)?,
                        gop: ((self.gop_s * self.fps).round() as u32).max(1),
                    },
                    self.decoder_args
                        .split_whitespace()
                        .map(str::to_string)
                        .collect(),
                ))
            }
            other => anyhow::bail!("--source {other}: sim or h264"),
        }
    }

    pub fn run(self) -> Result<i32> {
        match self.what {
            Some(BenchCmd::Detect {
                vs_opencv,
                frames,
                dilate,
                python,
                json,
            }) => detect::detect(vs_opencv, frames, dilate, json, python.as_deref()),
            Some(BenchCmd::Camera {
                video,
                config,
                passes,
                json,
            }) => camera::camera(&video, config.as_deref(), passes, json),
            None => pipeline::pipeline(
                &pipeline::parse_counts(&self.cameras).unwrap_or_default(),
                self.seconds,
                self.fps,
                self.source()?,
                self.config.as_deref(),
                self.json,
                self.require_budget,
            ),
        }
    }
}
