#![warn(missing_docs)]
//! # skywatch-media
//!
//! Frames from outside: video files, streams and devices through an `ffmpeg`
//! child process ([`video`]), and image files (PNG/JPEG) decoded to gray.

pub mod video;

/// The PNG/JPEG files of an image-folder source, in name order.
pub fn image_files(dir: &std::path::Path) -> std::io::Result<Vec<std::path::PathBuf>> {
    let mut files: Vec<std::path::PathBuf> = std::fs::read_dir(dir)?
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            matches!(
                p.extension()
                    .and_then(|e| e.to_str())
                    .map(|e| e.to_ascii_lowercase())
                    .as_deref(),
                Some("png" | "jpg" | "jpeg")
            )
        })
        .collect();
    files.sort();
    Ok(files)
}

/// Decodes a PNG/JPEG image to 8-bit gray with bounded memory: at most
/// 8192x8192 pixels and 256 MiB of decoder allocations, whatever the file's header
/// claims. Used by the image-folder source.
pub fn decode_gray(bytes: &[u8]) -> Result<image::GrayImage, image::ImageError> {
    let mut reader = image::ImageReader::new(std::io::Cursor::new(bytes)).with_guessed_format()?;
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(8192);
    limits.max_image_height = Some(8192);
    limits.max_alloc = Some(256 * 1024 * 1024);
    reader.limits(limits);
    Ok(reader.decode()?.into_luma8())
}
