//! The Halmstad videos: which are which class, the development and validation
//! splits, and the configuration their evaluations default to.
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use skywatch_config::PipelineConfig;

/// The configuration of a Halmstad-style command (its own default).
pub fn halmstad_config(config: Option<&Path>) -> Result<PipelineConfig> {
    crate::paths::config_or(config, "launch/configs/halmstad.toml")
}

/// Video number of `V_<CLASS>_<NNN>`.
pub fn video_number(stem: &str) -> Option<u32> {
    stem.rsplit('_').next()?.parse().ok()
}

/// Split membership by video number.
pub fn in_split(stem: &str, split: &str) -> Result<bool> {
    let n = video_number(stem).unwrap_or(0);
    Ok(match split {
        "all" => true,
        "dev" => !n.is_multiple_of(4),
        "val" => n.is_multiple_of(4),
        other => bail!("--split {other}: expected all, dev or val"),
    })
}

pub fn class_of(stem: &str) -> String {
    stem.split('_')
        .nth(1)
        .unwrap_or("UNKNOWN")
        .to_ascii_lowercase()
}

/// The videos of a Halmstad-style folder in the selection: (stem, video, gt).
pub fn halmstad_videos(
    data: &Path,
    filter: Option<&str>,
    split: &str,
    limit: Option<usize>,
) -> Result<Vec<(String, PathBuf, PathBuf)>> {
    let videos_dir = data.join("videos");
    let gt_dir = data.join("gt");
    let mut videos: Vec<PathBuf> = std::fs::read_dir(&videos_dir)
        .with_context(|| format!("{}: cannot read videos folder", videos_dir.display()))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().and_then(|e| e.to_str()) == Some("mp4"))
        .collect();
    videos.sort();
    let mut selected = Vec::new();
    for v in videos {
        let stem = v
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or("")
            .to_string();
        if filter.is_some_and(|f| !stem.contains(f)) || !in_split(&stem, split)? {
            continue;
        }
        let gt = gt_dir.join(format!("{stem}.txt"));
        if !gt.is_file() {
            eprintln!(
                "skywatch: {}: no ground truth {}, skipped",
                v.display(),
                gt.display()
            );
            continue;
        }
        selected.push((stem, v, gt));
    }
    if let Some(l) = limit {
        selected.truncate(l);
    }
    if selected.is_empty() {
        bail!("{}: no video with ground truth selected", data.display());
    }
    Ok(selected)
}
