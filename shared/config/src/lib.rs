#![warn(missing_docs)]
//! # skywatch-config
//!
//! The pipeline configuration (TOML). Unknown keys and wrong types are errors that
//! name the key; values are range-checked with the key in the message. Every
//! section type checks its own values (`validate`, keys relative to the
//! section); [`PipelineConfig::validate`] chains them, adding each section's
//! name, and checks what spans sections. docs/configuration.md documents each
//! key; `launch/configs/reference.toml` lists them at their defaults.

mod camera;
mod network;
pub mod secrets;
mod sections;
#[cfg(test)]
mod tests;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use skywatch_classify::{AlertRule, SnapshotPolicy};
use skywatch_matching::MatcherParams;
use skywatch_sim::{SceneConfig, SceneError};
use skywatch_vision::{CameraParams, DetectorParams, TrackerParams};

pub use camera::{validate_source_path, CameraConfig, Pace, SourceKind};
pub use network::{
    is_loopback, BridgeSection, Listener, MetricsSection, MqttEndpoint, MqttSection, WebviewSection,
};
pub use sections::{
    CaptureSection, ClassifierSection, PipelineSection, RetentionSection, StagePrograms,
    SupervisorSection, TrackerStage,
};

/// A value out of range: its key (relative to the section that checked it) and
/// why.
pub type Invalid = (String, String);

/// `e` one section further out: its key becomes `section.key`.
fn within(section: &str) -> impl Fn(Invalid) -> Invalid + '_ {
    move |(key, reason)| (format!("{section}.{key}"), reason)
}

/// Errors of a pipeline configuration.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The text is not TOML, or a key is unknown or of the wrong type.
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// The TOML reader's message (it names the key and line).
        message: String,
    },
    /// A value is out of range.
    #[error("{path}: {key}: {reason}")]
    Invalid {
        /// The file.
        path: String,
        /// The key, with its section (`tracker.gate_px`).
        key: String,
        /// The range or rule it breaks.
        reason: String,
    },
}

/// The whole pipeline configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct PipelineConfig {
    /// Run-wide settings.
    pub pipeline: PipelineSection,
    /// How the launcher supervises the stages.
    pub supervisor: SupervisorSection,
    /// What the run folders may take on disk.
    pub retention: RetentionSection,
    /// The synthetic scene (the cameras when no `[[camera]]` is given).
    pub scene: SceneConfig,
    /// The capture stage.
    pub capture: CaptureSection,
    /// The frame-difference detector of every camera.
    pub detector: DetectorParams,
    /// The tracker of every camera.
    pub tracker: TrackerParams,
    /// The tracker stage and the camera chain around the detector and tracker.
    pub tracker_stage: TrackerStage,
    /// Cross-camera matcher (runs when the pipeline has two or more cameras).
    pub matcher: MatcherParams,
    /// Which tracks get snapshots for the classifier, how often, how cropped.
    pub snapshots: SnapshotPolicy,
    /// The classifier stage.
    pub classifier: ClassifierSection,
    /// When a global track raises an alert.
    pub alerts: AlertRule,
    /// The opt-in metrics endpoint.
    pub metrics: MetricsSection,
    /// The opt-in live web view.
    pub webview: WebviewSection,
    /// The opt-in MQTT publisher.
    pub mqtt: MqttSection,
    /// The opt-in Zenoh bridge.
    pub bridge: BridgeSection,
    /// Stages replaced by other programs.
    pub stages: StagePrograms,
    /// Cameras; when empty, `scene.cameras` synthetic cameras 0..N.
    pub camera: Vec<CameraConfig>,
}

impl PipelineConfig {
    /// Parses TOML text; `path` names the source in errors.
    pub fn from_toml(text: &str, path: &str) -> Result<Self, ConfigError> {
        let cfg: PipelineConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: path.to_string(),
            message: e.to_string().trim_end().replace('\n', " "),
        })?;
        cfg.validate(path)?;
        Ok(cfg)
    }

    /// This configuration with `key` (dotted, as in the reference:
    /// `tracker.gate_px`) set to `value` (TOML: `3`, `0.5`, `true`,
    /// `"text"`), checked like a file; `origin` names it in errors. A key the
    /// configuration does not have is an error naming it.
    pub fn with_value(&self, key: &str, value: &str, origin: &str) -> Result<Self, ConfigError> {
        let parse = |message: String| ConfigError::Parse {
            path: origin.to_string(),
            message,
        };
        let mut root = toml::Value::try_from(self).map_err(|e| parse(e.to_string()))?;
        let new: toml::Value = toml::from_str::<toml::Table>(&format!("v = {value}"))
            .map_err(|e| parse(format!("{key} = {value}: not a TOML value ({e})")))?
            .remove("v")
            .ok_or_else(|| parse(format!("{key} = {value}: no value")))?;
        let mut at = &mut root;
        let parts: Vec<&str> = key.split('.').collect();
        for (i, part) in parts.iter().enumerate() {
            let table = at.as_table_mut().ok_or_else(|| {
                parse(format!("{key}: {} is not a section", parts[..i].join(".")))
            })?;
            at = table
                .get_mut(*part)
                .ok_or_else(|| parse(format!("{key}: no such key")))?;
        }
        *at = new;
        let text = toml::to_string(&root).map_err(|e| parse(e.to_string()))?;
        Self::from_toml(&text, origin)
    }

    /// The keys under `sections` (dotted prefixes such as `tracker`) whose
    /// value differs from the default: (key, this value, default value), both
    /// as TOML text, in key order.
    pub fn changed_keys(&self, sections: &[&str]) -> Vec<(String, String, String)> {
        fn walk(
            prefix: &str,
            mine: &toml::Value,
            default: Option<&toml::Value>,
            out: &mut Vec<(String, String, String)>,
        ) {
            match (mine, default) {
                (toml::Value::Table(t), Some(toml::Value::Table(d))) => {
                    for (k, v) in t {
                        let key = if prefix.is_empty() {
                            k.clone()
                        } else {
                            format!("{prefix}.{k}")
                        };
                        walk(&key, v, d.get(k), out);
                    }
                }
                (v, Some(d)) if v != d => {
                    out.push((prefix.to_string(), v.to_string(), d.to_string()))
                }
                _ => {}
            }
        }
        let (Ok(mine), Ok(default)) = (
            toml::Value::try_from(self),
            toml::Value::try_from(PipelineConfig::default()),
        ) else {
            return Vec::new();
        };
        let mut out = Vec::new();
        walk("", &mine, Some(&default), &mut out);
        out.retain(|(k, _, _)| {
            sections
                .iter()
                .any(|s| k == s || k.starts_with(&format!("{s}.")))
        });
        out
    }

    /// Reads and checks a configuration file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: name.clone(),
            source,
        })?;
        Self::from_toml(&text, &name)
    }

    /// Site name of the MQTT and bridge stages: their own, else `pipeline.name`.
    pub fn site<'a>(&'a self, own: &'a str) -> &'a str {
        if own.is_empty() {
            &self.pipeline.name
        } else {
            own
        }
    }

    /// This configuration with every password written out in it (in a camera
    /// URL, `mqtt.password`) replaced by a `{SKYWATCH_…}` placeholder, and the
    /// values those placeholders stand for: what the launcher writes into the
    /// run folder and passes to its stages in their environment, so no password
    /// lands on disk or in a log. Placeholders already there are kept.
    pub fn without_secrets(&self) -> (PipelineConfig, Vec<(String, String)>) {
        let mut cfg = self.clone();
        let mut values = Vec::new();
        for cam in &mut cfg.camera {
            let Some(path) = cam.path.as_mut() else {
                continue;
            };
            if let Some(range) = crate::secrets::literal_password(path) {
                let name = format!("{}CAMERA{}_PASSWORD", crate::secrets::PREFIX, cam.id);
                values.push((name.clone(), path[range.clone()].to_string()));
                path.replace_range(range, &format!("{{{name}}}"));
            }
        }
        for (key, pw) in [
            ("MQTT_PASSWORD", &mut cfg.mqtt.password),
            ("METRICS_TOKEN", &mut cfg.metrics.token),
            ("METRICS_PASSWORD", &mut cfg.metrics.password),
            ("WEBVIEW_TOKEN", &mut cfg.webview.token),
            ("WEBVIEW_PASSWORD", &mut cfg.webview.password),
        ] {
            if !pw.is_empty() && !crate::secrets::is_placeholder_only(pw) {
                let name = format!("{}{key}", crate::secrets::PREFIX);
                values.push((name.clone(), std::mem::take(pw)));
                *pw = format!("{{{name}}}");
            }
        }
        (cfg, values)
    }

    /// TOML of the effective configuration.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    /// Every network listener of the pipeline, enabled or not.
    pub fn listeners(&self) -> [Listener<'_>; 2] {
        [self.metrics.listener(), self.webview.listener()]
    }

    /// The cameras of the run (the explicit list, or the synthetic ones).
    pub fn cameras(&self) -> Vec<CameraConfig> {
        if !self.camera.is_empty() {
            return self.camera.clone();
        }
        (0..self.scene.cameras as u32)
            .map(|id| CameraConfig {
                id,
                fps: self.scene.fps,
                ..CameraConfig::default()
            })
            .collect()
    }

    /// The detection and tracking settings of one camera.
    pub fn camera_params(&self) -> CameraParams {
        CameraParams {
            detector: self.detector,
            tracker: self.tracker,
            chain: self.tracker_stage.chain,
        }
    }

    /// How streams treat a slow consumer: lossless in evaluation runs, newest
    /// sample wins otherwise.
    pub fn delivery(&self) -> skywatch_contract::Delivery {
        if self.pipeline.lossless {
            skywatch_contract::Delivery::Lossless
        } else {
            skywatch_contract::Delivery::Live
        }
    }

    /// Run folder root as a path.
    pub fn runs_dir(&self) -> PathBuf {
        PathBuf::from(&self.pipeline.runs_dir)
    }

    /// Checks every value; the error names the file and the key.
    pub fn validate(&self, path: &str) -> Result<(), ConfigError> {
        self.check().map_err(|(key, reason)| ConfigError::Invalid {
            path: path.to_string(),
            key,
            reason,
        })
    }

    /// Every section's own checks, then those that span sections.
    fn check(&self) -> Result<(), Invalid> {
        self.pipeline.validate().map_err(within("pipeline"))?;
        self.supervisor.validate().map_err(within("supervisor"))?;
        self.retention.validate().map_err(within("retention"))?;
        self.scene.validate().map_err(|e| match e {
            SceneError::Invalid { key, reason } => (format!("scene.{key}"), reason),
        })?;
        self.detector.validate().map_err(within("detector"))?;
        self.tracker.validate().map_err(within("tracker"))?;
        self.tracker_stage
            .chain
            .validate()
            .map_err(within("tracker_stage"))?;
        self.matcher.validate().map_err(within("matcher"))?;
        self.snapshots.validate().map_err(within("snapshots"))?;
        self.alerts.validate().map_err(within("alerts"))?;
        self.classifier.validate().map_err(within("classifier"))?;
        self.metrics.validate().map_err(within("metrics"))?;
        self.webview.validate().map_err(within("webview"))?;
        self.mqtt.validate().map_err(within("mqtt"))?;
        self.bridge.validate().map_err(within("bridge"))?;
        for (i, c) in self.camera.iter().enumerate() {
            c.validate().map_err(within(&format!("camera[{i}]")))?;
        }
        self.check_across()
    }

    /// The rules that span sections.
    fn check_across(&self) -> Result<(), Invalid> {
        let bad = |k: &str, r: &str| Err((k.to_string(), r.to_string()));
        if self.tracker.max_tracks > skywatch_contract::MAX_TRACKS {
            return bad("tracker.max_tracks", "must be 1..=64");
        }
        if self.tracker_stage.chain.sky_search.every_frames > 0
            && (self.classifier.model.is_empty() || self.classifier.onnxruntime.is_empty())
        {
            return bad(
                "tracker_stage.sky_search.every_frames",
                "the sky search needs classifier.model and classifier.onnxruntime",
            );
        }
        if self.webview.enabled && self.pipeline.lossless {
            return bad(
                "webview.enabled",
                "the web view watches live pipelines only (pipeline.lossless = false)",
            );
        }
        let mut ids = std::collections::HashSet::new();
        let mut names = std::collections::HashSet::new();
        for (i, c) in self.camera.iter().enumerate() {
            let key = |k: &str| format!("camera[{i}].{k}");
            if !ids.insert(c.id) {
                return bad(&key("id"), "duplicate camera id");
            }
            if !names.insert(c.display_name()) {
                return bad(&key("name"), "two cameras have the same name");
            }
            if c.source == SourceKind::Sim && c.id as usize >= self.scene.cameras {
                return bad(&key("id"), "sim camera id must be below scene.cameras");
            }
        }
        Ok(())
    }
}
