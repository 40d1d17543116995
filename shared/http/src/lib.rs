#![warn(missing_docs)]
//! A small HTTP/1.1 server for the stages that answer operators (metrics, web
//! view): GET only, one request per connection.
//!
//! It is one `poll(2)` loop over non-blocking sockets on the calling thread, so
//! no client can hold it: a connection that sends nothing, or drips its request a
//! byte at a time, only occupies a slot until its deadline (`HEAD_DEADLINE` from
//! accept to the end of its request head, `WRITE_DEADLINE` to take the answer);
//! a request head over `MAX_REQUEST` bytes is answered 431 and closed; when all
//! `MAX_CONNECTIONS` slots are taken, the oldest connection still sending its
//! request is dropped for the new one. Requests are answered as soon as their head
//! is complete, whatever the other connections do. The stage's heartbeat must not
//! run in the handler: it reads [`Counters`] from its own loop.

use skywatch_runtime::names::counter;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::os::fd::AsRawFd;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// Largest request head read, bytes.
pub const MAX_REQUEST: usize = 8 * 1024;
/// Connections served at once; more evict the oldest unfinished one.
pub const MAX_CONNECTIONS: usize = 256;
/// Time from accept to a complete request head.
pub const HEAD_DEADLINE: Duration = Duration::from_secs(2);
/// Time a client has to take its answer.
pub const WRITE_DEADLINE: Duration = Duration::from_secs(5);

/// The listen address cannot be bound (in use, not local, no permission).
#[derive(Debug, thiserror::Error)]
#[error("cannot listen on {addr}: {source}")]
pub struct BindError {
    /// The address asked for.
    pub addr: String,
    /// Why it could not be bound.
    #[source]
    pub source: std::io::Error,
}

/// Exit code of a serving stage that failed with `e`: 3 when its address
/// cannot be bound or its credential is missing (that does not heal by
/// restarting; the launcher does not restart it), else 2.
pub fn exit_code(e: &anyhow::Error) -> i32 {
    if e.downcast_ref::<BindError>().is_some()
        || e.downcast_ref::<skywatch_config::secrets::SecretError>()
            .is_some()
    {
        3
    } else {
        2
    }
}

/// One answer: status line text, content type, body.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Response {
    /// Status code and reason, e.g. `200 OK`.
    pub status: &'static str,
    /// `Content-Type` of the body.
    pub content_type: &'static str,
    /// The body, sent with its `Content-Length`.
    pub body: Vec<u8>,
    /// `Cache-Control: no-store` (live content).
    pub no_store: bool,
    /// Further header lines (name, value).
    pub headers: Vec<(&'static str, String)>,
}

impl Response {
    /// `200 OK` with this body, not to be cached.
    pub fn ok(content_type: &'static str, body: Vec<u8>) -> Self {
        Self {
            status: "200 OK",
            content_type,
            body,
            no_store: true,
            headers: Vec::new(),
        }
    }

    /// A status other than 200 with a short text body.
    pub fn status(status: &'static str, text: &str) -> Self {
        Self {
            status,
            content_type: "text/plain; charset=utf-8",
            body: format!("{text}\n").into_bytes(),
            no_store: true,
            headers: Vec::new(),
        }
    }

    /// `404 Not Found` with a hint of what exists.
    pub fn not_found(hint: &str) -> Self {
        Self::status("404 Not Found", hint)
    }

    /// The whole answer as sent: status line, head and body.
    fn to_bytes(&self) -> Vec<u8> {
        let mut head = format!(
            "HTTP/1.1 {}\r\nContent-Type: {}\r\nContent-Length: {}\r\n",
            self.status,
            self.content_type,
            self.body.len()
        );
        if self.no_store {
            head.push_str("Cache-Control: no-store\r\n");
        }
        for (k, v) in &self.headers {
            // A value never carries a line break into the head.
            let v: String = v.chars().filter(|c| *c != '\r' && *c != '\n').collect();
            head.push_str(&format!("{k}: {v}\r\n"));
        }
        head.push_str("Connection: close\r\n\r\n");
        let mut out = head.into_bytes();
        out.extend_from_slice(&self.body);
        out
    }
}

/// The request line of a GET: path and query string (without `?`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Request<'a> {
    /// The path, from its leading `/`.
    pub path: &'a str,
    /// The query string, empty when there is none.
    pub query: &'a str,
}

/// Binds `addr` (an error that names it when it cannot).
pub fn bind(addr: &str) -> Result<(TcpListener, SocketAddr), BindError> {
    let err = |source| BindError {
        addr: addr.to_string(),
        source,
    };
    let listener = TcpListener::bind(addr).map_err(err)?;
    listener.set_nonblocking(true).map_err(err)?;
    let local = listener.local_addr().map_err(err)?;
    Ok((listener, local))
}

/// Who may ask: everyone (a loopback listener), or clients that present a
/// bearer token or a basic-auth user and password. Clients connecting from
/// loopback never need one, so local tools keep working.
#[derive(Clone, Default, PartialEq, Eq)]
pub struct Auth {
    /// `Bearer <token>`.
    bearer: Option<String>,
    /// `Basic <base64(user:password)>`.
    basic: Option<String>,
    /// Ask loopback clients too.
    everywhere: bool,
}

impl std::fmt::Debug for Auth {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Auth")
            .field("bearer", &self.bearer.as_ref().map(|_| "<redacted>"))
            .field("basic", &self.basic.as_ref().map(|_| "<redacted>"))
            .finish()
    }
}

impl Auth {
    /// No credential asked.
    pub fn open() -> Self {
        Self::default()
    }

    /// A bearer token and/or a user and password (empty = not used).
    pub fn new(token: &str, username: &str, password: &str) -> Self {
        Self {
            bearer: (!token.is_empty()).then(|| token.to_string()),
            basic: (!username.is_empty())
                .then(|| base64(format!("{username}:{password}").as_bytes())),
            everywhere: false,
        }
    }

    /// The credential of a listener (`metrics`, `webview`), with
    /// `{SKYWATCH_…}` placeholders filled in from the environment or systemd
    /// credentials.
    pub fn of(
        l: &skywatch_config::Listener<'_>,
    ) -> Result<Self, skywatch_config::secrets::SecretError> {
        use skywatch_config::secrets::expand;
        let key = |k: &str| format!("{}.{k}", l.section);
        Ok(Self::new(
            &expand(l.token, &key("token"))?,
            &expand(l.username, &key("username"))?,
            &expand(l.password, &key("password"))?,
        ))
    }

    /// Asks clients on loopback too.
    pub fn everywhere(mut self) -> Self {
        self.everywhere = true;
        self
    }

    /// Does it let every client in (no token, no password)?
    pub fn is_open(&self) -> bool {
        self.bearer.is_none() && self.basic.is_none()
    }

    /// Does the request head carry an accepted `Authorization` header?
    fn allows(&self, head: &[u8]) -> bool {
        let Ok(text) = std::str::from_utf8(head) else {
            return false;
        };
        text.split("\r\n").skip(1).any(|line| {
            let Some((name, value)) = line.split_once(':') else {
                return false;
            };
            if !name.trim().eq_ignore_ascii_case("authorization") {
                return false;
            }
            let value = value.trim();
            let (scheme, cred) = value.split_once(' ').unwrap_or((value, ""));
            let cred = cred.trim();
            let wanted = if scheme.eq_ignore_ascii_case("bearer") {
                self.bearer.as_deref()
            } else if scheme.eq_ignore_ascii_case("basic") {
                self.basic.as_deref()
            } else {
                None
            };
            wanted.is_some_and(|w| same(w.as_bytes(), cred.as_bytes()))
        })
    }
}

/// Compares in time that depends on the lengths only.
fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Standard base64 with padding.
fn base64(bytes: &[u8]) -> String {
    const ABC: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [
            chunk[0],
            *chunk.get(1).unwrap_or(&0),
            *chunk.get(2).unwrap_or(&0),
        ];
        let n = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        for i in 0..4 {
            if i <= chunk.len() {
                out.push(ABC[(n >> (18 - 6 * i) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

pub use skywatch_config::is_loopback;

/// Counters of a serving loop, readable from another thread while it runs.
#[derive(Debug, Default)]
pub struct Counters {
    requests: AtomicU64,
    bad_requests: AtomicU64,
    timed_out: AtomicU64,
    evicted: AtomicU64,
    open: AtomicU64,
    unauthorized: AtomicU64,
}

/// A reading of [`Counters`].
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct ServeCounters {
    /// Requests answered by the handler.
    pub requests: u64,
    /// Requests refused (not GET, head too large, malformed) or failed in writing.
    pub bad_requests: u64,
    /// Connections closed at their deadline.
    pub timed_out: u64,
    /// Unfinished connections dropped to make room for a new one.
    pub evicted: u64,
    /// Connections open now.
    pub open: u64,
    /// Requests without an accepted credential (answered 401).
    pub unauthorized: u64,
}

impl Counters {
    /// The counters now.
    pub fn get(&self) -> ServeCounters {
        ServeCounters {
            requests: self.requests.load(Ordering::Relaxed),
            bad_requests: self.bad_requests.load(Ordering::Relaxed),
            timed_out: self.timed_out.load(Ordering::Relaxed),
            evicted: self.evicted.load(Ordering::Relaxed),
            open: self.open.load(Ordering::Relaxed),
            unauthorized: self.unauthorized.load(Ordering::Relaxed),
        }
    }

    fn bump(c: &AtomicU64) {
        c.fetch_add(1, Ordering::Relaxed);
    }
}

impl ServeCounters {
    /// Writes the counters into a stage's counters file.
    pub fn record(&self, stats: &mut skywatch_runtime::StatsFile) {
        stats.set(counter::REQUESTS, self.requests);
        stats.set(counter::BAD_REQUESTS, self.bad_requests);
        stats.set(counter::HTTP_TIMED_OUT, self.timed_out);
        stats.set(counter::HTTP_EVICTED, self.evicted);
        stats.set(counter::HTTP_OPEN, self.open);
        stats.set(counter::HTTP_UNAUTHORIZED, self.unauthorized);
    }
}

/// One client connection.
struct Conn {
    stream: TcpStream,
    accepted: Instant,
    deadline: Instant,
    head: Vec<u8>,
    /// The answer and how much of it is sent; `None` while reading the head.
    out: Option<(Vec<u8>, usize)>,
    /// The client connected from loopback (needs no credential).
    local: bool,
}

enum Progress {
    Open,
    Done,
    Failed,
}

impl Conn {
    /// Reads what is there; answers once the head is complete.
    fn read(
        &mut self,
        handler: &mut impl FnMut(&Request) -> Response,
        counters: &Counters,
        auth: &Auth,
    ) -> Progress {
        let mut buf = [0u8; 4096];
        loop {
            match self.stream.read(&mut buf) {
                Ok(0) => return Progress::Failed,
                Ok(n) => {
                    // Only the new bytes (and the three before) can complete the head.
                    let from = self.head.len().saturating_sub(3);
                    self.head.extend_from_slice(&buf[..n]);
                    if self.head[from..].windows(4).any(|w| w == b"\r\n\r\n") {
                        let asked = !self.local || auth.everywhere;
                        if asked && !auth.is_open() && !auth.allows(&self.head) {
                            Counters::bump(&counters.unauthorized);
                            let mut r =
                                Response::status("401 Unauthorized", "credentials required");
                            r.headers.push((
                                "WWW-Authenticate",
                                "Basic realm=\"skywatch\", charset=\"UTF-8\"".into(),
                            ));
                            return self.start_answer(r);
                        }
                        let r = answer(&self.head, handler);
                        if r.status.starts_with("200") || r.status.starts_with("404") {
                            Counters::bump(&counters.requests);
                        } else {
                            Counters::bump(&counters.bad_requests);
                        }
                        return self.start_answer(r);
                    }
                    if self.head.len() > MAX_REQUEST {
                        Counters::bump(&counters.bad_requests);
                        return self.start_answer(Response::status(
                            "431 Request Header Fields Too Large",
                            "request too large",
                        ));
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return Progress::Open,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(_) => return Progress::Failed,
            }
        }
    }

    fn start_answer(&mut self, r: Response) -> Progress {
        self.head = Vec::new();
        self.out = Some((r.to_bytes(), 0));
        self.deadline = Instant::now() + WRITE_DEADLINE;
        self.write()
    }

    /// Sends what the socket takes of the answer.
    fn write(&mut self) -> Progress {
        let Some((out, sent)) = self.out.as_mut() else {
            return Progress::Open;
        };
        while *sent < out.len() {
            match self.stream.write(&out[*sent..]) {
                Ok(0) => return Progress::Failed,
                Ok(n) => *sent += n,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return Progress::Open,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(_) => return Progress::Failed,
            }
        }
        let _ = self.stream.shutdown(std::net::Shutdown::Write);
        Progress::Done
    }
}

/// The answer to one complete request head.
fn answer(head: &[u8], handler: &mut impl FnMut(&Request) -> Response) -> Response {
    let end = head
        .windows(2)
        .position(|w| w == b"\r\n")
        .unwrap_or(head.len());
    let Ok(line) = std::str::from_utf8(&head[..end]) else {
        return Response::status("400 Bad Request", "request line is not UTF-8");
    };
    let mut parts = line.split_whitespace();
    let (method, target, version) = (
        parts.next().unwrap_or(""),
        parts.next().unwrap_or(""),
        parts.next().unwrap_or(""),
    );
    if !version.starts_with("HTTP/1.") || !target.starts_with('/') {
        return Response::status("400 Bad Request", "malformed request line");
    }
    if method != "GET" {
        return Response::status("405 Method Not Allowed", "GET only");
    }
    let (path, query) = target.split_once('?').unwrap_or((target, ""));
    handler(&Request { path, query })
}

/// Accepts and answers requests until `stop` is set. Never blocks on a client.
/// Clients not on loopback must satisfy `auth`.
pub fn serve(
    listener: &TcpListener,
    stop: &AtomicBool,
    counters: &Counters,
    auth: &Auth,
    mut handler: impl FnMut(&Request) -> Response,
) {
    let _ = listener.set_nonblocking(true);
    let mut conns: Vec<Conn> = Vec::new();
    let mut fds: Vec<libc::pollfd> = Vec::new();
    while !stop.load(Ordering::SeqCst) {
        fds.clear();
        fds.push(libc::pollfd {
            fd: listener.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        });
        for c in &conns {
            let events = if c.out.is_some() {
                libc::POLLOUT
            } else {
                libc::POLLIN
            };
            fds.push(libc::pollfd {
                fd: c.stream.as_raw_fd(),
                events,
                revents: 0,
            });
        }
        // Wake at the next deadline, and at least every 50 ms to see `stop`.
        let now = Instant::now();
        let wait = conns
            .iter()
            .map(|c| c.deadline.saturating_duration_since(now))
            .min()
            .unwrap_or(Duration::MAX)
            .min(Duration::from_millis(50));
        // SAFETY: `fds` is a valid array of `fds.len()` pollfd structs.
        let n = unsafe {
            libc::poll(
                fds.as_mut_ptr(),
                fds.len() as libc::nfds_t,
                wait.as_millis() as libc::c_int,
            )
        };
        if n < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() != std::io::ErrorKind::Interrupted {
                tracing::warn!("http: poll: {e}");
                std::thread::sleep(Duration::from_millis(10));
            }
            continue;
        }
        // Connections with something to do, newest state first; then deadlines.
        let mut keep = vec![true; conns.len()];
        for (i, c) in conns.iter_mut().enumerate() {
            let rev = fds[i + 1].revents;
            if rev == 0 {
                continue;
            }
            let p = if c.out.is_some() {
                c.write()
            } else if rev & (libc::POLLIN | libc::POLLHUP | libc::POLLERR) != 0 {
                c.read(&mut handler, counters, auth)
            } else {
                Progress::Open
            };
            match p {
                Progress::Open => {}
                Progress::Done => keep[i] = false,
                Progress::Failed => {
                    if c.out.is_some() {
                        Counters::bump(&counters.bad_requests);
                    }
                    keep[i] = false;
                }
            }
        }
        let now = Instant::now();
        for (i, c) in conns.iter().enumerate() {
            if keep[i] && now >= c.deadline {
                Counters::bump(&counters.timed_out);
                keep[i] = false;
            }
        }
        let mut k = keep.iter();
        conns.retain(|_| *k.next().unwrap_or(&false));
        if fds[0].revents & libc::POLLIN != 0 {
            accept_all(listener, &mut conns, counters);
        }
        counters.open.store(conns.len() as u64, Ordering::Relaxed);
    }
}

/// Takes every pending connection; a full table drops its oldest unfinished one.
fn accept_all(listener: &TcpListener, conns: &mut Vec<Conn>, counters: &Counters) {
    loop {
        match listener.accept() {
            Ok((stream, peer)) => {
                if stream.set_nonblocking(true).is_err() {
                    continue;
                }
                let _ = stream.set_nodelay(true);
                if conns.len() >= MAX_CONNECTIONS {
                    let oldest = conns
                        .iter()
                        .enumerate()
                        .filter(|(_, c)| c.out.is_none())
                        .min_by_key(|(_, c)| c.accepted)
                        .map(|(i, _)| i);
                    match oldest {
                        Some(i) => {
                            conns.swap_remove(i);
                            Counters::bump(&counters.evicted);
                        }
                        None => {
                            // Every slot is sending an answer: this one waits for none.
                            Counters::bump(&counters.evicted);
                            continue;
                        }
                    }
                }
                let now = Instant::now();
                conns.push(Conn {
                    stream,
                    accepted: now,
                    deadline: now + HEAD_DEADLINE,
                    head: Vec::with_capacity(512),
                    out: None,
                    local: peer.ip().is_loopback(),
                });
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => {
                // Out of file descriptors or a reset before accept: try again later.
                tracing::debug!("http: accept: {e}");
                return;
            }
        }
    }
}

/// GETs `http://addr/path` and returns (status code, body): for tests and tools
/// on loopback.
pub fn get(addr: &str, path: &str) -> std::io::Result<(u16, Vec<u8>)> {
    let mut s = TcpStream::connect(addr)?;
    s.set_read_timeout(Some(Duration::from_secs(5)))?;
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )?;
    let mut raw = Vec::new();
    s.read_to_end(&mut raw)?;
    let split = raw
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .ok_or_else(|| std::io::Error::other("no end of the response head"))?;
    let head = String::from_utf8_lossy(&raw[..split]);
    let code = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .ok_or_else(|| std::io::Error::other(format!("bad status line: {head}")))?;
    Ok((code, raw[split + 4..].to_vec()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    struct Echo {
        addr: SocketAddr,
        stop: Arc<AtomicBool>,
        counters: Arc<Counters>,
        thread: std::thread::JoinHandle<()>,
    }

    /// A server on a free loopback port answering `/echo` with its query.
    fn echo_server() -> Echo {
        echo_server_with(Auth::open())
    }

    fn echo_server_with(auth: Auth) -> Echo {
        let (listener, addr) = bind("127.0.0.1:0").unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let counters = Arc::new(Counters::default());
        let (s2, c2) = (stop.clone(), counters.clone());
        let thread = std::thread::spawn(move || {
            serve(&listener, &s2, &c2, &auth, |r| {
                if r.path == "/echo" {
                    Response::ok("text/plain", format!("q={}", r.query).into_bytes())
                } else {
                    Response::not_found("try /echo")
                }
            })
        });
        Echo {
            addr,
            stop,
            counters,
            thread,
        }
    }

    impl Echo {
        fn end(self) -> ServeCounters {
            self.stop.store(true, Ordering::SeqCst);
            self.thread.join().unwrap();
            self.counters.get()
        }
    }

    fn raw_answer(addr: SocketAddr, request: &[u8]) -> String {
        let mut s = TcpStream::connect(addr).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        let _ = s.write_all(request);
        let mut raw = Vec::new();
        let _ = s.read_to_end(&mut raw);
        String::from_utf8_lossy(&raw).into_owned()
    }

    #[test]
    fn a_get_is_answered_with_its_path_and_query_and_other_methods_are_refused() {
        let e = echo_server();
        let a = e.addr.to_string();
        assert_eq!(get(&a, "/echo?x=1").unwrap(), (200, b"q=x=1".to_vec()));
        assert_eq!(get(&a, "/nope").unwrap().0, 404);
        let raw = raw_answer(e.addr, b"POST /echo HTTP/1.1\r\n\r\n");
        assert!(raw.starts_with("HTTP/1.1 405"), "{raw}");
        let raw = raw_answer(e.addr, b"\xff\xfe garbage\r\n\r\n");
        assert!(raw.starts_with("HTTP/1.1 400"), "{raw}");
        let c = e.end();
        assert_eq!((c.requests, c.bad_requests), (2, 2));
    }

    #[test]
    fn an_oversized_request_head_is_cut_off() {
        let e = echo_server();
        let mut req = b"GET /".to_vec();
        req.extend(vec![b'a'; MAX_REQUEST + 2048]);
        let raw = raw_answer(e.addr, &req);
        assert!(raw.starts_with("HTTP/1.1 431"), "{raw}");
        e.end();
    }

    #[test]
    fn a_request_dripped_a_byte_at_a_time_is_answered_when_it_is_complete() {
        let e = echo_server();
        let mut s = TcpStream::connect(e.addr).unwrap();
        for b in b"GET /echo?d=1 HTTP/1.1\r\nHost: x\r\n\r\n" {
            s.write_all(&[*b]).unwrap();
            std::thread::sleep(Duration::from_millis(2));
        }
        let mut raw = String::new();
        s.read_to_string(&mut raw).unwrap();
        assert!(raw.ends_with("q=d=1"), "{raw}");
        e.end();
    }

    #[test]
    fn idle_connections_neither_block_other_clients_nor_stay_past_their_deadline() {
        let e = echo_server();
        // More idle connections than there are slots.
        let idle: Vec<TcpStream> = (0..MAX_CONNECTIONS + 20)
            .map(|_| TcpStream::connect(e.addr).unwrap())
            .collect();
        let a = e.addr.to_string();
        for k in 0..5 {
            let (code, body) = get(&a, &format!("/echo?k={k}")).unwrap();
            assert_eq!((code, body), (200, format!("q=k={k}").into_bytes()));
        }
        // Past the head deadline every idle connection is closed by the server.
        std::thread::sleep(HEAD_DEADLINE + Duration::from_millis(300));
        let mut closed = 0;
        for mut s in idle {
            s.set_read_timeout(Some(Duration::from_millis(200)))
                .unwrap();
            let mut b = [0u8; 1];
            if matches!(s.read(&mut b), Ok(0) | Err(_)) {
                closed += 1;
            }
        }
        assert_eq!(closed, MAX_CONNECTIONS + 20);
        let c = e.end();
        assert_eq!(c.requests, 5);
        // Each idle connection was closed once: evicted for a newer one, or at its
        // deadline (how many of each depends on how fast the kernel let them in).
        assert_eq!(
            c.timed_out + c.evicted,
            (MAX_CONNECTIONS + 20) as u64,
            "{c:?}"
        );
        assert_eq!(c.open, 0);
    }

    #[test]
    fn a_listener_with_credentials_answers_401_without_them_and_200_with_a_token_or_basic_auth() {
        let e = echo_server_with(Auth::new("s3cret-token", "ops", "pa:ss").everywhere());
        let ask = |auth: &str| {
            raw_answer(
                e.addr,
                format!("GET /echo?x HTTP/1.1\r\nHost: a\r\n{auth}\r\n").as_bytes(),
            )
        };
        let none = ask("");
        assert!(none.starts_with("HTTP/1.1 401"), "{none}");
        assert!(none.contains("WWW-Authenticate: Basic"), "{none}");
        assert!(!none.contains("q=x"));
        assert!(ask("Authorization: Bearer wrong\r\n").starts_with("HTTP/1.1 401"));
        assert!(ask("Authorization: Bearer s3cret-token\r\n").starts_with("HTTP/1.1 200"));
        // base64("ops:pa:ss")
        assert!(ask("authorization: basic b3BzOnBhOnNz\r\n").starts_with("HTTP/1.1 200"));
        assert!(ask("Authorization: Basic b3BzOnBhOnN6\r\n").starts_with("HTTP/1.1 401"));
        let c = e.end();
        assert_eq!(c.unauthorized, 3);
        assert_eq!(c.requests, 2);
        assert_eq!(base64(b"ops:pa:ss"), "b3BzOnBhOnNz");
        assert_eq!(base64(b"ab"), "YWI=");
        assert_eq!(base64(b"a"), "YQ==");
    }

    #[test]
    fn loopback_clients_need_no_credential_unless_asked_everywhere() {
        let e = echo_server_with(Auth::new("t", "", ""));
        let a = raw_answer(e.addr, b"GET /echo?y HTTP/1.1\r\nHost: a\r\n\r\n");
        assert!(a.starts_with("HTTP/1.1 200"), "{a}");
        e.end();
        assert!(
            is_loopback("127.0.0.1:9464") && is_loopback("[::1]:80") && is_loopback("localhost:1")
        );
        assert!(
            !is_loopback("0.0.0.0:9464") && !is_loopback("192.0.2.7:80") && !is_loopback("box:80")
        );
    }
}
