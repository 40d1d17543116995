//! Edge deployment: the systemd install script, its unit checked by systemd's
//! own verifier, and the installed pipeline run the way the unit runs it.

use std::process::Command;
use std::time::Duration;

use skywatch_e2e::*;

#[test]
fn the_systemd_install_gives_a_verified_unit_whose_command_runs_the_pipeline() {
    let _g = serial();
    let dir = temp_dir("systemd");
    let (prefix, etc, state) = (dir.join("opt/skywatch"), dir.join("etc"), dir.join("state"));
    let cfg = write_config(
        &dir,
        "[pipeline]\nname = \"edge\"\n\n[scene]\ncameras = 2\n",
    );
    let out = Command::new(repo_root().join("launch/systemd/install.sh"))
        .args(["--prefix", prefix.to_str().unwrap()])
        .args(["--etc", etc.to_str().unwrap()])
        .args(["--state", state.to_str().unwrap()])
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
    assert!(
        !text.contains('@'),
        "unfilled placeholder in the unit:\n{text}"
    );
    assert!(text.contains("RemoveIPC=no"));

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

    // Run the unit's command in its working folder, then stop it as systemd
    // does (SIGTERM to the supervisor).
    let line = text
        .lines()
        .find_map(|l| l.strip_prefix("ExecStart="))
        .expect("ExecStart");
    let workdir = text
        .lines()
        .find_map(|l| l.strip_prefix("WorkingDirectory="))
        .expect("WorkingDirectory");
    let argv: Vec<&str> = line.split_whitespace().collect();
    let mut child = Command::new(argv[0])
        .args(&argv[1..])
        .current_dir(workdir)
        .env("RUST_LOG", "warn")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("the installed supervisor starts");
    let runs = state.join("runs");
    let run_dir =
        find_run_dir(&runs, Duration::from_secs(10)).expect("run folder under the state folder");
    stage_pid(&run_dir, "capture-1", Duration::from_secs(20)).expect("the pipeline runs");
    std::thread::sleep(Duration::from_secs(5));
    kill(child.id(), libc::SIGTERM);
    let status = child.wait().unwrap();
    let mut err = String::new();
    if let Some(mut e) = child.stderr.take() {
        use std::io::Read;
        let _ = e.read_to_string(&mut err);
    }
    assert!(status.success(), "stopped with {status}: {err}");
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
