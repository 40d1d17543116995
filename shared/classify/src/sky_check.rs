//! The learned check of the sky search (`skywatch_vision::sky`): the snapshot
//! classifier's model, loaded for one camera's tracker.

use std::path::Path;

use skywatch_vision::camera::{BoxConvention, Verifier};

use crate::onnx::{OnnxClassifier, TargetCheck};
use crate::ModelError;
use crate::SnapshotPolicy;

/// The sky search's verifier: `model` loaded with the ONNX Runtime library `lib`
/// on one thread, cropping candidates as `snapshots` says, and how it wants an
/// object's box drawn (the model's `crop_box`). A missing or unusable model or
/// library is an error naming it. Errors of single checks are logged once and
/// count as "no target".
pub fn sky_verifier(
    lib: &Path,
    model: &Path,
    snapshots: &SnapshotPolicy,
) -> Result<(Verifier, BoxConvention), ModelError> {
    let classifier = OnnxClassifier::load(lib, model, 1, 1)?;
    let view = model_box(classifier.spec().crop_box);
    let mut check = TargetCheck::new(classifier, snapshots);
    let mut warned = false;
    let verifier: Verifier = Box::new(move |img, bbox| {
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
    });
    Ok((verifier, view))
}

/// The box convention of a model's training crops.
pub fn model_box(c: crate::CropBox) -> BoxConvention {
    BoxConvention {
        scale: c.scale,
        pad_px: c.pad_px,
    }
}
