//! End-to-end runs of the file sources (image folder, video through ffmpeg) in
//! lossless mode, including broken inputs.

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use skywatch_e2e::*;

const W: u32 = 320;
const H: u32 = 240;
const FRAMES: u32 = 60;

/// A dark 6x6 square crossing a gray sky, 3 px per frame.
fn write_frames(dir: &Path) {
    std::fs::create_dir_all(dir).unwrap();
    for f in 0..FRAMES {
        let mut img = image::GrayImage::from_pixel(W, H, image::Luma([160]));
        let x0 = 20 + 3 * f;
        for y in 100..106 {
            for x in x0..x0 + 6 {
                img.put_pixel(x, y, image::Luma([40]));
            }
        }
        img.save(dir.join(format!("frame{f:04}.png"))).unwrap();
    }
}

fn file_config(runs: &Path, source: &str, path: &Path) -> String {
    format!(
        r#"
[pipeline]
name = "e2e"
seconds = 0
lossless = true
runs_dir = "{}"

[detector]
dilate_iterations = 4

# The fixtures' square and ball are drawn shapes, not footage the model knows,
# and their runs are a few seconds: the seed-001 tracker, no model checks.
# The square's frames are noiseless and plain but for it: the motion estimate
# would take the square's motion for the camera's.
[tracker]
confirm_hits = 3

[tracker_stage]
motion_compensation = false

[tracker_stage.sky_search]
every_frames = 0

[[camera]]
id = 0
source = "{source}"
path = "{}"
pace = "fast"
"#,
        runs.display(),
        path.display()
    )
}

/// Runs the configuration `text` to its end; its run folder and summary.
fn run_to_end(dir: &Path, text: &str, runs: &Path) -> (std::path::PathBuf, serde_json::Value) {
    let cfg = write_config(dir, text);
    let out = run_launcher(&["run", cfg.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run_dir = find_run_dir(runs, Duration::from_secs(1)).unwrap();
    let s = read_summary(&run_dir);
    (run_dir, s)
}

fn longest_track_len(run_dir: &Path) -> usize {
    let res = skywatch_eval::read_mot(&run_dir.join("mot/cam0.txt"), false).unwrap();
    let mut counts = std::collections::HashMap::new();
    for r in &res {
        *counts.entry(r.id).or_insert(0usize) += 1;
    }
    counts.values().copied().max().unwrap_or(0)
}

#[test]
fn image_folder_runs_losslessly_and_the_moving_square_is_tracked() {
    let _g = serial();
    let dir = temp_dir("images");
    let frames = dir.join("frames");
    write_frames(&frames);
    // A broken file in the folder is skipped with its name logged.
    std::fs::write(frames.join("frame0030b.png"), b"garbage").unwrap();
    let runs = dir.join("runs");
    let (run_dir, s) = run_to_end(&dir, &file_config(&runs, "images", &frames), &runs);
    let c = &s["cameras"][0];
    assert_eq!(c["frames_published"].as_u64(), Some(FRAMES as u64), "{c}");
    assert_eq!(c["frames_processed"].as_u64(), Some(FRAMES as u64), "{c}");
    // The broken file is the one frame missing from the sequence.
    assert_eq!(c["frames_dropped"].as_u64(), Some(1), "{c}");
    // Every frame but the first few (no previous frame, confirmation) has a box.
    assert!(longest_track_len(&run_dir) >= FRAMES as usize - 6);
    let log = std::fs::read_to_string(run_dir.join("logs/capture-0.log")).unwrap();
    assert!(log.contains("frame0030b.png"), "{log}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The frames of `write_frames` in `frames` as an H.264 clip at `fps`.
fn encode_clip(frames: &Path, fps: u32, video: &Path) {
    let st = Command::new("ffmpeg")
        .args([
            "-loglevel",
            "error",
            "-y",
            "-framerate",
            &fps.to_string(),
            "-i",
        ])
        .arg(frames.join("frame%04d.png"))
        .args(["-c:v", "libx264", "-pix_fmt", "yuv420p", "-g", "10"])
        .arg(video)
        .status()
        .unwrap();
    assert!(st.success());
}

#[test]
fn a_video_read_at_its_own_pace_is_stamped_when_each_frame_arrives_not_when_the_read_began() {
    if !have_ffmpeg() {
        panic!("ffmpeg is required (./launch/skywatch setup installs it)");
    }
    let _g = serial();
    let dir = temp_dir("paced");
    let frames = dir.join("frames");
    write_frames(&frames);
    // 10 fps: each read waits up to 100 ms for ffmpeg's next frame.
    let video = dir.join("clip.mp4");
    encode_clip(&frames, 10, &video);
    let runs = dir.join("runs");
    let text = file_config(&runs, "video", &video)
        .replace("lossless = true", "lossless = false")
        .replace("pace = \"fast\"", "pace = \"source\"");
    let (_, s) = run_to_end(&dir, &text, &runs);
    assert_eq!(
        s["cameras"][0]["frames_processed"].as_u64(),
        Some(FRAMES as u64),
        "{}",
        s["cameras"][0]
    );
    // Stamped before the read, a frame would be ~100 ms old when tracked (the
    // wait for ffmpeg); stamped on arrival it is as old as the processing.
    let lat = &s["latency_ms"]["capture_to_tracks"];
    let (p50, p99) = (lat["p50"].as_f64().unwrap(), lat["p99"].as_f64().unwrap());
    assert!(p50 < 20.0 && p99 < 50.0, "capture -> tracks {lat}");
    // The capture's own work excludes the wait too.
    let write = &s["latency_ms"]["capture_write"];
    assert!(
        write["p50"].as_f64().unwrap() < 20.0,
        "capture_write {write}"
    );
    assert!(s["budget_ok"].as_bool().unwrap(), "{}", s["budget_ms"]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn truncated_video_ends_the_camera_cleanly_after_the_frames_it_holds() {
    if !have_ffmpeg() {
        panic!("ffmpeg is required (./launch/skywatch setup installs it)");
    }
    let _g = serial();
    let dir = temp_dir("video");
    let frames = dir.join("frames");
    write_frames(&frames);
    let video = dir.join("clip.mp4");
    encode_clip(&frames, 30, &video);
    let runs = dir.join("runs");
    let (run_dir, s) = run_to_end(&dir, &file_config(&runs, "video", &video), &runs);
    assert_eq!(
        s["cameras"][0]["frames_processed"].as_u64(),
        Some(FRAMES as u64)
    );
    assert!(longest_track_len(&run_dir) >= FRAMES as usize - 6);

    // Cut the file in half: the camera ends after what could be decoded.
    let bytes = std::fs::read(&video).unwrap();
    let cut = dir.join("cut.mp4");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let runs2 = dir.join("runs2");
    let (_, s) = run_to_end(&dir, &file_config(&runs2, "video", &cut), &runs2);
    let p = s["cameras"][0]["frames_processed"].as_u64().unwrap();
    assert!(p < FRAMES as u64, "{p}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn eval_mot_scores_hand_made_files() {
    let dir = temp_dir("eval-mot");
    let gt = dir.join("gt.txt");
    let res = dir.join("res.txt");
    std::fs::write(&gt, "1,1,0,0,10,10,1,3,1\n2,1,0,0,10,10,1,3,1\n").unwrap();
    std::fs::write(&res, "1,7,0,0,10,10,1,-1,-1,-1\n").unwrap();
    let v = launcher_json(&[
        "eval",
        "mot",
        "--gt",
        gt.to_str().unwrap(),
        "--res",
        res.to_str().unwrap(),
        "--json",
    ]);
    // One of two GT boxes found: MOTA 0.5, IDF1 = 2*1/(2+1).
    assert!((v["mota"].as_f64().unwrap() - 0.5).abs() < 1e-9);
    assert!((v["idf1"].as_f64().unwrap() - 2.0 / 3.0).abs() < 1e-9);
    std::fs::write(&res, "1,7,0,zero,10,10\n").unwrap();
    let out = run_launcher(&[
        "eval",
        "mot",
        "--gt",
        gt.to_str().unwrap(),
        "--res",
        res.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("res.txt:1"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// A 14-s pipeline reading one RTSP camera at `url` (reopened with short
/// back-off), runs into `runs`.
fn rtsp_config(dir: &Path, name: &str, url: &str, runs: &Path) -> std::path::PathBuf {
    write_config(
        dir,
        &format!(
            r#"
[pipeline]
name = "{name}"
seconds = 14
runs_dir = "{}"

[capture]
reopen_backoff_ms = 200
reopen_backoff_max_ms = 800

[detector]
dilate_iterations = 4

# The fixtures' square and ball are drawn shapes, not footage the model knows,
# and their runs are a few seconds: the seed-001 tracker, no model checks.
[tracker]
confirm_hits = 3

[tracker_stage.sky_search]
every_frames = 0

[[camera]]
id = 0
source = "video"
path = "{url}"
reopen = true
"#,
            runs.display()
        ),
    )
}

/// How many capture-0 processes wrote counters in the run (1: never restarted).
fn capture_instances(run_dir: &Path) -> usize {
    std::fs::read_dir(run_dir.join("stats"))
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with("capture-0."))
        .count()
}

#[test]
fn an_rtsp_camera_is_read_live_and_reconnected_when_its_server_comes_back() {
    let _g = serial();
    let dir = temp_dir("rtsp");
    let port = free_port();
    let url = format!("rtsp://127.0.0.1:{port}/cam");
    let mut server = start_rtsp_server(port, None);
    let runs = dir.join("runs");
    let cfg = rtsp_config(&dir, "rtsp", &url, &runs);
    let child = spawn_launcher(&["run", cfg.to_str().unwrap()]);
    let run_dir = find_run_dir(&runs, Duration::from_secs(10)).expect("run folder");
    stage_pid(&run_dir, "capture-0", Duration::from_secs(10)).expect("capture runs");
    std::thread::sleep(Duration::from_secs(4));
    // The camera goes away (server killed) and comes back 1.5 s later.
    let _ = server.kill();
    let _ = server.wait();
    std::thread::sleep(Duration::from_millis(1500));
    let mut server = start_rtsp_server(port, None);
    let out = child.wait_with_output().unwrap();
    let _ = server.kill();
    let _ = server.wait();
    succeeded(out);
    assert!(
        stage_counter(&run_dir, "capture-0", "reopens") >= 1,
        "the stream was not reopened"
    );
    // One capture process did it all: never restarted.
    let instances = capture_instances(&run_dir);
    assert_eq!(
        instances, 1,
        "the capture was restarted instead of reconnecting"
    );
    let events = std::fs::read_to_string(run_dir.join("events.jsonl")).unwrap();
    assert!(!events.contains("stage_died"), "{events}");
    let s = read_summary(&run_dir);
    let cam = &s["cameras"][0];
    let processed = cam["frames_processed"].as_u64().unwrap();
    assert!(processed > 250, "only {processed} frames processed");
    assert_eq!(cam["bad_frames"].as_u64(), Some(0));
    // The tracker reset on the gap, and the moving ball was tracked on both sides.
    assert!(stage_counter(&run_dir, "tracker-0", "resets") >= 1);
    assert!(longest_track_len(&run_dir) > 60, "the ball was not tracked");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_rtsp_camera_that_is_down_when_the_pipeline_starts_is_waited_for_and_read_once_it_answers() {
    let _g = serial();
    let dir = temp_dir("rtsp-late");
    let port = free_port();
    let runs = dir.join("runs");
    let cfg = rtsp_config(
        &dir,
        "rtsp-late",
        &format!("rtsp://127.0.0.1:{port}/cam"),
        &runs,
    );
    let child = spawn_launcher(&["run", cfg.to_str().unwrap()]);
    let run_dir = find_run_dir(&runs, Duration::from_secs(10)).expect("run folder");
    stage_pid(&run_dir, "capture-0", Duration::from_secs(10)).expect("capture runs");
    // The camera comes up 3 s after the pipeline (a camera still booting).
    std::thread::sleep(Duration::from_secs(3));
    let mut server = start_rtsp_server(port, None);
    let out = child.wait_with_output().unwrap();
    let _ = server.kill();
    let _ = server.wait();
    succeeded(out);
    assert!(
        stage_counter(&run_dir, "capture-0", "source_open_failures") >= 1,
        "the camera was never found down"
    );
    let instances = capture_instances(&run_dir);
    assert_eq!(instances, 1, "the capture was restarted instead of waiting");
    let events = std::fs::read_to_string(run_dir.join("events.jsonl")).unwrap();
    assert!(
        !events.contains("stage_died") && !events.contains("stage_hung"),
        "{events}"
    );
    let s = read_summary(&run_dir);
    let processed = s["cameras"][0]["frames_processed"].as_u64().unwrap();
    assert!(processed > 150, "only {processed} frames processed");
    assert!(longest_track_len(&run_dir) > 60, "the ball was not tracked");
    let _ = std::fs::remove_dir_all(&dir);
}

/// An H.264 transport stream of `seconds` at `w`x`h`, 30 fps, with a dark box
/// crossing a gray sky.
fn ts_segment(path: &Path, w: u32, h: u32, seconds: u32) {
    let st = Command::new("ffmpeg")
        .args(["-loglevel", "error", "-y", "-f", "lavfi", "-i"])
        .arg(format!(
            "color=c=0xa0a0a0:s={w}x{h}:r=30:d={seconds}[bg];color=c=0x282828:s=8x8:r=30:d={seconds}[b];[bg][b]overlay=x=40+4*n:y={}",
            h / 2 - 4
        ))
        .args(["-c:v", "libx264", "-pix_fmt", "yuv420p", "-g", "30", "-f", "mpegts"])
        .arg(path)
        .status()
        .unwrap();
    assert!(st.success(), "ffmpeg could not write {}", path.display());
}

#[test]
fn a_camera_whose_stream_changes_resolution_is_read_on_at_the_new_size_and_only_its_tracker_resets()
{
    if !have_ffmpeg() {
        panic!("ffmpeg is required (./launch/skywatch setup installs it)");
    }
    let _g = serial();
    let dir = temp_dir("reformat");
    // A live camera: 720p, then 1080p (a firmware update), then 720p again,
    // 4 s each.
    let mut segs = Vec::new();
    for (i, (w, h)) in [(1280, 720), (1920, 1080), (1280, 720)]
        .into_iter()
        .enumerate()
    {
        let seg = dir.join(format!("seg{i}.ts"));
        ts_segment(&seg, w, h, 4);
        segs.push(seg);
    }
    let port = free_port();
    let mut server = Command::new("/usr/bin/python3")
        .arg(repo_root().join("tests/tools/live_ts_server.py"))
        .args([port.to_string(), "4".to_string()])
        .args(&segs)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("the live camera server starts");
    {
        use std::io::BufRead;
        let mut line = String::new();
        std::io::BufReader::new(server.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        assert_eq!(line.trim(), "ready");
    }
    let frames = dir.join("frames");
    write_frames(&frames);
    let runs = dir.join("runs");
    let cfg = format!(
        "[pipeline]\nname = \"reformat\"\nseconds = 14\nruns_dir = \"{}\"\n\n[detector]\ndilate_iterations = 4\n\n[classifier]\nenabled = false\n\n[[camera]]\nid = 0\nsource = \"video\"\npath = \"http://127.0.0.1:{port}/live.ts\"\nreopen = true\n\n[[camera]]\nid = 1\nsource = \"images\"\npath = \"{}\"\npace = \"source\"\nfps = 5\n",
        runs.display(),
        frames.display()
    );
    let cfg = write_config(&dir, &cfg);
    let out = run_launcher(&["run", cfg.to_str().unwrap()]);
    let _ = server.kill();
    let _ = server.wait();
    let (run_dir, s) = finished_run(out, &runs);
    for p in s["processes"].as_array().unwrap() {
        assert_eq!(p["restarts"], 0, "{} restarted", p["name"]);
    }
    assert_eq!(stage_counter(&run_dir, "capture-0", "format_changes"), 2);
    let processed = s["cameras"][0]["frames_processed"].as_u64().unwrap();
    assert!(processed > 240, "{processed} of 360 frames");
    assert!(stage_counter(&run_dir, "tracker-0", "resets") >= 2);
    // The other camera never noticed.
    assert_eq!(
        s["cameras"][1]["frames_processed"].as_u64(),
        Some(FRAMES as u64)
    );
    assert_eq!(s["cameras"][1]["frames_dropped"].as_u64(), Some(0));
    assert_eq!(stage_counter(&run_dir, "tracker-1", "resets"), 0);
    let changes: Vec<serde_json::Value> = std::fs::read_to_string(run_dir.join("events.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|e| e["event"] == "camera_format_changed")
        .collect();
    assert_eq!(changes.len(), 2, "{changes:?}");
    assert_eq!(changes[0]["camera"], 0);
    assert_eq!(changes[0]["to"], serde_json::json!([1920, 1080]));
    assert_eq!(changes[1]["to"], serde_json::json!([1280, 720]));
    // Results of the 1080p part are in its own pixels: the box crosses at y = 540.
    let first_1080 = changes[0]["frame"].as_u64().unwrap();
    let last_1080 = changes[1]["frame"].as_u64().unwrap();
    let rows = skywatch_eval::read_mot(&run_dir.join("mot/cam0.txt"), false).unwrap();
    let mid: Vec<_> = rows
        .iter()
        .filter(|r| r.frame >= first_1080 && r.frame < last_1080)
        .collect();
    assert!(!mid.is_empty(), "no result in the 1080p part");
    assert!(
        mid.iter().all(|r| (r.y + r.h / 2.0 - 540.0).abs() < 12.0),
        "{:?}",
        &mid[..mid.len().min(5)]
    );
    let _ = std::fs::remove_dir_all(&dir);
}
