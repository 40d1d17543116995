//! Edge deployment: the systemd install script, its unit checked by systemd's
//! own verifier and security analysis, and the installed pipeline run the way
//! the unit runs it: the `ExecStartPre=` check, then `ExecStart=` speaking the
//! notification protocol to a socket as systemd's would.

use std::os::unix::net::UnixDatagram;
use std::process::Command;
use std::time::{Duration, Instant};

use skywatch_e2e::*;

#[test]
fn the_systemd_install_gives_a_verified_unit_whose_command_runs_the_pipeline() {
    let _g = serial();
    let dir = temp_dir("systemd");
    let (prefix, etc, state) = (dir.join("opt/skywatch"), dir.join("etc"), dir.join("state"));
    // The unit's StateDirectory= is /var/lib/skywatch; here it is `state`.
    let runs = state.join("runs");
    let cfg = write_config(
        &dir,
        "[pipeline]\nname = \"edge\"\n\n[scene]\ncameras = 2\n",
    );
    let out = Command::new(repo_root().join("launch/systemd/install.sh"))
        .args(["--prefix", prefix.to_str().unwrap()])
        .args(["--etc", etc.to_str().unwrap()])
        .args(["--config", cfg.to_str().unwrap()])
        .arg("--no-enable")
        .output()
        .expect("install.sh runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for b in ["skywatch"]
        .into_iter()
        .chain(skywatch_runtime::STAGE_BINARIES)
    {
        assert!(prefix.join("bin").join(b).exists(), "{b} not installed");
    }
    assert!(etc.join("skywatch/pipeline.toml").exists());
    let unit = etc.join("systemd/system/skywatch.service");
    let text = std::fs::read_to_string(&unit).unwrap();
    for placeholder in ["@PREFIX@", "@ETC@", "@USER@"] {
        assert!(
            !text.contains(placeholder),
            "unfilled {placeholder} in the unit:\n{text}"
        );
    }
    assert!(text.contains("RemoveIPC=no"));
    assert!(text.contains("Type=notify") && text.contains("WatchdogSec="));

    // systemd's verifier: no unknown key, no bad value, the command exists.
    let v = Command::new("systemd-analyze")
        .arg("verify")
        .arg(&unit)
        .output()
        .expect("systemd-analyze runs (./launch/skywatch test installs systemd)");
    let verr = String::from_utf8_lossy(&v.stderr);
    assert!(
        v.status.success() && verr.trim().is_empty(),
        "systemd-analyze verify:\n{verr}"
    );

    // systemd's exposure score of the unit (0 safest .. 10): the hardening
    // must stay in place (the unit without it scores 8.5).
    let sec = Command::new("systemd-analyze")
        .args(["security", "--offline=true"])
        .arg(&unit)
        .output()
        .expect("systemd-analyze security runs");
    let sec_out = String::from_utf8_lossy(&sec.stdout);
    let exposure: f64 = sec_out
        .lines()
        .find_map(|l| l.split("skywatch.service: ").nth(1))
        .and_then(|r| r.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no exposure level in:\n{sec_out}"));
    assert!(exposure <= 2.0, "exposure {exposure}:\n{sec_out}");

    // The unit's commands, in its working folder, with the runs in `state`.
    let command = |key: &str| -> Vec<String> {
        let line = text
            .lines()
            .find_map(|l| l.strip_prefix(key))
            .unwrap_or_else(|| panic!("no {key} in the unit"));
        line.split_whitespace()
            .map(|a| a.replace("/var/lib/skywatch/runs", runs.to_str().unwrap()))
            .collect()
    };
    let workdir = text
        .lines()
        .find_map(|l| l.strip_prefix("WorkingDirectory="))
        .expect("WorkingDirectory");
    let pre = command("ExecStartPre=");
    let check = Command::new(&pre[0])
        .args(&pre[1..])
        .current_dir(workdir)
        .output()
        .expect("the installed check runs");
    let check_out = String::from_utf8_lossy(&check.stdout);
    assert!(check.status.success(), "ExecStartPre failed:\n{check_out}");
    for what in [
        "configuration",
        "stage binaries",
        "runs folder",
        "camera 1",
        "classifier",
    ] {
        assert!(
            check_out
                .lines()
                .any(|l| l.starts_with("ok") && l.contains(what)),
            "{what} not checked:\n{check_out}"
        );
    }

    // The supervisor as a Type=notify service: a socket stands for systemd's.
    let sock_path = dir.join("notify.sock");
    let sock = UnixDatagram::bind(&sock_path).unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let argv = command("ExecStart=");
    let mut child = Command::new(&argv[0])
        .args(&argv[1..])
        .current_dir(workdir)
        .env("RUST_LOG", "warn")
        .env("NOTIFY_SOCKET", &sock_path)
        .env("WATCHDOG_USEC", "1000000")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("the installed supervisor starts");
    let run_dir =
        find_run_dir(&runs, Duration::from_secs(10)).expect("run folder under the state folder");
    // (seconds since start, message, every stage's counters there when it came)
    let mut heard: Vec<(f64, String, bool)> = Vec::new();
    let t0 = Instant::now();
    let mut buf = [0u8; 4096];
    let mut stopped = false;
    while t0.elapsed() < Duration::from_secs(40) {
        if let Ok(n) = sock.recv(&mut buf) {
            let msg = String::from_utf8_lossy(&buf[..n]).to_string();
            let all_up = [
                "monitor",
                "classifier",
                "matcher",
                "tracker-0",
                "tracker-1",
                "capture-0",
                "capture-1",
            ]
            .iter()
            .all(|st| stage_pid(&run_dir, st, Duration::ZERO).is_some());
            heard.push((t0.elapsed().as_secs_f64(), msg.clone(), all_up));
            if msg.contains("STOPPING=1") {
                break;
            }
        }
        let ready_at = heard.iter().find(|h| h.1.contains("READY=1")).map(|h| h.0);
        if !stopped && ready_at.is_some_and(|t| t0.elapsed().as_secs_f64() > t + 5.0) {
            kill(child.id(), libc::SIGTERM);
            stopped = true;
        }
    }
    if !stopped {
        kill(child.id(), libc::SIGTERM);
    }
    let status = child.wait().unwrap();
    let mut err = String::new();
    if let Some(mut e) = child.stderr.take() {
        use std::io::Read;
        let _ = e.read_to_string(&mut err);
    }
    assert!(status.success(), "stopped with {status}: {err}");
    let said: Vec<&str> = heard.iter().map(|h| h.1.as_str()).collect();
    let ready: Vec<&(f64, String, bool)> =
        heard.iter().filter(|h| h.1.contains("READY=1")).collect();
    assert_eq!(ready.len(), 1, "READY=1 not sent once: {said:?}");
    assert!(ready[0].2, "READY=1 before every stage was up: {said:?}");
    assert!(
        ready[0].1.contains("STATUS=7 of 7 stages running"),
        "{said:?}"
    );
    // WATCHDOG_USEC of 1 s: a heartbeat every 0.5 s for the 5 s after READY.
    let beats = heard
        .iter()
        .filter(|h| h.1 == "WATCHDOG=1" && h.0 > ready[0].0)
        .count();
    assert!(beats >= 8, "{beats} heartbeats in 5 s: {said:?}");
    assert!(
        said.last().is_some_and(|m| m.contains("STOPPING=1")),
        "no STOPPING=1 at the end: {said:?}"
    );
    let s = read_summary(&run_dir);
    for c in s["cameras"].as_array().unwrap() {
        assert!(c["frames_processed"].as_u64().unwrap() > 60, "{c}");
    }
    // The installed classifier found its model and ONNX Runtime library.
    let cls = &s["classification"];
    assert!(
        cls["snapshots_classified"].as_u64().unwrap_or(0) > 0,
        "{cls}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn check_names_each_thing_that_cannot_run_and_tells_a_camera_that_does_not_answer_apart() {
    let _g = serial();
    let dir = temp_dir("check");
    let port = free_port(); // nothing listens there
    let camera = |id: u32, path: &str| {
        format!("[[camera]]\nid = {id}\nsource = \"video\"\npath = \"{path}\"\nreopen = true\ntimeout_s = 2.0\n\n")
    };
    let run_check = |cfg: &std::path::Path, extra: &[&str]| {
        let mut args = vec!["check", cfg.to_str().unwrap()];
        args.extend_from_slice(extra);
        let out = run_launcher(&args);
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stdout).to_string(),
        )
    };
    let line = |out: &str, what: &str| -> String {
        out.lines()
            .find(|l| l.contains(what))
            .unwrap_or_else(|| panic!("no line for {what}:\n{out}"))
            .to_string()
    };
    let runs = format!(
        "[pipeline]\nruns_dir = \"{}\"\n\n",
        dir.join("runs").display()
    );

    // A camera that does not answer and a video file that is not there.
    let missing = dir.join("no-such-video.mp4");
    let cfg = write_config(
        &dir,
        &format!(
            "{runs}[classifier]\nenabled = false\n\n{}{}",
            camera(0, &format!("rtsp://127.0.0.1:{port}/cam")),
            camera(1, missing.to_str().unwrap())
        ),
    );
    let (code, out) = run_check(&cfg, &[]);
    assert_eq!(code, Some(1), "{out}");
    assert!(line(&out, "camera 0").starts_with("NO ANSWER"), "{out}");
    let l = line(&out, "camera 1");
    assert!(
        l.starts_with("FAILED") && l.contains("no-such-video.mp4"),
        "{out}"
    );
    // A missing file is not something to wait for.
    let (code, _) = run_check(&cfg, &["--unreachable-ok"]);
    assert_eq!(code, Some(1));

    // Only the camera that does not answer: fine for ExecStartPre=, not otherwise.
    let cfg = write_config(
        &dir,
        &format!(
            "{runs}[classifier]\nenabled = false\n\n{}",
            camera(0, &format!("rtsp://127.0.0.1:{port}/cam"))
        ),
    );
    assert_eq!(run_check(&cfg, &[]).0, Some(1));
    let (code, out) = run_check(&cfg, &["--unreachable-ok"]);
    assert_eq!(code, Some(0), "{out}");

    // A bad value and a model that is not there, each named.
    let cfg = write_config(&dir, &format!("{runs}[scene]\ncameras = 0\n"));
    let (code, out) = run_check(&cfg, &[]);
    assert_eq!(code, Some(1));
    assert!(
        line(&out, "configuration").contains("scene.cameras"),
        "{out}"
    );
    let cfg = write_config(
        &dir,
        &format!(
            "{runs}[classifier]\nmodel = \"{}\"\n",
            dir.join("gone.onnx").display()
        ),
    );
    let (code, out) = run_check(&cfg, &["--json"]);
    assert_eq!(code, Some(1));
    let v: serde_json::Value = serde_json::from_str(&out).expect("JSON report");
    let cls = v["checks"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["what"] == "classifier")
        .expect("classifier checked");
    assert_eq!(cls["verdict"], "failed");
    assert!(
        cls["detail"].as_str().unwrap().contains("gone.onnx"),
        "{cls}"
    );
    assert_eq!(v["passed"], false);
    let _ = std::fs::remove_dir_all(&dir);
}
