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
    /// Further ffmpeg input options, before `-i`.
    pub input_args: Vec<String>,
    /// Hardware decoding options, before `-i`.
    pub hwaccel_args: Vec<String>,
    /// `tcp`, `udp` or `http` for `rtsp://` inputs.
    pub rtsp_transport: String,
    /// A network stream silent this long is closed (and reopened with `reopen`), s.
    pub timeout_s: f64,
}

impl Default for InputOptions {
    fn default() -> Self {
        Self::of(&skywatch_config::CameraConfig::default())
    }
}

impl InputOptions {
    /// The options camera `cam` is configured with.
    pub fn of(cam: &skywatch_config::CameraConfig) -> Self {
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
        // A live stream arrives in real time: ffmpeg's default of analysing
        // 5 s of it before the first frame would hold the camera (and its
        // heartbeat) that long at every start and reconnect. One second finds
        // the format of any stream with a keyframe a second.
        if is_stream(path)
            && !self
                .input_args
                .iter()
                .any(|x| x == "-analyzeduration" || x == "-probesize")
        {
            a.extend(["-analyzeduration".into(), "1000000".into()]);
            a.extend(["-probesize".into(), "1000000".into()]);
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
    let shown = skywatch_config::secrets::redact(path);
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
            skywatch_config::secrets::redact(String::from_utf8_lossy(&out.stderr).trim())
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
/// its stdout (`realtime`: at the file's own rate, `-re`), one per frame of the
/// stream as it is stored (`-fps_mode passthrough`, ffmpeg 5.1 or newer: a
/// variable-rate stream is not padded with repeated frames, which a frame
/// difference would see as a still sky). The path is one argument; no shell
/// ever sees it. The child dies with its parent. Its stderr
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
    // Verbose with level tags: errors are relayed, and the filter graph's
    // input line tells when the stream's format changes (see `relay_stderr`).
    cmd.args([
        "-nostdin",
        "-hide_banner",
        "-nostats",
        "-loglevel",
        "+level+verbose",
    ]);
    if realtime {
        cmd.arg("-re");
    }
    cmd.args(input.args(path, true));
    cmd.arg("-i").arg(path);
    cmd.args([
        "-an",
        "-fps_mode",
        "passthrough",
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

/// The format of a decoded stream as ffmpeg's filter graph receives it.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamFormat {
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// ffmpeg's name of the decoded pixel format (`yuv420p`, …).
    pub pixfmt: String,
    /// Frames per second (0 when ffmpeg does not say).
    pub fps: f64,
}

impl std::fmt::Display for StreamFormat {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}x{} {} @ {:.2} fps",
            self.width, self.height, self.pixfmt, self.fps
        )
    }
}

impl StreamFormat {
    /// Parses ffmpeg's `[graph 0 input from stream 0:0 @ …] [verbose] w:1920
    /// h:1080 pixfmt:yuv420p tb:1/90000 fr:30/1 sar:1/1` line.
    pub fn from_graph_line(line: &str) -> Option<Self> {
        if !line.starts_with("[graph") || !line.contains("input from stream") {
            return None;
        }
        let field = |k: &str| {
            line.split_whitespace()
                .find_map(|w| w.strip_prefix(k))
                .map(str::to_string)
        };
        let fps = field("fr:")
            .and_then(|r| {
                let (n, d) = r.split_once('/')?;
                let (n, d): (f64, f64) = (n.parse().ok()?, d.parse().ok()?);
                (d > 0.0).then_some(n / d)
            })
            .unwrap_or(0.0);
        Some(Self {
            width: field("w:")?.parse().ok()?,
            height: field("h:")?.parse().ok()?,
            pixfmt: field("pixfmt:").unwrap_or_default(),
            fps,
        })
    }
}

/// What the stderr relay of one ffmpeg child saw of its stream's format.
#[derive(Debug, Default)]
pub struct StreamWatch {
    first: std::sync::Mutex<Option<StreamFormat>>,
    changed: std::sync::Mutex<Option<StreamFormat>>,
    /// The frame size the reader expects; a first format of another size is
    /// already a change.
    expect: Option<(usize, usize)>,
}

impl StreamWatch {
    /// A watch for a reader of `width` x `height` frames.
    pub fn expecting(width: usize, height: usize) -> Self {
        Self {
            expect: Some((width, height)),
            ..Self::default()
        }
    }

    /// The new format, once the stream changed from the one it started with
    /// (resolution, pixel format or frame rate).
    pub fn changed(&self) -> Option<StreamFormat> {
        self.changed.lock().ok()?.clone()
    }

    /// The format the stream started with.
    pub fn first(&self) -> Option<StreamFormat> {
        self.first.lock().ok()?.clone()
    }

    fn saw(&self, f: StreamFormat) {
        let Ok(mut first) = self.first.lock() else {
            return;
        };
        match first.as_ref() {
            None => {
                if self.expect.is_some_and(|e| e != (f.width, f.height)) {
                    if let Ok(mut c) = self.changed.lock() {
                        *c = Some(f.clone());
                    }
                }
                *first = Some(f);
            }
            Some(a) if *a != f => {
                if let Ok(mut c) = self.changed.lock() {
                    if c.is_none() {
                        *c = Some(f);
                    }
                }
            }
            Some(_) => {}
        }
    }
}

/// Copies the child's error messages, line by line with URL passwords masked
/// ([`skywatch_config::secrets::redact`]), to this process's stderr, on a thread that ends
/// with the child's stderr; watches the stream's format on the way
/// ([`StreamWatch`]).
pub fn relay_stderr(child: &mut Child) -> std::sync::Arc<StreamWatch> {
    relay_stderr_into(child, std::sync::Arc::new(StreamWatch::default()))
}

/// [`relay_stderr`] reporting into `watch`.
pub fn relay_stderr_into(
    child: &mut Child,
    watch: std::sync::Arc<StreamWatch>,
) -> std::sync::Arc<StreamWatch> {
    let Some(err) = child.stderr.take() else {
        return watch;
    };
    let w = watch.clone();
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
                        let text = text.trim_end();
                        if let Some(f) = StreamFormat::from_graph_line(text) {
                            w.saw(f);
                        } else if ["[error]", "[fatal]", "[panic]"]
                            .iter()
                            .any(|t| text.contains(t))
                        {
                            // Never panics (a full disk under the log): the
                            // pipe must keep being drained.
                            use std::io::Write as _;
                            let _ = writeln!(
                                std::io::stderr(),
                                "ffmpeg: {}",
                                skywatch_config::secrets::redact(text)
                            );
                        }
                    }
                }
            }
        });
    watch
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
        /// Bytes of the frame that arrived.
        got: usize,
        /// Bytes a frame has.
        need: usize,
    },
    /// Reading failed.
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
    /// Frame width, px.
    pub width: usize,
    /// Frame height, px.
    pub height: usize,
    /// Frame rate as ffprobe reports it.
    pub fps: f64,
    path: String,
    child: Child,
    stdout: ChildStdout,
    watch: std::sync::Arc<StreamWatch>,
}

impl GrayVideo {
    /// Probes `path` with `ffprobe` and starts `ffmpeg` decoding it to 8-bit gray;
    /// errors name the file.
    pub fn open(ffmpeg: &str, ffprobe: &str, path: &str) -> Result<Self> {
        let input = InputOptions::default();
        let (width, height, fps) = probe_video(ffprobe, path, &input)?;
        let mut child = gray_ffmpeg_command(ffmpeg, path, width, height, false, &input)
            .spawn()
            .with_context(|| format!("starting {ffmpeg} for {path}"))?;
        let watch = relay_stderr_into(
            &mut child,
            std::sync::Arc::new(StreamWatch::expecting(width, height)),
        );
        let stdout = child.stdout.take().context("ffmpeg stdout")?;
        Ok(Self {
            width,
            height,
            fps,
            path: path.to_string(),
            child,
            stdout,
            watch,
        })
    }

    /// The stream's new format once it changed from the one probed (its
    /// frames are still scaled to the probed size).
    pub fn format_change(&self) -> Option<StreamFormat> {
        self.watch.changed()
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
    /// The video being read.
    pub video: GrayVideo,
    prev: Vec<u8>,
    curr: Vec<u8>,
    /// Frames read so far.
    pub frames: u64,
}

impl GrayPairs {
    /// Pairs of `video`'s frames, with buffers for two frames.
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_filter_graph_line_gives_the_stream_format_and_a_change_is_seen_once() {
        let a = "[graph 0 input from stream 0:0 @ 0x55662548f3c0] [verbose] w:1280 h:720 pixfmt:yuv420p tb:1/90000 fr:30/1 sar:1/1";
        let b = "[graph 0 input from stream 0:0 @ 0x556625464d00] [verbose] w:1920 h:1080 pixfmt:yuv420p tb:1/90000 fr:30000/1001 sar:1/1";
        let fa = StreamFormat::from_graph_line(a).unwrap();
        assert_eq!(
            (fa.width, fa.height, fa.pixfmt.as_str()),
            (1280, 720, "yuv420p")
        );
        assert!((fa.fps - 30.0).abs() < 1e-9);
        let fb = StreamFormat::from_graph_line(b).unwrap();
        assert!((fb.fps - 29.97).abs() < 0.01);
        assert!(StreamFormat::from_graph_line(
            "[h264 @ 0x1] [verbose] Reinit context to 1920x1088"
        )
        .is_none());
        let w = StreamWatch::default();
        w.saw(fa.clone());
        w.saw(fa.clone());
        assert!(w.changed().is_none());
        w.saw(fb.clone());
        w.saw(fa.clone());
        assert_eq!(w.changed(), Some(fb.clone()));
        assert_eq!(w.first(), Some(fa.clone()));
        // A reader set up for 1080p that gets 720p sees the change at once.
        let w = StreamWatch::expecting(1920, 1080);
        w.saw(fa.clone());
        assert_eq!(w.changed(), Some(fa));
        let w = StreamWatch::expecting(1920, 1080);
        w.saw(fb);
        assert!(w.changed().is_none());
    }
}
