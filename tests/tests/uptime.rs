//! What a box left alone for weeks meets: the disk fills and empties, the power
//! goes in the middle of a write, the runs folder grows. Each case ends with
//! every camera tracking and every output file parseable.
//!
//! The full-disk test mounts a small tmpfs and needs root (CI runs as root).

use std::collections::HashSet;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use skywatch_e2e::*;

/// A tmpfs of `mb` MB mounted at `dir`, unmounted on drop.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(dir: &Path, mb: u32) -> Self {
        std::fs::create_dir_all(dir).unwrap();
        let ok = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={mb}m"), "tmpfs"])
            .arg(dir)
            .status()
            .is_ok_and(|s| s.success());
        assert!(
            ok,
            "mounting a {mb} MB tmpfs at {} failed: this test needs root",
            dir.display()
        );
        Self(dir.to_path_buf())
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount")
            .arg("-l")
            .arg(&self.0)
            .status();
    }
}

/// One HTTP GET on loopback: the body.
fn get(port: u16, path: &str) -> String {
    let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).expect("metrics listens");
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    write!(s, "GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n").unwrap();
    let mut text = String::new();
    let _ = s.read_to_string(&mut text);
    text.split_once("\r\n\r\n")
        .map(|(_, b)| b.to_string())
        .unwrap_or_default()
}

fn sample(text: &str, series: &str) -> Option<f64> {
    text.lines()
        .find_map(|l| l.strip_prefix(series)?.trim().parse().ok())
}

/// Every file under `dir`.
fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let p = e.path();
        if p.is_symlink() {
            continue;
        }
        if p.is_dir() {
            out.extend(files_under(&p));
        } else {
            out.push(p);
        }
    }
    out
}

/// Checks that every output file of a run folder parses: JSON lines, JSON
/// documents, MOT rows, track records; no temporary file is left. Returns the
/// number of lines checked.
fn assert_every_output_parses(run: &Path) -> usize {
    let mut lines = 0;
    for p in files_under(run) {
        let name = p.file_name().unwrap().to_string_lossy().to_string();
        let rel = p.strip_prefix(run).unwrap().display().to_string();
        assert!(!name.contains(".tmp"), "temporary file left: {rel}");
        let ext = p.extension().and_then(|e| e.to_str()).unwrap_or("");
        let text = || std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{rel}: {e}"));
        match ext {
            "jsonl" => {
                let t = text();
                assert!(
                    t.is_empty() || t.ends_with('\n'),
                    "{rel} ends inside a line"
                );
                for (i, l) in t.lines().enumerate() {
                    serde_json::from_str::<serde_json::Value>(l)
                        .unwrap_or_else(|e| panic!("{rel}:{}: {e}: {l}", i + 1));
                    lines += 1;
                }
            }
            "json" => {
                let t = text();
                // An empty counters file is a heartbeat (a disk full from the start).
                if !(t.is_empty() && rel.starts_with("stats/")) {
                    serde_json::from_str::<serde_json::Value>(&t)
                        .unwrap_or_else(|e| panic!("{rel}: {e}"));
                }
            }
            "txt" if rel.starts_with("mot") => {
                let t = text();
                assert!(
                    t.is_empty() || t.ends_with('\n'),
                    "{rel} ends inside a line"
                );
                for (i, l) in t.lines().enumerate() {
                    let f: Vec<&str> = l.split(',').collect();
                    assert_eq!(f.len(), 10, "{rel}:{}: {l}", i + 1);
                    assert!(
                        f.iter().all(|x| x.parse::<f64>().is_ok()),
                        "{rel}:{}: {l}",
                        i + 1
                    );
                    lines += 1;
                }
            }
            "csv" if rel.starts_with("tracks") => {
                let t = text();
                assert!(
                    t.is_empty() || t.ends_with('\n'),
                    "{rel} ends inside a line"
                );
                for (i, l) in t.lines().enumerate() {
                    if l == skywatch_contract::TRACK_RECORD_HEADER {
                        continue;
                    }
                    skywatch_contract::parse_track_record(l)
                        .unwrap_or_else(|e| panic!("{rel}:{}: {e}", i + 1));
                    lines += 1;
                }
            }
            _ => {}
        }
    }
    lines
}

/// Fills the filesystem of `dir` with `dir/fill` until it takes no more.
fn fill_disk(dir: &Path) {
    let mut f = std::fs::File::create(dir.join("fill")).unwrap();
    let block = vec![0xA5u8; 1 << 20];
    while f.write_all(&block).is_ok() {}
    let small = vec![0u8; 512];
    while f.write_all(&small).is_ok() {}
}

#[test]
fn a_disk_that_fills_mid_run_costs_file_lines_only_and_files_resume_when_space_returns() {
    let _g = serial();
    let dir = temp_dir("disk-full");
    let disk = dir.join("disk");
    let _fs = Tmpfs::mount(&disk, 48);
    let runs = disk.join("runs");
    let port = free_port();
    let cfg = write_config(
        &dir,
        &synthetic_config(
            "diskfull",
            26,
            2,
            &runs,
            &format!(
                "[classifier]\nenabled = false\n\n[metrics]\nenabled = true\nlisten = \"127.0.0.1:{port}\"\n"
            ),
        )
        .replace("[scene]", "record_tracks = true\n\n[scene]"),
    );
    let child = spawn_launcher(&["run", cfg.to_str().unwrap()]);
    let run = find_run_dir(&runs, Duration::from_secs(10)).expect("run folder");
    stage_pid(&run, "metrics", Duration::from_secs(15)).expect("metrics runs");
    stage_pid(&run, "capture-1", Duration::from_secs(15)).expect("capture runs");
    std::thread::sleep(Duration::from_secs(5));

    fill_disk(&disk);
    let mot = run.join("mot").join("cam0.txt");
    // While the disk is full: tracking and the metrics go on.
    std::thread::sleep(Duration::from_secs(2));
    let tracked = "skywatch_latency_seconds_count{stage=\"tracker\",camera=\"cam0\",camera_id=\"0\",metric=\"capture_to_tracks\"}";
    let a = sample(&get(port, "/metrics"), tracked).expect("tracker latency served");
    std::thread::sleep(Duration::from_secs(3));
    let b = sample(&get(port, "/metrics"), tracked).expect("tracker latency served");
    assert!(
        b > a + 60.0,
        "frames tracked while the disk was full did not show: {a} then {b}"
    );
    let size_full = std::fs::metadata(&mot).unwrap().len();
    std::thread::sleep(Duration::from_secs(2));
    assert_eq!(
        std::fs::metadata(&mot).unwrap().len(),
        size_full,
        "the result file grew on a full disk"
    );

    // Space returns: the held lines and the new ones are written within a second.
    std::fs::remove_file(disk.join("fill")).unwrap();
    let freed = Instant::now();
    while std::fs::metadata(&mot).unwrap().len() == size_full
        && freed.elapsed() < Duration::from_secs(5)
    {
        std::thread::sleep(Duration::from_millis(10));
    }
    let resumed = freed.elapsed();
    assert!(
        resumed < Duration::from_secs(1),
        "results resumed {resumed:?} after space returned"
    );

    let out = child.wait_with_output().unwrap();
    let out = succeeded(out);
    let s = read_summary(&run);
    for p in s["processes"].as_array().unwrap() {
        assert_eq!(
            p["restarts"], 0,
            "{} restarted on the full disk: {s}",
            p["name"]
        );
    }
    for c in s["cameras"].as_array().unwrap() {
        let (published, processed) = (
            c["frames_published"].as_u64().unwrap(),
            c["frames_processed"].as_u64().unwrap(),
        );
        assert_eq!(c["frames_dropped"], 0, "frames dropped: {c}");
        assert!(published > 600, "{c}");
        assert!(
            processed + 2 >= published,
            "frames lost on the tracking path: {c}"
        );
    }
    let nw = &s["not_written"];
    assert!(nw["file_writes_failed"].as_u64().unwrap() > 0, "{nw}");
    // Seven seconds of results fit what a file holds while it cannot write:
    // none is lost, and the track records have no hole.
    assert_eq!(nw["file_lines_lost"], 0, "{nw}");
    let mut seqs: Vec<u64> = std::fs::read_to_string(run.join("tracks").join("cam0.csv"))
        .unwrap()
        .lines()
        .filter_map(|l| skywatch_contract::parse_track_record(l).ok())
        .map(|r| r.sequence)
        .collect();
    seqs.dedup();
    let gap = seqs
        .windows(2)
        .map(|w| w[1].saturating_sub(w[0]))
        .max()
        .unwrap();
    assert!(gap <= 30, "a hole of {gap} frames in the track records");
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(table.contains("not written"), "{table}");
    let lines = assert_every_output_parses(&run);
    assert!(lines > 1000, "{lines} lines");
    eprintln!("disk full for 7 s: results resumed {resumed:?} after space returned; not written: {nw}; {lines} lines parsed");
    // The last results are there: the monitor wrote to the end.
    let last_frame: u64 = std::fs::read_to_string(&mot)
        .unwrap()
        .lines()
        .filter_map(|l| l.split(',').next()?.parse().ok())
        .max()
        .unwrap();
    assert!(
        last_frame + 60 > s["cameras"][0]["frames_published"].as_u64().unwrap(),
        "last result frame {last_frame}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Global ids of a run (its MOT files with global ids).
fn global_ids(run: &Path) -> HashSet<u64> {
    let mut ids = HashSet::new();
    for p in files_under(&run.join("mot_global")) {
        for l in std::fs::read_to_string(p).unwrap().lines() {
            if let Some(id) = l.split(',').nth(1).and_then(|x| x.parse().ok()) {
                ids.insert(id);
            }
        }
    }
    ids
}

/// Run folders of `runs`, oldest first.
fn run_folders(runs: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(runs)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.is_dir() && !p.is_symlink())
        .collect();
    v.sort_by_key(|p| {
        std::fs::read_to_string(p.join("state/run.json"))
            .ok()
            .and_then(|t| {
                serde_json::from_str::<serde_json::Value>(&t).ok()?["run_number"].as_u64()
            })
    });
    v
}

#[test]
fn power_cuts_at_random_moments_leave_parseable_files_clean_starts_and_distinct_global_ids() {
    let _g = serial();
    let cuts: u64 = std::env::var("SKYWATCH_POWER_CUTS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(8);
    let dir = temp_dir("power-cut");
    let runs = dir.join("runs");
    let port = free_port();
    let cfg = write_config(
        &dir,
        &synthetic_config(
            "powercut",
            3600,
            2,
            &runs,
            &format!(
                "[classifier]\nenabled = false\n\n[metrics]\nenabled = true\nlisten = \"127.0.0.1:{port}\"\n"
            ),
        )
        .replace("[scene]", "record_tracks = true\n\n[scene]"),
    );
    let mut rng = 0x9E37_79B9_7F4A_7C15u64;
    let mut startup_failures = Vec::new();
    for cut in 0..cuts {
        let before: HashSet<PathBuf> = run_folders_or_none(&runs);
        let mut child = spawn_launcher(&["run", cfg.to_str().unwrap()]);
        let t0 = Instant::now();
        let mut run = None;
        while run.is_none() && t0.elapsed() < Duration::from_secs(15) {
            run = run_folders_or_none(&runs)
                .difference(&before)
                .next()
                .cloned();
            std::thread::sleep(Duration::from_millis(20));
        }
        let run = run.expect("a new run folder");
        // Cut anywhere from the middle of the start-up to well into the run.
        rng = rng
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let wait_ms = 300 + (rng >> 33) % 4500;
        std::thread::sleep(Duration::from_millis(wait_ms));
        if wait_ms > 3500 && stage_pid(&run, "monitor", Duration::from_millis(10)).is_none() {
            startup_failures.push(format!("cut {cut}: no monitor after {wait_ms} ms"));
        }
        // Power cut: the launcher and every stage at once.
        let tree = process_tree(child.id());
        for p in &tree {
            kill(*p, libc::SIGKILL);
        }
        let _ = child.wait();
        let t = Instant::now();
        while tree.iter().any(|p| process_alive(*p)) && t.elapsed() < Duration::from_secs(5) {
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    // The box comes back: a normal run starts clean and repairs what was cut.
    let before = run_folders_or_none(&runs);
    let cfg_final = write_config(
        &dir,
        &std::fs::read_to_string(&cfg)
            .unwrap()
            .replace("seconds = 3600", "seconds = 6"),
    );
    let out = run_launcher(&["run", cfg_final.to_str().unwrap()]);
    succeeded(out);
    let last = run_folders_or_none(&runs)
        .difference(&before)
        .next()
        .cloned()
        .expect("the final run folder");
    let s = read_summary(&last);
    assert_eq!(s["stale_nodes_after"], 0);
    for p in s["processes"].as_array().unwrap() {
        assert_eq!(p["restarts"], 0, "{}: {s}", p["name"]);
    }
    assert!(
        s["cameras"][0]["frames_processed"].as_u64().unwrap() > 100,
        "the camera is tracking: {}",
        s["cameras"][0]
    );
    assert!(startup_failures.is_empty(), "{startup_failures:?}");
    let folders = run_folders(&runs);
    assert_eq!(folders.len() as u64, cuts + 1);
    let mut seen: HashSet<u64> = HashSet::new();
    let mut lines = 0;
    for f in &folders {
        lines += assert_every_output_parses(f);
        if f != &last {
            assert!(
                f.join("recovered.json").exists(),
                "{} was not recovered",
                f.display()
            );
        }
        let ids = global_ids(f);
        let shared: Vec<&u64> = ids.intersection(&seen).collect();
        assert!(
            shared.is_empty(),
            "{} reuses global ids {shared:?} of an earlier run",
            f.display()
        );
        seen.extend(ids);
    }
    assert!(lines > 0);
    assert!(!seen.is_empty(), "no global ids at all");
    eprintln!(
        "{cuts} power cuts: {} runs, {lines} lines parsed, {} distinct global ids",
        folders.len(),
        seen.len()
    );
    let _ = std::fs::remove_dir_all(&dir);
}

fn run_folders_or_none(runs: &Path) -> HashSet<PathBuf> {
    if !runs.exists() {
        return HashSet::new();
    }
    run_folders(runs).into_iter().collect()
}

/// Bytes of every file under `dir`.
fn bytes_under(dir: &Path) -> u64 {
    files_under(dir)
        .iter()
        .filter_map(|p| std::fs::symlink_metadata(p).ok())
        .map(|m| m.len())
        .sum()
}

/// A finished run folder of `bytes` written `age_days` ago.
fn old_run(runs: &Path, name: &str, bytes: usize, alerts: bool, age_days: f64) -> PathBuf {
    let r = runs.join(name);
    std::fs::create_dir_all(r.join("mot")).unwrap();
    std::fs::write(r.join("config.toml"), "").unwrap();
    std::fs::write(r.join("summary.json"), "{}").unwrap();
    let line = "1,1,10.00,10.00,4.00,4.00,1.000,-1,-1,-1\n";
    std::fs::write(
        r.join("mot").join("cam0.txt"),
        line.repeat(bytes / line.len()),
    )
    .unwrap();
    let ev = if alerts {
        "{\"event\":\"alert\"}\n"
    } else {
        "{\"event\":\"run_started\"}\n"
    };
    std::fs::write(r.join("events.jsonl"), ev).unwrap();
    let t = std::time::SystemTime::now() - Duration::from_secs_f64(age_days * 86_400.0);
    for p in files_under(&r) {
        std::fs::File::options()
            .write(true)
            .open(&p)
            .unwrap()
            .set_modified(t)
            .unwrap();
    }
    r
}

#[test]
fn a_run_writing_far_past_the_retention_cap_keeps_the_runs_folder_under_it_and_alerts_longest() {
    let _g = serial();
    let dir = temp_dir("retention");
    let runs = dir.join("runs");
    let (cap_mb, rotate_mb) = (1.5, 0.1);
    let mut fillers = Vec::new();
    for d in 1..=4 {
        fillers.push(old_run(
            &runs,
            &format!("old-{d}"),
            1_000_000,
            false,
            d as f64,
        ));
    }
    let alerted = old_run(&runs, "old-alert", 200_000, true, 5.0);
    let ancient = old_run(&runs, "ancient", 10_000, false, 20.0);
    let cfg = write_config(
        &dir,
        &synthetic_config(
            "retention",
            20,
            2,
            &runs,
            &format!(
                "[classifier]\nenabled = false\n\n[retention]\nmax_mb = {cap_mb}\nrotate_mb = {rotate_mb}\nevery_s = 0.5\n"
            ),
        )
        .replace("[scene]", "record_tracks = true\n\n[scene]"),
    );
    let mut child = spawn_launcher(&["run", cfg.to_str().unwrap()]);
    let mut peak = 0u64;
    let t0 = Instant::now();
    // The first sweep runs before any stage starts.
    std::thread::sleep(Duration::from_millis(1500));
    while child.try_wait().unwrap().is_none() && t0.elapsed() < Duration::from_secs(60) {
        peak = peak.max(bytes_under(&runs));
        std::thread::sleep(Duration::from_millis(100));
    }
    let out = child.wait_with_output().unwrap();
    succeeded(out);
    // Every sweep leaves the folder within the cap: what the retention events
    // still in the run's event files say.
    let cap = (cap_mb * 1e6) as u64;
    let run = runs.join(std::fs::read_link(runs.join("latest")).expect("runs/latest"));
    let sweeps: Vec<serde_json::Value> = files_under(&run)
        .iter()
        .filter(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("events")
        })
        .flat_map(|p| {
            std::fs::read_to_string(p)
                .unwrap()
                .lines()
                .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
                .filter(|v| v["event"] == "retention")
                .collect::<Vec<_>>()
        })
        .collect();
    assert!(
        !sweeps.is_empty(),
        "no retention event in {}",
        run.display()
    );
    for s in &sweeps {
        assert!(s["bytes_left"].as_u64().unwrap() <= cap, "{s}");
    }
    // Between sweeps the run writes on: sampled every 100 ms, the folder stays
    // near the cap (the bytes one sweep interval writes, on a loaded box up to
    // two rotation units), never near the 6 MB it would reach unswept.
    let limit = ((cap_mb + 2.0 * rotate_mb) * 1e6) as u64;
    assert!(
        peak <= limit,
        "the runs folder reached {peak} bytes, cap {cap} (+ two rotations {limit})"
    );
    assert!(!ancient.exists(), "a run past max_age_days is kept");
    assert!(
        fillers.iter().all(|f| !f.exists()),
        "older runs without alerts are kept"
    );
    assert!(
        alerted.exists(),
        "the run with alerts went before the others"
    );
    let s = read_summary(&run);
    assert!(
        s["retention"]["runs_removed"].as_u64().unwrap() >= 5,
        "{}",
        s["retention"]
    );
    // The run wrote past the cap: its older rotated files went too.
    let written =
        bytes_under(&run) + s["retention"]["bytes_removed"].as_u64().unwrap() - 4_000_000 - 10_000;
    let rotated: Vec<PathBuf> = files_under(&run.join("tracks"))
        .into_iter()
        .filter(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .matches('.')
                .count()
                == 2
        })
        .collect();
    assert!(!rotated.is_empty(), "no rotated track records");
    assert!(
        s["retention"]["files_removed"].as_u64().unwrap() > 0,
        "{}",
        s["retention"]
    );
    assert_every_output_parses(&run);
    eprintln!(
        "retention: cap {cap_mb} MB, rotation {rotate_mb} MB: peak {:.2} MB; {}; this run wrote {:.2} MB",
        peak as f64 / 1e6,
        s["retention"],
        written as f64 / 1e6
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_wall_clock_set_an_hour_forwards_and_back_changes_no_track_and_no_latency_and_is_an_event() {
    let _g = serial();
    let dir = temp_dir("clock-step");
    // The two runs start a few frames apart on the scene's clock-driven time
    // line; without the sky search, no single model look at a different frame
    // decides whether a track is confirmed, so they can be compared.
    let scene = |runs: &Path| {
        synthetic_config(
            "clock",
            16,
            2,
            runs,
            "[classifier]\nenabled = false\n\n[tracker_stage.sky_search]\nevery_frames = 0\n",
        )
        .replace("[scene]", "lossless = true\n\n[scene]")
    };
    // The same scene without a step, for comparison.
    let runs_a = dir.join("steady");
    let cfg_a = write_config(&dir, &scene(&runs_a));
    let (_, steady) = finished_run(run_launcher(&["run", cfg_a.to_str().unwrap()]), &runs_a);
    // With the wall clock set +1 h at about 6 s and back at about 11 s.
    let offset = dir.join("offset");
    std::fs::write(&offset, "0").unwrap();
    let runs_b = dir.join("stepped");
    let cfg_b = write_config(&dir, &scene(&runs_b));
    let child = launcher_command(&["run", cfg_b.to_str().unwrap()])
        .env("SKYWATCH_WALL_OFFSET_FILE", &offset)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let run = find_run_dir(&runs_b, Duration::from_secs(10)).expect("run folder");
    stage_pid(&run, "capture-1", Duration::from_secs(15)).expect("pipeline runs");
    std::thread::sleep(Duration::from_secs(5));
    std::fs::write(&offset, "+3600").unwrap();
    std::thread::sleep(Duration::from_secs(5));
    std::fs::write(&offset, "0").unwrap();
    let (run, stepped) = finished_run(child.wait_with_output().unwrap(), &runs_b);

    assert_eq!(
        stepped["wall_clock_jumps"], 2,
        "{}",
        stepped["wall_clock_jumps"]
    );
    let events: Vec<serde_json::Value> = std::fs::read_to_string(run.join("events.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let jumps: Vec<f64> = events
        .iter()
        .filter(|e| e["event"] == "wall_clock_jumped")
        .map(|e| e["by_s"].as_f64().unwrap())
        .collect();
    assert_eq!(jumps.len(), 2);
    assert!(
        (jumps[0] - 3600.0).abs() < 1.0 && (jumps[1] + 3600.0).abs() < 1.0,
        "{jumps:?}"
    );
    // Wall times follow the clock: events in between carry the hour.
    let started = events[0]["wall_ns"].as_u64().unwrap();
    assert!(
        events.iter().any(|e| e["event"] == "track_confirmed"
            && e["wall_ns"].as_u64().unwrap() > started + 3_500_000_000_000),
        "no event carries the stepped wall time"
    );
    for p in stepped["processes"].as_array().unwrap() {
        assert_eq!(p["restarts"], 0, "{} restarted", p["name"]);
    }
    // Tracks and latencies as without the step.
    for (a, b) in steady["cameras"]
        .as_array()
        .unwrap()
        .iter()
        .zip(stepped["cameras"].as_array().unwrap())
    {
        let (fa, fb) = (a["idf1"].as_f64().unwrap(), b["idf1"].as_f64().unwrap());
        assert!((fa - fb).abs() < 0.05, "IDF1 {fa} steady, {fb} stepped");
        let (sa, sb) = (a["idsw"].as_u64().unwrap(), b["idsw"].as_u64().unwrap());
        assert!(sb <= sa + 1, "identity switches {sa} steady, {sb} stepped");
        assert_eq!(b["frames_dropped"], 0);
    }
    let lat = &stepped["latency_ms"]["capture_to_tracks"];
    assert!(
        lat["max"].as_f64().unwrap() < 100.0,
        "capture to tracks {lat}"
    );
    assert!(stepped["budget_ok"].as_bool().unwrap());
    assert_every_output_parses(&run);
    let _ = std::fs::remove_dir_all(&dir);
}
