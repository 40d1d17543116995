//! The learned check of the sky search ([`skywatch_vision::sky`]): the snapshot
//! classifier's model, loaded for one camera's tracker.

use anyhow::{Context, Result};
use skywatch_classify::onnx::{OnnxClassifier, TargetCheck};
use skywatch_vision::camera::Verifier;

use crate::config::PipelineConfig;

/// The verifier of `cfg`'s sky search, `None` when the search is off
/// (`tracker_stage.sky_search.every_frames = 0`). Loads `classifier.model` with
/// `classifier.onnxruntime` (relative paths: working folder, then project
/// folder) on one thread; a missing or unusable model or library is an error
/// naming it. Errors of single checks are logged once and count as "no target".
pub fn sky_verifier(cfg: &PipelineConfig) -> Result<Option<Verifier>> {
    if cfg.tracker_stage.sky_search.every_frames == 0 {
        return Ok(None);
    }
    let c = &cfg.classifier;
    let (model, lib) = (
        crate::resolve_file(&c.model),
        crate::resolve_file(&c.onnxruntime),
    );
    let classifier = OnnxClassifier::load(&lib, &model, 1, 1).with_context(|| {
        format!(
            "tracker_stage.sky_search needs the classifier model {}",
            model.display()
        )
    })?;
    let mut check = TargetCheck::new(classifier, &cfg.snapshots);
    let mut warned = false;
    Ok(Some(Box::new(move |img, bbox| {
        let size = (img.width as u32, img.height as u32, img.stride);
        match check.target_probability(img.data, size, bbox) {
            Ok(p) => p,
            Err(e) => {
                if !warned {
                    tracing::warn!("sky search check failed (later failures not logged): {e}");
                    warned = true;
                }
                None
            }
        }
    })))
}
