//! # skywatch-stage
//!
//! What a stage process (or a command that runs a stage's code in process)
//! builds from the pipeline configuration.

use anyhow::{Context, Result};
use skywatch_config::PipelineConfig;
use skywatch_runtime::resolve_file;
use skywatch_vision::camera::Verifier;

/// The verifier of `cfg`'s sky search, `None` when the search is off
/// (`tracker_stage.sky_search.every_frames = 0`). Loads `classifier.model` with
/// `classifier.onnxruntime` (relative paths: working folder, then project
/// folder) on one thread; a missing or unusable model or library is an error
/// naming it.
pub fn sky_verifier(cfg: &PipelineConfig) -> Result<Option<Verifier>> {
    if cfg.tracker_stage.chain.sky_search.every_frames == 0 {
        return Ok(None);
    }
    let c = &cfg.classifier;
    let (model, lib) = (resolve_file(&c.model), resolve_file(&c.onnxruntime));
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
    let model = match model {
        Some(m) => m.to_path_buf(),
        None => resolve_file(&c.model),
    };
    let lib = resolve_file(&c.onnxruntime);
    Ok(skywatch_classify::onnx::OnnxClassifier::load(
        &lib,
        &model,
        c.threads,
        c.max_batch,
    )?)
}
