#![warn(missing_docs)]
//! # skywatch-runtime
//!
//! Process plumbing shared by every skywatch stage: clocks, latency histograms
//! and counters written into the run folder, whole-line files, logging, the
//! common command line of a stage, and the iceoryx2 node of a process. It
//! depends on the contract only; the configuration is `skywatch-config`, media
//! input `skywatch-media`, the HTTP server `skywatch-http`.
//!
//! Run folder layout (`runs/<run-id>/`):
//! ```text
//! config.toml            effective configuration
//! summary.json           run summary (written by the launcher)
//! events.jsonl           event log (monitor)
//! mot/cam<N>.txt         MOTChallenge results per camera (monitor)
//! gt/cam<N>.txt          ground truth per camera (synthetic scene)
//! hist/<stage>.<pid>.<metric>.hdr   latency histograms (HdrHistogram V2)
//! stats/<stage>.<pid>.json          counters of each process instance
//! logs/<stage>.log       stderr of each stage
//! ```

pub mod files;
pub mod lines;
pub mod names;
pub mod stats;
pub mod waitset;

use std::path::{Path, PathBuf};
use std::time::Duration;

use clap::Args;
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use skywatch_contract::Ipc;

/// The binaries of the pipeline's stages, next to the `skywatch` supervisor.
pub const STAGE_BINARIES: [&str; 9] = [
    "capture",
    "tracker",
    "matcher",
    "monitor",
    "classifier",
    "metrics",
    "webview",
    "mqtt",
    "bridge",
];

pub use files::FileWriter;
pub use lines::LineFile;
pub use stats::{LatencyHistogram, StatsFile};
pub use waitset::{run_waitset, Flow, Handlers};

/// `name` as an identifier part (a metric name, an MQTT topic segment): ASCII
/// letters and digits in lower case, `_` for anything else.
pub fn slug(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() {
                c.to_ascii_lowercase()
            } else {
                '_'
            }
        })
        .collect()
}

/// CLOCK_MONOTONIC now, ns (the clock every message's capture time uses).
pub fn mono_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into the timespec we own.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Wall-clock time now, ns since the UNIX epoch: the one clock every wall time
/// of skywatch (events, files, MQTT) is read from. Capture times and every
/// duration use [`mono_ns`] instead, so setting the wall clock changes no
/// track and no latency.
///
/// `SKYWATCH_WALL_OFFSET_FILE` names a file holding a signed number of seconds
/// added to the system's wall clock, read again every 250 ms: it sets the wall
/// clock of a pipeline forwards and backwards as NTP or a box without a
/// real-time clock would, without touching the machine's clock (for tests).
pub fn wall_ns() -> u64 {
    let real = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as i128)
        .unwrap_or(0);
    (real + wall_offset::get() as i128).max(0) as u64
}

mod wall_offset {
    use std::sync::atomic::{AtomicI64, AtomicU64, Ordering};
    use std::sync::OnceLock;

    static FILE: OnceLock<Option<std::path::PathBuf>> = OnceLock::new();
    static OFFSET_NS: AtomicI64 = AtomicI64::new(0);
    static READ_AT: AtomicU64 = AtomicU64::new(0);

    /// The offset of `SKYWATCH_WALL_OFFSET_FILE`, ns (0 without it).
    pub fn get() -> i64 {
        let Some(path) = FILE
            .get_or_init(|| std::env::var_os("SKYWATCH_WALL_OFFSET_FILE").map(Into::into))
            .as_ref()
        else {
            return 0;
        };
        let now = super::mono_ns();
        let at = READ_AT.load(Ordering::Relaxed);
        if at == 0 || now.saturating_sub(at) > 250_000_000 {
            READ_AT.store(now, Ordering::Relaxed);
            if let Some(s) = std::fs::read_to_string(path)
                .ok()
                .and_then(|t| t.trim().trim_start_matches('+').parse::<f64>().ok())
            {
                OFFSET_NS.store((s * 1e9) as i64, Ordering::Relaxed);
            }
        }
        OFFSET_NS.load(Ordering::Relaxed)
    }
}

/// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns` (returns at once if past).
pub fn sleep_until_mono(deadline_ns: u64) {
    let now = mono_ns();
    if deadline_ns > now {
        std::thread::sleep(Duration::from_nanos(deadline_ns - now));
    }
}

/// Command-line arguments every stage takes from the launcher.
#[derive(Debug, Clone, Args)]
pub struct StageArgs {
    /// Effective pipeline configuration (TOML).
    #[arg(long)]
    pub config: PathBuf,
    /// Run folder to write outputs, histograms and counters into.
    #[arg(long)]
    pub run_dir: PathBuf,
    /// Service namespace of this pipeline.
    #[arg(long, default_value = "default")]
    pub namespace: String,
    /// CLOCK_MONOTONIC time of the run start, ns (0 = now).
    #[arg(long, default_value_t = 0)]
    pub start_mono_ns: u64,
    /// Instance number of this process within the run (0 = first start); restarted
    /// stages get the next number.
    #[arg(long, default_value_t = 0)]
    pub generation: u32,
    /// Exit when this process id is no longer the parent (the launcher died).
    #[arg(long)]
    pub parent_pid: Option<i32>,
}

impl StageArgs {
    /// The run's start on CLOCK_MONOTONIC, ns (now when not given).
    pub fn start_ns(&self) -> u64 {
        if self.start_mono_ns == 0 {
            mono_ns()
        } else {
            self.start_mono_ns
        }
    }
}

/// Logs to stderr; `RUST_LOG` overrides the level (default `info`), and
/// `IOX2_LOG_LEVEL` the level of iceoryx2 (default `Error`).
pub fn init_logging() {
    set_log_level_from_env_or(LogLevel::Error);
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(|| LossyStderr)
        .with_target(false)
        .try_init();
}

/// Bytes of log lines that could not be written (stderr on a full disk, a
/// closed pipe), since the process started.
pub fn log_bytes_lost() -> u64 {
    LOG_BYTES_LOST.load(std::sync::atomic::Ordering::Relaxed)
}

static LOG_BYTES_LOST: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// Standard error that never fails: a stage's log is its `logs/<stage>.log` in
/// the run folder, and a full disk must cost log lines, not the stage (the
/// logging library reports a failed write through `eprintln!`, which panics).
/// What could not be written is counted ([`log_bytes_lost`]).
struct LossyStderr;

impl std::io::Write for LossyStderr {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if std::io::stderr().write_all(buf).is_err() {
            LOG_BYTES_LOST.fetch_add(buf.len() as u64, std::sync::atomic::Ordering::Relaxed);
        }
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        let _ = std::io::stderr().flush();
        Ok(())
    }
}

/// Asks the kernel to send SIGTERM to this process when its parent dies, and exits
/// at once if the expected parent is already gone. Stages never outlive the
/// launcher.
pub fn die_with_parent(parent_pid: Option<i32>) {
    // SAFETY: prctl(PR_SET_PDEATHSIG) only sets a flag of this process.
    unsafe {
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
    }
    if let Some(p) = parent_pid {
        // SAFETY: getppid has no preconditions.
        if unsafe { libc::getppid() } != p {
            tracing::warn!("launcher {p} is gone; exiting");
            std::process::exit(0);
        }
    }
}

/// Creates the iceoryx2 node of a stage (cleaning up dead nodes of crashed
/// processes first). SIGINT/SIGTERM are turned into termination requests seen by
/// `node.wait` and WaitSets.
pub fn create_node(name: &str) -> anyhow::Result<Node<Ipc>> {
    set_log_level_from_env_or(LogLevel::Error);
    let node_name = NodeName::new(name).ipc(format_args!("node name {name}"))?;
    let node = NodeBuilder::new()
        .name(&node_name)
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<Ipc>()
        .ipc(format_args!("creating iceoryx2 node {name}"))?;
    let _ = node.try_cleanup_dead_nodes();
    Ok(node)
}

/// Subscriber of one camera's track batches.
pub type TrackSubscriber =
    iceoryx2::port::subscriber::Subscriber<Ipc, skywatch_contract::TrackBatch, ()>;
/// Listener of an event service.
pub type EventListener = iceoryx2::port::listener::Listener<Ipc>;

/// A subscriber and an event listener on the track service of every camera in
/// `cameras` (for stages that consume all cameras' tracks in one WaitSet).
pub fn subscribe_all_tracks(
    node: &Node<Ipc>,
    names: &skywatch_contract::Names,
    cameras: &[u32],
    delivery: skywatch_contract::Delivery,
    stage: &str,
) -> anyhow::Result<(Vec<TrackSubscriber>, Vec<EventListener>)> {
    let mut subs = Vec::with_capacity(cameras.len());
    let mut listeners = Vec::with_capacity(cameras.len());
    for &c in cameras {
        let svc = skywatch_contract::open_tracks(node, names, c, delivery)?;
        subs.push(
            svc.subscriber_builder()
                .create()
                .ipc(format_args!("{stage}: track subscriber of camera {c}"))?,
        );
        let ev = skywatch_contract::open_event(node, &names.tracks(c))?;
        listeners.push(
            ev.listener_builder()
                .create()
                .ipc(format_args!("{stage}: track listener of camera {c}"))?,
        );
    }
    Ok((subs, listeners))
}

/// Subscriber of the global tracks.
pub type GlobalSubscriber =
    iceoryx2::port::subscriber::Subscriber<Ipc, skywatch_contract::GlobalTrackBatch, ()>;
/// Subscriber of the alerts.
pub type AlertSubscriber =
    iceoryx2::port::subscriber::Subscriber<Ipc, skywatch_contract::Alert, ()>;

/// A subscriber and a listener of the global tracks.
pub fn subscribe_global(
    node: &Node<Ipc>,
    names: &skywatch_contract::Names,
    stage: &str,
) -> anyhow::Result<(GlobalSubscriber, EventListener)> {
    let svc = skywatch_contract::open_global(node, names)?;
    let sub = svc
        .subscriber_builder()
        .create()
        .ipc(format_args!("{stage}: global subscriber"))?;
    let ev = skywatch_contract::open_event(node, &names.global())?;
    let l = ev
        .listener_builder()
        .create()
        .ipc(format_args!("{stage}: global listener"))?;
    Ok((sub, l))
}

/// A subscriber and a listener of the alerts.
pub fn subscribe_alerts(
    node: &Node<Ipc>,
    names: &skywatch_contract::Names,
    stage: &str,
) -> anyhow::Result<(AlertSubscriber, EventListener)> {
    let svc = skywatch_contract::open_alerts(node, names)?;
    let sub = svc
        .subscriber_builder()
        .create()
        .ipc(format_args!("{stage}: alert subscriber"))?;
    let ev = skywatch_contract::open_event(node, &names.alerts())?;
    let l = ev
        .listener_builder()
        .create()
        .ipc(format_args!("{stage}: alert listener"))?;
    Ok((sub, l))
}

static STOP_REQUESTED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

extern "C" fn on_stop_signal(_: libc::c_int) {
    STOP_REQUESTED.store(true, std::sync::atomic::Ordering::SeqCst);
}

/// Turns SIGINT and SIGTERM into a flag the stage polls (for stages whose loop
/// is not an iceoryx2 WaitSet, or that must finish their own work first).
pub fn stop_on_signals() -> &'static std::sync::atomic::AtomicBool {
    // SAFETY: the handler only stores into an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(
            libc::SIGINT,
            on_stop_signal as *const () as libc::sighandler_t,
        );
        libc::signal(
            libc::SIGTERM,
            on_stop_signal as *const () as libc::sighandler_t,
        );
    }
    &STOP_REQUESTED
}

/// Lowers the scheduling priority of this process (0..=19) so that it yields
/// the CPU to the frame path; threads created later inherit it.
pub fn set_niceness(nice: i32) -> bool {
    if nice <= 0 {
        return true;
    }
    // SAFETY: setpriority on this process only.
    unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, nice) == 0 }
}

/// Hands the heap's free pages back to the system (glibc `malloc_trim`). Stages
/// that create and drop many small maps per track (matcher, monitor) call it now
/// and then, so their resident size follows what they hold rather than the
/// allocator's high-water mark. Returns true when memory was released.
pub fn release_free_heap() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: malloc_trim only walks the allocator's own free lists.
        unsafe { libc::malloc_trim(0) == 1 }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

/// Reads one byte of every page of this process's iceoryx2 shared-memory
/// mappings, so they are resident before the hot path first touches them: no page
/// fault on a frame sample used for the first time (a latency spike), and a
/// resident size that does not creep up as new sample slots come into use.
/// Returns the bytes touched.
pub fn prefault_shared_memory() -> u64 {
    let Ok(maps) = std::fs::read_to_string("/proc/self/maps") else {
        return 0;
    };
    let mut touched = 0u64;
    for line in maps.lines() {
        let mut f = line.split_whitespace();
        let (Some(range), Some(perms)) = (f.next(), f.next()) else {
            continue;
        };
        let path = line.split_whitespace().nth(5).unwrap_or("");
        if !path.starts_with("/dev/shm/iox2_") || !perms.starts_with('r') {
            continue;
        }
        let Some((a, b)) = range.split_once('-') else {
            continue;
        };
        let (Ok(start), Ok(end)) = (usize::from_str_radix(a, 16), usize::from_str_radix(b, 16))
        else {
            continue;
        };
        let mut addr = start;
        while addr < end {
            // SAFETY: the range is a readable mapping of this process (from its
            // own /proc/self/maps); a volatile read of one byte changes nothing.
            unsafe {
                std::ptr::read_volatile(addr as *const u8);
            }
            addr += 4096;
        }
        touched += (end - start) as u64;
    }
    touched
}

/// Removes what dead iceoryx2 nodes left behind (after a crash or at launcher
/// start). Returns the number of dead nodes cleaned.
pub fn cleanup_dead_nodes() -> usize {
    let config = iceoryx2::config::Config::global_config();
    let mut dead = Vec::new();
    let _ = Node::<Ipc>::list(config, |state| {
        if let NodeState::Dead(d) = state {
            dead.push(d);
        }
        CallbackProgression::Continue
    });
    let mut n = 0;
    for d in dead {
        if d.try_remove_stale_resources().is_ok() {
            n += 1;
        }
    }
    n
}

/// Process ids of live iceoryx2 nodes whose name starts with `prefix`.
pub fn live_nodes(prefix: &str) -> Vec<u32> {
    let config = iceoryx2::config::Config::global_config();
    let mut pids = Vec::new();
    let _ = Node::<Ipc>::list(config, |state| {
        if let NodeState::Alive(a) = &state {
            if let Some(details) = a.details() {
                if details.name().as_str().starts_with(prefix) {
                    pids.push(details.process_id().value() as u32);
                }
            }
        }
        CallbackProgression::Continue
    });
    pids
}

/// Paths inside a run folder.
#[derive(Debug, Clone)]
pub struct RunDir {
    /// The run folder itself.
    pub root: PathBuf,
}

impl RunDir {
    /// The paths of the run folder `root`.
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }
    /// Creates the sub-folders.
    pub fn create(&self) -> std::io::Result<()> {
        for d in ["mot", "gt", "hist", "stats", "logs", "state"] {
            std::fs::create_dir_all(self.root.join(d))?;
        }
        Ok(())
    }
    /// `mot/cam<N>.txt`: a camera's MOTChallenge results.
    pub fn mot(&self, camera: u32) -> PathBuf {
        self.root.join("mot").join(format!("cam{camera}.txt"))
    }
    /// `gt/cam<N>.txt`: a camera's ground truth (synthetic scenes).
    pub fn gt(&self, camera: u32) -> PathBuf {
        self.root.join("gt").join(format!("cam{camera}.txt"))
    }
    /// `events.jsonl`: the event log.
    pub fn events(&self) -> PathBuf {
        self.root.join("events.jsonl")
    }
    /// `hist/`: latency histograms.
    pub fn hist_dir(&self) -> PathBuf {
        self.root.join("hist")
    }
    /// `stats/`: counters of every process.
    pub fn stats_dir(&self) -> PathBuf {
        self.root.join("stats")
    }
    /// `logs/`: each stage's log.
    pub fn logs_dir(&self) -> PathBuf {
        self.root.join("logs")
    }
    /// `summary.json`: the run summary.
    pub fn summary(&self) -> PathBuf {
        self.root.join("summary.json")
    }
    /// `config.toml`: the effective configuration.
    pub fn config(&self) -> PathBuf {
        self.root.join("config.toml")
    }
    /// Restart caches of the run's stages (the synthetic renderer's
    /// precomputation, megabytes per camera): in the system's temporary
    /// folder, not the run folder, so they never count against retention;
    /// removed by the launcher at the end of the run.
    pub fn cache_dir(&self) -> PathBuf {
        std::env::temp_dir().join(format!(
            "skywatch-cache-{:016x}",
            files::folder_hash(&self.root)
        ))
    }
    /// `state/`: what a restarted stage takes over.
    pub fn state_dir(&self) -> PathBuf {
        self.root.join("state")
    }
    /// `state/run.json`: the run's number in its runs folder and the first
    /// global id of its range, written by the launcher before any stage starts.
    pub fn run_info(&self) -> PathBuf {
        self.state_dir().join("run.json")
    }
    /// Writes [`RunDir::run_info`] for run number `n` (global ids from
    /// `n * ids_per_run`).
    pub fn write_run_info(&self, n: u64, ids_per_run: u64) -> std::io::Result<()> {
        std::fs::create_dir_all(self.state_dir())?;
        let doc = format!(
            "{{\"run_number\":{n},\"global_id_base\":{}}}\n",
            n.saturating_mul(ids_per_run)
        );
        write_atomic(&self.run_info(), doc.as_bytes())
    }
    /// The run's first global id ([`RunDir::run_info`]); 0 when the file is
    /// missing or unreadable (a run started without the launcher).
    pub fn global_id_base(&self) -> u64 {
        std::fs::read_to_string(self.run_info())
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .and_then(|v| v.get("global_id_base").and_then(|b| b.as_u64()))
            .unwrap_or(0)
    }
}

/// Writes `bytes` to `path` atomically (temporary file + rename), so a reader or a
/// crash never sees half a file. A write that fails (a full disk) removes its
/// temporary file and leaves the previous `path` as it was.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let tmp = path.with_extension(format!(
        "{}.tmp",
        path.extension().and_then(|e| e.to_str()).unwrap_or("")
    ));
    let done = std::fs::write(&tmp, bytes).and_then(|()| std::fs::rename(&tmp, path));
    if done.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    done
}

/// `path` resolved as [`repo_file`] does, or as given when no such file exists
/// (so an error about it names the path the configuration gave).
pub fn resolve_file(path: &str) -> std::path::PathBuf {
    repo_file(path).unwrap_or_else(|| std::path::PathBuf::from(path))
}

/// A file of the project: `rel` itself when it exists (absolute, or relative to
/// the working folder), else `$SKYWATCH_ROOT/rel`, else relative to the project
/// folder of the running executable (`target/release/..`).
pub fn repo_file(rel: &str) -> Option<std::path::PathBuf> {
    let direct = std::path::PathBuf::from(rel);
    if direct.is_absolute() {
        return direct.exists().then_some(direct);
    }
    let mut roots = vec![std::path::PathBuf::from(".")];
    if let Ok(r) = std::env::var("SKYWATCH_ROOT") {
        roots.push(std::path::PathBuf::from(r));
    }
    if let Ok(exe) = std::env::current_exe() {
        if let Some(d) = exe
            .parent()
            .and_then(|p| p.parent())
            .and_then(|p| p.parent())
        {
            roots.push(d.to_path_buf());
        }
    }
    roots.into_iter().map(|r| r.join(rel)).find(|p| p.exists())
}

/// iceoryx2's errors (which are `Debug` only) turned into errors that name what
/// failed: `port.publish().ipc("tracker-0: track publisher")?`. Nothing is
/// formatted unless there is an error.
pub trait IpcContext<T> {
    /// The error as `<what>: <error>`.
    fn ipc(self, what: impl std::fmt::Display) -> anyhow::Result<T>;
}

impl<T, E: std::fmt::Debug> IpcContext<T> for Result<T, E> {
    fn ipc(self, what: impl std::fmt::Display) -> anyhow::Result<T> {
        self.map_err(|e| anyhow::anyhow!("{what}: {e:?}"))
    }
}
