//! The classifier's model contract through ONNX Runtime (the library the set-up
//! installs), and the classifier stage in a running pipeline.

use std::path::PathBuf;
use std::time::Duration;

use skywatch_classify::onnx::{OnnxClassifier, DEFAULT_LIBRARY};
use skywatch_classify::ModelError;
use skywatch_e2e::*;

fn lib() -> PathBuf {
    let p = repo_root().join(DEFAULT_LIBRARY);
    assert!(
        p.is_file(),
        "{} missing: `launch/skywatch setup` installs it",
        p.display()
    );
    p
}

fn model(name: &str) -> PathBuf {
    repo_root().join("tests/corpus/models").join(name)
}

/// The final classes of the tracks that ended in a run (`classes.jsonl`).
fn ended_classes(run_dir: &std::path::Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run_dir.join("classes.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).expect("every line is JSON"))
        .collect()
}

fn softmax(z: &[f32]) -> Vec<f32> {
    let m = z.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let e: Vec<f32> = z.iter().map(|v| (v - m).exp()).collect();
    let s: f32 = e.iter().sum();
    e.iter().map(|v| v / s).collect()
}

#[test]
fn a_model_of_another_size_layout_channel_count_and_class_order_is_used_as_its_metadata_says() {
    let mut c = OnnxClassifier::load(&lib(), &model("mean_nhwc_rgb.onnx"), 1, 4).unwrap();
    assert_eq!(
        (c.spec().width, c.spec().height, c.spec().channels),
        (32, 24, 3)
    );
    // A constant crop: every input value of channel k is (v/255 - mean_k)/std_k.
    let v = 200u8;
    let crop = vec![v; 10 * 7];
    let x = v as f32 / 255.0;
    let chans = [(x - 0.5) / 0.5, (x - 0.25) / 0.25, x];
    let m = chans.iter().sum::<f32>() / 3.0;
    // Output order of the model: bird, aircraft, drone, cloud.
    let p = softmax(&[m, -m, 2.0 * m, 0.0]);
    let want = [p[1], p[2], p[0], p[3]]; // aircraft, drone, bird, cloud
    let mut out = Vec::new();
    c.classify(&[(&crop, 10, 7), (&crop, 10, 7)], &mut out)
        .unwrap();
    assert_eq!(out.len(), 2);
    for k in 0..4 {
        assert!(
            (out[0][k] - want[k]).abs() < 1e-4,
            "{:?} vs {want:?}",
            out[0]
        );
    }
    // A crop smaller than its stated size is an error, not a panic.
    let err = c.classify(&[(&crop[..5], 10, 7)], &mut out).unwrap_err();
    assert!(matches!(err, ModelError::Inference { .. }), "{err}");
}

#[test]
fn a_model_that_outputs_logits_gets_them_turned_into_probabilities() {
    let mut c = OnnxClassifier::load(&lib(), &model("mean_nchw_gray_logits.onnx"), 1, 8).unwrap();
    let crop: Vec<u8> = (0..40 * 40).map(|i| (i % 256) as u8).collect();
    let mut out = Vec::new();
    // More crops than one batch: split into batches of 8.
    let crops: Vec<(&[u8], u32, u32)> = (0..11).map(|_| (&crop[..], 40u32, 40u32)).collect();
    c.classify(&crops, &mut out).unwrap();
    assert_eq!(out.len(), 11);
    // Reference: the model's input is the bilinear 16x16 resize of the crop / 255.
    let spec = c.spec().clone();
    let mut input = vec![0.0f32; spec.input_len()];
    assert!(skywatch_classify::preprocess(
        &crop, 40, 40, &spec, &mut input
    ));
    let m = input.iter().sum::<f32>() / input.len() as f32;
    let want = softmax(&[m, 0.0, 0.0, -m]);
    for k in 0..4 {
        assert!(
            (out[10][k] - want[k]).abs() < 1e-4,
            "{:?} vs {want:?}",
            out[10]
        );
    }
    assert!((out[0].iter().sum::<f32>() - 1.0).abs() < 1e-5);
}

#[test]
fn a_model_without_its_contract_or_whose_graph_disagrees_or_a_missing_file_is_refused_clearly() {
    let e = OnnxClassifier::load(&lib(), &model("no_metadata.onnx"), 1, 1)
        .err()
        .unwrap();
    assert!(e.to_string().contains("skywatch.input"), "{e}");
    let e = OnnxClassifier::load(&lib(), &model("wrong_size.onnx"), 1, 1)
        .err()
        .unwrap();
    assert!(e.to_string().contains("graph input"), "{e}");
    let e = OnnxClassifier::load(&lib(), &model("nope.onnx"), 1, 1)
        .err()
        .unwrap();
    assert!(matches!(e, ModelError::ModelMissing(_)), "{e}");
    let e = OnnxClassifier::load(
        &repo_root().join("no/such/libonnxruntime.so"),
        &model("mean_nhwc_rgb.onnx"),
        1,
        1,
    )
    .err()
    .unwrap();
    assert!(matches!(e, ModelError::LibraryMissing { .. }), "{e}");
    assert!(e.to_string().contains("launch/skywatch setup"), "{e}");
}

#[test]
fn the_shipped_model_loads_with_its_contract_and_gives_probabilities() {
    let path = repo_root().join("processes/classifier/model/skywatch-cls.onnx");
    let mut c = OnnxClassifier::load(&lib(), &path, 1, 8).unwrap();
    let s = c.spec().clone();
    assert_eq!(s.classes.len(), 4);
    assert!(std::fs::metadata(&path).unwrap().len() <= 20_000_000);
    // A dark blob on a bright sky.
    let mut crop = vec![180u8; 48 * 48];
    for y in 20..28 {
        for x in 18..30 {
            crop[y * 48 + x] = 40;
        }
    }
    let mut out = Vec::new();
    c.classify(&[(&crop, 48, 48)], &mut out).unwrap();
    assert!(
        (out[0].iter().sum::<f32>() - 1.0).abs() < 1e-4,
        "{:?}",
        out[0]
    );
}

#[test]
fn the_demo_pipeline_classifies_snapshots_and_reports_the_fused_classes() {
    let _g = serial();
    let dir = temp_dir("classifier-run");
    let runs = dir.join("runs");
    let extra = "[snapshots]\nmin_hits = 3\ninterval_s = 0.3\n";
    let cfg = write_config(&dir, &synthetic_config("classify", 12, 2, &runs, extra));
    let (run_dir, s) = finished_run(run_launcher(&["run", cfg.to_str().unwrap()]), &runs);
    let c = &s["classification"];
    let sent = c["snapshots_sent"].as_u64().unwrap();
    let classified = c["snapshots_classified"].as_u64().unwrap();
    assert!(sent > 10, "{c}");
    // Nothing waits for the classifier; it keeps up with a few snapshots a second.
    assert!(classified * 10 >= sent * 8, "{c}");
    assert!(
        s["latency_ms"]["classifier"]["count"].as_u64().unwrap() > 0,
        "{s}"
    );
    // Fused classes reach the trackers' batches, the matcher and the monitor,
    // which writes every ended track's final class as a JSON line.
    let lines = ended_classes(&run_dir);
    let local: Vec<&serde_json::Value> = lines.iter().filter(|v| v["local_id"].is_u64()).collect();
    assert!(!local.is_empty(), "{lines:?}");
    for l in &local {
        let sum: f64 = l["probs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p.as_f64().unwrap())
            .sum();
        assert!((sum - 1.0).abs() < 0.01, "{l}");
        assert!(l["votes"].as_u64().unwrap() >= 1);
    }
    assert!(lines.iter().any(|v| v["global_id"].is_u64()), "{lines:?}");
    assert!(!c["global_tracks"].as_array().unwrap().is_empty(), "{c}");
    assert_eq!(s["stale_nodes_after"].as_u64(), Some(0));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_track_whose_calibrated_confidence_is_low_is_reported_unknown_rather_than_guessed() {
    let _g = serial();
    let dir = temp_dir("classifier-unknown");
    let runs = dir.join("runs");
    // The shipped model with a calibration beside it that flattens every
    // track's class (a track temperature of 20): no class reaches 0.5.
    let model = dir.join("flat.onnx");
    std::fs::copy(
        repo_root().join("processes/classifier/model/skywatch-cls.onnx"),
        &model,
    )
    .unwrap();
    std::fs::write(
        dir.join("flat.calibration.json"),
        r#"{"temperature": 1.0, "track_pool": "mean", "track_temperature": 20.0, "fitted_on": "test"}"#,
    )
    .unwrap();
    let extra = format!(
        "[snapshots]\nmin_hits = 3\ninterval_s = 0.3\n\n[classifier]\nmodel = \"{}\"\nunknown_below = 0.5\n",
        model.display()
    );
    let cfg = write_config(&dir, &synthetic_config("unknown", 8, 1, &runs, &extra));
    let (run_dir, s) = finished_run(run_launcher(&["run", cfg.to_str().unwrap()]), &runs);
    assert!(
        s["classification"]["snapshots_classified"]
            .as_u64()
            .unwrap()
            > 5,
        "{s}"
    );
    let lines = ended_classes(&run_dir);
    let classified: Vec<&serde_json::Value> = lines
        .iter()
        .filter(|v| v["votes"].as_u64().unwrap_or(0) >= 1)
        .collect();
    assert!(!classified.is_empty(), "{lines:?}");
    for l in &classified {
        assert_eq!(l["class"], "unknown", "{l}");
        let best = l["probs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p.as_f64().unwrap())
            .fold(0.0, f64::max);
        assert!(best < 0.5, "the published class is the calibrated one: {l}");
    }
    let log = std::fs::read_to_string(run_dir.join("logs/tracker-0.log")).unwrap();
    assert!(!log.contains("uncalibrated"), "{log}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_model_whose_output_is_not_finite_gives_no_class_rather_than_a_wrong_one() {
    let mut c = OnnxClassifier::load(&lib(), &model("nan_when_dark.onnx"), 1, 4).unwrap();
    let dark = vec![40u8; 16 * 16];
    let bright = vec![220u8; 16 * 16];
    let mut out = Vec::new();
    c.classify(&[(&dark, 16, 16), (&bright, 16, 16)], &mut out)
        .unwrap();
    assert_eq!(out[0], [0.0; 4], "a NaN output is no class");
    assert!(
        (out[1].iter().sum::<f32>() - 1.0).abs() < 1e-5,
        "{:?}",
        out[1]
    );
    // Fusion takes no vote from it.
    let mut b = skywatch_classify::ClassBelief::default();
    b.add(&out[0]);
    assert_eq!(b.votes, 0);
    assert_eq!(b.best(), None);
}

#[test]
fn a_pipeline_whose_model_is_missing_runs_on_without_classes_and_says_why() {
    let _g = serial();
    let dir = temp_dir("classifier-missing");
    let runs = dir.join("runs");
    let extra = "[classifier]\nmodel = \"/nonexistent/model.onnx\"\n";
    let cfg = write_config(&dir, &synthetic_config("nomodel", 5, 1, &runs, extra));
    let (run_dir, s) = finished_run(run_launcher(&["run", cfg.to_str().unwrap()]), &runs);
    let p = summary_process(&s, "classifier");
    assert_eq!(p["restarts"].as_u64(), Some(0), "{p}");
    assert!(p["failed"].as_str().unwrap().contains("model"), "{p}");
    let log = std::fs::read_to_string(run_dir.join("logs/classifier.log")).unwrap();
    assert!(
        log.contains("/nonexistent/model.onnx: no such model file"),
        "{log}"
    );
    // Tracking went on, without the sky search that needs the same model, and
    // the tracker said so.
    assert!(
        s["cameras"][0]["frames_processed"].as_u64().unwrap() > 60,
        "{s}"
    );
    let tracker = summary_process(&s, "tracker-0");
    assert_eq!(tracker["restarts"].as_u64(), Some(0), "{tracker}");
    let log = std::fs::read_to_string(run_dir.join("logs/tracker-0.log")).unwrap();
    assert!(
        log.contains("sky search off") && log.contains("/nonexistent/model.onnx"),
        "{log}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_stopped_classifier_never_holds_up_tracking() {
    let _g = serial();
    let dir = temp_dir("classifier-stopped");
    let runs = dir.join("runs");
    // The watchdog replaces the hung classifier after 3 s; a tracker that waited
    // on it would miss those 90 frames in one gap.
    let extra = "[snapshots]\nmin_hits = 3\ninterval_s = 0.2\n\n[supervisor]\nwatchdog_s = 3.0\n";
    let cfg = write_config(&dir, &synthetic_config("clsstop", 13, 2, &runs, extra));
    let child = spawn_launcher(&["run", cfg.to_str().unwrap()]);
    let run_dir = find_run_dir(&runs, Duration::from_secs(10)).expect("run folder");
    let pid = stage_pid(&run_dir, "classifier", Duration::from_secs(10)).expect("classifier runs");
    std::thread::sleep(Duration::from_secs(3));
    // Hung: trackers keep publishing snapshots into a buffer nobody drains.
    kill(pid, libc::SIGSTOP);
    std::thread::sleep(Duration::from_secs(5));
    kill(pid, libc::SIGCONT);
    let (run_dir, s) = finished_run(child.wait_with_output().unwrap(), &runs);
    for (i, cam) in s["cameras"].as_array().unwrap().iter().enumerate() {
        let published = cam["frames_published"].as_u64().unwrap();
        assert!(published > 250, "{cam}");
        // Tracking never stopped for the classifier: no gap near the 90 frames of
        // the hang (short gaps from the machine's load are allowed).
        let longest = stage_counter(&run_dir, &format!("tracker-{i}"), "longest_miss");
        assert!(
            longest < 30,
            "tracker-{i} missed {longest} frames at once: {cam}"
        );
        let processed = cam["frames_processed"].as_u64().unwrap();
        assert!(
            processed * 10 >= published * 9,
            "tracking fell behind: {cam}"
        );
    }
    // The watchdog replaced the hung classifier, and classes flowed again.
    let restarts = s["processes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "classifier")
        .and_then(|p| p["restarts"].as_u64());
    assert!(restarts.is_some_and(|r| r >= 1), "{s}");
    let after = stage_counter(&run_dir, "classifier", "snapshots_classified")
        - instance_counter(&run_dir, "classifier", pid, "snapshots_classified");
    assert!(after > 0, "the new classifier classified nothing: {s}");
    let _ = std::fs::remove_dir_all(&dir);
}
