//! The pipeline configuration (TOML). Unknown keys and wrong types are errors that
//! name the key; values are range-checked with the key in the message.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use skywatch_classify::{AlertRule, SnapshotPolicy};
use skywatch_matching::MatcherParams;
use skywatch_sim::SceneConfig;
use skywatch_vision::{
    BoxConvention, CameraParams, DetectorParams, SkySearchParams, TrackerParams,
};

/// Errors of a pipeline configuration.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{path}: {source}")]
    Read {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: String, message: String },
    #[error("{path}: {key}: {reason}")]
    Invalid {
        path: String,
        key: String,
        reason: String,
    },
}

/// Where a camera's frames come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum SourceKind {
    /// The synthetic scene (`[scene]`).
    #[default]
    Sim,
    /// A video file, stream URL or V4L2 device read by an `ffmpeg` child process.
    Video,
    /// A folder of PNG/JPEG frames, in name order.
    Images,
}

/// Pacing of file sources.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Pace {
    /// At the source's frame rate.
    #[default]
    Source,
    /// As fast as the consumer allows.
    Fast,
}

/// One camera of the pipeline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// Camera id, `0..16`, unique.
    pub id: u32,
    #[serde(default)]
    pub source: SourceKind,
    /// File, URL (`rtsp://`, `http://`, …), `/dev/videoN`, or image folder.
    #[serde(default)]
    pub path: Option<String>,
    #[serde(default)]
    pub pace: Pace,
    /// Frame rate for image folders (video takes the stream's own).
    #[serde(default = "default_fps")]
    pub fps: f64,
    /// Reopen a source that ends (streams); files end the camera cleanly.
    #[serde(default)]
    pub reopen: bool,
    /// Ground truth (MOTChallenge) for this camera's source, if known.
    #[serde(default)]
    pub gt: Option<String>,
    /// Name shown in logs, metrics, events and the web view; empty: `cam<id>`.
    #[serde(default)]
    pub name: String,
    /// Further `ffmpeg` input options before `-i` (Frigate's `input_args`),
    /// e.g. `["-fflags", "+genpts+discardcorrupt"]`.
    #[serde(default)]
    pub input_args: Vec<String>,
    /// `ffmpeg` hardware decoding options before `-i` (Frigate's
    /// `hwaccel_args`), e.g. `["-hwaccel", "vaapi"]` or `["-c:v", "h264_v4l2m2m"]`.
    #[serde(default)]
    pub hwaccel_args: Vec<String>,
    /// RTSP lower transport: `tcp` (no lost packets behind NAT), `udp` or `http`.
    #[serde(default = "default_rtsp_transport")]
    pub rtsp_transport: String,
    /// A network stream that sends nothing for this long is closed and
    /// reopened, s (ffmpeg's socket timeout).
    #[serde(default = "default_stream_timeout_s")]
    pub timeout_s: f64,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            id: 0,
            source: SourceKind::Sim,
            path: None,
            pace: Pace::Source,
            fps: default_fps(),
            reopen: false,
            gt: None,
            name: String::new(),
            input_args: Vec::new(),
            hwaccel_args: Vec::new(),
            rtsp_transport: default_rtsp_transport(),
            timeout_s: default_stream_timeout_s(),
        }
    }
}

impl CameraConfig {
    /// The camera's name: its own, else `cam<id>`.
    pub fn display_name(&self) -> String {
        if self.name.is_empty() {
            format!("cam{}", self.id)
        } else {
            self.name.clone()
        }
    }
}

fn default_fps() -> f64 {
    30.0
}

fn default_rtsp_transport() -> String {
    "tcp".into()
}

fn default_stream_timeout_s() -> f64 {
    10.0
}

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

/// Tracker-stage settings beyond the algorithm's parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerStage {
    /// A gap of more than this many frames resets the tracks.
    pub reset_gap_frames: u64,
    /// Publish tentative tracks too (they are never written as results).
    pub publish_tentative: bool,
    /// Keep confirmed tracks whose object left no frame difference (still or slow)
    /// by searching the current frame around the prediction (against a background
    /// textured beyond `clutter_texture`, when that is on, the search takes nothing).
    pub rescue_search: bool,
    /// Compensate the global motion of a panning camera before differencing
    /// (off for static cameras).
    pub motion_compensation: bool,
    /// Largest frame-to-frame camera motion searched, px.
    pub max_shift_px: u32,
    /// With `motion_compensation`: also measure the camera's zoom and roll and,
    /// when they move a corner of the frame by over a pixel, difference against
    /// the previous frame warped by them (pan/tilt/zoom cameras).
    pub zoom_roll_compensation: bool,
    /// Published (and written) boxes: `w' = scale·w + pad_px` about the object's
    /// centre, to meet the margin a labelling convention draws around objects.
    pub boxes: BoxConvention,
    /// Detections whose background (an 8-px ring around them) has a mean
    /// neighbour difference above this many grey levels are clutter: they keep
    /// tracks going but do not confirm new ones. 0 turns it off.
    pub clutter_texture: f32,
    /// Detections whose difference pixels fill less than this share of their box
    /// (scattered cloud or ground edges) are clutter too. 0 turns it off.
    pub clutter_min_fill: f32,
    /// Still cameras: while the view has not moved for twice this many frames,
    /// each frame is also differenced against the frames this many and twice
    /// this many back, for objects too slow for consecutive frames (0: off).
    pub still_baseline_frames: u32,
    /// Single-frame search for still targets, checked by the classifier's model
    /// (`classifier.model`, cropped as `snapshots` says); off by default.
    pub sky_search: SkySearchParams,
}

impl Default for TrackerStage {
    fn default() -> Self {
        Self {
            reset_gap_frames: 15,
            publish_tentative: false,
            rescue_search: true,
            motion_compensation: false,
            max_shift_px: 48,
            zoom_roll_compensation: false,
            boxes: BoxConvention::default(),
            clutter_texture: 0.0,
            clutter_min_fill: 0.0,
            still_baseline_frames: 0,
            sky_search: SkySearchParams::default(),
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
        }
    }
}

/// The metrics stage: counters and latency percentiles over HTTP.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MetricsSection {
    /// Run the metrics stage (no network listener otherwise).
    pub enabled: bool,
    /// Address it listens on; loopback unless set otherwise. Beyond loopback a
    /// `token` or `username` + `password` is required.
    pub listen: String,
    /// Bearer token clients not on loopback must send (a `{SKYWATCH_…}`
    /// placeholder, from the environment or a systemd credential).
    pub token: String,
    /// Basic-auth user and password clients not on loopback may send instead.
    pub username: String,
    pub password: String,
}

impl Default for MetricsSection {
    fn default() -> Self {
        Self {
            enabled: false,
            listen: "127.0.0.1:9464".into(),
            token: String::new(),
            username: String::new(),
            password: String::new(),
        }
    }
}

/// The live web view stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WebviewSection {
    /// Run the web view stage (no listener otherwise).
    pub enabled: bool,
    /// Address it listens on; loopback unless set otherwise. Beyond loopback a
    /// `token` or `username` + `password` is required.
    pub listen: String,
    /// Bearer token clients not on loopback must send (a `{SKYWATCH_…}`
    /// placeholder).
    pub token: String,
    /// Basic-auth user and password clients not on loopback may send instead
    /// (what a browser asks for).
    pub username: String,
    pub password: String,
    /// Width of the served camera pictures, pixels (the height keeps the aspect).
    pub width: u32,
    /// Pictures per second and camera it prepares at most.
    pub fps: f64,
    /// JPEG quality 1..=100.
    pub jpeg_quality: u8,
    /// Scheduling niceness (0..=19): it yields the CPU to the frame path.
    pub nice: i32,
}

impl Default for WebviewSection {
    fn default() -> Self {
        Self {
            enabled: false,
            listen: "127.0.0.1:8090".into(),
            token: String::new(),
            username: String::new(),
            password: String::new(),
            width: 480,
            fps: 5.0,
            jpeg_quality: 75,
            nice: 10,
        }
    }
}

/// A network listener of the pipeline (the metrics endpoint, the web view): its
/// section, address and the credential clients not on loopback must send.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Listener<'a> {
    pub section: &'static str,
    pub enabled: bool,
    pub listen: &'a str,
    pub token: &'a str,
    pub username: &'a str,
    pub password: &'a str,
}

impl MetricsSection {
    pub fn listener(&self) -> Listener<'_> {
        Listener {
            section: "metrics",
            enabled: self.enabled,
            listen: &self.listen,
            token: &self.token,
            username: &self.username,
            password: &self.password,
        }
    }
}

impl WebviewSection {
    pub fn listener(&self) -> Listener<'_> {
        Listener {
            section: "webview",
            enabled: self.enabled,
            listen: &self.listen,
            token: &self.token,
            username: &self.username,
            password: &self.password,
        }
    }
}

/// The MQTT publisher stage: alerts and global-track events to a broker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MqttSection {
    /// Run the MQTT stage.
    pub enabled: bool,
    /// Broker: `host:port` or `mqtt://host[:port]` (MQTT 3.1.1 over TCP, port
    /// 1883), `mqtts://host[:port]` (over TLS, port 8883).
    pub broker: String,
    /// PEM file of the certificate authorities a TLS broker's certificate is
    /// checked against; empty: the system's (`/etc/ssl/certs/ca-certificates.crt`).
    pub ca_file: String,
    /// PEM client certificate and its private key, for a TLS broker that asks
    /// for one (mutual TLS); both or neither.
    pub client_cert: String,
    pub client_key: String,
    /// Client id; empty: `skywatch-<site>`.
    pub client_id: String,
    /// First topic level: topics are `<topic_prefix>/<site>/...`.
    pub topic_prefix: String,
    /// Site name in topics and ids; empty: `pipeline.name`.
    pub site: String,
    /// User name and password; empty: none.
    pub username: String,
    pub password: String,
    /// QoS of event and alert messages (0 or 1).
    pub qos: u8,
    /// Keep-alive interval, seconds.
    pub keep_alive_s: u64,
    /// Seconds between two `update` events of one object (0: none).
    pub update_every_s: f64,
    /// Publish Home Assistant discovery configs (retained) under `discovery_prefix`.
    pub discovery: bool,
    pub discovery_prefix: String,
}

impl Default for MqttSection {
    fn default() -> Self {
        Self {
            enabled: false,
            broker: "127.0.0.1:1883".into(),
            ca_file: String::new(),
            client_cert: String::new(),
            client_key: String::new(),
            client_id: String::new(),
            topic_prefix: "skywatch".into(),
            site: String::new(),
            username: String::new(),
            password: String::new(),
            qos: 1,
            keep_alive_s: 30,
            update_every_s: 1.0,
            discovery: true,
            discovery_prefix: "homeassistant".into(),
        }
    }
}

/// Where the MQTT broker is and how to talk to it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MqttEndpoint {
    pub host: String,
    pub port: u16,
    pub tls: bool,
}

impl MqttEndpoint {
    /// From `host:port`, `mqtt://host[:port]` or `mqtts://host[:port]`.
    pub fn parse(broker: &str) -> Result<Self, String> {
        let usage = "must be host:port, mqtt://host[:port] or mqtts://host[:port] (TLS)";
        let (tls, rest, default_port) = if let Some(r) = broker.strip_prefix("mqtts://") {
            (true, r, Some(8883))
        } else if let Some(r) = broker.strip_prefix("mqtt://") {
            (false, r, Some(1883))
        } else if broker.contains("://") {
            return Err(format!("'{broker}': unknown scheme; {usage}"));
        } else {
            (false, broker, None)
        };
        let rest = rest.trim_end_matches('/');
        if rest.contains('@') {
            return Err(format!(
                "'{}': no credentials in the URL; use mqtt.username and mqtt.password",
                crate::secrets::redact(broker)
            ));
        }
        let (host, port) = match rest.rsplit_once(':') {
            Some((h, p)) if !h.ends_with(':') => match p.parse::<u16>() {
                Ok(p) if p > 0 => (h, p),
                _ => return Err(format!("'{broker}': bad port '{p}'; {usage}")),
            },
            _ => match default_port {
                Some(p) => (rest, p),
                None => return Err(format!("'{broker}' {usage}")),
            },
        };
        let host = host.trim_start_matches('[').trim_end_matches(']');
        if host.is_empty() || host.contains('/') {
            return Err(format!("'{broker}': no host; {usage}"));
        }
        Ok(Self {
            host: host.to_string(),
            port,
            tls,
        })
    }
}

/// The bridge stage: global tracks and alerts (never frames) to Zenoh.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BridgeSection {
    /// Run the bridge stage.
    pub enabled: bool,
    /// Zenoh mode: `peer` or `client`.
    pub mode: String,
    /// Endpoints to connect to, e.g. `tcp/10.0.0.5:7447`.
    pub connect: Vec<String>,
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7447`; empty: Zenoh's default.
    pub listen: Vec<String>,
    /// Multicast scouting of other peers on the network.
    pub scouting: bool,
    /// First key level: keys are `<key_prefix>/<site>/...`.
    pub key_prefix: String,
    /// Site name in keys; empty: `pipeline.name`.
    pub site: String,
    /// Seconds between two `update` events of one object (0: none).
    pub update_every_s: f64,
}

impl Default for BridgeSection {
    fn default() -> Self {
        Self {
            enabled: false,
            mode: "peer".into(),
            connect: Vec::new(),
            listen: Vec::new(),
            scouting: false,
            key_prefix: "skywatch".into(),
            site: String::new(),
            update_every_s: 1.0,
        }
    }
}

/// Programs run in place of the built-in stages: each gets the same arguments
/// as the built-in one and must speak the contract (`skywatch-contract`) and
/// write its counters like it. Empty: the built-in stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct StagePrograms {
    pub capture: String,
    pub tracker: String,
    pub matcher: String,
    pub classifier: String,
    pub monitor: String,
}

/// The whole pipeline configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct PipelineConfig {
    pub pipeline: PipelineSection,
    pub supervisor: SupervisorSection,
    /// What the run folders may take on disk.
    pub retention: RetentionSection,
    pub scene: SceneConfig,
    pub capture: CaptureSection,
    pub detector: DetectorParams,
    pub tracker: TrackerParams,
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

    /// Checks every value; errors name the key.
    /// The detection and tracking settings of one camera.
    pub fn camera_params(&self) -> CameraParams {
        let s = &self.tracker_stage;
        CameraParams {
            detector: self.detector,
            tracker: self.tracker,
            motion_compensation: s.motion_compensation,
            max_shift_px: s.max_shift_px,
            zoom_roll_compensation: s.zoom_roll_compensation,
            rescue_search: s.rescue_search,
            boxes: s.boxes,
            clutter_texture: s.clutter_texture,
            clutter_min_fill: s.clutter_min_fill,
            sky: s.sky_search,
            still_baseline_frames: s.still_baseline_frames,
        }
    }

    #[expect(
        clippy::too_many_lines,
        reason = "one check per key, each naming its key, in the order of the file; to be split into one validate per parameter type"
    )]
    pub fn validate(&self, path: &str) -> Result<(), ConfigError> {
        let bad = |key: &str, reason: &str| ConfigError::Invalid {
            path: path.to_string(),
            key: key.to_string(),
            reason: reason.to_string(),
        };
        let p = &self.pipeline;
        if !(p.seconds.is_finite() && p.seconds >= 0.0) {
            return Err(bad("pipeline.seconds", "must be a number >= 0"));
        }
        if !(p.budget_ms.is_finite() && p.budget_ms > 0.0) {
            return Err(bad("pipeline.budget_ms", "must be > 0"));
        }
        if p.name.is_empty()
            || p.name.len() > 24
            || !p
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            return Err(bad("pipeline.name", "1-24 characters of [A-Za-z0-9_-]"));
        }
        if p.runs_dir.is_empty() {
            return Err(bad("pipeline.runs_dir", "must not be empty"));
        }
        for l in self.listeners() {
            let (section, listen) = (l.section, l.listen);
            if l.username.is_empty() != l.password.is_empty() {
                return Err(bad(
                    &format!("{section}.username"),
                    &format!("{section}.username and {section}.password go together"),
                ));
            }
            if l.enabled
                && !crate::http::is_loopback(listen)
                && l.token.is_empty()
                && l.username.is_empty()
            {
                return Err(bad(
                    &format!("{section}.listen"),
                    &format!(
                        "{listen} is reachable from the network: set {section}.token (or {section}.username and {section}.password), e.g. token = \"{{SKYWATCH_{}_TOKEN}}\" with the value in the environment or a systemd credential",
                        section.to_uppercase()
                    ),
                ));
            }
        }
        let r = &self.retention;
        for (key, v) in [
            ("retention.max_mb", r.max_mb),
            ("retention.max_age_days", r.max_age_days),
            ("retention.alerts_max_age_days", r.alerts_max_age_days),
            ("retention.rotate_mb", r.rotate_mb),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(key, "must be a number >= 0 (0 = off)"));
            }
        }
        if r.max_mb > 0.0 && r.rotate_mb > r.max_mb / 4.0 {
            return Err(bad(
                "retention.rotate_mb",
                "must be at most a quarter of retention.max_mb (or 0 = off), so rotated files can be removed one by one",
            ));
        }
        if !(r.every_s.is_finite() && r.every_s >= 0.1) {
            return Err(bad("retention.every_s", "must be >= 0.1"));
        }
        self.scene
            .validate()
            .map_err(|e| bad(&e.to_string(), "invalid value"))?;
        let d = &self.detector;
        if d.thresh_min > d.thresh_max {
            return Err(bad(
                "detector.thresh_min",
                "must not exceed detector.thresh_max",
            ));
        }
        if d.thresh_min == 0 {
            return Err(bad("detector.thresh_min", "must be >= 1"));
        }
        if d.dilate_iterations > 200 {
            return Err(bad("detector.dilate_iterations", "must be 0..=200"));
        }
        if d.max_detections == 0 || d.max_detections > 4096 {
            return Err(bad("detector.max_detections", "must be 1..=4096"));
        }
        let t = &self.tracker;
        for (key, v) in [
            ("tracker.process_noise", t.process_noise),
            ("tracker.measurement_noise", t.measurement_noise),
            ("tracker.gate_px", t.gate_px),
            ("tracker.link_gate_px", t.link_gate_px),
            (
                "tracker.link_max_velocity_change",
                t.link_max_velocity_change,
            ),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(key, "must be a number > 0"));
            }
        }
        if t.confirm_hits == 0 {
            return Err(bad("tracker.confirm_hits", "must be >= 1"));
        }
        if !(t.confirm_min_travel_px.is_finite() && t.confirm_min_travel_px >= 0.0) {
            return Err(bad(
                "tracker.confirm_min_travel_px",
                "must be a number >= 0",
            ));
        }
        if t.max_tracks == 0 || t.max_tracks > skywatch_contract::MAX_TRACKS {
            return Err(bad("tracker.max_tracks", "must be 1..=64"));
        }
        if !(0.0..=1.0).contains(&t.size_smoothing) {
            return Err(bad("tracker.size_smoothing", "must be 0..=1"));
        }
        for (key, v) in [
            ("tracker.link_gate_per_size", t.link_gate_per_size),
            ("tracker.link_velocity_per_size", t.link_velocity_per_size),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(key, "must be a number >= 0"));
            }
        }
        if !(t.size_gate.is_finite() && (t.size_gate == 0.0 || t.size_gate >= 1.0)) {
            return Err(bad("tracker.size_gate", "must be 0 (off) or a ratio >= 1"));
        }
        let b = &self.tracker_stage.boxes;
        if !(b.scale.is_finite() && (0.1..=10.0).contains(&b.scale)) {
            return Err(bad("tracker_stage.boxes.scale", "must be 0.1..=10"));
        }
        if !(b.pad_px.is_finite() && (-64.0..=256.0).contains(&b.pad_px)) {
            return Err(bad("tracker_stage.boxes.pad_px", "must be -64..=256"));
        }
        let ct = self.tracker_stage.clutter_texture;
        if !(ct.is_finite() && ct >= 0.0) {
            return Err(bad(
                "tracker_stage.clutter_texture",
                "must be a number >= 0",
            ));
        }
        if self.tracker_stage.zoom_roll_compensation && !self.tracker_stage.motion_compensation {
            return Err(bad(
                "tracker_stage.zoom_roll_compensation",
                "needs tracker_stage.motion_compensation = true",
            ));
        }
        let mf = self.tracker_stage.clutter_min_fill;
        if !(mf.is_finite() && (0.0..=1.0).contains(&mf)) {
            return Err(bad("tracker_stage.clutter_min_fill", "must be 0..=1"));
        }
        if self.tracker_stage.still_baseline_frames > 60 {
            return Err(bad("tracker_stage.still_baseline_frames", "must be 0..=60"));
        }
        let sky = &self.tracker_stage.sky_search;
        if sky.contrast == 0 {
            return Err(bad("tracker_stage.sky_search.contrast", "must be 1..=255"));
        }
        if !(1..=256).contains(&sky.radius_px) {
            return Err(bad("tracker_stage.sky_search.radius_px", "must be 1..=256"));
        }
        if !(1..=64).contains(&sky.max_candidates) {
            return Err(bad(
                "tracker_stage.sky_search.max_candidates",
                "must be 1..=64",
            ));
        }
        let mp = sky.min_probability;
        if !(mp.is_finite() && (0.0..=1.0).contains(&mp)) {
            return Err(bad(
                "tracker_stage.sky_search.min_probability",
                "must be 0..=1",
            ));
        }
        let rb = sky.reject_below;
        if !(rb.is_finite() && (0.0..=1.0).contains(&rb) && rb <= mp) {
            return Err(bad(
                "tracker_stage.sky_search.reject_below",
                "must be 0..=1 and at most min_probability",
            ));
        }
        let hp = sky.contrail_head_px;
        if !(hp.is_finite() && (0.0..=256.0).contains(&hp)) {
            return Err(bad(
                "tracker_stage.sky_search.contrail_head_px",
                "must be 0..=256",
            ));
        }
        for (key, v) in [
            ("check_tentative_hits", sky.check_tentative_hits),
            ("check_clutter_hits", sky.check_clutter_hits),
        ] {
            if v > 1000 {
                return Err(bad(
                    &format!("tracker_stage.sky_search.{key}"),
                    "must be 0..=1000",
                ));
            }
        }
        if sky.every_frames > 0
            && (self.classifier.model.is_empty() || self.classifier.onnxruntime.is_empty())
        {
            return Err(bad(
                "tracker_stage.sky_search.every_frames",
                "the sky search needs classifier.model and classifier.onnxruntime",
            ));
        }
        let m = &self.matcher;
        for (key, v) in [
            ("matcher.lambda_box", m.lambda_box),
            ("matcher.dustbin_cost", m.dustbin_cost),
            ("matcher.sync_tolerance_ms", m.sync_tolerance_ms),
            ("matcher.geo_scale_px", m.geo_scale_px),
            ("matcher.h_threshold_px", m.h_threshold_px),
            ("matcher.f_threshold_px", m.f_threshold_px),
            ("matcher.assign_delay_s", m.assign_delay_s),
            ("matcher.track_timeout_s", m.track_timeout_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(key, "must be a number > 0"));
            }
        }
        for (key, v) in [
            ("matcher.reid_window_s", m.reid_window_s),
            ("matcher.reid_gate_px", m.reid_gate_px),
            ("matcher.reid_gate_px_per_s", m.reid_gate_px_per_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(key, "must be a number >= 0"));
            }
        }
        if m.window_frames < 10 || m.every_frames == 0 || m.every_frames > m.window_frames {
            return Err(bad(
                "matcher.window_frames",
                "window_frames must be >= 10 and every_frames in 1..=window_frames",
            ));
        }
        if m.min_overlap < 4 || m.ransac_iterations == 0 || m.max_points_per_pair < m.min_overlap {
            return Err(bad(
                "matcher.min_overlap",
                "min_overlap >= 4, ransac_iterations >= 1, max_points_per_pair >= min_overlap",
            ));
        }
        if m.history_len < m.window_frames as usize {
            return Err(bad(
                "matcher.history_len",
                "must be >= matcher.window_frames",
            ));
        }
        self.snapshots.validate().map_err(|(k, r)| bad(&k, &r))?;
        self.alerts.validate().map_err(|(k, r)| bad(&k, &r))?;
        let c = &self.classifier;
        if c.threads == 0 || c.threads > 64 {
            return Err(bad("classifier.threads", "must be 1..=64"));
        }
        if !(0..=19).contains(&c.nice) {
            return Err(bad("classifier.nice", "must be 0..=19"));
        }
        if c.max_batch == 0 || c.max_batch > 256 {
            return Err(bad("classifier.max_batch", "must be 1..=256"));
        }
        if self.metrics.listen.parse::<std::net::SocketAddr>().is_err() {
            return Err(bad(
                "metrics.listen",
                "must be an address and port such as 127.0.0.1:9464",
            ));
        }
        let w = &self.webview;
        if w.listen.parse::<std::net::SocketAddr>().is_err() {
            return Err(bad(
                "webview.listen",
                "must be an address and port such as 127.0.0.1:8090",
            ));
        }
        if !(16..=4096).contains(&w.width) {
            return Err(bad("webview.width", "must be 16..=4096"));
        }
        if !(w.fps.is_finite() && w.fps > 0.0 && w.fps <= 60.0) {
            return Err(bad("webview.fps", "must be in (0, 60]"));
        }
        if !(1..=100).contains(&w.jpeg_quality) {
            return Err(bad("webview.jpeg_quality", "must be 1..=100"));
        }
        if !(0..=19).contains(&w.nice) {
            return Err(bad("webview.nice", "must be 0..=19"));
        }
        if w.enabled && p.lossless {
            return Err(bad(
                "webview.enabled",
                "the web view watches live pipelines only (pipeline.lossless = false)",
            ));
        }
        let q = &self.mqtt;
        match MqttEndpoint::parse(&q.broker) {
            Err(e) => return Err(bad("mqtt.broker", &e)),
            Ok(ep) => {
                if q.client_cert.is_empty() != q.client_key.is_empty() {
                    return Err(bad(
                        "mqtt.client_cert",
                        "mqtt.client_cert and mqtt.client_key go together: set both or neither",
                    ));
                }
                let tls_settings = !q.ca_file.is_empty() || !q.client_cert.is_empty();
                if tls_settings && !ep.tls {
                    return Err(bad(
                        "mqtt.broker",
                        "mqtt.ca_file and mqtt.client_cert need a TLS broker (mqtts://host[:port])",
                    ));
                }
            }
        }
        if q.qos > 1 {
            return Err(bad("mqtt.qos", "must be 0 or 1"));
        }
        if q.keep_alive_s < 5 {
            return Err(bad("mqtt.keep_alive_s", "must be >= 5"));
        }
        for (key, v) in [
            ("mqtt.update_every_s", q.update_every_s),
            ("bridge.update_every_s", self.bridge.update_every_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(key, "must be a number >= 0"));
            }
        }
        let topic_ok = |t: &str| {
            !t.is_empty()
                && !t.contains(['+', '#', '*', '$', '?'])
                && !t.starts_with('/')
                && !t.ends_with('/')
        };
        for (key, v) in [
            ("mqtt.topic_prefix", q.topic_prefix.as_str()),
            ("mqtt.discovery_prefix", q.discovery_prefix.as_str()),
            ("bridge.key_prefix", self.bridge.key_prefix.as_str()),
        ] {
            if !topic_ok(v) {
                return Err(bad(
                    key,
                    "must be a topic without wildcards or leading/trailing '/'",
                ));
            }
        }
        for (key, v) in [
            ("mqtt.site", q.site.as_str()),
            ("bridge.site", self.bridge.site.as_str()),
        ] {
            if !v
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
            {
                return Err(bad(key, "characters of [A-Za-z0-9_-] only"));
            }
        }
        if !matches!(self.bridge.mode.as_str(), "peer" | "client") {
            return Err(bad("bridge.mode", "must be 'peer' or 'client'"));
        }
        if self.bridge.mode == "client" && self.bridge.connect.is_empty() {
            return Err(bad(
                "bridge.connect",
                "a Zenoh client needs an endpoint to connect to",
            ));
        }
        for (i, e) in self
            .bridge
            .connect
            .iter()
            .chain(&self.bridge.listen)
            .enumerate()
        {
            let ok = e
                .split_once('/')
                .is_some_and(|(proto, addr)| !proto.is_empty() && !addr.is_empty());
            if !ok {
                return Err(bad(
                    "bridge.connect",
                    &format!("endpoint {i} '{e}' must look like tcp/127.0.0.1:7447"),
                ));
            }
        }
        if c.enabled && (c.model.is_empty() || c.onnxruntime.is_empty()) {
            return Err(bad(
                "classifier.model",
                "model and onnxruntime paths must not be empty",
            ));
        }
        let s = &self.supervisor;
        if !(s.watchdog_s.is_finite() && s.watchdog_s >= 0.0) {
            return Err(bad("supervisor.watchdog_s", "must be a number >= 0"));
        }
        if !(s.watchdog_grace_s.is_finite() && s.watchdog_grace_s >= 0.0) {
            return Err(bad("supervisor.watchdog_grace_s", "must be a number >= 0"));
        }
        if s.restart_backoff_ms == 0 || s.restart_backoff_max_ms < s.restart_backoff_ms {
            return Err(bad(
                "supervisor.restart_backoff_ms",
                "must be > 0 and <= supervisor.restart_backoff_max_ms",
            ));
        }
        let mut seen = std::collections::HashSet::new();
        let mut names = std::collections::HashSet::new();
        for (i, c) in self.camera.iter().enumerate() {
            let key = |k: &str| format!("camera[{i}].{k}");
            if c.id as usize >= skywatch_contract::MAX_CAMERAS {
                return Err(bad(&key("id"), "must be 0..16"));
            }
            if !seen.insert(c.id) {
                return Err(bad(&key("id"), "duplicate camera id"));
            }
            if !(c.fps.is_finite() && c.fps > 0.0 && c.fps <= 240.0) {
                return Err(bad(&key("fps"), "must be in (0, 240]"));
            }
            if c.name.len() > 64
                || !c
                    .name
                    .chars()
                    .all(|ch| ch.is_alphanumeric() || matches!(ch, ' ' | '-' | '_' | '.'))
            {
                return Err(bad(
                    &key("name"),
                    "at most 64 letters, digits, spaces and '-', '_', '.'",
                ));
            }
            if !names.insert(c.display_name()) {
                return Err(bad(&key("name"), "two cameras have the same name"));
            }
            if !matches!(c.rtsp_transport.as_str(), "tcp" | "udp" | "http") {
                return Err(bad(
                    &key("rtsp_transport"),
                    "must be 'tcp', 'udp' or 'http'",
                ));
            }
            if !(c.timeout_s.is_finite() && c.timeout_s >= 1.0 && c.timeout_s <= 300.0) {
                return Err(bad(&key("timeout_s"), "must be in [1, 300] seconds"));
            }
            for (k, args) in [
                ("input_args", &c.input_args),
                ("hwaccel_args", &c.hwaccel_args),
            ] {
                if let Some(a) = args
                    .iter()
                    .find(|a| a.is_empty() || a.chars().any(|ch| ch.is_control()))
                {
                    return Err(bad(
                        &key(k),
                        &format!("argument {a:?} is empty or holds control characters"),
                    ));
                }
                // The input and the output stay the launcher's.
                if let Some(a) = args.iter().find(|a| {
                    matches!(
                        a.as_str(),
                        "-i" | "-vf" | "-filter:v" | "-filter_complex" | "-map"
                    )
                }) {
                    return Err(bad(
                        &key(k),
                        &format!("'{a}' is set by the capture stage and cannot be given here"),
                    ));
                }
            }
            match c.source {
                SourceKind::Sim => {
                    if c.id as usize >= self.scene.cameras {
                        return Err(bad(&key("id"), "sim camera id must be below scene.cameras"));
                    }
                }
                SourceKind::Video | SourceKind::Images => {
                    let Some(path) = c.path.as_deref() else {
                        return Err(bad(&key("path"), "required for this source"));
                    };
                    validate_source_path(path).map_err(|r| bad(&key("path"), &r))?;
                }
            }
        }
        Ok(())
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
}

/// A source path or URL must not be empty, must not start with `-` (it would be
/// read as an ffmpeg option) and must not hold control characters. It is passed
/// as one argument, never through a shell.
pub fn validate_source_path(path: &str) -> Result<(), String> {
    if path.is_empty() {
        return Err("must not be empty".into());
    }
    if path.starts_with('-') {
        return Err("must not start with '-'".into());
    }
    if path.chars().any(|c| c.is_control()) {
        return Err("must not contain control characters".into());
    }
    if path.len() > 4096 {
        return Err("longer than 4096 characters".into());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn broker_addresses_are_read_as_plain_tcp_or_tls_with_default_ports() {
        let e = |b: &str| MqttEndpoint::parse(b);
        assert_eq!(
            e("127.0.0.1:1883").unwrap(),
            MqttEndpoint {
                host: "127.0.0.1".into(),
                port: 1883,
                tls: false
            }
        );
        assert_eq!(
            e("mqtts://broker.lan").unwrap(),
            MqttEndpoint {
                host: "broker.lan".into(),
                port: 8883,
                tls: true
            }
        );
        assert_eq!(e("mqtt://broker.lan:1884/").unwrap().port, 1884);
        assert_eq!(e("mqtts://[::1]:8884").unwrap().host, "::1");
        for bad in ["broker.lan", "ws://b:1", "mqtts://:8883", "b:0", "b:x"] {
            assert!(e(bad).is_err(), "{bad} accepted");
        }
        let err = e("mqtts://user:secret@b:8883").unwrap_err();
        assert!(
            !err.contains("secret") && err.contains("mqtt.password"),
            "{err}"
        );
    }

    #[test]
    fn empty_config_gives_the_four_camera_synthetic_default() {
        let c = PipelineConfig::from_toml("", "x.toml").unwrap();
        assert_eq!(c.cameras().len(), 4);
        assert_eq!(c.detector.thresh_min, 30);
        assert_eq!(c.detector.dilate_iterations, 15);
        assert_eq!(c.tracker.gate_px, 75.0);
        assert_eq!(c.tracker.max_idle_frames, 20);
    }

    #[test]
    fn unknown_key_is_an_error_naming_the_key() {
        let e = PipelineConfig::from_toml("[detector]\nthresh_mni = 3\n", "p.toml").unwrap_err();
        let s = e.to_string();
        assert!(s.contains("p.toml") && s.contains("thresh_mni"), "{s}");
    }

    #[test]
    fn wrong_type_is_an_error_naming_the_key() {
        let e = PipelineConfig::from_toml("[tracker]\ngate_px = \"far\"\n", "p.toml").unwrap_err();
        let s = e.to_string();
        assert!(s.contains("gate_px"), "{s}");
    }

    #[test]
    fn out_of_range_values_name_their_key() {
        for (text, key) in [
            ("[tracker]\ngate_px = -1.0\n", "tracker.gate_px"),
            ("[tracker]\nsize_gate = 0.5\n", "tracker.size_gate"),
            (
                "[tracker]\nlink_gate_per_size = -1\n",
                "tracker.link_gate_per_size",
            ),
            (
                "[detector]\nthresh_min = 200\nthresh_max = 100\n",
                "detector.thresh_min",
            ),
            ("[scene]\ncameras = 0\n", "scene.cameras"),
            ("[pipeline]\nbudget_ms = 0\n", "pipeline.budget_ms"),
            ("[[camera]]\nid = 0\nsource = \"video\"\n", "camera[0].path"),
            (
                "[[camera]]\nid = 0\nsource = \"video\"\npath = \"-i evil\"\n",
                "camera[0].path",
            ),
            ("[[camera]]\nid = 1\n[[camera]]\nid = 1\n", "camera[1].id"),
            (
                "[tracker]\nconfirm_min_travel_px = -2\n",
                "tracker.confirm_min_travel_px",
            ),
            (
                "[tracker_stage]\nclutter_texture = -1\n",
                "tracker_stage.clutter_texture",
            ),
            (
                "[tracker_stage]\nclutter_min_fill = 1.5\n",
                "tracker_stage.clutter_min_fill",
            ),
            (
                "[tracker_stage]\nstill_baseline_frames = 61\n",
                "tracker_stage.still_baseline_frames",
            ),
            (
                "[tracker_stage]\nzoom_roll_compensation = true\n",
                "tracker_stage.zoom_roll_compensation",
            ),
            (
                "[tracker_stage.sky_search]\ncontrast = 0\n",
                "tracker_stage.sky_search.contrast",
            ),
            (
                "[tracker_stage.sky_search]\nmax_candidates = 100\n",
                "tracker_stage.sky_search.max_candidates",
            ),
            (
                "[tracker_stage.sky_search]\nmin_probability = 2\n",
                "tracker_stage.sky_search.min_probability",
            ),
            (
                "[tracker_stage.sky_search]\nreject_below = 0.99\n",
                "tracker_stage.sky_search.reject_below",
            ),
            (
                "[tracker_stage.sky_search]\ncontrail_head_px = -5\n",
                "tracker_stage.sky_search.contrail_head_px",
            ),
            (
                "[tracker_stage.sky_search]\ncheck_clutter_hits = 5000\n",
                "tracker_stage.sky_search.check_clutter_hits",
            ),
            (
                "[tracker_stage.boxes]\nscale = 0\n",
                "tracker_stage.boxes.scale",
            ),
            (
                "[tracker_stage.boxes]\npad_px = 1000\n",
                "tracker_stage.boxes.pad_px",
            ),
            ("[matcher]\nreid_window_s = -1\n", "matcher.reid_window_s"),
            (
                "[matcher]\nreid_gate_px_per_s = nan\n",
                "matcher.reid_gate_px_per_s",
            ),
        ] {
            let e = PipelineConfig::from_toml(text, "p.toml")
                .unwrap_err()
                .to_string();
            assert!(e.contains(key), "{text:?} gave {e}");
        }
    }

    #[test]
    fn bad_web_view_mqtt_and_bridge_settings_name_their_key() {
        for (text, key) in [
            ("[webview]\nlisten = \"localhost\"\n", "webview.listen"),
            ("[webview]\nfps = 0\n", "webview.fps"),
            (
                "[pipeline]\nlossless = true\n[webview]\nenabled = true\n",
                "webview.enabled",
            ),
            ("[mqtt]\nbroker = \"broker.local\"\n", "mqtt.broker"),
            ("[mqtt]\nqos = 2\n", "mqtt.qos"),
            (
                "[mqtt]\nbroker = \"mqtts://b\"\nclient_cert = \"c.pem\"\n",
                "mqtt.client_cert",
            ),
            ("[mqtt]\nca_file = \"ca.pem\"\n", "mqtt.broker"),
            ("[mqtt]\ntopic_prefix = \"sky/#\"\n", "mqtt.topic_prefix"),
            ("[mqtt]\nsite = \"a b\"\n", "mqtt.site"),
            ("[bridge]\nmode = \"router\"\n", "bridge.mode"),
            ("[bridge]\nmode = \"client\"\n", "bridge.connect"),
            (
                "[bridge]\nconnect = [\"10.0.0.5:7447\"]\n",
                "bridge.connect",
            ),
            ("[stages]\nclassifer = \"x\"\n", "classifer"),
        ] {
            let e = PipelineConfig::from_toml(text, "p.toml")
                .unwrap_err()
                .to_string();
            assert!(e.contains(key), "{text:?} gave {e}");
        }
        let c =
            PipelineConfig::from_toml("[mqtt]\nsite = \"\"\n[bridge]\nsite = \"yard\"\n", "p.toml")
                .unwrap();
        assert_eq!(c.site(&c.mqtt.site), "run", "pipeline.name");
        assert_eq!(c.site(&c.bridge.site), "yard");
    }

    #[test]
    fn effective_config_round_trips_through_toml() {
        let mut c = PipelineConfig::default();
        c.scene.cameras = 2;
        c.camera.push(CameraConfig {
            id: 1,
            source: SourceKind::Video,
            path: Some("a.mp4".into()),
            pace: Pace::Fast,
            name: "east fence".into(),
            input_args: vec!["-fflags".into(), "+genpts".into()],
            ..CameraConfig::default()
        });
        let back = PipelineConfig::from_toml(&c.to_toml(), "t").unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn written_out_passwords_are_replaced_by_placeholders_and_kept_apart() {
        let c = PipelineConfig::from_toml(
            r#"
[mqtt]
username = "sky"
password = "mqtt pw"

[[camera]]
id = 3
source = "video"
path = "rtsp://admin:s3cret@10.0.0.5:554/stream1"

[[camera]]
id = 4
source = "video"
path = "rtsp://admin:{SKYWATCH_GATE}@10.0.0.6/s"
"#,
            "t",
        )
        .unwrap();
        let (stored, values) = c.without_secrets();
        assert_eq!(
            stored.camera[0].path.as_deref(),
            Some("rtsp://admin:{SKYWATCH_CAMERA3_PASSWORD}@10.0.0.5:554/stream1")
        );
        assert_eq!(stored.camera[1].path, c.camera[1].path);
        assert_eq!(stored.mqtt.password, "{SKYWATCH_MQTT_PASSWORD}");
        assert_eq!(stored.mqtt.username, "sky");
        assert_eq!(
            values,
            vec![
                ("SKYWATCH_CAMERA3_PASSWORD".into(), "s3cret".into()),
                ("SKYWATCH_MQTT_PASSWORD".into(), "mqtt pw".into())
            ]
        );
        let text = stored.to_toml();
        assert!(
            !text.contains("s3cret") && !text.contains("mqtt pw"),
            "{text}"
        );
        // Nothing to take out of a configuration without passwords.
        assert!(stored.without_secrets().1.is_empty());
    }
}
