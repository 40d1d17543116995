//! What /proc says of a stage's process: CPU time, memory, its children.

/// CPU seconds (user + system) and peak RSS (kB) of a live process, from /proc.
pub fn proc_usage(pid: u32) -> Option<(f64, u64)> {
    Some((proc_state(pid)?.1, status_kb(pid, "VmHWM:")?))
}

/// (pid, parent pid) of every live process, from /proc.
pub fn process_parents() -> Vec<(u32, u32)> {
    std::fs::read_dir("/proc")
        .map(|d| {
            d.flatten()
                .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
                .filter_map(|p| {
                    let stat = std::fs::read_to_string(format!("/proc/{p}/stat")).ok()?;
                    let ppid = stat
                        .rsplit_once(')')?
                        .1
                        .split_whitespace()
                        .nth(1)?
                        .parse()
                        .ok()?;
                    Some((p, ppid))
                })
                .collect()
        })
        .unwrap_or_default()
}

/// CPU seconds (user + system) of the live descendants of `pid` (children,
/// their children, …) in `parents` ([`process_parents`], read once for all).
pub fn descendants_cpu_s(pid: u32, parents: &[(u32, u32)]) -> f64 {
    let mut found = vec![pid];
    let mut i = 0;
    while i < found.len() {
        let parent = found[i];
        found.extend(
            parents
                .iter()
                .filter(|(_, pp)| *pp == parent)
                .map(|(p, _)| *p),
        );
        i += 1;
    }
    found[1..]
        .iter()
        .filter_map(|&p| proc_state(p).map(|(_, cpu)| cpu))
        .fold(0.0, |a, b| a + b)
}

/// Scheduler state letter (`R` runnable, `S` sleeping, `T` stopped, …) and CPU
/// seconds (user + system) of a live process, from one read of its
/// `/proc/<pid>/stat`.
pub fn proc_state(pid: u32) -> Option<(char, f64)> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command name (which may hold spaces) start after ')'.
    let rest = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let state = f.first()?.chars().next()?;
    // utime and stime are fields 14 and 15 of the whole line: 12 and 13 here.
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as f64;
    Some((state, ticks / hz))
}

/// A `kB` field of `/proc/<pid>/status` (`VmRSS:`, `VmHWM:`).
pub fn status_kb(pid: u32, key: &str) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find(|l| l.starts_with(key))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|v| v.parse().ok())
}
