//! Fault injection through the launcher: stages killed, a stage hung, the launcher
//! itself killed.

use std::path::Path;
use std::time::{Duration, Instant};

use skywatch_e2e::*;

fn config(runs: &Path, seconds: u32) -> String {
    format!(
        r#"
[pipeline]
name = "faults"
seconds = {seconds}
runs_dir = "{}"

[scene]
cameras = 2

[detector]
dilate_iterations = 4
"#,
        runs.display()
    )
}

fn events(run_dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run_dir.join("events.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).expect("every event line is JSON"))
        .collect()
}

fn restarts(summary: &serde_json::Value, stage: &str) -> u64 {
    summary["processes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == stage)
        .and_then(|p| p["restarts"].as_u64())
        .unwrap_or(0)
}

fn wait_new_pid(run_dir: &Path, stage: &str, old: u32, timeout: Duration) -> Option<u32> {
    let t0 = Instant::now();
    while t0.elapsed() < timeout {
        if let Some(p) = stage_pid(run_dir, stage, Duration::from_millis(10)) {
            if p != old {
                return Some(p);
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

#[test]
fn capture_matcher_monitor_and_classifier_killed_mid_run_are_restarted_and_outputs_stay_complete() {
    let _g = serial();
    let dir = temp_dir("kill-each");
    let runs = dir.join("runs");
    let cfg = write_config(&dir, &config(&runs, 16));
    let child = spawn_launcher(&["run", cfg.to_str().unwrap()]);
    let run_dir = find_run_dir(&runs, Duration::from_secs(10)).expect("run folder");
    std::thread::sleep(Duration::from_secs(3));
    for stage in ["capture-0", "matcher", "monitor", "classifier"] {
        let pid = stage_pid(&run_dir, stage, Duration::from_secs(10)).expect("stage runs");
        kill(pid, libc::SIGKILL);
        let new = wait_new_pid(&run_dir, stage, pid, Duration::from_secs(2));
        assert!(new.is_some(), "{stage} was not restarted within 2 s");
        std::thread::sleep(Duration::from_secs(2));
    }
    succeeded(child.wait_with_output().unwrap());
    let s = read_summary(&run_dir);
    for stage in ["capture-0", "matcher", "monitor", "classifier"] {
        assert!(restarts(&s, stage) >= 1, "{stage}: {s}");
    }
    let ev = events(&run_dir);
    for e in ev.iter().filter(|e| e["event"] == "stage_died") {
        assert!(e["restart_in_ms"].as_u64().unwrap() <= 1000, "{e}");
    }
    // The other camera never stopped: its tracker saw (almost) every frame.
    let cam1 = &s["cameras"][1];
    assert!(
        cam1["frames_processed"].as_u64().unwrap() + 30
            >= cam1["frames_published"].as_u64().unwrap(),
        "{cam1}"
    );
    assert!(cam1["frames_processed"].as_u64().unwrap() > 300, "{cam1}");
    // Outputs are complete and parse, including what the restarted monitor wrote.
    for cam in 0..2 {
        let res = skywatch_eval::read_mot(&run_dir.join(format!("mot/cam{cam}.txt")), false)
            .expect("results parse");
        assert!(!res.is_empty());
        skywatch_eval::read_mot(&run_dir.join(format!("mot_global/cam{cam}.txt")), false)
            .expect("global results parse");
    }
    // The restarted matcher took over the global ids of the tracks it knew: the
    // local tracks alive across its restart keep their ids (ids of the new
    // instance would start at 10^6).
    assert!(
        stage_counter(&run_dir, "matcher", "ids_taken_over") > 0,
        "the restarted matcher took over no ids"
    );
    let restarted_ns = ev
        .iter()
        .find(|e| e["event"] == "stage_restarted" && e["stage"] == "matcher")
        .and_then(|e| e["wall_ns"].as_u64())
        .expect("matcher restart event");
    let (mut kept, mut lost) = (0, Vec::new());
    for cam in 0..2u64 {
        // Frame of camera `cam` at the restart, from the confirmed-track events.
        let restart_frame = ev
            .iter()
            .filter(|e| e["event"] == "track_confirmed" && e["camera"].as_u64() == Some(cam))
            .filter_map(|e| Some((e["wall_ns"].as_u64()?, e["frame"].as_u64()?)))
            .min_by_key(|(w, _)| w.abs_diff(restarted_ns))
            .map(|(w, f)| {
                let d = (restarted_ns as f64 - w as f64) / 1e9 * 30.0;
                (f as f64 + d).max(0.0) as u64
            })
            .expect("confirmed tracks in every camera");
        let local =
            skywatch_eval::read_mot(&run_dir.join(format!("mot/cam{cam}.txt")), false).unwrap();
        let global =
            skywatch_eval::read_mot(&run_dir.join(format!("mot_global/cam{cam}.txt")), false)
                .unwrap();
        let key = |r: &skywatch_eval::MotRow| (r.frame, (r.x * 100.0) as i64, (r.y * 100.0) as i64);
        let local_of: std::collections::HashMap<_, u64> =
            local.iter().map(|r| (key(r), r.id)).collect();
        // Per local track: its global id just before the restart and 1 s after.
        let mut before = std::collections::HashMap::new();
        let mut after = std::collections::HashMap::new();
        for g in &global {
            let Some(&l) = local_of.get(&key(g)) else {
                continue;
            };
            if g.frame < restart_frame {
                before.insert(l, g.id);
            } else if g.frame >= restart_frame + 30 {
                after.entry(l).or_insert(g.id);
            }
        }
        for (l, b) in &before {
            match after.get(l) {
                Some(a) if a == b => kept += 1,
                Some(a) if *a >= 1_000_000 => lost.push((cam, *l, *b, *a)),
                _ => {}
            }
        }
    }
    assert!(
        kept >= 3,
        "only {kept} local tracks kept their global id across the restart"
    );
    assert!(
        lost.len() * 4 <= kept,
        "local tracks that lost their global id to the restart: {lost:?} ({kept} kept)"
    );
    assert_eq!(s["stale_nodes_after"].as_u64(), Some(0));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_hung_stage_is_detected_by_the_watchdog_and_restarted() {
    let _g = serial();
    let dir = temp_dir("hang");
    let runs = dir.join("runs");
    let cfg = write_config(&dir, &config(&runs, 16));
    let child = spawn_launcher(&["run", cfg.to_str().unwrap()]);
    let run_dir = find_run_dir(&runs, Duration::from_secs(10)).expect("run folder");
    std::thread::sleep(Duration::from_secs(6));
    let pid = stage_pid(&run_dir, "tracker-0", Duration::from_secs(5)).expect("tracker-0 runs");
    kill(pid, libc::SIGSTOP);
    let new = wait_new_pid(&run_dir, "tracker-0", pid, Duration::from_secs(5));
    // Let the stopped process go (it was killed already when the watchdog fired).
    kill(pid, libc::SIGCONT);
    assert!(new.is_some(), "the hung tracker was not replaced");
    succeeded(child.wait_with_output().unwrap());
    let ev = events(&run_dir);
    let hung: Vec<_> = ev.iter().filter(|e| e["event"] == "stage_hung").collect();
    assert!(hung.iter().any(|e| e["stage"] == "tracker-0"), "{hung:?}");
    let s = read_summary(&run_dir);
    assert!(restarts(&s, "tracker-0") >= 1);
    // Camera 1 kept running meanwhile.
    assert!(s["cameras"][1]["frames_processed"].as_u64().unwrap() > 300);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn killing_the_launcher_stops_every_stage() {
    let _g = serial();
    let dir = temp_dir("kill-launcher");
    let runs = dir.join("runs");
    let cfg = write_config(&dir, &config(&runs, 60));
    let mut child = spawn_launcher(&["run", cfg.to_str().unwrap()]);
    let run_dir = find_run_dir(&runs, Duration::from_secs(10)).expect("run folder");
    let mut pids = Vec::new();
    for stage in [
        "capture-0",
        "capture-1",
        "tracker-0",
        "tracker-1",
        "matcher",
        "monitor",
        "classifier",
    ] {
        pids.push(stage_pid(&run_dir, stage, Duration::from_secs(10)).expect("stage runs"));
    }
    // The script execs the supervisor: the child is the launcher itself.
    kill(child.id(), libc::SIGKILL);
    let _ = child.wait();
    let t0 = Instant::now();
    while pids.iter().any(|p| process_alive(*p)) && t0.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(50));
    }
    let orphans: Vec<u32> = pids.iter().copied().filter(|p| process_alive(*p)).collect();
    assert!(
        orphans.is_empty(),
        "stages outlived the launcher: {orphans:?}"
    );
    // The next start cleans up what the dead run left and runs normally.
    let runs2 = dir.join("runs2");
    let cfg2 = write_config(&dir, &config(&runs2, 4));
    let out = run_launcher(&["run", cfg2.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = read_summary(&find_run_dir(&runs2, Duration::from_secs(1)).unwrap());
    assert_eq!(s["stale_nodes_after"].as_u64(), Some(0));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_lost_stream_is_reopened_and_a_stalled_one_is_restarted_by_the_watchdog() {
    if !have_ffmpeg() {
        panic!("ffmpeg is required (./launch/skywatch setup installs it)");
    }
    let _g = serial();
    let dir = temp_dir("stream-loss");
    let video = dir.join("clip.mp4");
    let st = std::process::Command::new("ffmpeg")
        .args([
            "-loglevel",
            "error",
            "-y",
            "-f",
            "lavfi",
            "-i",
            "testsrc=size=320x240:rate=30",
            "-t",
            "20",
        ])
        .args(["-c:v", "libx264", "-pix_fmt", "yuv420p"])
        .arg(&video)
        .status()
        .unwrap();
    assert!(st.success());
    let runs = dir.join("runs");
    let cfg = write_config(
        &dir,
        &format!(
            r#"
[pipeline]
name = "stream"
seconds = 14
runs_dir = "{}"

[capture]
reopen_backoff_ms = 200

[[camera]]
id = 0
source = "video"
path = "{}"
pace = "source"
reopen = true
"#,
            runs.display(),
            video.display()
        ),
    );
    let child = spawn_launcher(&["run", cfg.to_str().unwrap()]);
    let run_dir = find_run_dir(&runs, Duration::from_secs(10)).expect("run folder");
    let cap = stage_pid(&run_dir, "capture-0", Duration::from_secs(10)).expect("capture runs");
    std::thread::sleep(Duration::from_secs(3));
    // The stream ends abruptly: the capture reopens it by itself.
    let ff = children_of(cap);
    assert_eq!(ff.len(), 1, "one ffmpeg child expected: {ff:?}");
    kill(ff[0], libc::SIGKILL);
    std::thread::sleep(Duration::from_secs(3));
    assert!(
        stage_counter(&run_dir, "capture-0", "reopens") >= 1,
        "stream was not reopened"
    );
    assert_eq!(
        stage_pid(&run_dir, "capture-0", Duration::from_secs(1)),
        Some(cap),
        "capture restarted instead of reopening"
    );
    // The stream stalls (its ffmpeg stops delivering): the watchdog restarts the capture.
    let ff = children_of(cap);
    assert_eq!(ff.len(), 1);
    kill(ff[0], libc::SIGSTOP);
    let new = wait_new_pid(&run_dir, "capture-0", cap, Duration::from_secs(5));
    assert!(new.is_some(), "stalled capture was not replaced");
    std::thread::sleep(Duration::from_millis(500));
    // The stopped ffmpeg died with its capture.
    assert!(
        !process_alive(ff[0])
            || std::fs::read_to_string(format!("/proc/{}/stat", ff[0]))
                .map(|s| s.contains(") Z"))
                .unwrap_or(true)
    );
    succeeded(child.wait_with_output().unwrap());
    let ev = events(&run_dir);
    assert!(ev
        .iter()
        .any(|e| e["event"] == "stage_hung" && e["stage"] == "capture-0"));
    // The tracker reset on the discontinuities instead of tracking across them.
    assert!(stage_counter(&run_dir, "tracker-0", "resets") >= 1);
    let s = read_summary(&run_dir);
    assert!(s["cameras"][0]["frames_processed"].as_u64().unwrap() > 200);
    let _ = std::fs::remove_dir_all(&dir);
}
