//! `skywatch`: the supervisor of a pipeline and the commands around it.
//!
//! - `skywatch run CONFIG.toml`: starts every stage as its own process,
//!   supervises them, stops them cleanly and writes the run summary into
//!   `runs/<run-id>/` (with `runs/latest` pointing at it) — [`supervisor`].
//! - every other command (check, eval, bench, render, crops, soak, starve) is a
//!   module of [`commands`], dispatched by [`Cmd::run`]; commands share the
//!   supervisor, the summary and the data-set readers ([`datasets`]), never
//!   each other.
//!
//! `launch/skywatch` is the script users call; it builds what is missing and runs
//! this binary.

mod commands;
mod datasets;
mod paths;
mod procfs;
mod progress;
mod retention;
mod sdnotify;
mod summary;
mod supervisor;

use anyhow::Result;
use clap::{Parser, Subcommand};
use skywatch_runtime::init_logging;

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
    Run(commands::run::RunArgs),
    /// Check that a configuration can run here: the file, the stage binaries,
    /// the runs folder, credentials, every camera's source, the classifier
    /// model and the MQTT broker. Exit code 1 when something failed.
    Check(commands::check::CheckArgs),
    /// Evaluate tracking results.
    #[command(subcommand)]
    Eval(commands::eval::EvalCmd),
    /// Annotated videos (mp4 per camera) and track-path pictures of a finished run.
    Render(commands::render::RenderCmd),
    /// Benchmark the pipeline per camera count, or the detection chain.
    Bench(commands::bench::BenchArgs),
    /// Write the snapshots of labelled videos as a classifier training folder
    /// (OUT/<class>/*.png): target crops from the ground truth, cloud crops from
    /// what the motion detector fires on away from the targets.
    Crops(commands::crops::CropsArgs),
    /// Run the demo for a long time while killing random stages; report restarts,
    /// frames lost and memory over time.
    Soak(commands::soak::SoakArgs),
    /// Run the demo on a starved box: busy threads at the stages' priority for
    /// a window of the run, optionally under a memory limit (a cgroup; needs
    /// root); report drops, recovery, latency and memory.
    Starve(commands::starve::StarveArgs),
}

impl Cmd {
    /// Runs the command; its exit code.
    fn run(self) -> Result<i32> {
        match self {
            Cmd::Run(c) => c.run(),
            Cmd::Check(c) => c.run(),
            Cmd::Eval(c) => c.run(),
            Cmd::Render(c) => c.run(),
            Cmd::Bench(c) => c.run(),
            Cmd::Crops(c) => c.run(),
            Cmd::Soak(c) => c.run(),
            Cmd::Starve(c) => c.run(),
        }
    }
}

fn main() {
    init_logging();
    supervisor::install_signal_handlers();
    match Cli::parse().cmd.run() {
        Ok(code) => std::process::exit(code),
        Err(e) => {
            eprintln!("skywatch: {e:#}");
            std::process::exit(2);
        }
    }
}
