//! The ALBL multi-camera recordings: cameras, intrinsics, undistortion and the
//! time alignment of `sync.txt` refined from the dataset's README tables.
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use nalgebra::Matrix3;

/// Side of the box placed around each labelled position, px.
pub const BOX: f64 = 10.0;

pub struct Camera {
    pub id: u32,
    pub model: String,
    pub fps: f64,
    pub alpha: f64,
    pub beta: f64,
    /// Alpha the held-out correspondences are timed with (see the module docs).
    pub pairing_alpha: f64,
    /// Undistorted labelled positions by the camera's own frame number.
    pub labels: BTreeMap<i64, (f64, f64)>,
}

fn read_json(path: &Path) -> Result<serde_json::Value> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: not valid JSON", path.display()))
}

/// Intrinsics of a camera model: K, distortion [k1, k2, p1, p2, k3], fps.
fn intrinsics(calib_dir: &Path, model: &str) -> Result<(Matrix3<f64>, [f64; 5], f64)> {
    let dir = calib_dir.join(model);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .with_context(|| format!("{}: no calibration folder", dir.display()))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().and_then(|e| e.to_str()) == Some("json"))
        .collect();
    files.sort();
    let file = files
        .first()
        .with_context(|| format!("{}: no calibration file", dir.display()))?;
    let v = read_json(file)?;
    let k = v["K-matrix"]
        .as_array()
        .with_context(|| format!("{}: no K-matrix", file.display()))?;
    let mut km = Matrix3::zeros();
    for r in 0..3 {
        for c in 0..3 {
            km[(r, c)] = k
                .get(r)
                .and_then(|row| row.get(c))
                .and_then(|x| x.as_f64())
                .with_context(|| format!("{}: K-matrix is not 3x3 numbers", file.display()))?;
        }
    }
    let mut dist = [0.0; 5];
    if let Some(d) = v["distCoeff"].as_array() {
        for (i, x) in d.iter().take(5).enumerate() {
            dist[i] = x.as_f64().unwrap_or(0.0);
        }
    }
    let fps = v["fps"].as_f64().filter(|f| *f > 0.0).unwrap_or(30.0);
    Ok((km, dist, fps))
}

/// Undistorts a pixel (OpenCV radial-tangential model) by fixed-point iteration and
/// maps it back to pixels with the same K.
fn undistort(k: &Matrix3<f64>, d: &[f64; 5], u: f64, v: f64) -> (f64, f64) {
    let (fx, fy, cx, cy) = (k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)]);
    let (xd, yd) = ((u - cx) / fx, (v - cy) / fy);
    let (mut x, mut y) = (xd, yd);
    for _ in 0..20 {
        let r2 = x * x + y * y;
        let radial = 1.0 + d[0] * r2 + d[1] * r2 * r2 + d[4] * r2 * r2 * r2;
        let dx = 2.0 * d[2] * x * y + d[3] * (r2 + 2.0 * x * x);
        let dy = d[2] * (r2 + 2.0 * y * y) + 2.0 * d[3] * x * y;
        x = (xd - dx) / radial;
        y = (yd - dy) / radial;
    }
    (fx * x + cx, fy * y + cy)
}

pub fn load(data: &Path) -> Result<Vec<Camera>> {
    let cams_txt = std::fs::read_to_string(data.join("cameras.txt"))
        .with_context(|| format!("{}: no cameras.txt", data.display()))?;
    let sync_txt = std::fs::read_to_string(data.join("sync.txt"))
        .with_context(|| format!("{}: no sync.txt", data.display()))?;
    let mut sync = HashMap::new();
    for line in sync_txt.lines() {
        let l = line.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let f: Vec<&str> = l.split_whitespace().collect();
        if f.len() < 3 {
            bail!("sync.txt: line {l:?} is not 'cam alpha beta'");
        }
        let (c, a, b): (u32, f64, f64) = (
            f[0].parse().with_context(|| format!("sync.txt: {l:?}"))?,
            f[1].parse().with_context(|| format!("sync.txt: {l:?}"))?,
            f[2].parse().with_context(|| format!("sync.txt: {l:?}"))?,
        );
        sync.insert(c, (a, b));
    }
    let refined = match std::fs::read_to_string(data.join("README.md")) {
        Ok(text) => refined_alphas(&text, &sync),
        Err(_) => HashMap::new(),
    };
    let calib_dir = data.join("..").join("calibration");
    let mut cams = Vec::new();
    for line in cams_txt.lines() {
        let l = line.trim();
        let Some((name, model)) = l.split_once('-') else {
            continue;
        };
        let name = name.trim();
        let Some(id) = name.strip_prefix("cam").and_then(|n| n.parse::<u32>().ok()) else {
            continue;
        };
        let model = model.trim().to_string();
        let (k, d, fps) = intrinsics(&calib_dir, &model)?;
        let &(alpha, beta) = sync
            .get(&id)
            .with_context(|| format!("sync.txt has no line for camera {id}"))?;
        let det_path = data.join("detections").join(format!("cam{id}.txt"));
        let text = std::fs::read_to_string(&det_path)
            .with_context(|| format!("reading {}", det_path.display()))?;
        let mut labels = BTreeMap::new();
        for (n, line) in text.lines().enumerate().skip(1) {
            let f: Vec<f64> = line
                .split_whitespace()
                .filter_map(|x| x.parse().ok())
                .collect();
            if f.len() < 3 {
                bail!("{}:{}: expected 'frame x y'", det_path.display(), n + 1);
            }
            if f[1] == 0.0 && f[2] == 0.0 {
                continue;
            }
            labels.insert(f[0].round() as i64, undistort(&k, &d, f[1], f[2]));
        }
        cams.push(Camera {
            id,
            model,
            fps,
            alpha,
            beta,
            pairing_alpha: refined.get(&id).copied().unwrap_or(alpha),
            labels,
        });
    }
    if cams.len() < 2 {
        bail!("{}: fewer than two cameras", data.display());
    }
    Ok(cams)
}

/// Cells of the markdown table under the heading that contains `title`: rows of
/// `|`-separated cells as text, the header row first, separator rows left out.
fn markdown_table(text: &str, title: &str) -> Vec<Vec<String>> {
    let mut rows = Vec::new();
    let mut lines = text
        .lines()
        .skip_while(|l| !(l.starts_with('#') && l.contains(title)));
    lines.next();
    for l in lines
        .map(str::trim)
        .skip_while(|l| !l.starts_with('|'))
        .take_while(|l| l.starts_with('|'))
    {
        let cells: Vec<String> = l
            .trim_matches('|')
            .split('|')
            .map(|c| c.trim().to_string())
            .collect();
        if !cells
            .iter()
            .all(|c| c.chars().all(|ch| ch == '-' || ch == ':'))
        {
            rows.push(cells);
        }
    }
    rows
}

/// A decimal number and half a unit of its last written digit.
fn rounded(cell: &str) -> Option<(f64, f64)> {
    let v: f64 = cell.parse().ok()?;
    let decimals = cell.split_once('.').map_or(0, |(_, d)| d.len()) as i32;
    Some((v, 0.5 * 10f64.powi(-decimals)))
}

/// Alphas of the cameras against camera 0 narrowed by the README's "Time scale
/// (alpha)" table: row r, column c is the alpha of camera c against camera r.
/// Row 0 gives alpha rounded; column 0 gives 1/alpha rounded. Where row 0 agrees
/// with `sync.txt` and the two rounding intervals overlap, the midpoint of the
/// overlap replaces the rounded value. Cameras the table does not cover, or
/// covers inconsistently, are left out (they keep the `sync.txt` alpha).
fn refined_alphas(readme: &str, sync: &HashMap<u32, (f64, f64)>) -> HashMap<u32, f64> {
    let rows = markdown_table(readme, "Time scale (alpha)");
    let mut out = HashMap::new();
    let Some((header, body)) = rows.split_first() else {
        return out;
    };
    let cols: Vec<Option<u32>> = header.iter().map(|c| c.parse().ok()).collect();
    let cell = |r: u32, c: u32| -> Option<(f64, f64)> {
        let row = body
            .iter()
            .find(|row| row.first().and_then(|x| x.parse::<u32>().ok()) == Some(r))?;
        let k = cols.iter().position(|x| *x == Some(c))?;
        rounded(row.get(k)?)
    };
    for (&cam, &(alpha, _)) in sync {
        if cam == 0 {
            continue;
        }
        let (Some((fwd, uf)), Some((rev, ur))) = (cell(0, cam), cell(cam, 0)) else {
            continue;
        };
        if (fwd - alpha).abs() > uf || rev <= ur {
            continue;
        }
        let lo = (fwd - uf).max(1.0 / (rev + ur));
        let hi = (fwd + uf).min(1.0 / (rev - ur));
        if lo <= hi {
            out.insert(cam, 0.5 * (lo + hi));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn distort(k: &Matrix3<f64>, d: &[f64; 5], u: f64, v: f64) -> (f64, f64) {
        let (fx, fy, cx, cy) = (k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)]);
        let (x, y) = ((u - cx) / fx, (v - cy) / fy);
        let r2 = x * x + y * y;
        let radial = 1.0 + d[0] * r2 + d[1] * r2 * r2 + d[4] * r2 * r2 * r2;
        let xd = x * radial + 2.0 * d[2] * x * y + d[3] * (r2 + 2.0 * x * x);
        let yd = y * radial + d[2] * (r2 + 2.0 * y * y) + 2.0 * d[3] * x * y;
        (fx * xd + cx, fy * yd + cy)
    }

    const README: &str = "# Info\n\n### Time scale (alpha)\n\
        |Ref. camera | 0 | 1 | 2 |\n\
        | --- | --- | --- | --- |\n\
        | 0 | 1.0000 |0.4960 |0.5000 |\n\
        | 1 | 2.0163 |1.0000 |1.0081 |\n\
        | 2 | 1.9000 |0.9919 |1.0000 |\n\
        \n### Time shift (beta)\n| 0 | 9.0 | 9.0 | 9.0 |\n";

    #[test]
    fn alphas_rounded_both_ways_are_narrowed_to_the_interval_both_roundings_allow() {
        let sync = HashMap::from([(0, (1.0, 0.0)), (1, (0.4960, 546.98))]);
        let a = refined_alphas(README, &sync);
        let a1 = a[&1];
        // 0.4960 ± 5e-5 and 1/(2.0163 ± 5e-5) overlap in [0.49595, 0.49597].
        assert!((a1 - 0.49596).abs() < 1.5e-5, "{a1}");
        assert!((0.49595..=0.49597).contains(&a1), "{a1}");
        assert!(!a.contains_key(&0));
    }

    #[test]
    fn an_alpha_the_table_contradicts_or_does_not_cover_keeps_its_sync_value() {
        // Camera 2: 0.5000 against 1/1.9000 do not overlap. Camera 1: sync.txt
        // says 0.5100, the table 0.4960. Camera 3 is not in the table.
        let sync = HashMap::from([(1, (0.5100, 0.0)), (2, (0.5, 0.0)), (3, (0.4, 0.0))]);
        assert!(refined_alphas(README, &sync).is_empty());
        assert!(refined_alphas("no tables here", &sync).is_empty());
    }

    #[test]
    fn undistortion_inverts_the_radial_tangential_model() {
        let k = Matrix3::new(1500.0, 0.0, 960.0, 0.0, 1500.0, 540.0, 0.0, 0.0, 1.0);
        let d = [-0.26, 0.075, -1.4e-4, 1.7e-4, -0.009];
        for &(u, v) in &[
            (100.0, 80.0),
            (960.0, 540.0),
            (1800.0, 1000.0),
            (300.0, 900.0),
        ] {
            let (ud, vd) = distort(&k, &d, u, v);
            let (ur, vr) = undistort(&k, &d, ud, vd);
            assert!(
                (ur - u).abs() < 1e-3 && (vr - v).abs() < 1e-3,
                "{u},{v} -> {ur},{vr}"
            );
        }
    }
}
