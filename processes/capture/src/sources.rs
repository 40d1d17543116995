//! Frame sources of the capture stage. Each writes one frame straight into the
//! caller's buffer (the loaned shared-memory sample).

use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout};

use anyhow::{bail, Context, Result};
use skywatch_config::secrets::{expand, redact};
use skywatch_config::{CameraConfig, Pace, PipelineConfig};
use skywatch_media::video::{
    gray_ffmpeg_command, is_stream, probe_video, read_frame, relay_stderr_into, FrameRead,
    InputOptions, StreamWatch,
};
use skywatch_media::{decode_gray, image_files};
use skywatch_runtime::mono_ns;
use skywatch_sim::{CameraRenderer, Scene};

/// What a source produced.
#[derive(Debug, PartialEq, Eq)]
pub enum Pull {
    /// A frame was written; `copied` bytes went through an intermediate buffer;
    /// `waited_ns` the pull spent waiting for the frame to exist (a decoder
    /// that had not produced it yet), which is not the capture's own work.
    Frame {
        sequence: u64,
        copied: u64,
        waited_ns: u64,
    },
    /// The frame could not be produced (corrupt file, wrong size); skip it.
    Skip { reason: String },
    /// The source ended.
    End { reason: String },
    /// The stream changed its resolution, pixel format or frame rate (a
    /// firmware update, a user's setting): the source now delivers frames of
    /// its new [`FrameSource::width`] × [`FrameSource::height`]; nothing was
    /// written.
    FormatChanged { reason: String },
}

/// A camera's frame source.
pub trait FrameSource {
    fn width(&self) -> usize;
    fn height(&self) -> usize;
    fn fps(&self) -> f64;
    /// Whether the stage should pace frames itself (sim, images, paced files).
    fn self_paced(&self) -> bool;
    /// Writes the next frame (`sequence` is the frame number the stage wants for
    /// clock-driven sources) into `out` (`width * height` bytes).
    fn pull(&mut self, sequence: u64, out: &mut [u8]) -> Pull;
    /// Reopens after an end (streams); false when impossible.
    fn reopen(&mut self) -> Result<()>;
    fn describe(&self) -> String;
}

/// The synthetic scene: renders frame `sequence` of the camera.
pub struct SimSource {
    renderer: CameraRenderer,
    fps: f64,
    camera: u32,
}

impl SimSource {
    /// The renderer's precomputed state is cached in `cache_dir` (the run
    /// folder's `cache/`), so a restarted capture resumes within milliseconds.
    pub fn new(cfg: &PipelineConfig, camera: u32, cache_dir: &Path) -> Result<Self> {
        let scene = Scene::new(&cfg.scene).context("scene")?;
        let renderer = CameraRenderer::new_cached(&scene, camera as usize, cache_dir)
            .with_context(|| {
                format!(
                    "camera {camera} is not in the scene (scene.cameras = {})",
                    cfg.scene.cameras
                )
            })?;
        Ok(Self {
            renderer,
            fps: cfg.scene.fps,
            camera,
        })
    }
}

impl FrameSource for SimSource {
    fn width(&self) -> usize {
        self.renderer.width()
    }
    fn height(&self) -> usize {
        self.renderer.height()
    }
    fn fps(&self) -> f64 {
        self.fps
    }
    fn self_paced(&self) -> bool {
        true
    }
    fn pull(&mut self, sequence: u64, out: &mut [u8]) -> Pull {
        let w = self.renderer.width();
        if self.renderer.render(sequence, out, w) {
            Pull::Frame {
                sequence,
                copied: 0,
                waited_ns: 0,
            }
        } else {
            Pull::Skip {
                reason: "buffer too small".into(),
            }
        }
    }
    fn reopen(&mut self) -> Result<()> {
        Ok(())
    }
    fn describe(&self) -> String {
        format!("sim camera {}", self.camera)
    }
}

/// A video file, stream URL or V4L2 device through an `ffmpeg` child writing raw
/// gray frames to its stdout; frames are read straight into the sample.
pub struct VideoSource {
    /// The path as configured, placeholders unexpanded and passwords masked:
    /// what messages show.
    path: String,
    /// The real input, credentials expanded: only ffmpeg gets it.
    url: String,
    input: InputOptions,
    ffmpeg: String,
    width: usize,
    height: usize,
    fps: f64,
    pace: Pace,
    child: Option<Child>,
    stdout: Option<ChildStdout>,
    /// The format ffmpeg reports for the running child (a recording whose
    /// format changed is not watched further: its frames are scaled).
    watch: Option<std::sync::Arc<StreamWatch>>,
    next_sequence: u64,
    is_file: bool,
}

impl VideoSource {
    pub fn open(cfg: &PipelineConfig, cam: &CameraConfig) -> Result<Self> {
        let configured = cam.path.clone().context("video source needs a path")?;
        let url = expand(&configured, &format!("camera {} path", cam.id))?;
        let path = redact(&configured);
        let is_file = !is_stream(&url);
        if is_file && !Path::new(&url).is_file() {
            bail!("{path}: no such video file");
        }
        let input = InputOptions::of(cam);
        let (width, height, fps) = probe_video(&cfg.capture.ffprobe, &url, &input)?;
        let mut s = Self {
            path,
            url,
            input,
            ffmpeg: cfg.capture.ffmpeg.clone(),
            width,
            height,
            fps,
            pace: cam.pace,
            child: None,
            stdout: None,
            watch: None,
            next_sequence: 0,
            is_file,
        };
        s.spawn()?;
        Ok(s)
    }

    fn spawn(&mut self) -> Result<()> {
        self.kill();
        let mut cmd = gray_ffmpeg_command(
            &self.ffmpeg,
            &self.url,
            self.width,
            self.height,
            self.is_file && self.pace == Pace::Source,
            &self.input,
        );
        let mut child = cmd
            .spawn()
            .with_context(|| format!("starting {} for {}", self.ffmpeg, self.path))?;
        let watch = std::sync::Arc::new(StreamWatch::expecting(self.width, self.height));
        self.watch = Some(relay_stderr_into(&mut child, watch));
        self.stdout = child.stdout.take();
        self.child = Some(child);
        Ok(())
    }

    /// Takes the stream's new format: ffmpeg is started again for it (the
    /// stream is joined anew, as after a drop).
    fn reformat(&mut self, to: &skywatch_media::video::StreamFormat) -> Result<String> {
        let before = format!("{}x{} @ {:.2} fps", self.width, self.height, self.fps);
        self.width = to.width;
        self.height = to.height;
        if to.fps > 0.0 {
            self.fps = to.fps;
        }
        if self.width == 0 || self.height == 0 || self.width > 8192 || self.height > 8192 {
            bail!("{}: stream changed to an unusable size {to}", self.path);
        }
        self.spawn()?;
        Ok(format!(
            "{}: stream format changed from {before} to {to}",
            self.path
        ))
    }

    fn kill(&mut self) {
        self.stdout = None;
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    fn finish_reason(&mut self, what: &str) -> String {
        let status = self.child.as_mut().and_then(|c| c.wait().ok());
        self.stdout = None;
        self.child = None;
        match status {
            Some(s) if s.success() => format!("{}: {what}", self.path),
            Some(s) => format!("{}: {what} (ffmpeg exited with {s})", self.path),
            None => format!("{}: {what}", self.path),
        }
    }
}

impl Drop for VideoSource {
    fn drop(&mut self) {
        self.kill();
    }
}

impl FrameSource for VideoSource {
    fn width(&self) -> usize {
        self.width
    }
    fn height(&self) -> usize {
        self.height
    }
    fn fps(&self) -> f64 {
        self.fps
    }
    fn self_paced(&self) -> bool {
        false
    }
    fn pull(&mut self, _sequence: u64, out: &mut [u8]) -> Pull {
        if let Some(to) = self.watch.as_ref().and_then(|w| w.changed()) {
            if self.is_file {
                // A recording cannot be joined where it was without a frame-exact
                // seek: its frames go on, scaled to the size it started with.
                // Said once; this ffmpeg is not watched any more.
                tracing::warn!(
                    "{}: the video's format changed to {to}; its frames are scaled to {}x{}",
                    self.path,
                    self.width,
                    self.height
                );
                self.watch = None;
            } else {
                return match self.reformat(&to) {
                    Ok(reason) => Pull::FormatChanged { reason },
                    Err(e) => Pull::End {
                        reason: format!("{e:#}"),
                    },
                };
            }
        }
        let Some(stdout) = self.stdout.as_mut() else {
            return Pull::End {
                reason: format!("{}: not open", self.path),
            };
        };
        // The frame exists once its first byte is in the pipe: the time until
        // then is the decoder's (or the camera's), not the capture's.
        let waited_ns = wait_readable(stdout);
        match read_frame(stdout, &mut out[..self.width * self.height]) {
            FrameRead::Full => {}
            FrameRead::End => {
                return Pull::End {
                    reason: self.finish_reason("end of stream"),
                }
            }
            FrameRead::Truncated { got, need } => {
                return Pull::End {
                    reason: self.finish_reason(&format!("truncated frame ({got} of {need} bytes)")),
                }
            }
            FrameRead::Error(e) => {
                return Pull::End {
                    reason: self.finish_reason(&format!("read error {e}")),
                }
            }
        }
        let sequence = self.next_sequence;
        self.next_sequence += 1;
        Pull::Frame {
            sequence,
            copied: 0,
            waited_ns,
        }
    }
    fn reopen(&mut self) -> Result<()> {
        self.spawn()
    }
    fn describe(&self) -> String {
        format!(
            "video {} ({}x{} @ {:.2} fps)",
            self.path, self.width, self.height, self.fps
        )
    }
}

/// Blocks until `pipe` has bytes to read (or its writer closed); the time it
/// waited. A signal does not end the wait (the read that follows blocks anyway).
fn wait_readable(pipe: &impl std::os::fd::AsRawFd) -> u64 {
    let t0 = mono_ns();
    let mut fd = libc::pollfd {
        fd: pipe.as_raw_fd(),
        events: libc::POLLIN,
        revents: 0,
    };
    loop {
        // SAFETY: one valid, initialised pollfd for a descriptor this source
        // owns, and a count of 1.
        let r = unsafe { libc::poll(&mut fd, 1, -1) };
        if r >= 0 || std::io::Error::last_os_error().kind() != std::io::ErrorKind::Interrupted {
            return mono_ns() - t0;
        }
    }
}

/// A folder of PNG/JPEG frames in name order. The decoder writes into its own
/// buffer; the frame is then copied once into the sample (counted).
pub struct ImagesSource {
    dir: String,
    files: Vec<PathBuf>,
    index: usize,
    width: usize,
    height: usize,
    fps: f64,
    pace: Pace,
}

impl ImagesSource {
    pub fn open(cam: &CameraConfig) -> Result<Self> {
        let dir = cam.path.clone().context("images source needs a path")?;
        let files = image_files(Path::new(&dir))
            .with_context(|| format!("{dir}: cannot read image folder"))?;
        // The first decodable image fixes the frame size.
        let mut size = None;
        for f in &files {
            if let Some(img) = std::fs::read(f).ok().and_then(|b| decode_gray(&b).ok()) {
                size = Some((img.width() as usize, img.height() as usize));
                break;
            }
        }
        let Some((width, height)) = size else {
            bail!("{dir}: no decodable PNG/JPEG image");
        };
        if width > 8192 || height > 8192 {
            bail!("{dir}: images of {width}x{height} are too large");
        }
        Ok(Self {
            dir,
            files,
            index: 0,
            width,
            height,
            fps: cam.fps,
            pace: cam.pace,
        })
    }
}

impl FrameSource for ImagesSource {
    fn width(&self) -> usize {
        self.width
    }
    fn height(&self) -> usize {
        self.height
    }
    fn fps(&self) -> f64 {
        self.fps
    }
    fn self_paced(&self) -> bool {
        self.pace == Pace::Source
    }
    fn pull(&mut self, _sequence: u64, out: &mut [u8]) -> Pull {
        let Some(path) = self.files.get(self.index).cloned() else {
            return Pull::End {
                reason: format!("{}: last image", self.dir),
            };
        };
        let sequence = self.index as u64;
        self.index += 1;
        let img = match std::fs::read(&path)
            .map_err(|e| e.to_string())
            .and_then(|b| decode_gray(&b).map_err(|e| e.to_string()))
        {
            Ok(i) => i,
            Err(e) => {
                return Pull::Skip {
                    reason: format!("{}: {e}", path.display()),
                }
            }
        };
        if img.width() as usize != self.width || img.height() as usize != self.height {
            return Pull::Skip {
                reason: format!(
                    "{}: {}x{} differs from the folder's {}x{}",
                    path.display(),
                    img.width(),
                    img.height(),
                    self.width,
                    self.height
                ),
            };
        }
        let n = self.width * self.height;
        out[..n].copy_from_slice(img.as_raw());
        Pull::Frame {
            sequence,
            copied: n as u64,
            waited_ns: 0,
        }
    }
    fn reopen(&mut self) -> Result<()> {
        self.index = 0;
        Ok(())
    }
    fn describe(&self) -> String {
        format!(
            "images {} ({} files, {}x{})",
            self.dir,
            self.files.len(),
            self.width,
            self.height
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam(path: &str) -> CameraConfig {
        CameraConfig {
            id: 0,
            source: skywatch_config::SourceKind::Images,
            path: Some(path.into()),
            pace: Pace::Fast,
            ..CameraConfig::default()
        }
    }

    #[test]
    fn image_folder_with_a_broken_and_a_wrong_sized_image_skips_them_with_their_names() {
        let dir = std::env::temp_dir().join(format!("skyw-img-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        image::GrayImage::from_pixel(8, 6, image::Luma([9]))
            .save(dir.join("a.png"))
            .unwrap();
        std::fs::write(dir.join("b.png"), b"not a png").unwrap();
        image::GrayImage::from_pixel(4, 4, image::Luma([9]))
            .save(dir.join("c.png"))
            .unwrap();
        image::GrayImage::from_pixel(8, 6, image::Luma([200]))
            .save(dir.join("d.png"))
            .unwrap();
        let mut s = ImagesSource::open(&cam(dir.to_str().unwrap())).unwrap();
        assert_eq!((s.width(), s.height()), (8, 6));
        let mut buf = vec![0u8; 48];
        assert_eq!(
            s.pull(0, &mut buf),
            Pull::Frame {
                sequence: 0,
                copied: 48,
                waited_ns: 0
            }
        );
        assert!(matches!(s.pull(0, &mut buf), Pull::Skip { reason } if reason.contains("b.png")));
        assert!(
            matches!(s.pull(0, &mut buf), Pull::Skip { reason } if reason.contains("c.png") && reason.contains("4x4"))
        );
        assert_eq!(
            s.pull(0, &mut buf),
            Pull::Frame {
                sequence: 3,
                copied: 48,
                waited_ns: 0
            }
        );
        assert_eq!(buf[0], 200);
        assert!(matches!(s.pull(0, &mut buf), Pull::End { .. }));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn missing_image_folder_or_video_file_is_a_clear_error() {
        let e = ImagesSource::open(&cam("/nonexistent/frames"))
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("/nonexistent/frames"), "{e}");
        let cfg = PipelineConfig::default();
        let mut c = cam("/nonexistent/video.mp4");
        c.source = skywatch_config::SourceKind::Video;
        let e = VideoSource::open(&cfg, &c).err().unwrap().to_string();
        assert!(e.contains("/nonexistent/video.mp4"), "{e}");
    }
}
