//! `crops`: labelled videos written out as a classifier training folder.
use std::path::PathBuf;

use anyhow::Result;

use crate::datasets::crops::{extract, write_folder, Sampling};
use crate::datasets::halmstad::halmstad_config;

fn crops(
    videos: &std::path::Path,
    gt: &std::path::Path,
    out: &std::path::Path,
    sampling: Sampling,
    config: Option<&std::path::Path>,
) -> Result<i32> {
    let cfg = halmstad_config(config)?;
    let crops = extract(&cfg, videos, gt, &sampling, false)?;
    let counts = write_folder(&crops, out)?;
    println!("{:<10} {:>7}", "class", "crops");
    for (c, n) in &counts {
        println!("{c:<10} {n:>7}");
    }
    println!("written to {}", out.display());
    Ok(0)
}

// The command line of `crops`; its help text is the doc of `Cmd` in main.rs.
#[derive(Debug, clap::Args)]
pub struct CropsArgs {
    /// Folder of videos (*.mp4).
    #[arg(long)]
    pub videos: PathBuf,
    /// Folder of MOTChallenge ground truth named like the videos.
    #[arg(long)]
    pub gt: PathBuf,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// all, dev or val (by video number, as in eval halmstad).
    #[arg(long, default_value = "dev")]
    pub split: String,
    /// A snapshot of each labelled target every this many frames.
    #[arg(long, default_value_t = 4)]
    pub every: u64,
    /// Cloud/clutter snapshots per video, at most.
    #[arg(long, default_value_t = 60)]
    pub clutter_per_video: usize,
    /// Only videos whose name contains this.
    #[arg(long)]
    pub filter: Option<String>,
    /// At most this many videos.
    #[arg(long)]
    pub limit: Option<usize>,
    /// Configuration for the crop and the clutter detector (default:
    /// launch/configs/halmstad.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

impl CropsArgs {
    pub fn run(self) -> Result<i32> {
        crops(
            &self.videos,
            &self.gt,
            &self.out,
            Sampling {
                split: self.split,
                every: self.every,
                clutter_per_video: self.clutter_per_video,
                filter: self.filter,
                limit: self.limit,
            },
            self.config.as_deref(),
        )
    }
}
