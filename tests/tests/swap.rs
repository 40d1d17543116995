//! A stage swapped for a program in another language: the Python classifier
//! (`processes/classifier-py`, the iceoryx2 binding from PyPI) runs in the
//! pipeline in place of the Rust one. The contract is the only coupling.

use std::path::PathBuf;
use std::process::Command;

use skywatch_classify::onnx::{OnnxClassifier, DEFAULT_LIBRARY};
use skywatch_e2e::*;

const MODEL: &str = "processes/classifier/model/skywatch-cls.onnx";

fn python_stage() -> PathBuf {
    let p = repo_root().join("processes/classifier-py/classifier");
    let venv = repo_root().join(".skywatch/py-stage/bin/python");
    assert!(
        venv.exists(),
        "{} missing: `launch/skywatch setup-python` (run by `launch/skywatch test`) installs it",
        venv.display()
    );
    p
}

/// A crop with some structure: a dark blob on a gradient.
fn crop(w: u32, h: u32, seed: u32) -> Vec<u8> {
    (0..h)
        .flat_map(|y| {
            (0..w).map(move |x| {
                let g = 120 + (x * 60 / w) as i32 + (y * 40 / h) as i32;
                let (dx, dy) = (
                    x as i32 - (w / 2) as i32,
                    y as i32 - (h / 2 + seed % 3) as i32,
                );
                let blob = if dx * dx + dy * dy < (w.min(h) as i32 / 3).pow(2) {
                    90
                } else {
                    0
                };
                ((g - blob + (seed * 13 % 20) as i32).clamp(0, 255)) as u8
            })
        })
        .collect()
}

#[test]
fn the_python_classifier_gives_the_probabilities_of_the_rust_one_for_the_same_crops() {
    let dir = temp_dir("pyclass");
    let sizes = [(24u32, 18u32), (64, 64), (7, 31), (120, 80)];
    let mut files = Vec::new();
    let mut crops = Vec::new();
    for (i, &(w, h)) in sizes.iter().enumerate() {
        let px = crop(w, h, i as u32);
        let path = dir.join(format!("c{i}.pgm"));
        let mut bytes = format!("P5\n{w} {h}\n255\n").into_bytes();
        bytes.extend_from_slice(&px);
        std::fs::write(&path, bytes).unwrap();
        files.push(path);
        crops.push((px, w, h));
    }
    let out = Command::new(python_stage())
        .arg("--classify")
        .args(&files)
        .arg("--model")
        .arg(repo_root().join(MODEL))
        .output()
        .expect("the Python stage runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let py: Vec<Vec<f32>> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON array per crop"))
        .collect();
    let mut rust = OnnxClassifier::load(
        &repo_root().join(DEFAULT_LIBRARY),
        &repo_root().join(MODEL),
        1,
        4,
    )
    .unwrap();
    let refs: Vec<(&[u8], u32, u32)> = crops.iter().map(|(p, w, h)| (&p[..], *w, *h)).collect();
    let mut want = Vec::new();
    rust.classify(&refs, &mut want).unwrap();
    assert_eq!(py.len(), want.len());
    for (p, r) in py.iter().zip(&want) {
        for k in 0..4 {
            assert!((p[k] - r[k]).abs() < 2e-3, "Python {p:?} vs Rust {r:?}");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_pipeline_with_its_classifier_swapped_for_the_python_stage_classifies_every_snapshot() {
    let _g = serial();
    let stage = python_stage();
    let dir = temp_dir("pystage");
    let runs = dir.join("runs");
    let cfg = write_config(
        &dir,
        &synthetic_config(
            "pystage",
            10,
            2,
            &runs,
            &format!("[stages]\nclassifier = \"{}\"\n", stage.display()),
        ),
    );
    let (run_dir, s) = finished_run(run_launcher(&["run", cfg.to_str().unwrap()]), &runs);
    // The stage that ran was the Python one.
    let stats = std::fs::read_dir(run_dir.join("stats"))
        .unwrap()
        .flatten()
        .find(|e| e.file_name().to_string_lossy().starts_with("classifier."))
        .expect("the classifier wrote its counters");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(stats.path()).unwrap()).unwrap();
    assert_eq!(v["notes"]["implementation"], "python");
    let sent = skywatch_runtime::stats::sum_counters(&run_dir.join("stats"), "tracker")
        .get("snapshots_sent")
        .copied()
        .unwrap_or(0);
    let classified = v["counters"]["snapshots_classified"].as_u64().unwrap();
    assert!(sent >= 20, "only {sent} snapshots sent");
    // Live delivery may drop the newest few at the stop; none in the run.
    assert!(classified + 4 >= sent, "{classified} of {sent} classified");
    assert_eq!(v["counters"]["bad_snapshots"], 0);
    // Its classes reached the trackers: tracks carry fused votes.
    let ended = std::fs::read_to_string(run_dir.join("classes.jsonl")).unwrap();
    let voted = ended
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|t| t["votes"].as_u64().unwrap_or(0) > 0)
        .count();
    assert!(voted >= 2, "no fused classes in {ended}");
    for p in s["processes"].as_array().unwrap() {
        assert_eq!(p["restarts"], 0, "{p}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
