//! `skywatch check CONFIG`: is this configuration ready to run here?
//!
//! Validates the file, finds the stage binaries, writes into the runs folder,
//! resolves every credential placeholder, opens every camera's source as the
//! capture stage would (ffprobe with the camera's own transport and timeout),
//! loads the classifier model with ONNX Runtime (and reads its calibration file)
//! and connects to the MQTT broker.
//! Prints one line per check; exit code 0 when everything passed, 1 when
//! something failed. `--unreachable-ok` reports cameras and brokers that do not
//! answer without failing (the pipeline waits for them itself), which is how
//! the systemd unit's `ExecStartPre=` calls it.

use std::net::{TcpStream, ToSocketAddrs};
use std::path::Path;
use std::path::PathBuf;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::Result;
use serde::Serialize;
use skywatch_config::secrets::{expand, redact};
use skywatch_config::{PipelineConfig, SourceKind};
use skywatch_media::video::{is_stream, probe_video, InputOptions};

/// How one check ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    Ok,
    /// Does not answer now; the pipeline retries it by itself.
    Unreachable,
    Failed,
}

#[derive(Debug, Serialize)]
pub struct Check {
    pub what: String,
    pub verdict: Verdict,
    pub detail: String,
}

#[derive(Debug, Serialize)]
pub struct Report {
    pub config: String,
    pub checks: Vec<Check>,
    pub passed: bool,
}

fn push(out: &mut Vec<Check>, what: impl Into<String>, r: Result<String, (Verdict, String)>) {
    let (verdict, detail) = match r {
        Ok(d) => (Verdict::Ok, d),
        Err((v, d)) => (v, d),
    };
    out.push(Check {
        what: what.into(),
        verdict,
        detail,
    });
}

fn failed(e: impl std::fmt::Display) -> (Verdict, String) {
    (Verdict::Failed, e.to_string())
}

/// Runs `f` on a thread and gives up waiting after `limit` (a probe of a host
/// that never answers must not hold the check).
fn within<T: Send + 'static>(limit: Duration, f: impl FnOnce() -> T + Send + 'static) -> Option<T> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(f());
    });
    rx.recv_timeout(limit).ok()
}

fn check_camera(
    cfg: &PipelineConfig,
    cam: &skywatch_config::CameraConfig,
) -> Result<String, (Verdict, String)> {
    match cam.source {
        SourceKind::Sim => Ok(format!(
            "synthetic scene, {}x{} at {} fps",
            cfg.scene.width, cfg.scene.height, cfg.scene.fps
        )),
        SourceKind::Images => {
            let dir = cam.path.clone().unwrap_or_default();
            let n = skywatch_media::image_files(Path::new(&dir))
                .map_err(|e| failed(format!("{dir}: {e}")))?
                .len();
            if n == 0 {
                return Err(failed(format!("{dir}: no PNG/JPEG image")));
            }
            Ok(format!("{dir}: {n} images"))
        }
        SourceKind::Video => {
            let configured = cam.path.clone().unwrap_or_default();
            let shown = redact(&configured);
            let url = expand(&configured, &format!("camera {} path", cam.id)).map_err(failed)?;
            let live = is_stream(&url);
            if !live && !Path::new(&url).is_file() {
                return Err(failed(format!("{shown}: no such video file")));
            }
            let input = InputOptions::of(cam);
            let ffprobe = cfg.capture.ffprobe.clone();
            let limit = Duration::from_secs_f64(cam.timeout_s.max(1.0) + 5.0);
            let probe = within(limit, move || {
                probe_video(&ffprobe, &url, &input).map_err(|e| format!("{e:#}"))
            });
            let not_now = |d: String| {
                if live {
                    (Verdict::Unreachable, d)
                } else {
                    (Verdict::Failed, d)
                }
            };
            match probe {
                Some(Ok((w, h, fps))) => Ok(format!("{shown}: {w}x{h} at {fps:.1} fps")),
                Some(Err(e)) => Err(not_now(e)),
                None => Err(not_now(format!(
                    "{shown}: no answer within {:.0} s",
                    limit.as_secs_f64()
                ))),
            }
        }
    }
}

fn check_broker(cfg: &PipelineConfig) -> Result<String, (Verdict, String)> {
    let m = &cfg.mqtt;
    for (what, v) in [
        ("mqtt.username", &m.username),
        ("mqtt.password", &m.password),
    ] {
        expand(v, what).map_err(failed)?;
    }
    let ep = skywatch_config::MqttEndpoint::parse(&m.broker).map_err(failed)?;
    let addrs: Vec<_> = (ep.host.as_str(), ep.port)
        .to_socket_addrs()
        .map_err(|e| (Verdict::Unreachable, format!("{}: {e}", m.broker)))?
        .collect();
    let t0 = Instant::now();
    for a in &addrs {
        if TcpStream::connect_timeout(a, Duration::from_secs(3)).is_ok() {
            return Ok(format!(
                "{} answers ({:.0} ms)",
                m.broker,
                t0.elapsed().as_secs_f64() * 1e3
            ));
        }
    }
    Err((
        Verdict::Unreachable,
        format!("{}: no TCP answer within 3 s", m.broker),
    ))
}

/// Can runs be written to `dir`? A folder that is not there yet must be
/// creatable: its nearest existing parent must be writable (nothing is created).
fn check_writable(dir: &Path) -> Result<String, (Verdict, String)> {
    let mut at = dir;
    loop {
        if at.exists() {
            break;
        }
        match at.parent() {
            Some(p) if !p.as_os_str().is_empty() => at = p,
            _ => {
                at = Path::new(".");
                break;
            }
        }
    }
    let c = std::ffi::CString::new(at.as_os_str().as_encoded_bytes())
        .map_err(|_| failed(format!("{}: bad path", dir.display())))?;
    // SAFETY: access(2) on a NUL-terminated path we own.
    let ok = unsafe { libc::access(c.as_ptr(), libc::W_OK | libc::X_OK) } == 0;
    match (ok, at == dir) {
        (true, true) => Ok(format!("{} is writable", dir.display())),
        (true, false) => Ok(format!("{} will be created", dir.display())),
        (false, _) => Err(failed(format!(
            "{}: {} is not writable by this user",
            dir.display(),
            at.display()
        ))),
    }
}

/// Every check of `config` (runs written to `runs_dir`, else the configured
/// folder).
pub fn check(config: &Path, runs_dir: Option<&Path>) -> Report {
    let mut checks = Vec::new();
    let shown = config.display().to_string();
    let cfg = match PipelineConfig::load(config).and_then(|c| c.validate(&shown).map(|_| c)) {
        Ok(c) => {
            push(
                &mut checks,
                "configuration",
                Ok(format!("{shown}: {} camera(s)", c.cameras().len())),
            );
            c
        }
        Err(e) => {
            push(&mut checks, "configuration", Err(failed(e)));
            return Report {
                config: shown,
                passed: false,
                checks,
            };
        }
    };
    push(
        &mut checks,
        "stage binaries",
        crate::paths::bin_dir()
            .map(|d| d.display().to_string())
            .map_err(|e| failed(format!("{e:#}"))),
    );
    let runs = runs_dir
        .map(Path::to_path_buf)
        .unwrap_or_else(|| cfg.runs_dir());
    push(&mut checks, "runs folder", check_writable(&runs));
    for cam in cfg.cameras() {
        push(
            &mut checks,
            format!("camera {} ({})", cam.id, cam.display_name()),
            check_camera(&cfg, &cam),
        );
    }
    if cfg.classifier.enabled {
        push(
            &mut checks,
            "classifier",
            skywatch_stage::load_classifier(&cfg, None)
                .and_then(|mut c| {
                    c.warm_up()?;
                    let (model, _) = skywatch_stage::model_files(&cfg);
                    let calibration = match skywatch_classify::Calibration::load_beside(&model)? {
                        Some(k) => format!(
                            "calibrated (snapshot temperature {:.2}, track pool {:?}, track temperature {:.2})",
                            k.temperature, k.track_pool, k.track_temperature
                        ),
                        None => "no calibration file: probabilities as the model gives them".into(),
                    };
                    Ok(format!(
                        "{} ({}x{}) loads and runs; {calibration}",
                        cfg.classifier.model,
                        c.spec().width,
                        c.spec().height
                    ))
                })
                .map_err(|e| failed(format!("{e:#}"))),
        );
    }
    if cfg.mqtt.enabled {
        push(&mut checks, "mqtt broker", check_broker(&cfg));
    }
    for l in cfg.listeners().iter().filter(|l| l.enabled) {
        let credential = skywatch_http::Auth::of(l)
            .map(|a| {
                if a.is_open() {
                    format!("{}, loopback only", l.listen)
                } else {
                    format!("{}, clients not on loopback authenticate", l.listen)
                }
            })
            .map_err(|e| failed(e.to_string()));
        push(&mut checks, format!("{} listener", l.section), credential);
    }
    let passed = checks.iter().all(|c| c.verdict != Verdict::Failed);
    Report {
        config: shown,
        checks,
        passed,
    }
}

/// The report as a table.
pub fn render(r: &Report) -> String {
    let mut s = String::new();
    for c in &r.checks {
        let v = match c.verdict {
            Verdict::Ok => "ok",
            Verdict::Unreachable => "NO ANSWER",
            Verdict::Failed => "FAILED",
        };
        s.push_str(&format!("{v:<10} {:<24} {}\n", c.what, c.detail));
    }
    s
}

/// Exit code: 1 when a check failed, or a camera or broker did not answer and
/// that is not allowed; else 0.
pub fn exit_code(r: &Report, unreachable_ok: bool) -> i32 {
    let bad = r.checks.iter().any(|c| {
        c.verdict == Verdict::Failed || (c.verdict == Verdict::Unreachable && !unreachable_ok)
    });
    i32::from(bad)
}

// The command line of `check`; its help text is the doc of `Cmd` in main.rs.
#[derive(Debug, clap::Args)]
pub struct CheckArgs {
    /// Pipeline configuration (TOML).
    pub config: PathBuf,
    /// Cameras and brokers that do not answer now are reported but do not
    /// fail the check (the pipeline waits for them); for systemd's
    /// ExecStartPre=.
    #[arg(long)]
    pub unreachable_ok: bool,
    /// The runs folder `run --runs-dir` will be given (default: the
    /// configuration's pipeline.runs_dir).
    #[arg(long)]
    pub runs_dir: Option<PathBuf>,
    #[arg(long)]
    pub json: bool,
}

impl CheckArgs {
    pub fn run(self) -> anyhow::Result<i32> {
        let r = check(&self.config, self.runs_dir.as_deref());
        if self.json {
            println!("{}", serde_json::to_string_pretty(&r)?);
        } else {
            print!("{}", render(&r));
        }
        Ok(exit_code(&r, self.unreachable_ok))
    }
}
