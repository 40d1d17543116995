#![warn(missing_docs)]
//! # skywatch-classify
//!
//! Everything between a track and the answer "what is it":
//! - [`snapshot`]: which tracks are suspicious, the crop around a box (the software
//!   zoom-in of seed 001) and the per-track snapshot rate limit;
//! - [`model`]: the input contract a model carries in its ONNX metadata (size,
//!   channels, normalisation, class order) and the pre-processing it implies;
//! - [`calibrate`]: temperature scaling of a model's probabilities and the
//!   expected calibration error;
//! - [`motion`]: how a track moves (constant-memory cues) and the small model
//!   that fuses them with the look;
//! - [`fusion`]: the running fusion of a track's snapshot probabilities, across
//!   cameras, and the alert rule;
//! - `onnx` (feature `onnx`): inference through ONNX Runtime, loaded at run time.
//!
//! The classifier process and `skywatch eval classifier` run the same code.

pub mod calibrate;
pub mod fusion;
pub mod model;
pub mod motion;
#[cfg(feature = "onnx")]
pub mod onnx;
#[cfg(feature = "onnx")]
pub mod sky_check;
pub mod snapshot;

pub use calibrate::Calibration;
pub use fusion::{class_of_mot, AlertRule, ClassBelief};
pub use model::{preprocess, CropBox, ModelError, ModelSpec, METADATA_KEY};
pub use snapshot::{copy_crop, crop_rect, CropRect, SnapshotPolicy, SnapshotScheduler};
