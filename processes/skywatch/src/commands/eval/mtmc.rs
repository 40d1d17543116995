//! `eval mtmc`: multi-camera identity metrics of per-camera result files.
use std::path::Path;

use anyhow::{bail, Context, Result};
use serde::Serialize;
use skywatch_eval::{mot_metrics, pack_frame, read_mot, MotMetrics, MotRow};

/// Result of `eval mtmc`: the figures over all cameras together and per camera.
#[derive(Debug, Serialize)]
pub struct MtmcReport {
    pub cameras: Vec<MtmcCamera>,
    pub overall: MotMetrics,
}

#[derive(Debug, Serialize)]
pub struct MtmcCamera {
    pub name: String,
    /// False when the result file is missing (every ground-truth box is missed).
    pub has_result: bool,
    #[serde(flatten)]
    pub metrics: MotMetrics,
}

/// Multi-camera metrics of GT_DIR/<name>.txt against RES_DIR/<name>.txt: frames of
/// camera k are packed with k, ids are kept (global), so an object that keeps
/// one id across cameras is one identity and a switch between cameras counts.
pub fn mtmc(gt_dir: &Path, res_dir: &Path, iou: f64) -> Result<MtmcReport> {
    if !res_dir.is_dir() {
        bail!("result folder {} does not exist", res_dir.display());
    }
    let mut names: Vec<String> = std::fs::read_dir(gt_dir)
        .with_context(|| format!("reading ground-truth folder {}", gt_dir.display()))?
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "txt"))
        .filter_map(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
        .collect();
    names.sort();
    if names.is_empty() {
        bail!("no ground-truth files (*.txt) in {}", gt_dir.display());
    }
    let (mut all_gt, mut all_res) = (Vec::new(), Vec::new());
    let mut cameras = Vec::new();
    for (k, name) in names.iter().enumerate() {
        let gt = read_mot(&gt_dir.join(name), true)?;
        let res_path = res_dir.join(name);
        let has_result = res_path.exists();
        let res = if has_result {
            read_mot(&res_path, false)?
        } else {
            Vec::new()
        };
        let pack = |r: &MotRow| MotRow {
            frame: pack_frame(k as u32, r.frame),
            ..*r
        };
        all_gt.extend(gt.iter().map(pack));
        all_res.extend(res.iter().map(pack));
        cameras.push(MtmcCamera {
            name: name.clone(),
            has_result,
            metrics: mot_metrics(&gt, &res, iou),
        });
    }
    Ok(MtmcReport {
        overall: mot_metrics(&all_gt, &all_res, iou),
        cameras,
    })
}

pub fn print_mtmc(r: &MtmcReport) {
    println!(
        "{:<22} {:>6} {:>6} {:>6} {:>5} {:>6} {:>7} {:>7}",
        "camera", "IDF1", "IDP", "IDR", "IDSW", "MOTA", "GT", "results"
    );
    let row = |name: &str, m: &MotMetrics| {
        println!(
            "{:<22} {:>6.3} {:>6.3} {:>6.3} {:>5} {:>6.3} {:>7} {:>7}",
            name, m.idf1, m.idp, m.idr, m.idsw, m.mota, m.num_gt, m.num_hyp
        )
    };
    for c in &r.cameras {
        let name = if c.has_result {
            c.name.clone()
        } else {
            format!("{} (no result)", c.name)
        };
        row(&name, &c.metrics);
    }
    row("all cameras (global)", &r.overall);
}
