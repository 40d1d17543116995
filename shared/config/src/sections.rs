//! The run-wide and per-stage sections: pipeline, supervisor, retention,
//! capture, tracker stage, classifier, replaced stages.
use serde::{Deserialize, Serialize};
use skywatch_vision::ChainParams;

use crate::Invalid;

/// Run-wide settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PipelineSection {
    /// Name of the run (prefix of the run id).
    pub name: String,
    /// Seconds to run; 0 runs until stopped (or until every file source ended).
    pub seconds: f64,
    /// Real-time budget of capture → output, ms.
    pub budget_ms: f64,
    /// Folder of the run folders.
    pub runs_dir: String,
    /// Evaluation mode: the capture waits for the tracker instead of dropping.
    pub lossless: bool,
    /// Number of frames per camera to run, 0 = no limit.
    pub max_frames: u64,
    /// The monitor writes every track batch to `tracks/cam<N>.csv` (the input of
    /// `skywatch eval matcher`).
    pub record_tracks: bool,
}

impl Default for PipelineSection {
    fn default() -> Self {
        Self {
            name: "run".into(),
            seconds: 60.0,
            budget_ms: 33.0,
            runs_dir: "runs".into(),
            lossless: false,
            max_frames: 0,
            record_tracks: false,
        }
    }
}

/// Supervision of the stages.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SupervisorSection {
    /// First restart delay, ms (doubles per consecutive crash).
    pub restart_backoff_ms: u64,
    /// Longest restart delay, ms.
    pub restart_backoff_max_ms: u64,
    /// A stage that ran this long is considered healthy again, s.
    pub healthy_after_s: f64,
    /// A stage whose counters file was not rewritten for this long is hung: it is
    /// killed and restarted, s (0 = no watchdog). Stages rewrite it every 0.5 s.
    pub watchdog_s: f64,
    /// No watchdog in the first seconds of a stage (start-up), s.
    pub watchdog_grace_s: f64,
}

impl Default for SupervisorSection {
    fn default() -> Self {
        Self {
            restart_backoff_ms: 100,
            restart_backoff_max_ms: 5000,
            healthy_after_s: 10.0,
            watchdog_s: 2.0,
            watchdog_grace_s: 5.0,
        }
    }
}

/// What the run folders may take on disk (Frigate's `retain` settings are the
/// model). The launcher removes, oldest first, whole earlier runs and the
/// rotated files of the current one: first those without alerts, past
/// `max_age_days` or while everything under `pipeline.runs_dir` is over
/// `max_mb`; runs with alerts only past `alerts_max_age_days` or when nothing
/// else is left to remove. The files the current run is writing are never
/// removed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RetentionSection {
    /// Cap on everything under `pipeline.runs_dir`, MB (0 = no cap).
    pub max_mb: f64,
    /// Runs and rotated files without alerts older than this go, days (0 = kept).
    pub max_age_days: f64,
    /// Runs with alerts older than this go, days (0 = kept).
    pub alerts_max_age_days: f64,
    /// A result, track-record or event file past this size is moved aside as
    /// `<name>.<n>.<ext>` and started afresh, MB (0 = never).
    pub rotate_mb: f64,
    /// How often the launcher checks, s.
    pub every_s: f64,
}

impl Default for RetentionSection {
    fn default() -> Self {
        Self {
            max_mb: 2048.0,
            max_age_days: 14.0,
            alerts_max_age_days: 30.0,
            rotate_mb: 64.0,
            every_s: 10.0,
        }
    }
}

impl RetentionSection {
    /// `rotate_mb` in bytes (0 = never).
    pub fn rotate_bytes(&self) -> u64 {
        (self.rotate_mb * 1e6) as u64
    }
}

/// Capture-stage settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CaptureSection {
    /// First reopen delay of a stream that ended, ms.
    pub reopen_backoff_ms: u64,
    /// Longest reopen delay, ms.
    pub reopen_backoff_max_ms: u64,
    /// `ffmpeg` executable.
    pub ffmpeg: String,
    /// `ffprobe` executable.
    pub ffprobe: String,
}

impl Default for CaptureSection {
    fn default() -> Self {
        Self {
            reopen_backoff_ms: 200,
            reopen_backoff_max_ms: 5000,
            ffmpeg: "ffmpeg".into(),
            ffprobe: "ffprobe".into(),
        }
    }
}

/// The `[tracker_stage]` section: the tracker stage's own settings, and the
/// chain around the detector and the tracker ([`ChainParams`], documented there
/// and in docs/configuration.md) with its keys at the same level.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerStage {
    /// A gap of more than this many frames resets the tracks.
    pub reset_gap_frames: u64,
    /// Publish tentative tracks too (they are never written as results).
    pub publish_tentative: bool,
    /// With `deny_unknown_fields` on both types, a key neither knows is refused.
    #[serde(flatten)]
    pub chain: ChainParams,
}

impl Default for TrackerStage {
    fn default() -> Self {
        Self {
            reset_gap_frames: 15,
            publish_tentative: false,
            chain: ChainParams::default(),
        }
    }
}

/// The classifier stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClassifierSection {
    /// Run the classifier stage (trackers take snapshots only when it runs).
    pub enabled: bool,
    /// ONNX model carrying its input contract in its metadata. A relative path is
    /// looked up in the working folder, then in the project folder.
    pub model: String,
    /// ONNX Runtime shared library (set up by `launch/skywatch setup`).
    pub onnxruntime: String,
    /// Intra-op threads of ONNX Runtime.
    pub threads: usize,
    /// Snapshots classified in one call, at most.
    pub max_batch: usize,
    /// Scheduling niceness of the stage (0..=19): it yields the CPU to capture,
    /// tracking and matching, which carry the real-time budget.
    pub nice: i32,
    /// A track whose fused, calibrated best-class probability is below this is
    /// reported `unknown` rather than guessed (0: always the best class).
    pub unknown_below: f32,
}

impl Default for ClassifierSection {
    fn default() -> Self {
        Self {
            enabled: true,
            model: "processes/classifier/model/skywatch-cls.onnx".into(),
            onnxruntime: ".skywatch/onnxruntime/libonnxruntime.so.1.31.1".into(),
            threads: 1,
            max_batch: 8,
            nice: 10,
            unknown_below: 0.5,
        }
    }
}

/// Programs run in place of the built-in stages: each gets the same arguments
/// as the built-in one and must speak the contract (`skywatch-contract`) and
/// write its counters like it. Empty: the built-in stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct StagePrograms {
    /// Program run as each camera's capture stage.
    pub capture: String,
    /// Program run as each camera's tracker stage.
    pub tracker: String,
    /// Program run as the matcher.
    pub matcher: String,
    /// Program run as the classifier.
    pub classifier: String,
    /// Program run as the monitor.
    pub monitor: String,
}

impl PipelineSection {
    /// The first value out of range: its key within `[pipeline]` and why.
    pub fn validate(&self) -> Result<(), Invalid> {
        let bad = |k: &str, r: &str| Err((k.to_string(), r.to_string()));
        if !(self.seconds.is_finite() && self.seconds >= 0.0) {
            return bad("seconds", "must be a number >= 0");
        }
        if !(self.budget_ms.is_finite() && self.budget_ms > 0.0) {
            return bad("budget_ms", "must be > 0");
        }
        if self.name.is_empty()
            || self.name.len() > 24
            || !self
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            return bad("name", "1-24 characters of [A-Za-z0-9_-]");
        }
        if self.runs_dir.is_empty() {
            return bad("runs_dir", "must not be empty");
        }
        Ok(())
    }
}

impl SupervisorSection {
    /// The first value out of range: its key within `[supervisor]` and why.
    pub fn validate(&self) -> Result<(), Invalid> {
        let bad = |k: &str, r: &str| Err((k.to_string(), r.to_string()));
        if !(self.watchdog_s.is_finite() && self.watchdog_s >= 0.0) {
            return bad("watchdog_s", "must be a number >= 0");
        }
        if !(self.watchdog_grace_s.is_finite() && self.watchdog_grace_s >= 0.0) {
            return bad("watchdog_grace_s", "must be a number >= 0");
        }
        if self.restart_backoff_ms == 0 || self.restart_backoff_max_ms < self.restart_backoff_ms {
            return bad(
                "restart_backoff_ms",
                "must be > 0 and <= supervisor.restart_backoff_max_ms",
            );
        }
        Ok(())
    }
}

impl RetentionSection {
    /// The first value out of range: its key within `[retention]` and why.
    pub fn validate(&self) -> Result<(), Invalid> {
        let bad = |k: &str, r: &str| Err((k.to_string(), r.to_string()));
        for (key, v) in [
            ("max_mb", self.max_mb),
            ("max_age_days", self.max_age_days),
            ("alerts_max_age_days", self.alerts_max_age_days),
            ("rotate_mb", self.rotate_mb),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(key, "must be a number >= 0 (0 = off)");
            }
        }
        if self.max_mb > 0.0 && self.rotate_mb > self.max_mb / 4.0 {
            return bad(
                "rotate_mb",
                "must be at most a quarter of retention.max_mb (or 0 = off), so rotated files can be removed one by one",
            );
        }
        if !(self.every_s.is_finite() && self.every_s >= 0.1) {
            return bad("every_s", "must be >= 0.1");
        }
        Ok(())
    }
}

impl ClassifierSection {
    /// The first value out of range: its key within `[classifier]` and why.
    pub fn validate(&self) -> Result<(), Invalid> {
        let bad = |k: &str, r: &str| Err((k.to_string(), r.to_string()));
        if self.threads == 0 || self.threads > 64 {
            return bad("threads", "must be 1..=64");
        }
        if !(0..=19).contains(&self.nice) {
            return bad("nice", "must be 0..=19");
        }
        if self.max_batch == 0 || self.max_batch > 256 {
            return bad("max_batch", "must be 1..=256");
        }
        if !(self.unknown_below.is_finite() && (0.0..1.0).contains(&self.unknown_below)) {
            return bad("unknown_below", "must be in 0..1");
        }
        if self.enabled && (self.model.is_empty() || self.onnxruntime.is_empty()) {
            return bad("model", "model and onnxruntime paths must not be empty");
        }
        Ok(())
    }
}
