//! Starts the stages of a pipeline as separate processes, supervises them and
//! stops them in order.
//!
//! Start: monitor, matcher (two or more cameras), then one tracker per camera,
//! then one capture per camera; each
//! stage is awaited until it has written its first counters (its ports exist), so
//! no frame is published before its consumer is connected. A stage that dies is
//! restarted after a back-off (doubling while it keeps dying young), logged to
//! `events.jsonl` and counted. Stop (time is up, SIGINT/SIGTERM, or every file
//! source ended): captures first, then trackers (which drain what they received),
//! then the matcher, then the monitor; SIGKILL after a grace period. Stale iceoryx2 resources of dead
//! processes are removed before the start and after the stop. A watchdog kills
//! and restarts a stage whose counters file (its heartbeat, rewritten every
//! 0.5 s) went stale for `supervisor.watchdog_s`: a hang is treated like a crash.

use std::fs::OpenOptions;
use std::io::Write;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use skywatch_config::PipelineConfig;
use skywatch_runtime::{cleanup_dead_nodes, live_nodes, mono_ns, wall_ns, RunDir};
use tracing::{error, info, warn};

use crate::procfs::{descendants_cpu_s, proc_state, proc_usage, process_parents, status_kb};
use crate::retention;
use crate::sdnotify::Notifier;

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::SeqCst);
}

/// Routes SIGINT and SIGTERM to a stop request.
pub fn install_signal_handlers() {
    // SAFETY: the handler only stores into an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
    }
}

/// Has a stop been requested by a signal?
pub fn stop_requested() -> bool {
    STOP.load(Ordering::SeqCst)
}

/// Exit code of a stage that cannot work with what it was given (a capture whose
/// source cannot be opened, a classifier without its model or library): it is
/// not restarted, the rest of the pipeline goes on.
const EXIT_SOURCE_FAILED: i32 = 3;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Capture,
    Tracker,
    Matcher,
    Monitor,
    Classifier,
    Metrics,
    Webview,
    Mqtt,
    Bridge,
}

impl Kind {
    /// The built-in binary of the stage.
    fn binary(self) -> &'static str {
        match self {
            Kind::Capture => "capture",
            Kind::Tracker => "tracker",
            Kind::Matcher => "matcher",
            Kind::Monitor => "monitor",
            Kind::Classifier => "classifier",
            Kind::Metrics => "metrics",
            Kind::Webview => "webview",
            Kind::Mqtt => "mqtt",
            Kind::Bridge => "bridge",
        }
    }

    /// Side stages serve operators and other systems; one that cannot start
    /// (exit code 3: address in use, broker refused) is not restarted.
    fn is_side(self) -> bool {
        matches!(
            self,
            Kind::Metrics | Kind::Webview | Kind::Mqtt | Kind::Bridge
        )
    }
}

/// One supervised stage.
#[derive(Debug)]
pub struct Stage {
    pub name: String,
    pub kind: Kind,
    pub camera: Option<u32>,
    child: Option<Child>,
    pub pids: Vec<u32>,
    pub restarts: u32,
    generation: u32,
    started: Instant,
    backoff: Duration,
    restart_at: Option<Instant>,
    /// Ended by itself with success (a file source ran out) or failed for good.
    pub done: bool,
    pub failed: Option<String>,
    /// CPU time (user + system) and peak resident memory of the last instance,
    /// read from /proc just before the stop.
    pub cpu_s: f64,
    pub peak_rss_kb: u64,
    /// CPU time of the live instance's child processes (a video source's
    /// ffmpeg decoder), read at the same moment.
    pub children_cpu_s: f64,
    /// The last modification time seen on the running instance's counters file
    /// and when (monotonic) it was seen to change: the heartbeat, read so that
    /// a wall clock set forwards or backwards never looks like a hang. Cleared
    /// when an instance is started.
    beat: Option<(std::time::SystemTime, Instant)>,
    /// CPU seconds of the instance when its heartbeat last changed.
    beat_cpu_s: f64,
    /// The instance has been killed by the watchdog (not signalled again).
    killed: bool,
    /// The instance is silent because it gets no CPU (said once per episode).
    starving: bool,
}

/// Options of one pipeline run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub run_dir: PathBuf,
    pub namespace: String,
    /// Folder of the stage binaries.
    pub bin_dir: PathBuf,
    /// Print progress to stderr.
    pub quiet: bool,
    /// Kill a random stage every this many seconds (soak runs).
    pub chaos_kill_every_s: Option<f64>,
    /// Sample the RSS of every stage into `rss.csv` every this many seconds.
    pub rss_sample_s: Option<f64>,
    /// Keep the runs folder (the run folder's parent) within `[retention]`.
    pub retention: bool,
}

/// What a run left behind.
#[derive(Debug)]
pub struct RunOutcome {
    pub stages: Vec<Stage>,
    pub elapsed_s: f64,
    pub stale_nodes_after: usize,
    /// Number of this run in its runs folder (its global ids start at
    /// `run_number × 10⁹`).
    pub run_number: u64,
    /// Cut-off earlier runs repaired before this one started.
    pub recovered: retention::Recovered,
    /// What retention removed during the run.
    pub retention: retention::Swept,
    /// The retention policy and runs folder when the run keeps to one (the
    /// summary sweeps again after writing a synthetic run's ground truth).
    pub keep: Option<(skywatch_config::RetentionSection, PathBuf)>,
    /// Times the wall clock jumped during the run.
    pub wall_jumps: u64,
}

/// Appends one line to the run's event log in a single write, so it never
/// interleaves with the monitor's lines; a line that cannot be written (a full
/// disk) is counted by the runtime and logged once.
fn event_line(run_dir: &RunDir, json: &str) {
    let path = run_dir.events();
    let line = format!("{json}\n");
    let written = OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .and_then(|mut f| f.write_all(line.as_bytes()));
    let _ = skywatch_runtime::files::track_write(&path, written);
}

/// Wall clock minus monotonic clock, ns: constant unless the wall clock is set
/// (NTP stepping it, a box without a real-time clock after a power cut).
fn wall_offset_ns() -> i128 {
    wall_ns() as i128 - mono_ns() as i128
}

/// The wall clock moved against the monotonic one by more than this: an event
/// says so.
const WALL_JUMP_NS: i128 = 1_000_000_000;

/// `SKYWATCH_STAGE_RUNNER`: a command every stage binary is started through,
/// split at spaces, e.g. `qemu-aarch64 -L /usr/aarch64-linux-gnu` for the
/// binaries of another architecture, or `taskset -c 1`.
fn stage_runner() -> Option<Vec<String>> {
    let v = std::env::var("SKYWATCH_STAGE_RUNNER").ok()?;
    let words: Vec<String> = v.split_whitespace().map(str::to_string).collect();
    (!words.is_empty()).then_some(words)
}

struct Supervisor<'a> {
    opts: &'a RunOptions,
    run_dir: RunDir,
    config_path: PathBuf,
    start_mono_ns: u64,
    programs: skywatch_config::StagePrograms,
    /// Passwords taken out of the configuration, given to the stages in their
    /// environment under the placeholder names the run folder's copy holds.
    secrets: Vec<(String, String)>,
}

impl Supervisor<'_> {
    fn spawn(&self, stage: &mut Stage) -> Result<()> {
        let bin = match self.program(stage.kind) {
            Some(p) => p,
            None => self.opts.bin_dir.join(stage.kind.binary()),
        };
        let log_path = self.run_dir.logs_dir().join(format!("{}.log", stage.name));
        let log = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log_path)
            .with_context(|| format!("opening {}", log_path.display()))?;
        let mut cmd = match stage_runner() {
            Some(runner) => {
                let mut c = Command::new(&runner[0]);
                c.args(&runner[1..]).arg(&bin);
                c
            }
            None => Command::new(&bin),
        };
        cmd.envs(self.secrets.iter().map(|(k, v)| (k, v)));
        // Only the supervisor speaks to systemd (NotifyAccess=main).
        cmd.env_remove("NOTIFY_SOCKET")
            .env_remove("WATCHDOG_USEC")
            .env_remove("WATCHDOG_PID");
        if let Some(c) = stage.camera {
            cmd.arg("--camera").arg(c.to_string());
        }
        cmd.arg("--config")
            .arg(&self.config_path)
            .arg("--run-dir")
            .arg(&self.run_dir.root)
            .arg("--namespace")
            .arg(&self.opts.namespace)
            .arg("--start-mono-ns")
            .arg(self.start_mono_ns.to_string())
            .arg("--generation")
            .arg(stage.generation.to_string())
            .arg("--parent-pid")
            .arg(std::process::id().to_string())
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log)
            // Own process group: a terminal's Ctrl-C reaches the launcher only,
            // which then stops the stages in order.
            .process_group(0);
        let child = cmd
            .spawn()
            .with_context(|| format!("starting {} ({})", stage.name, bin.display()))?;
        // Under memory pressure the kernel's OOM killer takes the classifier
        // and the side stages before any stage of the frame path.
        if stage.kind == Kind::Classifier || stage.kind.is_side() {
            let _ = std::fs::write(format!("/proc/{}/oom_score_adj", child.id()), "500");
        }
        stage.pids.push(child.id());
        stage.child = Some(child);
        stage.started = Instant::now();
        stage.killed = false;
        stage.starving = false;
        stage.beat = None;
        Ok(())
    }

    /// The program configured in `[stages]` for a kind, if any (a relative path
    /// is looked up in the working folder, then in the project folder).
    fn program(&self, kind: Kind) -> Option<PathBuf> {
        let p = &self.programs;
        let path = match kind {
            Kind::Capture => &p.capture,
            Kind::Tracker => &p.tracker,
            Kind::Matcher => &p.matcher,
            Kind::Classifier => &p.classifier,
            Kind::Monitor => &p.monitor,
            _ => return None,
        };
        if path.is_empty() {
            return None;
        }
        Some(skywatch_runtime::resolve_file(path))
    }

    /// Has the stage's current process written its first counters (ports up,
    /// source opened)?
    fn has_reported(&self, stage: &Stage) -> bool {
        stage.child.is_some()
            && stage
                .pids
                .last()
                .is_some_and(|&pid| stats_file(&self.run_dir, &stage.name, pid).exists())
    }

    /// Waits until the stage has written its first counters (ports are up).
    fn await_ready(&self, stage: &mut Stage, timeout: Duration) -> bool {
        let Some(pid) = stage.pids.last().copied() else {
            return false;
        };
        let path = stats_file(&self.run_dir, &stage.name, pid);
        let t0 = Instant::now();
        while t0.elapsed() < timeout {
            if path.exists() {
                return true;
            }
            if let Some(c) = stage.child.as_mut() {
                if let Ok(Some(_)) = c.try_wait() {
                    return false;
                }
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        false
    }
}

/// The counters file a stage process writes (its heartbeat).
fn stats_file(run_dir: &RunDir, stage: &str, pid: u32) -> PathBuf {
    run_dir.stats_dir().join(format!("{stage}.{pid}.json"))
}

/// `READY=1` goes to systemd at the latest this long after the last stage was
/// started, naming the stages that are still not up.
const READY_WAIT_MAX: Duration = Duration::from_secs(60);

/// One line for `systemctl status`: stages running, restarts, failures.
fn status_line(stages: &[Stage], waiting: &[&str]) -> String {
    let running = stages.iter().filter(|s| s.child.is_some()).count();
    let restarts: u32 = stages.iter().map(|s| s.restarts).sum();
    let failed: Vec<&str> = stages
        .iter()
        .filter(|s| s.failed.is_some())
        .map(|s| s.name.as_str())
        .collect();
    let mut line = format!(
        "{running} of {} stages running, {restarts} restarts",
        stages.len()
    );
    if !failed.is_empty() {
        line.push_str(&format!("; failed: {}", failed.join(", ")));
    }
    if !waiting.is_empty() {
        line.push_str(&format!("; not up: {}", waiting.join(", ")));
    }
    line
}

fn new_stage(name: String, kind: Kind, camera: Option<u32>, backoff: Duration) -> Stage {
    Stage {
        name,
        kind,
        camera,
        child: None,
        pids: Vec::new(),
        restarts: 0,
        generation: 0,
        started: Instant::now(),
        backoff,
        restart_at: None,
        done: false,
        failed: None,
        cpu_s: 0.0,
        peak_rss_kb: 0,
        children_cpu_s: 0.0,
        beat: None,
        beat_cpu_s: 0.0,
        killed: false,
        starving: false,
    }
}

fn signal_stage(stage: &mut Stage, sig: libc::c_int) {
    if let Some(c) = stage.child.as_ref() {
        // SAFETY: kill with a pid we spawned and have not reaped yet.
        unsafe {
            libc::kill(c.id() as libc::pid_t, sig);
        }
    }
}

/// Sends SIGTERM to every stage of `kind`, waits up to `grace`, then SIGKILL.
fn stop_kind(stages: &mut [Stage], kind: Kind, grace: Duration) {
    for s in stages.iter_mut().filter(|s| s.kind == kind) {
        s.restart_at = None;
        signal_stage(s, libc::SIGTERM);
    }
    let t0 = Instant::now();
    loop {
        let mut alive = false;
        for s in stages.iter_mut().filter(|s| s.kind == kind) {
            if let Some(c) = s.child.as_mut() {
                match c.try_wait() {
                    Ok(Some(_)) | Err(_) => s.child = None,
                    Ok(None) => alive = true,
                }
            }
        }
        if !alive {
            return;
        }
        if t0.elapsed() > grace {
            for s in stages.iter_mut().filter(|s| s.kind == kind) {
                if let Some(mut c) = s.child.take() {
                    warn!("{} did not stop in {grace:?}; killing it", s.name);
                    let _ = c.kill();
                    let _ = c.wait();
                }
            }
            return;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Runs the pipeline of `cfg` to its end; the effective configuration is written
/// into the run folder first, any password in it replaced by a placeholder.
#[expect(
    clippy::too_many_lines,
    reason = "start order, health loop and stop order of every stage in one place; the order is the contract between stages"
)]
pub fn run_pipeline(cfg: &PipelineConfig, opts: &RunOptions) -> Result<RunOutcome> {
    let run_dir = RunDir::new(&opts.run_dir);
    run_dir
        .create()
        .with_context(|| format!("creating run folder {}", run_dir.root.display()))?;
    let (stored, secrets) = cfg.without_secrets();
    for (name, _) in &secrets {
        warn!(
            "a password is written out in the configuration; the run folder holds {{{name}}} \
             instead. Keep it out of the file: set {name} in the environment or as a systemd \
             credential and write {{{name}}} where it goes"
        );
    }
    std::fs::write(run_dir.config(), stored.to_toml())
        .with_context(|| format!("writing {}", run_dir.config().display()))?;
    let _lock = retention::lock_run(&run_dir.root)
        .with_context(|| format!("locking run folder {}", run_dir.root.display()))?;
    let runs_dir = run_dir
        .root
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."));
    let recovered = retention::recover(&runs_dir, &run_dir.root);
    let run_number = match retention::next_run_number(&runs_dir) {
        Ok(n) => n,
        Err(e) => {
            // Without the counter, a number from the wall clock's seconds keeps
            // the ranges apart unless the clock was set back.
            let n = wall_ns() / 1_000_000_000 % 1_000_000;
            warn!(
                "cannot count runs in {}: {e}; global ids of this run start at {}",
                runs_dir.display(),
                n * retention::IDS_PER_RUN
            );
            n
        }
    };
    run_dir
        .write_run_info(run_number, retention::IDS_PER_RUN)
        .with_context(|| format!("writing {}", run_dir.run_info().display()))?;
    let mut keeper = opts
        .retention
        .then(|| retention::Retention::new(&cfg.retention, &runs_dir, &run_dir.root));
    let cleaned = cleanup_dead_nodes();
    if cleaned > 0 {
        info!("removed resources of {cleaned} dead iceoryx2 nodes");
    }
    let start_mono_ns = mono_ns();
    let sup = Supervisor {
        opts,
        run_dir: run_dir.clone(),
        config_path: std::fs::canonicalize(run_dir.config())?,
        start_mono_ns,
        programs: cfg.stages.clone(),
        secrets,
    };
    let base = Duration::from_millis(cfg.supervisor.restart_backoff_ms);
    let cameras = cfg.cameras();
    let mut stages = vec![new_stage("monitor".into(), Kind::Monitor, None, base)];
    for (on, kind) in [
        (cfg.metrics.enabled, Kind::Metrics),
        (cfg.webview.enabled, Kind::Webview),
        (cfg.mqtt.enabled, Kind::Mqtt),
        (cfg.bridge.enabled, Kind::Bridge),
    ] {
        if on {
            stages.push(new_stage(kind.binary().into(), kind, None, base));
        }
    }
    if cfg.classifier.enabled {
        stages.push(new_stage("classifier".into(), Kind::Classifier, None, base));
    }
    if cameras.len() >= 2 {
        stages.push(new_stage("matcher".into(), Kind::Matcher, None, base));
    }
    for c in &cameras {
        stages.push(new_stage(
            format!("tracker-{}", c.id),
            Kind::Tracker,
            Some(c.id),
            base,
        ));
    }
    for c in &cameras {
        stages.push(new_stage(
            format!("capture-{}", c.id),
            Kind::Capture,
            Some(c.id),
            base,
        ));
    }
    event_line(
        &run_dir,
        &format!(
            "{{\"wall_ns\":{},\"event\":\"run_started\",\"cameras\":{},\"namespace\":\"{}\",\"run_number\":{run_number}}}",
            wall_ns(),
            cameras.len(),
            opts.namespace
        ),
    );
    for name in &recovered.runs {
        event_line(
            &run_dir,
            &format!(
                "{{\"wall_ns\":{},\"event\":\"run_recovered\",\"run\":\"{name}\"}}",
                wall_ns()
            ),
        );
    }
    let mut retention_sweep = |now_wall: std::time::SystemTime| {
        if let Some(k) = keeper.as_mut() {
            let s = k.sweep(now_wall);
            if s.runs_removed + s.files_removed > 0 {
                event_line(
                    &run_dir,
                    &format!(
                        "{{\"wall_ns\":{},\"event\":\"retention\",\"runs_removed\":{},\"files_removed\":{},\"bytes_removed\":{},\"bytes_left\":{}}}",
                        wall_ns(),
                        s.runs_removed,
                        s.files_removed,
                        s.bytes_removed,
                        s.total_bytes
                    ),
                );
            }
        }
    };
    retention_sweep(std::time::SystemTime::now());
    // Start in dependency order, each kind awaited before the next.
    for kind in [
        Kind::Monitor,
        Kind::Metrics,
        Kind::Webview,
        Kind::Mqtt,
        Kind::Bridge,
        Kind::Classifier,
        Kind::Matcher,
        Kind::Tracker,
        Kind::Capture,
    ] {
        for s in stages.iter_mut().filter(|s| s.kind == kind) {
            sup.spawn(s)?;
        }
        if kind != Kind::Capture {
            for s in stages.iter_mut().filter(|s| s.kind == kind) {
                if !sup.await_ready(s, Duration::from_secs(15)) {
                    warn!("{} did not report ready", s.name);
                }
            }
        }
    }
    let t_start = Instant::now();
    let mut notify = Notifier::from_env();
    let mut ready_sent = false;
    let mut last_status = Instant::now();
    let seconds = cfg.pipeline.seconds;
    let healthy_after = Duration::from_secs_f64(cfg.supervisor.healthy_after_s);
    let backoff_max = Duration::from_millis(cfg.supervisor.restart_backoff_max_ms);
    let mut last_report = Instant::now();
    let watchdog = Duration::from_secs_f64(cfg.supervisor.watchdog_s);
    let watchdog_grace = Duration::from_secs_f64(cfg.supervisor.watchdog_grace_s);
    let mut last_watchdog = Instant::now();
    let mut last_chaos = Instant::now();
    let mut chaos_rng = std::process::id() as u64 ^ 0x5eed;
    let mut last_rss = Instant::now();
    let mut last_sweep = Instant::now();
    let sweep_every = Duration::from_secs_f64(cfg.retention.every_s);
    let mut wall_offset = wall_offset_ns();
    let mut wall_jumps = 0u64;
    let mut rss_file = match opts.rss_sample_s {
        Some(_) => Some(std::io::BufWriter::new(
            std::fs::File::create(run_dir.root.join("rss.csv")).context("creating rss.csv")?,
        )),
        None => None,
    };
    if let Some(f) = rss_file.as_mut() {
        writeln!(f, "t_s,stage,pid,rss_kb,fds,threads")?;
    }
    loop {
        if stop_requested() {
            info!("stop requested");
            break;
        }
        if seconds > 0.0 && t_start.elapsed().as_secs_f64() >= seconds {
            break;
        }
        let captures_done = stages
            .iter()
            .filter(|s| s.kind == Kind::Capture)
            .all(|s| s.done);
        if captures_done {
            info!("every source ended");
            break;
        }
        if let Some(every) = opts.chaos_kill_every_s {
            if last_chaos.elapsed().as_secs_f64() >= every {
                last_chaos = Instant::now();
                chaos_rng = chaos_rng
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let live: Vec<usize> = (0..stages.len())
                    .filter(|&i| stages[i].child.is_some())
                    .collect();
                if !live.is_empty() {
                    let i = live[((chaos_rng >> 33) % live.len() as u64) as usize];
                    let pid = stages[i].child.as_ref().map(|c| c.id()).unwrap_or(0);
                    event_line(
                        &run_dir,
                        &format!(
                            "{{\"wall_ns\":{},\"event\":\"chaos_kill\",\"stage\":\"{}\",\"pid\":{pid}}}",
                            wall_ns(),
                            stages[i].name
                        ),
                    );
                    signal_stage(&mut stages[i], libc::SIGKILL);
                }
            }
        }
        let offset = wall_offset_ns();
        if (offset - wall_offset).abs() > WALL_JUMP_NS {
            let by_s = (offset - wall_offset) as f64 / 1e9;
            wall_jumps += 1;
            warn!("the wall clock jumped by {by_s:+.1} s; capture times are monotonic and unaffected, wall times follow the new clock");
            event_line(
                &run_dir,
                &format!(
                    "{{\"wall_ns\":{},\"event\":\"wall_clock_jumped\",\"by_s\":{by_s:.3}}}",
                    wall_ns()
                ),
            );
            wall_offset = offset;
        }
        if last_sweep.elapsed() >= sweep_every {
            last_sweep = Instant::now();
            retention_sweep(std::time::SystemTime::now());
        }
        if let (Some(every), Some(f)) = (opts.rss_sample_s, rss_file.as_mut()) {
            if last_rss.elapsed().as_secs_f64() >= every {
                last_rss = Instant::now();
                let t = t_start.elapsed().as_secs_f64();
                for st in stages.iter() {
                    if let Some(c) = st.child.as_ref() {
                        if let Some(kb) = status_kb(c.id(), "VmRSS:") {
                            let fds = std::fs::read_dir(format!("/proc/{}/fd", c.id()))
                                .map(|d| d.count())
                                .unwrap_or(0);
                            let threads = status_kb(c.id(), "Threads:").unwrap_or(0);
                            let _ =
                                writeln!(f, "{t:.1},{},{},{kb},{fds},{threads}", st.name, c.id());
                        }
                    }
                }
                let _ = f.flush();
            }
        }
        if watchdog > Duration::ZERO && last_watchdog.elapsed() > Duration::from_millis(100) {
            last_watchdog = Instant::now();
            for s in stages.iter_mut() {
                let Some(pid) = s.child.as_ref().map(|c| c.id()) else {
                    continue;
                };
                if s.started.elapsed() < watchdog_grace || s.killed {
                    continue;
                }
                let path = stats_file(&run_dir, &s.name, pid);
                let now = Instant::now();
                if let Ok(t) = std::fs::metadata(&path).and_then(|m| m.modified()) {
                    if s.beat.is_none_or(|(seen, _)| seen != t) {
                        s.beat = Some((t, now));
                        s.beat_cpu_s = proc_state(pid).map(|(_, c)| c).unwrap_or(0.0);
                        s.starving = false;
                    }
                }
                // Silent since the counters file last changed (or since the
                // instance started, when it never wrote one).
                let age = match s.beat {
                    Some((_, at)) => now.duration_since(at),
                    None => s.started.elapsed(),
                };
                if age > watchdog {
                    // Runnable but hardly on a CPU since its last heartbeat: the
                    // box is starved (another process takes the CPU), the stage
                    // is not hung. Killing it would only cost its restart.
                    if let Some((state, cpu)) = proc_state(pid) {
                        if state == 'R' && cpu - s.beat_cpu_s < 0.5 * age.as_secs_f64() {
                            if !s.starving {
                                s.starving = true;
                                warn!("{} is runnable but gets no CPU (silent {age:?}): starved, not hung", s.name);
                                event_line(
                                    &run_dir,
                                    &format!(
                                        "{{\"wall_ns\":{},\"event\":\"stage_starved\",\"stage\":\"{}\",\"pid\":{pid},\"silent_ms\":{}}}",
                                        wall_ns(),
                                        s.name,
                                        age.as_millis()
                                    ),
                                );
                            }
                            continue;
                        }
                    }
                    s.killed = true;
                    warn!("{} gave no heartbeat for {watchdog:?}: killing it", s.name);
                    event_line(
                        &run_dir,
                        &format!(
                            "{{\"wall_ns\":{},\"event\":\"stage_hung\",\"stage\":\"{}\",\"pid\":{pid},\"silent_ms\":{}}}",
                            wall_ns(),
                            s.name,
                            age.as_millis()
                        ),
                    );
                    signal_stage(s, libc::SIGKILL);
                }
            }
        }
        for s in stages.iter_mut() {
            if let Some(c) = s.child.as_mut() {
                match c.try_wait() {
                    Ok(Some(status)) => {
                        s.child = None;
                        let lived = s.started.elapsed();
                        if s.kind == Kind::Capture && status.code() == Some(0) {
                            s.done = true;
                            continue;
                        }
                        if status.code() == Some(EXIT_SOURCE_FAILED)
                            && (matches!(s.kind, Kind::Capture | Kind::Classifier)
                                || s.kind.is_side())
                        {
                            s.done = true;
                            s.failed = Some(match s.kind {
                                Kind::Capture => format!(
                                    "source of camera {} cannot be opened (see logs/{}.log)",
                                    s.camera.unwrap_or(0),
                                    s.name
                                ),
                                k if k.is_side() => format!(
                                    "{} cannot start (see logs/{}.log); running without it",
                                    s.name, s.name
                                ),
                                _ => format!(
                                    "model or ONNX Runtime library cannot be loaded (see logs/{}.log); running without classes",
                                    s.name
                                ),
                            });
                            error!("{}: {}", s.name, s.failed.as_deref().unwrap_or(""));
                            continue;
                        }
                        if lived > healthy_after {
                            s.backoff = base;
                        }
                        warn!(
                            "{} exited ({status}); restarting in {:?}",
                            s.name, s.backoff
                        );
                        event_line(
                            &run_dir,
                            &format!(
                                "{{\"wall_ns\":{},\"event\":\"stage_died\",\"stage\":\"{}\",\"status\":\"{}\",\"restart_in_ms\":{}}}",
                                wall_ns(),
                                s.name,
                                status,
                                s.backoff.as_millis()
                            ),
                        );
                        s.restart_at = Some(Instant::now() + s.backoff);
                        s.backoff = (s.backoff * 2).min(backoff_max);
                    }
                    Ok(None) => {}
                    Err(e) => warn!("{}: wait failed: {e}", s.name),
                }
            } else if let Some(at) = s.restart_at {
                if Instant::now() >= at {
                    s.restart_at = None;
                    s.generation += 1;
                    s.restarts += 1;
                    let _ = cleanup_dead_nodes();
                    match sup.spawn(s) {
                        Ok(()) => {
                            info!("{} restarted (restart {})", s.name, s.restarts);
                            event_line(
                                &run_dir,
                                &format!(
                                    "{{\"wall_ns\":{},\"event\":\"stage_restarted\",\"stage\":\"{}\",\"restarts\":{},\"pid\":{}}}",
                                    wall_ns(),
                                    s.name,
                                    s.restarts,
                                    s.pids.last().copied().unwrap_or(0)
                                ),
                            );
                        }
                        Err(e) => {
                            error!("{}: restart failed: {e:#}", s.name);
                            s.restart_at = Some(Instant::now() + s.backoff);
                        }
                    }
                }
            }
        }
        if !opts.quiet && last_report.elapsed() > Duration::from_secs(5) {
            last_report = Instant::now();
            eprintln!(
                "  running {:.0} s{}",
                t_start.elapsed().as_secs_f64(),
                if seconds > 0.0 {
                    format!(" of {seconds:.0} s")
                } else {
                    String::new()
                }
            );
        }
        if notify.active() {
            notify.watchdog();
            if !ready_sent {
                let waiting: Vec<&str> = stages
                    .iter()
                    .filter(|s| !s.done && !sup.has_reported(s))
                    .map(|s| s.name.as_str())
                    .collect();
                if waiting.is_empty() || t_start.elapsed() > READY_WAIT_MAX {
                    ready_sent = true;
                    notify.send(&format!(
                        "READY=1\nSTATUS={}",
                        status_line(&stages, &waiting)
                    ));
                    if !waiting.is_empty() {
                        warn!(
                            "reported ready to systemd with {} not up after {READY_WAIT_MAX:?}",
                            waiting.join(", ")
                        );
                    }
                }
            } else if last_status.elapsed() > Duration::from_secs(5) {
                last_status = Instant::now();
                notify.send(&format!("STATUS={}", status_line(&stages, &[])));
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    notify.send("STOPPING=1\nSTATUS=stopping");
    let elapsed_s = t_start.elapsed().as_secs_f64();
    let parents = process_parents();
    for s in stages.iter_mut() {
        if let Some(c) = s.child.as_ref() {
            if let Some((cpu, rss)) = proc_usage(c.id()) {
                s.cpu_s = cpu;
                s.peak_rss_kb = rss;
            }
            s.children_cpu_s = descendants_cpu_s(c.id(), &parents);
        }
    }
    let grace = Duration::from_secs(5);
    stop_kind(&mut stages, Kind::Capture, grace);
    // The stages flush what they hold while they stop: retention keeps the
    // cap through the shutdown too, once no new frame comes and once every
    // file is written.
    retention_sweep(std::time::SystemTime::now());
    stop_kind(&mut stages, Kind::Tracker, grace);
    stop_kind(&mut stages, Kind::Matcher, grace);
    stop_kind(&mut stages, Kind::Classifier, grace);
    stop_kind(&mut stages, Kind::Monitor, grace);
    stop_kind(&mut stages, Kind::Metrics, grace);
    stop_kind(&mut stages, Kind::Webview, grace);
    stop_kind(&mut stages, Kind::Mqtt, grace);
    stop_kind(&mut stages, Kind::Bridge, grace);
    retention_sweep(std::time::SystemTime::now());
    // Restart caches of the stages (the synthetic renderer's precomputation).
    let _ = std::fs::remove_dir_all(run_dir.cache_dir());
    let _ = cleanup_dead_nodes();
    let stale = live_nodes(&format!("skywatch-{}-", opts.namespace)).len();
    if stale > 0 {
        warn!("{stale} iceoryx2 nodes of this run are still alive after the stop");
    }
    event_line(
        &run_dir,
        &format!(
            "{{\"wall_ns\":{},\"event\":\"run_stopped\",\"elapsed_s\":{elapsed_s:.3}}}",
            wall_ns()
        ),
    );
    Ok(RunOutcome {
        stages,
        elapsed_s,
        stale_nodes_after: stale,
        run_number,
        recovered,
        retention: keeper.map(|k| k.totals).unwrap_or_default(),
        keep: opts
            .retention
            .then(|| (cfg.retention.clone(), runs_dir.clone())),
        wall_jumps,
    })
}

/// A service namespace unique to this launcher process and run.
pub fn namespace_for(name: &str) -> String {
    let short: String = name.chars().take(10).collect();
    format!(
        "{short}-{}-{:x}",
        std::process::id(),
        (wall_ns() / 1_000_000) & 0xFFFFF
    )
}

/// Points `runs/latest` at the run folder (replacing an older link).
pub fn link_latest(runs_dir: &Path, run_dir: &Path) {
    let latest = runs_dir.join("latest");
    let _ = std::fs::remove_file(&latest);
    if let Some(name) = run_dir.file_name() {
        let _ = std::os::unix::fs::symlink(name, &latest);
    }
}
