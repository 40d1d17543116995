#![warn(missing_docs)]
//! # skywatch-vision
//!
//! The per-camera algorithms of skywatch, free of any process plumbing:
//! - [`detector`]: the seed-001 frame-difference detector, O(1) per pixel in `D_I`;
//! - [`kalman`]: constant-velocity Kalman filter;
//! - the tracker assigns with `skywatch_assign` (Jonker–Volgenant);
//! - [`tracker`]: the multi-object tracker with online tracklet linking;
//! - [`appearance`]: the short appearance descriptor carried per track;
//! - [`motion`]: global motion of a panning camera between frames;
//! - [`sky`]: single-frame search for compact objects on the sky (still targets);
//! - [`streak`]: the head of a straight streak (an aircraft at the tip of its contrail);
//! - [`camera`]: all of the above, frame after frame, for one camera;
//! - [`input`]: black and frozen frames, what they say of the camera.
//!
//! All of them keep their buffers between calls: a caller builds one per camera and
//! feeds it frame after frame without allocation.

pub mod appearance;
pub mod camera;
pub mod detector;
pub mod input;
pub mod kalman;
pub mod motion;
pub mod sky;
pub mod streak;
pub mod tracker;

pub use camera::{BoxConvention, CameraParams, CameraTracker, ChainParams};
pub use detector::{Detection, Detector, DetectorParams, GrayRef, PixelBox};
pub use sky::{SkySearch, SkySearchParams};
pub use tracker::{Measurement, Phase, Track, Tracker, TrackerParams};
