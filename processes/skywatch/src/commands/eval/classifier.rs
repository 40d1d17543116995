//! `eval classifier`: the model scored on labelled crops (per class precision,
//! recall, F1; inference time).
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use serde::Serialize;
use skywatch_classify::onnx::OnnxClassifier;
use skywatch_contract::{ObjectClass, NUM_CLASSES};

use crate::datasets::crops::{extract, read_images, Crop};
use crate::datasets::halmstad::halmstad_config;
use crate::progress::bar as progress;

/// Confusion matrix and per-class figures.
#[derive(Debug, Serialize)]
pub struct ClassReport {
    pub classes: Vec<&'static str>,
    /// confusion[truth][predicted]
    pub confusion: [[u64; NUM_CLASSES]; NUM_CLASSES],
    pub recall: Vec<Option<f64>>,
    pub precision: Vec<Option<f64>>,
    pub f1: Vec<Option<f64>>,
    /// Mean F1 over the classes present in the truth.
    pub macro_f1: f64,
    pub accuracy: f64,
    pub crops: usize,
    pub inference_ms_p50: f64,
    pub inference_ms_p99: f64,
}

pub fn report(truth: &[ObjectClass], pred: &[ObjectClass], per_crop_ns: &mut [u64]) -> ClassReport {
    let mut m = [[0u64; NUM_CLASSES]; NUM_CLASSES];
    for (t, p) in truth.iter().zip(pred) {
        m[*t as usize][*p as usize] += 1;
    }
    let mut recall = Vec::new();
    let mut precision = Vec::new();
    let mut f1 = Vec::new();
    let mut f1s = Vec::new();
    for (c, row) in m.iter().enumerate() {
        let tp = row[c] as f64;
        let actual: u64 = row.iter().sum();
        let predicted: u64 = m.iter().map(|r| r[c]).sum();
        let r = (actual > 0).then(|| tp / actual as f64);
        let p = (predicted > 0).then(|| tp / predicted as f64);
        let f = match (r, p) {
            (Some(r), Some(p)) if r + p > 0.0 => Some(2.0 * r * p / (r + p)),
            (Some(_), _) => Some(0.0),
            _ => None,
        };
        if actual > 0 {
            f1s.push(f.unwrap_or(0.0));
        }
        recall.push(r);
        precision.push(p);
        f1.push(f);
    }
    let correct: u64 = (0..NUM_CLASSES).map(|c| m[c][c]).sum();
    per_crop_ns.sort_unstable();
    let q = |f: f64| -> f64 {
        if per_crop_ns.is_empty() {
            return 0.0;
        }
        let i = ((per_crop_ns.len() as f64 * f).ceil() as usize).clamp(1, per_crop_ns.len()) - 1;
        per_crop_ns[i] as f64 / 1e6
    };
    ClassReport {
        classes: ObjectClass::ALL.iter().map(|c| c.name()).collect(),
        confusion: m,
        recall,
        precision,
        f1,
        macro_f1: if f1s.is_empty() {
            0.0
        } else {
            f1s.iter().sum::<f64>() / f1s.len() as f64
        },
        accuracy: if truth.is_empty() {
            0.0
        } else {
            correct as f64 / truth.len() as f64
        },
        crops: truth.len(),
        inference_ms_p50: q(0.5),
        inference_ms_p99: q(0.99),
    }
}

/// Classifies every crop one at a time (the per-snapshot latency of the stage
/// at batch 1) and reports.
pub fn classify_all(cls: &mut OnnxClassifier, crops: &[Crop], quiet: bool) -> Result<ClassReport> {
    let bar = progress(crops.len(), "{bar:30} {pos}/{len} crops [{elapsed}]", quiet);
    let mut probs = Vec::with_capacity(1);
    let mut pred = Vec::with_capacity(crops.len());
    let mut ns = Vec::with_capacity(crops.len());
    for c in crops {
        let t0 = std::time::Instant::now();
        cls.classify(&[(&c.pixels, c.width, c.height)], &mut probs)?;
        ns.push(t0.elapsed().as_nanos() as u64);
        let p = probs.first().context("no output")?;
        let best = (0..NUM_CLASSES)
            .max_by(|a, b| p[*a].total_cmp(&p[*b]))
            .and_then(ObjectClass::from_index)
            .context("no class")?;
        pred.push(best);
        bar.inc(1);
    }
    bar.finish_and_clear();
    let truth: Vec<ObjectClass> = crops.iter().map(|c| c.class).collect();
    Ok(report(&truth, &pred, &mut ns))
}

pub fn render(r: &ClassReport, title: &str) -> String {
    let mut s = format!("{title}: {} crops\n", r.crops);
    s.push_str(&format!(
        "{:<10} {:>8} {:>9} {:>6}   confusion (rows truth, columns predicted: {})\n",
        "class",
        "recall",
        "precision",
        "F1",
        r.classes.join(" / ")
    ));
    let f = |v: Option<f64>| v.map(|x| format!("{x:.3}")).unwrap_or_else(|| "-".into());
    for c in 0..NUM_CLASSES {
        s.push_str(&format!(
            "{:<10} {:>8} {:>9} {:>6}   {}\n",
            r.classes[c],
            f(r.recall[c]),
            f(r.precision[c]),
            f(r.f1[c]),
            r.confusion[c]
                .iter()
                .map(|v| format!("{v:>6}"))
                .collect::<Vec<_>>()
                .join(" ")
        ));
    }
    s.push_str(&format!(
        "macro F1 {:.3}, accuracy {:.3}; inference per crop p50 {:.2} ms, p99 {:.2} ms\n",
        r.macro_f1, r.accuracy, r.inference_ms_p50, r.inference_ms_p99
    ));
    s
}

#[allow(clippy::too_many_arguments)]
pub fn eval_classifier(
    videos: Option<PathBuf>,
    gt: Option<PathBuf>,
    images: Option<PathBuf>,
    label: Option<String>,
    sampling: crate::datasets::crops::Sampling,
    model: Option<PathBuf>,
    config: Option<PathBuf>,
    json: bool,
) -> Result<i32> {
    let cfg = halmstad_config(config.as_deref())?;
    let mut cls = skywatch_stage::load_classifier(&cfg, model.as_deref())?;
    let (crops, title) = match (videos, images) {
        (Some(v), None) => {
            let gt = gt.context("--videos needs --gt")?;
            let c = extract(&cfg, &v, &gt, &sampling, json)?;
            (c, format!("{} (split {})", v.display(), sampling.split))
        }
        (None, Some(dir)) => {
            let label = match label.as_deref() {
                None => None,
                Some(l) => Some(
                    skywatch_contract::ObjectClass::ALL
                        .into_iter()
                        .find(|c| c.name() == l)
                        .with_context(|| {
                            format!("--label {l}: not a class (aircraft, drone, bird, cloud)")
                        })?,
                ),
            };
            (read_images(&dir, label)?, dir.display().to_string())
        }
        _ => bail!("give --videos DIR --gt DIR, or --images DIR"),
    };
    let r = classify_all(&mut cls, &crops, json)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        print!("{}", render(&r, &title));
    }
    Ok(0)
}
