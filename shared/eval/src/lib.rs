#![warn(missing_docs)]
//! # skywatch-eval
//!
//! Reading and writing MOTChallenge files and the tracking metrics skywatch
//! reports: CLEAR MOT (MOTA, MOTP, IDSW, FP, FN), identity metrics (IDF1, IDP, IDR)
//! and the track-based metrics of seed 001 (TP tracks %, TF, CT, TME, TC, TCM).
//!
//! ```
//! use skywatch_eval::{mot::parse_mot, metrics::mot_metrics};
//! let gt = parse_mot("1,1,0,0,10,10,1,3,1\n2,1,1,0,10,10,1,3,1\n", "gt", true).unwrap();
//! let res = parse_mot("1,5,0,0,10,10,1,-1,-1,-1\n2,5,1,0,10,10,1,-1,-1,-1\n", "res", false).unwrap();
//! let m = mot_metrics(&gt, &res, 0.5);
//! assert_eq!(m.idf1, 1.0);
//! ```

pub mod metrics;
pub mod mot;

pub use metrics::{
    identity_pairs, mot_metrics, track_metrics, MotMetrics, TrackMetrics, TrackThresholds,
};
pub use mot::{iou, parse_mot, read_mot, MotError, MotRow};

/// Packs a camera (or video) index into the frame key, so several sequences are
/// evaluated as one (multi-camera IDF1, pooled figures).
pub fn pack_frame(sequence: u32, frame: u64) -> u64 {
    ((sequence as u64) << 32) | (frame & 0xFFFF_FFFF)
}

/// Makes ids of one sequence distinct from other sequences' (pooled evaluation of
/// independent sequences; do not use for global ids shared across cameras).
pub fn pack_id(sequence: u32, id: u64) -> u64 {
    ((sequence as u64) << 40) | (id & 0xFF_FFFF_FFFF)
}
