//! The `[[camera]]` entries: where each camera's frames come from.
use serde::{Deserialize, Serialize};

use crate::Invalid;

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
    /// Where its frames come from.
    #[serde(default)]
    pub source: SourceKind,
    /// File, URL (`rtsp://`, `http://`, …), `/dev/videoN`, or image folder.
    #[serde(default)]
    pub path: Option<String>,
    /// How fast a file is read.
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

impl CameraConfig {
    /// The first value out of range: its key within this `[[camera]]` and why.
    pub fn validate(&self) -> Result<(), Invalid> {
        let bad = |k: &str, r: &str| Err((k.to_string(), r.to_string()));
        if self.id as usize >= skywatch_contract::MAX_CAMERAS {
            return bad("id", "must be 0..16");
        }
        if !(self.fps.is_finite() && self.fps > 0.0 && self.fps <= 240.0) {
            return bad("fps", "must be in (0, 240]");
        }
        if self.name.len() > 64
            || !self
                .name
                .chars()
                .all(|ch| ch.is_alphanumeric() || matches!(ch, ' ' | '-' | '_' | '.'))
        {
            return bad(
                "name",
                "at most 64 letters, digits, spaces and '-', '_', '.'",
            );
        }
        if !matches!(self.rtsp_transport.as_str(), "tcp" | "udp" | "http") {
            return bad("rtsp_transport", "must be 'tcp', 'udp' or 'http'");
        }
        if !(self.timeout_s.is_finite() && self.timeout_s >= 1.0 && self.timeout_s <= 300.0) {
            return bad("timeout_s", "must be in [1, 300] seconds");
        }
        for (k, args) in [
            ("input_args", &self.input_args),
            ("hwaccel_args", &self.hwaccel_args),
        ] {
            if let Some(a) = args
                .iter()
                .find(|a| a.is_empty() || a.chars().any(|ch| ch.is_control()))
            {
                return bad(
                    k,
                    &format!("argument {a:?} is empty or holds control characters"),
                );
            }
            // The input and the output stay the launcher's.
            if let Some(a) = args.iter().find(|a| {
                matches!(
                    a.as_str(),
                    "-i" | "-vf" | "-filter:v" | "-filter_complex" | "-map"
                )
            }) {
                return bad(
                    k,
                    &format!("'{a}' is set by the capture stage and cannot be given here"),
                );
            }
        }
        if matches!(self.source, SourceKind::Video | SourceKind::Images) {
            let Some(path) = self.path.as_deref() else {
                return bad("path", "required for this source");
            };
            validate_source_path(path).map_err(|r| ("path".to_string(), r))?;
        }
        Ok(())
    }
}
