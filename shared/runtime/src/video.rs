//! Video through an `ffmpeg` child: probing, the raw-gray decoding command and
//! reading whole frames from its output. The capture stage and the evaluation
//! tools decode video the same way.

use std::io::Read;
use std::os::unix::process::CommandExt;
use std::process::{Child, ChildStdout, Command, Stdio};

use anyhow::{bail, Context, Result};
use skywatch_vision::GrayRef;

/// Size and rate of a video as ffprobe reports it.
pub fn probe_video(ffprobe: &str, path: &str) -> Result<(usize, usize, f64)> {
    let out = Command::new(ffprobe)
        .args([
            "-v",
            "error",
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
            "{path}: ffprobe failed: {}",
            String::from_utf8_lossy(&out.stderr).trim()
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
        bail!("{path}: no usable video stream (size {w}x{h})");
    }
    if !(fps > 0.0 && fps <= 240.0) {
        fps = 30.0;
    }
    Ok((w, h, fps))
}

/// The `ffmpeg` command that decodes `path` to raw gray `width`x`height` frames on
/// its stdout (`realtime`: at the file's own rate, `-re`). The path is one
/// argument; no shell ever sees it. The child dies with its parent.
pub fn gray_ffmpeg_command(
    ffmpeg: &str,
    path: &str,
    width: usize,
    height: usize,
    realtime: bool,
) -> Command {
    let mut cmd = Command::new(ffmpeg);
    cmd.args(["-nostdin", "-hide_banner", "-loglevel", "error"]);
    if realtime {
        cmd.arg("-re");
    }
    if path.starts_with("rtsp://") {
        cmd.args(["-rtsp_transport", "tcp"]);
    }
    if path.starts_with("/dev/video") {
        cmd.args(["-f", "v4l2"]);
    }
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
        .stderr(Stdio::inherit());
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
        let (width, height, fps) = probe_video(ffprobe, path)?;
        let mut child = gray_ffmpeg_command(ffmpeg, path, width, height, false)
            .spawn()
            .with_context(|| format!("starting {ffmpeg} for {path}"))?;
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
