//! Video through an `ffmpeg` child: probing, the raw-gray decoding command and
//! reading whole frames from its output. The capture stage and the evaluation
//! tools decode video the same way.

use std::io::Read;
use std::os::unix::process::CommandExt;
use std::process::{Child, ChildStdout, Command, Stdio};

use anyhow::{bail, Context, Result};
use skywatch_vision::GrayRef;

/// How a camera's input is opened: the options a user gives per camera
/// (Frigate's `input_args` and `hwaccel_args`, the RTSP transport and the
/// socket timeout of network streams).
#[derive(Debug, Clone, PartialEq)]
pub struct InputOptions {
    pub input_args: Vec<String>,
    pub hwaccel_args: Vec<String>,
    pub rtsp_transport: String,
    pub timeout_s: f64,
}

impl Default for InputOptions {
    fn default() -> Self {
        Self::of(&crate::CameraConfig::default())
    }
}

impl InputOptions {
    pub fn of(cam: &crate::CameraConfig) -> Self {
        Self {
            input_args: cam.input_args.clone(),
            hwaccel_args: cam.hwaccel_args.clone(),
            rtsp_transport: cam.rtsp_transport.clone(),
            timeout_s: cam.timeout_s,
        }
    }

    /// The input options for `path` (ffmpeg and ffprobe alike, before `-i`);
    /// `decode` adds the hardware decoding options.
    fn args(&self, path: &str, decode: bool) -> Vec<String> {
        let mut a: Vec<String> = Vec::new();
        let us = ((self.timeout_s * 1e6) as u64).to_string();
        if path.starts_with("rtsp://") || path.starts_with("rtsps://") {
            a.extend(["-rtsp_transport".into(), self.rtsp_transport.clone()]);
            a.extend(["-timeout".into(), us]);
        } else if path.contains("://") {
            a.extend(["-rw_timeout".into(), us]);
        }
        if path.starts_with("/dev/video") && !self.input_args.iter().any(|x| x == "-f") {
            a.extend(["-f".into(), "v4l2".into()]);
        }
        if decode {
            a.extend(self.hwaccel_args.iter().cloned());
        }
        a.extend(self.input_args.iter().cloned());
        a
    }
}

/// Is `path` a network stream (`scheme://…`) or a device (`/dev/…`), which may
/// answer later, rather than a file that is there or not?
pub fn is_stream(path: &str) -> bool {
    path.contains("://") || path.starts_with("/dev/")
}

/// Size and rate of a video as ffprobe reports it. `path` is the real input
/// (credentials expanded); messages show it redacted.
pub fn probe_video(ffprobe: &str, path: &str, input: &InputOptions) -> Result<(usize, usize, f64)> {
    let shown = crate::secrets::redact(path);
    let out = Command::new(ffprobe)
        .args(["-v", "error"])
        .args(input.args(path, false))
        .args([
            "-select_streams",
            "v:0",
            "-show_entries",
            "stream=width,height,avg_frame_rate,r_frame_rate",
            "-of",
            "default=noprint_wrappers=1",
        ])
        .arg(path)
        .stdin(Stdio::null())
        .output()
        .with_context(|| {
            format!("running {ffprobe} (is ffmpeg installed? ./launch/skywatch setup installs it)")
        })?;
    if !out.status.success() {
        bail!(
            "{shown}: ffprobe failed: {}",
            crate::secrets::redact(String::from_utf8_lossy(&out.stderr).trim())
        );
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let mut w = 0;
    let mut h = 0;
    let mut fps = 0.0;
    for line in text.lines() {
        let Some((k, v)) = line.split_once('=') else {
            continue;
        };
        match k {
            "width" => w = v.trim().parse().unwrap_or(0),
            "height" => h = v.trim().parse().unwrap_or(0),
            "avg_frame_rate" | "r_frame_rate" if fps == 0.0 => {
                if let Some((a, b)) = v.trim().split_once('/') {
                    let (a, b): (f64, f64) = (a.parse().unwrap_or(0.0), b.parse().unwrap_or(0.0));
                    if a > 0.0 && b > 0.0 {
                        fps = a / b;
                    }
                }
            }
            _ => {}
        }
    }
    if w == 0 || h == 0 || w > 8192 || h > 8192 {
        bail!("{shown}: no usable video stream (size {w}x{h})");
    }
    if !(fps > 0.0 && fps <= 240.0) {
        fps = 30.0;
    }
    Ok((w, h, fps))
}

/// The `ffmpeg` command that decodes `path` to raw gray `width`x`height` frames on
/// its stdout (`realtime`: at the file's own rate, `-re`). The path is one
/// argument; no shell ever sees it. The child dies with its parent. Its stderr
/// is piped: hand the child to [`relay_stderr`] so that its messages reach the
/// log with passwords masked.
pub fn gray_ffmpeg_command(
    ffmpeg: &str,
    path: &str,
    width: usize,
    height: usize,
    realtime: bool,
    input: &InputOptions,
) -> Command {
    let mut cmd = Command::new(ffmpeg);
    cmd.args(["-nostdin", "-hide_banner", "-loglevel", "error"]);
    if realtime {
        cmd.arg("-re");
    }
    cmd.args(input.args(path, true));
    cmd.arg("-i").arg(path);
    cmd.args([
        "-an",
        "-vf",
        &format!("scale={width}:{height},format=gray"),
        "-f",
        "rawvideo",
        "-pix_fmt",
        "gray",
        "pipe:1",
    ]);
    cmd.stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    // SAFETY: the closure only calls prctl, which is async-signal-safe; the
    // ffmpeg child never outlives its parent (even when that is killed).
    unsafe {
        cmd.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
            Ok(())
        });
    }
    cmd
}

/// Copies the child's stderr, line by line with URL passwords masked
/// ([`crate::secrets::redact`]), to this process's stderr, on a thread that ends
/// with the child's stderr.
pub fn relay_stderr(child: &mut Child) {
    let Some(err) = child.stderr.take() else {
        return;
    };
    let _ = std::thread::Builder::new()
        .name("ffmpeg-stderr".into())
        .spawn(move || {
            use std::io::BufRead;
            let mut r = std::io::BufReader::new(err);
            let mut line = Vec::new();
            // Lines are capped so that a stream of junk cannot grow the buffer.
            loop {
                line.clear();
                match (&mut r).take(4096).read_until(b'\n', &mut line) {
                    Ok(0) | Err(_) => return,
                    Ok(_) => {
                        let text = String::from_utf8_lossy(&line);
                        eprintln!("ffmpeg: {}", crate::secrets::redact(text.trim_end()));
                    }
                }
            }
        });
}

/// Result of reading one frame.
#[derive(Debug)]
pub enum FrameRead {
    /// `out` is filled.
    Full,
    /// The stream ended on a frame boundary.
    End,
    /// The stream ended inside a frame.
    Truncated {
        got: usize,
        need: usize,
    },
    Error(std::io::Error),
}

/// Fills `out` with the next frame of `r`.
pub fn read_frame(r: &mut impl Read, out: &mut [u8]) -> FrameRead {
    let need = out.len();
    let mut got = 0;
    while got < need {
        match r.read(&mut out[got..]) {
            Ok(0) => break,
            Ok(k) => got += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => return FrameRead::Error(e),
        }
    }
    match got {
        0 => FrameRead::End,
        g if g < need => FrameRead::Truncated { got: g, need },
        _ => FrameRead::Full,
    }
}

/// A whole video file decoded frame by frame (as fast as ffmpeg goes).
pub struct GrayVideo {
    pub width: usize,
    pub height: usize,
    pub fps: f64,
    path: String,
    child: Child,
    stdout: ChildStdout,
}

impl GrayVideo {
    pub fn open(ffmpeg: &str, ffprobe: &str, path: &str) -> Result<Self> {
        let input = InputOptions::default();
        let (width, height, fps) = probe_video(ffprobe, path, &input)?;
        let mut child = gray_ffmpeg_command(ffmpeg, path, width, height, false, &input)
            .spawn()
            .with_context(|| format!("starting {ffmpeg} for {path}"))?;
        relay_stderr(&mut child);
        let stdout = child.stdout.take().context("ffmpeg stdout")?;
        Ok(Self {
            width,
            height,
            fps,
            path: path.to_string(),
            child,
            stdout,
        })
    }

    /// Reads the next frame into `out` (`width * height` bytes); `false` at the end.
    pub fn next_frame(&mut self, out: &mut [u8]) -> Result<bool> {
        let n = self.width * self.height;
        match read_frame(&mut self.stdout, &mut out[..n]) {
            FrameRead::Full => Ok(true),
            FrameRead::End => Ok(false),
            FrameRead::Truncated { got, need } => {
                bail!("{}: truncated frame ({got} of {need} bytes)", self.path)
            }
            FrameRead::Error(e) => bail!("{}: read error {e}", self.path),
        }
    }
}

/// The frames of a [`GrayVideo`] with the one before each, in two buffers it owns
/// (the difference detector's input).
pub struct GrayPairs {
    pub video: GrayVideo,
    prev: Vec<u8>,
    curr: Vec<u8>,
    /// Frames read so far.
    pub frames: u64,
}

impl GrayPairs {
    pub fn new(video: GrayVideo) -> Self {
        let n = video.width * video.height;
        Self {
            video,
            prev: vec![0; n],
            curr: vec![0; n],
            frames: 0,
        }
    }

    /// Reads the next frame: (the previous frame, none for the first; this
    /// frame), or `None` at the end.
    pub fn next_pair(&mut self) -> Result<Option<(Option<GrayRef<'_>>, GrayRef<'_>)>> {
        if self.frames > 0 {
            std::mem::swap(&mut self.prev, &mut self.curr);
        }
        if !self.video.next_frame(&mut self.curr)? {
            return Ok(None);
        }
        self.frames += 1;
        let (w, h) = (self.video.width, self.video.height);
        let prev = (self.frames > 1).then(|| GrayRef::new(&self.prev, w, h, w));
        Ok(Some((prev, GrayRef::new(&self.curr, w, h, w))))
    }
}

impl Drop for GrayVideo {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
