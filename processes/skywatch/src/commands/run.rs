//! `run`: a pipeline configuration under the supervisor, then its summary.
use std::path::PathBuf;

use anyhow::{bail, Result};
use skywatch_config::PipelineConfig;
use skywatch_runtime::RunDir;

use crate::paths::{bin_dir, run_id};
use crate::{summary, supervisor};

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
    /// Run without the classifier's model: no classifier stage and no
    /// model-checked sky search in the trackers (overrides classifier.enabled
    /// and tracker_stage.sky_search.every_frames).
    #[arg(long)]
    no_classifier: bool,
    /// Print the summary as JSON instead of a table.
    #[arg(long)]
    json: bool,
}

impl RunArgs {
    pub fn run(self) -> Result<i32> {
        run(self)
    }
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
        cfg.tracker_stage.chain.sky_search.every_frames = 0;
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
