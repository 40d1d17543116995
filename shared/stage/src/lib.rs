#![warn(missing_docs)]
//! # skywatch-stage
//!
//! What a stage process (or a command that runs a stage's code in process)
//! builds from the pipeline configuration.

use anyhow::{Context, Result};
use skywatch_config::PipelineConfig;
use skywatch_runtime::resolve_file;
use skywatch_vision::camera::{BoxConvention, Verifier};

/// The classifier's model and ONNX Runtime library as `cfg` names them
/// (relative paths: working folder, then project folder).
pub fn model_files(cfg: &PipelineConfig) -> (std::path::PathBuf, std::path::PathBuf) {
    let c = &cfg.classifier;
    (resolve_file(&c.model), resolve_file(&c.onnxruntime))
}

/// The verifier of `cfg`'s sky search and how it wants an object's box drawn
/// (the model's `crop_box`), `None` when the search is off
/// (`tracker_stage.sky_search.every_frames = 0`). Loads `classifier.model` with
/// `classifier.onnxruntime` (relative paths: working folder, then project
/// folder) on one thread; a missing or unusable model or library is an error
/// naming it.
pub fn sky_verifier(cfg: &PipelineConfig) -> Result<Option<(Verifier, BoxConvention)>> {
    if cfg.tracker_stage.chain.sky_search.every_frames == 0 {
        return Ok(None);
    }
    let (model, lib) = model_files(cfg);
    let verifier = skywatch_classify::sky_check::sky_verifier(&lib, &model, &cfg.snapshots)
        .with_context(|| {
            format!(
                "tracker_stage.sky_search needs the classifier model {}",
                model.display()
            )
        })?;
    Ok(Some(verifier))
}

/// The classifier's model as `cfg` names it (or `model` instead), loaded with
/// its ONNX Runtime library, threads and batch size (relative paths: working
/// folder, then project folder).
pub fn load_classifier(
    cfg: &PipelineConfig,
    model: Option<&std::path::Path>,
) -> Result<skywatch_classify::onnx::OnnxClassifier> {
    let c = &cfg.classifier;
    let (default_model, lib) = model_files(cfg);
    let model = model.map_or(default_model, std::path::Path::to_path_buf);
    Ok(skywatch_classify::onnx::OnnxClassifier::load(
        &lib,
        &model,
        c.threads,
        c.max_batch,
    )?)
}

/// What every stage process sets up from its command line before its own work:
/// the configuration, the run folder, the service names of its pipeline, its
/// iceoryx2 node (`skywatch-<namespace>-<stage>`) and its counters file.
pub struct StageCtx {
    /// The stage's name in logs, counters and node names (`tracker-0`).
    pub name: String,
    /// The pipeline configuration of the run (`--config`).
    pub cfg: PipelineConfig,
    /// The run folder (`--run-dir`).
    pub run_dir: skywatch_runtime::RunDir,
    /// The service names of the pipeline's namespace.
    pub names: skywatch_contract::Names,
    /// This process's iceoryx2 node.
    pub node: iceoryx2::node::Node<skywatch_contract::Ipc>,
    /// This process's counters, written into `stats/`.
    pub stats: skywatch_runtime::StatsFile,
}

impl StageCtx {
    /// Loads `--config`, opens the run folder and the node of stage `name`.
    /// Errors name the file or the namespace.
    pub fn init(args: &skywatch_runtime::StageArgs, name: &str) -> Result<Self> {
        let cfg = PipelineConfig::load(&args.config)?;
        let names = skywatch_contract::Names::new(&args.namespace)?;
        let node =
            skywatch_runtime::create_node(&format!("skywatch-{}-{name}", names.namespace()))?;
        Ok(Self {
            name: name.to_string(),
            cfg,
            run_dir: skywatch_runtime::RunDir::new(&args.run_dir),
            names,
            node,
            stats: skywatch_runtime::StatsFile::new(name, args.generation),
        })
    }
}

/// What the snapshot policy reads of a track: its id, phase, hits, the box it
/// follows (the object's extent, not the reported box) and its velocity.
pub fn track_view(t: &skywatch_vision::Track) -> skywatch_classify::snapshot::TrackView {
    let (x, y, w, h) = t.bbox();
    let (vx, vy) = t.kf.velocity();
    skywatch_classify::snapshot::TrackView {
        id: t.id,
        confirmed: t.phase == skywatch_vision::Phase::Confirmed,
        hits: t.hits,
        x,
        y,
        w,
        h,
        vx: vx as f32,
        vy: vy as f32,
    }
}
