//! Helpers of the end-to-end tests: run the launcher (`launch/skywatch`) with the
//! release binaries, find run folders, read summaries.

pub mod webdriver;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// End-to-end runs share two cores: one at a time.
static SERIAL: Mutex<()> = Mutex::new(());

pub fn serial() -> MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

/// The launcher script.
pub fn launcher() -> PathBuf {
    repo_root().join("launch").join("skywatch")
}

/// A fresh temporary folder.
pub fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!(
        "skywatch-e2e-{tag}-{}-{}",
        std::process::id(),
        Instant::now().elapsed().as_nanos()
    ));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The launcher with `args`, set up as the tests run it (release binaries, no build).
pub fn launcher_command(args: &[&str]) -> Command {
    let mut c = Command::new(launcher());
    c.args(args)
        .env("SKYWATCH_SKIP_BUILD", "1")
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null());
    c
}

/// Runs the launcher to completion.
pub fn run_launcher(args: &[&str]) -> Output {
    launcher_command(args).output().expect("launcher starts")
}

/// Runs the launcher to completion, requires success and parses its JSON output.
pub fn launcher_json(args: &[&str]) -> serde_json::Value {
    let out = run_launcher(args);
    assert!(
        out.status.success(),
        "launcher {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("launcher {args:?} printed no JSON: {e}"))
}

/// Starts the launcher in the background.
pub fn spawn_launcher(args: &[&str]) -> Child {
    launcher_command(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("launcher starts")
}

/// The single run folder under `runs_dir` (waits up to `timeout` for it).
pub fn find_run_dir(runs_dir: &Path, timeout: Duration) -> Option<PathBuf> {
    let t0 = Instant::now();
    loop {
        if let Ok(rd) = std::fs::read_dir(runs_dir) {
            for e in rd.flatten() {
                let p = e.path();
                if p.is_dir() && p.file_name().is_some_and(|n| n != "latest") {
                    return Some(p);
                }
            }
        }
        if t0.elapsed() > timeout {
            return None;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Pid of the running instance of `stage` (from its counters file).
pub fn stage_pid(run_dir: &Path, stage: &str, timeout: Duration) -> Option<u32> {
    let t0 = Instant::now();
    loop {
        if let Ok(rd) = std::fs::read_dir(run_dir.join("stats")) {
            for e in rd.flatten() {
                let name = e.file_name().to_string_lossy().to_string();
                if let Some(rest) = name.strip_prefix(&format!("{stage}.")) {
                    if let Some(pid) = rest.strip_suffix(".json").and_then(|p| p.parse().ok()) {
                        if process_alive(pid) {
                            return Some(pid);
                        }
                    }
                }
            }
        }
        if t0.elapsed() > timeout {
            return None;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

pub fn process_alive(pid: u32) -> bool {
    // SAFETY: signal 0 only checks existence.
    unsafe { libc::kill(pid as libc::pid_t, 0) == 0 }
}

pub fn kill(pid: u32, sig: i32) {
    // SAFETY: sending a signal to a pid of our own test run.
    unsafe {
        libc::kill(pid as libc::pid_t, sig);
    }
}

pub fn read_summary(run_dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(run_dir.join("summary.json")).expect("summary.json exists");
    serde_json::from_str(&text).expect("summary.json parses")
}

/// The entry of process `name` in a run summary's `processes`.
pub fn summary_process(summary: &serde_json::Value, name: &str) -> serde_json::Value {
    summary["processes"]
        .as_array()
        .and_then(|ps| ps.iter().find(|p| p["name"] == name))
        .unwrap_or_else(|| panic!("no process {name} in the summary: {summary}"))
        .clone()
}

/// Writes a pipeline configuration into `dir` and returns its path.
pub fn write_config(dir: &Path, text: &str) -> PathBuf {
    let p = dir.join("pipeline.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// Whether `ffmpeg` is available (installed by the launcher's setup).
pub fn have_ffmpeg() -> bool {
    Command::new("ffmpeg")
        .arg("-version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// A synthetic pipeline (D_I = 4 as in the demo) writing into `runs`, with `extra`
/// TOML sections appended.
pub fn synthetic_config(
    name: &str,
    seconds: u32,
    cameras: usize,
    runs: &Path,
    extra: &str,
) -> String {
    format!(
        "[pipeline]\nname = \"{name}\"\nseconds = {seconds}\nruns_dir = \"{}\"\n\n[scene]\ncameras = {cameras}\n\n[detector]\ndilate_iterations = 4\n\n{extra}",
        runs.display()
    )
}

/// Requires a finished launcher to have succeeded (its stderr in the failure).
pub fn succeeded(out: Output) -> Output {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Waits for a launcher run to succeed; returns its run folder and summary.
pub fn finished_run(out: Output, runs: &Path) -> (PathBuf, serde_json::Value) {
    succeeded(out);
    let run_dir = find_run_dir(runs, Duration::from_secs(1)).expect("run folder");
    let s = read_summary(&run_dir);
    (run_dir, s)
}

/// Counter `key` of every instance of `stage` in a run, summed.
pub fn stage_counter(run_dir: &Path, stage: &str, key: &str) -> u64 {
    let mut total = 0;
    let Ok(dir) = std::fs::read_dir(run_dir.join("stats")) else {
        return 0;
    };
    for e in dir.flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        if name.starts_with(&format!("{stage}.")) {
            let Ok(text) = std::fs::read_to_string(e.path()) else {
                continue;
            };
            // Empty: the heartbeat of a stage that could never write its
            // counters (a disk full from the start).
            if text.is_empty() {
                continue;
            }
            let v: serde_json::Value = serde_json::from_str(&text).expect("stats file is JSON");
            total += v["counters"][key].as_u64().unwrap_or(0);
        }
    }
    total
}

/// Counter `key` of the instance of `stage` that ran as `pid` (0 if none).
pub fn instance_counter(run_dir: &Path, stage: &str, pid: u32, key: &str) -> u64 {
    let path = run_dir.join("stats").join(format!("{stage}.{pid}.json"));
    let Ok(text) = std::fs::read_to_string(path) else {
        return 0;
    };
    let v: serde_json::Value = serde_json::from_str(&text).expect("stats file is JSON");
    v["counters"][key].as_u64().unwrap_or(0)
}

/// A TCP port free on loopback right now.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

/// Starts the test RTSP server (GStreamer) serving `rtsp://127.0.0.1:PORT/cam`,
/// asking for `auth` (`user:password`) when given, and waits until it listens.
pub fn start_rtsp_server(port: u16, auth: Option<&str>) -> Child {
    use std::io::BufRead;
    let script = repo_root().join("tests/tools/rtsp_server.py");
    let mut cmd = Command::new("/usr/bin/python3");
    cmd.arg(&script).arg(port.to_string());
    if let Some(a) = auth {
        cmd.arg(a);
    }
    let mut child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("the RTSP server starts (./launch/skywatch test installs GStreamer)");
    let mut line = String::new();
    std::io::BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    assert_eq!(line.trim(), "ready", "RTSP server did not start");
    child
}

/// Pids of the direct children of `pid`.
pub fn children_of(pid: u32) -> Vec<u32> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(p) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        if let Ok(stat) = std::fs::read_to_string(format!("/proc/{p}/stat")) {
            if let Some(rest) = stat.rsplit_once(')') {
                if rest
                    .1
                    .split_whitespace()
                    .nth(1)
                    .and_then(|x| x.parse::<u32>().ok())
                    == Some(pid)
                {
                    out.push(p);
                }
            }
        }
    }
    out
}

/// `pid` and every process below it.
pub fn process_tree(pid: u32) -> Vec<u32> {
    let mut out = vec![pid];
    let mut i = 0;
    while i < out.len() {
        let kids = children_of(out[i]);
        out.extend(kids);
        i += 1;
    }
    out
}
