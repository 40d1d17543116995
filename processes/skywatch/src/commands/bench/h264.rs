//! The synthetic scene as H.264 camera streams: each camera's frames encoded
//! once (as a camera would: constant bitrate, fixed GOP) into a cached file the
//! `video` source reads at its own pace, with the camera's ground truth.
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use skywatch_sim::{CameraRenderer, Scene, SceneConfig};

/// How the streams are encoded.
#[derive(Debug, Clone, Copy)]
pub struct Encoding {
    pub width: u32,
    pub height: u32,
    pub fps: f64,
    pub seconds: f64,
    /// Bits per second.
    pub bitrate: u64,
    /// Frames between key frames.
    pub gop: u32,
}

/// One encoded camera: its video and ground truth.
pub struct Stream {
    pub video: PathBuf,
    pub gt: PathBuf,
}

/// `4M`, `800k` or a plain number of bits per second.
pub fn parse_bitrate(text: &str) -> Result<u64> {
    let t = text.trim();
    let (num, mult) = match t.chars().last() {
        Some('M' | 'm') => (&t[..t.len() - 1], 1_000_000.0),
        Some('k' | 'K') => (&t[..t.len() - 1], 1_000.0),
        _ => (t, 1.0),
    };
    let v: f64 = num
        .parse()
        .with_context(|| format!("--bitrate {text}: expected e.g. 4M or 800k"))?;
    if v.is_nan() || v <= 0.0 {
        bail!("--bitrate {text}: must be positive");
    }
    Ok((v * mult) as u64)
}

/// `1280x720`.
pub fn parse_size(text: &str) -> Result<(u32, u32)> {
    let (w, h) = text
        .split_once('x')
        .with_context(|| format!("--size {text}: expected WIDTHxHEIGHT"))?;
    let (w, h): (u32, u32) = (
        w.parse().with_context(|| format!("--size {text}: width"))?,
        h.parse()
            .with_context(|| format!("--size {text}: height"))?,
    );
    if !(64..=3840).contains(&w) || !(64..=2160).contains(&h) || w % 2 == 1 || h % 2 == 1 {
        bail!("--size {text}: even sizes from 64x64 to 3840x2160");
    }
    Ok((w, h))
}

/// The scene of `scene` at the encoding's size and rate, cameras 0..`cameras`
/// encoded into `cache` (reused when already there: a file name holds every
/// parameter that shapes it).
pub fn encode_cameras(
    scene: &SceneConfig,
    cameras: usize,
    enc: Encoding,
    ffmpeg: &str,
    cache: &Path,
) -> Result<Vec<Stream>> {
    let mut cfg = scene.clone();
    cfg.cameras = cameras;
    cfg.width = enc.width;
    cfg.height = enc.height;
    cfg.fps = enc.fps;
    let scene = Scene::new(&cfg).map_err(|e| anyhow::anyhow!("bench scene: {e}"))?;
    std::fs::create_dir_all(cache).with_context(|| format!("creating {}", cache.display()))?;
    let frames = ((enc.seconds * enc.fps).ceil() as u64).max(1);
    let mut out = Vec::new();
    for cam in 0..cameras {
        let stem = format!(
            "seed{}-of{cameras}-cam{cam}-{}x{}-{}fps-{frames}f-{}bps-gop{}",
            cfg.seed, enc.width, enc.height, enc.fps, enc.bitrate, enc.gop
        );
        let video = cache.join(format!("{stem}.mp4"));
        let gt = cache.join(format!("{stem}.gt.txt"));
        if !(video.is_file() && gt.is_file()) {
            encode_one(&scene, cam, frames, enc, ffmpeg, &video)?;
            crate::summary::write_sim_gt(&scene, cam as u32, (0, frames - 1), &gt)?;
        }
        out.push(Stream { video, gt });
    }
    Ok(out)
}

/// Renders camera `cam`'s first `frames` frames into ffmpeg's libx264 at a
/// constant bitrate (1.5 s of buffer) and a fixed GOP, written to a temporary
/// file and renamed when complete.
fn encode_one(
    scene: &Scene,
    cam: usize,
    frames: u64,
    enc: Encoding,
    ffmpeg: &str,
    video: &Path,
) -> Result<()> {
    let renderer =
        CameraRenderer::new(scene, cam).with_context(|| format!("camera {cam} of the scene"))?;
    let (w, h) = (enc.width as usize, enc.height as usize);
    let tmp = video.with_extension("part.mp4");
    let rate = enc.bitrate.to_string();
    let mut child = std::process::Command::new(ffmpeg)
        .args([
            "-loglevel",
            "error",
            "-y",
            "-f",
            "rawvideo",
            "-pix_fmt",
            "gray",
        ])
        .args([
            "-s",
            &format!("{w}x{h}"),
            "-r",
            &enc.fps.to_string(),
            "-i",
            "-",
        ])
        .args([
            "-c:v", "libx264", "-preset", "veryfast", "-pix_fmt", "yuv420p",
        ])
        .args(["-b:v", &rate, "-maxrate", &rate])
        .args(["-bufsize", &(enc.bitrate * 3 / 2).to_string()])
        .args([
            "-g",
            &enc.gop.to_string(),
            "-keyint_min",
            &enc.gop.to_string(),
        ])
        .args(["-sc_threshold", "0"])
        .arg(&tmp)
        .stdin(std::process::Stdio::piped())
        .spawn()
        .with_context(|| format!("starting {ffmpeg} to encode camera {cam}"))?;
    let mut stdin = child.stdin.take().context("ffmpeg's stdin")?;
    let mut frame = vec![0u8; w * h];
    for f in 0..frames {
        if !renderer.render(f, &mut frame, w) {
            bail!("camera {cam}: frame {f} could not be rendered");
        }
        stdin
            .write_all(&frame)
            .with_context(|| format!("encoding camera {cam}: ffmpeg stopped reading"))?;
    }
    drop(stdin);
    let status = child.wait()?;
    if !status.success() {
        bail!("{ffmpeg} could not encode camera {cam} ({status})");
    }
    std::fs::rename(&tmp, video).with_context(|| format!("writing {}", video.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bitrates_and_sizes_are_read_as_a_camera_states_them() {
        assert_eq!(parse_bitrate("4M").unwrap(), 4_000_000);
        assert_eq!(parse_bitrate("800k").unwrap(), 800_000);
        assert_eq!(parse_bitrate("1500000").unwrap(), 1_500_000);
        assert!(parse_bitrate("fast").is_err());
        assert!(parse_bitrate("0").is_err());
        assert_eq!(parse_size("1280x720").unwrap(), (1280, 720));
        for bad in ["1280", "1281x720", "10x10", "axb"] {
            assert!(parse_size(bad).is_err(), "{bad}");
        }
    }
}
