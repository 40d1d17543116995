//! The systemd notification protocol (`sd_notify(3)`), for `Type=notify` units.
//!
//! systemd passes a datagram socket in `$NOTIFY_SOCKET` (a path, or an abstract
//! name written `@name`) and, with `WatchdogSec=`, the watchdog period in
//! `$WATCHDOG_USEC`. The supervisor sends `READY=1` once every stage is up,
//! `WATCHDOG=1` from its loop at half the period, `STATUS=…` lines and
//! `STOPPING=1`. Outside systemd (no `$NOTIFY_SOCKET`) every call does nothing.

use std::os::unix::net::UnixDatagram;
use std::time::{Duration, Instant};

use tracing::warn;

/// A connection to the service manager, or nothing when not run by one.
pub struct Notifier {
    socket: Option<(UnixDatagram, String)>,
    watchdog_every: Option<Duration>,
    last_watchdog: Option<Instant>,
    failed: bool,
}

impl Notifier {
    /// From `$NOTIFY_SOCKET` and `$WATCHDOG_USEC` (ignored when
    /// `$WATCHDOG_PID` names another process, as `sd_watchdog_enabled` does).
    pub fn from_env() -> Self {
        let socket = std::env::var("NOTIFY_SOCKET")
            .ok()
            .filter(|s| !s.is_empty())
            .and_then(|addr| match UnixDatagram::unbound() {
                Ok(s) => Some((s, addr)),
                Err(e) => {
                    warn!("NOTIFY_SOCKET is set but no socket can be made: {e}");
                    None
                }
            });
        let for_us = std::env::var("WATCHDOG_PID")
            .ok()
            .and_then(|p| p.parse::<u32>().ok())
            .is_none_or(|p| p == std::process::id());
        let watchdog_every = std::env::var("WATCHDOG_USEC")
            .ok()
            .and_then(|u| u.parse::<u64>().ok())
            .filter(|&u| u > 0 && for_us)
            .map(|u| Duration::from_micros(u / 2));
        Self {
            socket,
            watchdog_every,
            last_watchdog: None,
            failed: false,
        }
    }

    /// Is a service manager listening?
    pub fn active(&self) -> bool {
        self.socket.is_some()
    }

    /// Sends one notification (`KEY=VALUE` lines). A failure is logged once and
    /// never stops the pipeline.
    pub fn send(&mut self, state: &str) {
        let Some((sock, addr)) = self.socket.as_ref() else {
            return;
        };
        if let Err(e) = send_to(sock, addr, state.as_bytes()) {
            if !self.failed {
                warn!("cannot notify systemd at {addr}: {e}");
            }
            self.failed = true;
        }
    }

    /// `WATCHDOG=1` when half the watchdog period has passed since the last one.
    pub fn watchdog(&mut self) {
        let Some(every) = self.watchdog_every else {
            return;
        };
        if self.last_watchdog.is_none_or(|t| t.elapsed() >= every) {
            self.last_watchdog = Some(Instant::now());
            self.send("WATCHDOG=1");
        }
    }
}

fn send_to(sock: &UnixDatagram, addr: &str, msg: &[u8]) -> std::io::Result<usize> {
    if let Some(name) = addr.strip_prefix('@') {
        #[cfg(target_os = "linux")]
        {
            use std::os::linux::net::SocketAddrExt;
            let a = std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes())?;
            return sock.send_to_addr(msg, &a);
        }
        #[cfg(not(target_os = "linux"))]
        {
            let _ = name;
            return Err(std::io::Error::other("abstract sockets need Linux"));
        }
    }
    sock.send_to(msg, addr)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn notifications_reach_a_path_socket_and_an_abstract_one() {
        let dir = std::env::temp_dir().join(format!("sdnotify-{}", std::process::id()));
        let _ = std::fs::create_dir_all(&dir);
        let path = dir.join("notify.sock");
        let _ = std::fs::remove_file(&path);
        let rx = UnixDatagram::bind(&path).unwrap();
        let tx = UnixDatagram::unbound().unwrap();
        send_to(&tx, path.to_str().unwrap(), b"READY=1").unwrap();
        let mut buf = [0u8; 64];
        let n = rx.recv(&mut buf).unwrap();
        assert_eq!(&buf[..n], b"READY=1");

        use std::os::linux::net::SocketAddrExt;
        let name = format!("skywatch-sdnotify-test-{}", std::process::id());
        let a = std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes()).unwrap();
        let rx2 = UnixDatagram::bind_addr(&a).unwrap();
        send_to(&tx, &format!("@{name}"), b"WATCHDOG=1").unwrap();
        let n = rx2.recv(&mut buf).unwrap();
        assert_eq!(&buf[..n], b"WATCHDOG=1");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn without_a_service_manager_nothing_is_sent_and_nothing_fails() {
        let mut n = Notifier {
            socket: None,
            watchdog_every: Some(Duration::from_millis(1)),
            last_watchdog: None,
            failed: false,
        };
        n.send("READY=1");
        n.watchdog();
        assert!(!n.active());
        assert!(!n.failed);
    }
}
