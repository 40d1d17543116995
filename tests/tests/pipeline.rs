//! End-to-end runs of the synthetic pipeline through the launcher.

use std::time::Duration;

use skywatch_e2e::*;

fn two_camera_config(runs: &std::path::Path, seconds: u32) -> String {
    format!(
        r#"
[pipeline]
name = "e2e"
seconds = {seconds}
runs_dir = "{}"
record_tracks = true

[scene]
cameras = 2
"#,
        runs.display()
    )
}

#[test]
fn launcher_runs_two_synthetic_cameras_and_reports_accuracy_and_latency() {
    let _g = serial();
    let dir = temp_dir("two-cams");
    let runs = dir.join("runs");
    let cfg = write_config(&dir, &two_camera_config(&runs, 20));
    let out = run_launcher(&["run", cfg.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "launcher failed:\n{stdout}\n{stderr}");
    assert!(stdout.contains("budget"), "no summary table:\n{stdout}");
    let run_dir = find_run_dir(&runs, Duration::from_secs(1)).expect("run folder");
    assert!(
        runs.join("latest").join("summary.json").exists(),
        "runs/latest link"
    );
    let s = read_summary(&run_dir);
    let cams = s["cameras"].as_array().unwrap();
    assert_eq!(cams.len(), 2);
    for c in cams {
        let published = c["frames_published"].as_u64().unwrap();
        assert!(
            published > 200,
            "camera {} published only {published}",
            c["id"]
        );
        assert_eq!(c["bad_frames"].as_u64(), Some(0), "corrupt frames seen");
        // The tracker saw (almost) every frame: at most 2 % lost to the machine's load.
        let processed = c["frames_processed"].as_u64().unwrap();
        assert!(processed * 50 + 250 >= published * 49, "{c}");
        // Zero copy: the capture renders into the loaned sample, the tracker
        // reads it in place.
        assert_eq!(c["frame_bytes_copied_tracker"].as_u64(), Some(0));
        assert_eq!(c["frame_bytes_copied_capture"].as_u64(), Some(0));
        let idf1 = c["idf1"].as_f64().unwrap();
        assert!(idf1 > 0.6, "camera {} IDF1 {idf1}", c["id"]);
        // The outputs exist and parse.
        let id = c["id"].as_u64().unwrap();
        let res = skywatch_eval::read_mot(&run_dir.join(format!("mot/cam{id}.txt")), false)
            .expect("MOT results parse");
        assert!(!res.is_empty());
        skywatch_eval::read_mot(&run_dir.join(format!("gt/cam{id}.txt")), true).expect("GT parses");
    }
    let lat = &s["latency_ms"]["capture_to_tracks"];
    assert!(lat["count"].as_u64().unwrap() > 400, "{lat}");
    assert!(lat["p99"].as_f64().unwrap() > 0.0);
    assert!(s["budget_ok"].is_boolean());
    assert_eq!(s["stale_nodes_after"].as_u64(), Some(0));
    let events = std::fs::read_to_string(run_dir.join("events.jsonl")).unwrap();
    for line in events.lines() {
        serde_json::from_str::<serde_json::Value>(line).expect("event line is JSON");
    }
    assert!(events.contains("track_confirmed"));
    assert!(run_dir.join("gt/truth3d.csv").exists());
    // The matcher published global tracks that join both cameras, and the
    // multi-camera identity metrics are reported.
    assert!(
        events.contains("\"global_track\""),
        "no global track joined two cameras"
    );
    let mct = &s["mct"];
    assert_eq!(mct["cameras"].as_u64(), Some(2), "{mct}");
    let idf1 = mct["idf1"].as_f64().unwrap();
    assert!(idf1 > 0.25, "multi-camera IDF1 {idf1}");
    // The run's files give the same figure through `eval mtmc`.
    let r = launcher_json(&[
        "eval",
        "mtmc",
        "--gt",
        run_dir.join("gt").to_str().unwrap(),
        "--res",
        run_dir.join("mot_global").to_str().unwrap(),
        "--json",
    ]);
    let again = r["overall"]["idf1"].as_f64().unwrap();
    // Equal up to the rounding of the ground-truth boxes written to gt/ (the
    // summary scores the boxes it computed).
    assert!(
        (again - idf1).abs() < 0.005,
        "eval mtmc {again} vs summary {idf1}"
    );
    // The recorded track batches replay through the association: it joins the
    // cameras' tracks (better than no association) and stays below the bound.
    let r = launcher_json(&[
        "eval",
        "matcher",
        "--run",
        run_dir.to_str().unwrap(),
        "--modes",
        "app_f",
        "--json",
    ]);
    let replay = r["modes"][0]["idf1"].as_f64().unwrap();
    let none = r["no_association_idf1"].as_f64().unwrap();
    let bound = r["upper_bound_idf1"].as_f64().unwrap();
    assert!(
        replay > none,
        "replayed association {replay} vs none {none}"
    );
    assert!(bound >= none, "upper bound {bound} vs none {none}");
    assert!(s["latency_ms"]["end_to_end"]["count"].as_u64().unwrap() > 400);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn tracker_killed_mid_run_is_restarted_and_the_run_completes() {
    let _g = serial();
    let dir = temp_dir("kill-tracker");
    let runs = dir.join("runs");
    let cfg = write_config(&dir, &two_camera_config(&runs, 9));
    let child = spawn_launcher(&["run", cfg.to_str().unwrap()]);
    let run_dir = find_run_dir(&runs, Duration::from_secs(10)).expect("run folder");
    let pid = stage_pid(&run_dir, "tracker-1", Duration::from_secs(10)).expect("tracker-1 runs");
    std::thread::sleep(Duration::from_secs(3));
    kill(pid, libc::SIGKILL);
    let t0 = std::time::Instant::now();
    let new_pid = loop {
        if let Some(p) = stage_pid(&run_dir, "tracker-1", Duration::from_millis(10)) {
            if p != pid {
                break Some(p);
            }
        }
        if t0.elapsed() > Duration::from_secs(3) {
            break None;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(new_pid.is_some(), "tracker-1 was not restarted");
    succeeded(child.wait_with_output().unwrap());
    let s = read_summary(&run_dir);
    let p = summary_process(&s, "tracker-1");
    assert!(p["restarts"].as_u64().unwrap() >= 1, "{p}");
    // Both cameras kept producing tracks; the killed camera resumed.
    for c in s["cameras"].as_array().unwrap() {
        assert!(c["frames_processed"].as_u64().unwrap() > 150, "{c}");
    }
    // Ids of the restarted tracker come from a fresh range: no collision.
    let res = skywatch_eval::read_mot(&run_dir.join("mot/cam1.txt"), false).unwrap();
    assert!(
        res.iter().any(|r| r.id > 1_000_000),
        "no track after the restart"
    );
    let events = std::fs::read_to_string(run_dir.join("events.jsonl")).unwrap();
    assert!(events.contains("stage_restarted"));
    assert_eq!(s["stale_nodes_after"].as_u64(), Some(0));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn config_with_an_unknown_key_is_refused_naming_the_key() {
    let dir = temp_dir("bad-config");
    let cfg = write_config(&dir, "[tracker]\ngate_pxx = 3.0\n");
    let out = run_launcher(&["run", cfg.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("gate_pxx"), "{err}");
    let cfg = write_config(&dir, "[scene]\ncameras = \"four\"\n");
    let out = run_launcher(&["run", cfg.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("cameras"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_camera_whose_video_is_missing_fails_alone_while_the_others_run() {
    let _g = serial();
    let dir = temp_dir("missing-video");
    let runs = dir.join("runs");
    let cfg = write_config(
        &dir,
        &format!(
            r#"
[pipeline]
name = "e2e"
seconds = 5
runs_dir = "{}"

[scene]
cameras = 1

[[camera]]
id = 0
source = "sim"

[[camera]]
id = 1
source = "video"
path = "{}/no-such-video.mp4"
"#,
            runs.display(),
            dir.display()
        ),
    );
    let out = run_launcher(&["run", cfg.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run_dir = find_run_dir(&runs, Duration::from_secs(1)).unwrap();
    let s = read_summary(&run_dir);
    let cams = s["cameras"].as_array().unwrap();
    assert!(cams[0]["frames_processed"].as_u64().unwrap() > 60);
    assert_eq!(cams[1]["frames_published"].as_u64(), Some(0));
    let cap1 = s["processes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "capture-1")
        .unwrap();
    assert!(
        cap1["failed"].as_str().unwrap().contains("camera 1"),
        "{cap1}"
    );
    let log = std::fs::read_to_string(run_dir.join("logs/capture-1.log")).unwrap();
    assert!(log.contains("no-such-video.mp4"), "{log}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bench_runs_the_pipeline_per_camera_count_and_writes_its_report_and_plot() {
    let _g = serial();
    let dir = temp_dir("bench");
    let runs = dir.join("runs");
    let cfg = write_config(&dir, &two_camera_config(&runs, 3));
    let out = run_launcher(&[
        "bench",
        "--cameras",
        "1,2",
        "--seconds",
        "3",
        "--config",
        cfg.to_str().unwrap(),
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("bench prints JSON");
    let runs_v = v.as_array().unwrap();
    assert_eq!(runs_v.len(), 2);
    for (r, n) in runs_v.iter().zip([1u64, 2]) {
        assert_eq!(r["cameras"].as_u64(), Some(n));
        assert!(
            r["latency_ms"]["capture_to_tracks"]["p99"]
                .as_f64()
                .unwrap()
                > 0.0
        );
        assert_eq!(r["frames_dropped"].as_array().unwrap().len() as u64, n);
        assert!(r["total_cpu_pct_of_machine"].as_f64().unwrap() > 0.0);
        assert!(r["processes"]
            .as_array()
            .unwrap()
            .iter()
            .all(|p| p["peak_rss_mb"].as_f64().unwrap() > 0.0));
        assert_eq!(
            r["frame_bytes_copied_per_frame_tracker"].as_f64(),
            Some(0.0)
        );
    }
    let bench_dir = find_run_dir(&runs, Duration::from_secs(1)).unwrap();
    assert!(bench_dir.join("bench.json").exists());
    let svg = std::fs::read_to_string(bench_dir.join("bench.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("polyline"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bench_with_h264_cameras_decodes_encoded_streams_and_counts_the_decoders_cpu() {
    if !have_ffmpeg() {
        panic!("ffmpeg is required (./launch/skywatch setup installs it)");
    }
    let _g = serial();
    let dir = temp_dir("bench-h264");
    let runs = dir.join("runs");
    let cfg = write_config(&dir, &two_camera_config(&runs, 3));
    let bench = |extra: &[&str]| {
        let mut args = vec![
            "bench",
            "--source",
            "h264",
            "--size",
            "320x240",
            "--bitrate",
            "1M",
            "--cameras",
            "2",
            "--seconds",
            "3",
            "--config",
            cfg.to_str().unwrap(),
            "--json",
        ];
        args.extend_from_slice(extra);
        let out = run_launcher(&args);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("bench prints JSON");
        v[0].clone()
    };
    let r = bench(&[]);
    assert!(
        r["source"].as_str().unwrap().starts_with("h264 320x240"),
        "{r}"
    );
    // Each camera's stream was read through the video source, to its end or
    // the run's.
    for p in r["frames_published"].as_array().unwrap() {
        assert!(p.as_u64().unwrap() >= 60, "{r}");
    }
    let captures: Vec<&serde_json::Value> = r["processes"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|p| p["name"].as_str().unwrap().starts_with("capture"))
        .collect();
    assert_eq!(captures.len(), 2);
    for c in &captures {
        assert!(c["children_cpu_s"].as_f64().unwrap() > 0.0, "{c}");
    }
    let decoders = r["decoder_cpu_pct_of_machine"].as_f64().unwrap();
    assert!(
        decoders > 0.0 && decoders < r["total_cpu_pct_of_machine"].as_f64().unwrap(),
        "{r}"
    );
    // The streams carry their ground truth: the run is scored.
    assert!(r["mean_idf1"].as_f64().is_some(), "{r}");
    // A second run reuses the encoded streams, here with one decoder thread
    // per camera: the option reaches every camera's ffmpeg, which reads on.
    let cache = runs.join("bench-cache/h264");
    let files = || std::fs::read_dir(&cache).unwrap().count();
    let before = files();
    assert_eq!(before, 4, "two videos and their ground truth");
    let r = bench(&["--decoder-args", "-threads 1"]);
    assert_eq!(files(), before);
    assert!(
        r["source"]
            .as_str()
            .unwrap()
            .ends_with("decoder -threads 1"),
        "{r}"
    );
    for p in r["frames_published"].as_array().unwrap() {
        assert!(p.as_u64().unwrap() >= 60, "{r}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn shared_memory_of_a_running_pipeline_is_private_to_its_user() {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let _g = serial();
    let dir = temp_dir("perms");
    let runs = dir.join("runs");
    let cfg = write_config(&dir, &two_camera_config(&runs, 5));
    let started = std::time::SystemTime::now();
    let child = spawn_launcher(&["run", cfg.to_str().unwrap()]);
    let run_dir = find_run_dir(&runs, Duration::from_secs(10)).expect("run folder");
    stage_pid(&run_dir, "capture-1", Duration::from_secs(10)).expect("pipeline up");
    std::thread::sleep(Duration::from_secs(1));
    let uid = unsafe { libc::getuid() };
    let mut checked = 0;
    for e in std::fs::read_dir("/dev/shm").unwrap().flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        let Ok(meta) = e.metadata() else { continue };
        // Segments of this run (iceoryx2's machine-wide management file is not
        // the pipeline's).
        if !name.starts_with("iox2_")
            || name.contains("global_mgmt")
            || meta.modified().unwrap() < started
        {
            continue;
        }
        let mode = meta.permissions().mode() & 0o777;
        assert_eq!(mode & 0o077, 0, "{name} is accessible to others: {mode:o}");
        assert_eq!(meta.uid(), uid, "{name}");
        checked += 1;
    }
    assert!(checked > 10, "only {checked} segments found");
    for d in [
        "/tmp/iceoryx2",
        "/tmp/iceoryx2/services",
        "/tmp/iceoryx2/nodes",
    ] {
        let mode = std::fs::metadata(d).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode & 0o007, 0, "{d} is open to others: {mode:o}");
    }
    succeeded(child.wait_with_output().unwrap());
    let _ = std::fs::remove_dir_all(&dir);
}
