//! A small HTTP/1.1 server for the stages that answer operators (metrics, web
//! view): GET only, one request per connection, a bounded request head and read
//! and write timeouts, so a slow or hostile client cannot hold a stage for long or
//! make it allocate without bound. Requests are served one at a time on the
//! calling thread.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Largest request head read, bytes.
pub const MAX_REQUEST: usize = 8 * 1024;

/// The listen address cannot be bound (in use, not local, no permission).
#[derive(Debug, thiserror::Error)]
#[error("cannot listen on {addr}: {source}")]
pub struct BindError {
    pub addr: String,
    #[source]
    pub source: std::io::Error,
}

/// Exit code of a serving stage that failed with `e`: 3 when its address
/// cannot be bound (that does not heal by restarting; the launcher does not
/// restart it), else 2.
pub fn exit_code(e: &anyhow::Error) -> i32 {
    if e.downcast_ref::<BindError>().is_some() {
        3
    } else {
        2
    }
}

/// One answer: status line text, content type, body.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Response {
    pub status: &'static str,
    pub content_type: &'static str,
    pub body: Vec<u8>,
    /// `Cache-Control: no-store` (live content).
    pub no_store: bool,
    /// Further header lines (name, value).
    pub headers: Vec<(&'static str, String)>,
}

impl Response {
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

    pub fn not_found(hint: &str) -> Self {
        Self::status("404 Not Found", hint)
    }
}

/// The request line of a GET: path and query string (without `?`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Request<'a> {
    pub path: &'a str,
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

/// Counters of a serving loop.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct ServeCounters {
    pub requests: u64,
    pub bad_requests: u64,
}

/// Accepts and answers requests until `stop` is set; `tick` runs at least every
/// `tick_every` (counters, housekeeping). Returns the counters.
pub fn serve(
    listener: &TcpListener,
    stop: &AtomicBool,
    tick_every: Duration,
    mut handler: impl FnMut(&Request) -> Response,
    mut tick: impl FnMut(&ServeCounters),
) -> ServeCounters {
    let mut counters = ServeCounters::default();
    let mut last_tick = std::time::Instant::now() - tick_every;
    while !stop.load(Ordering::SeqCst) {
        if last_tick.elapsed() >= tick_every {
            last_tick = std::time::Instant::now();
            tick(&counters);
        }
        match listener.accept() {
            Ok((stream, _)) => match answer(stream, &mut handler) {
                Ok(()) => counters.requests += 1,
                Err(e) => {
                    counters.bad_requests += 1;
                    tracing::debug!("http: request failed: {e}");
                }
            },
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(10));
            }
            Err(e) => tracing::warn!("http: accept: {e}"),
        }
    }
    tick(&counters);
    counters
}

/// Reads one request head and answers it.
fn answer(
    mut stream: TcpStream,
    handler: &mut impl FnMut(&Request) -> Response,
) -> std::io::Result<()> {
    stream.set_nonblocking(false)?;
    stream.set_read_timeout(Some(Duration::from_secs(2)))?;
    stream.set_write_timeout(Some(Duration::from_secs(2)))?;
    let mut head = Vec::with_capacity(512);
    let mut buf = [0u8; 1024];
    while !head.windows(4).any(|w| w == b"\r\n\r\n") {
        let n = stream.read(&mut buf)?;
        if n == 0 {
            break;
        }
        head.extend_from_slice(&buf[..n]);
        if head.len() > MAX_REQUEST {
            return write_response(
                &mut stream,
                &Response::status("431 Request Header Fields Too Large", "request too large"),
            );
        }
    }
    let text = String::from_utf8_lossy(&head);
    let mut parts = text.lines().next().unwrap_or("").split_whitespace();
    let (method, target) = (parts.next().unwrap_or(""), parts.next().unwrap_or(""));
    if method != "GET" {
        return write_response(
            &mut stream,
            &Response::status("405 Method Not Allowed", "GET only"),
        );
    }
    let (path, query) = target.split_once('?').unwrap_or((target, ""));
    let response = handler(&Request { path, query });
    write_response(&mut stream, &response)
}

fn write_response(stream: &mut TcpStream, r: &Response) -> std::io::Result<()> {
    let mut head = format!(
        "HTTP/1.1 {}\r\nContent-Type: {}\r\nContent-Length: {}\r\n",
        r.status,
        r.content_type,
        r.body.len()
    );
    if r.no_store {
        head.push_str("Cache-Control: no-store\r\n");
    }
    for (k, v) in &r.headers {
        // A value never carries a line break into the head.
        let v: String = v.chars().filter(|c| *c != '\r' && *c != '\n').collect();
        head.push_str(&format!("{k}: {v}\r\n"));
    }
    head.push_str("Connection: close\r\n\r\n");
    stream.write_all(head.as_bytes())?;
    stream.write_all(&r.body)?;
    stream.flush()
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

    /// A server on a free loopback port answering `/echo` with its query.
    fn echo_server() -> (
        SocketAddr,
        Arc<AtomicBool>,
        std::thread::JoinHandle<ServeCounters>,
    ) {
        let (listener, addr) = bind("127.0.0.1:0").unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let s2 = stop.clone();
        let server = std::thread::spawn(move || {
            serve(
                &listener,
                &s2,
                Duration::from_millis(50),
                |r| {
                    if r.path == "/echo" {
                        Response::ok("text/plain", format!("q={}", r.query).into_bytes())
                    } else {
                        Response::not_found("try /echo")
                    }
                },
                |_| {},
            )
        });
        (addr, stop, server)
    }

    #[test]
    fn a_get_is_answered_with_its_path_and_query_and_other_methods_are_refused() {
        let (addr, stop, server) = echo_server();
        let a = addr.to_string();
        assert_eq!(get(&a, "/echo?x=1").unwrap(), (200, b"q=x=1".to_vec()));
        assert_eq!(get(&a, "/nope").unwrap().0, 404);
        let mut s = TcpStream::connect(addr).unwrap();
        write!(s, "POST /echo HTTP/1.1\r\n\r\n").unwrap();
        let mut raw = String::new();
        s.read_to_string(&mut raw).unwrap();
        assert!(raw.starts_with("HTTP/1.1 405"), "{raw}");
        stop.store(true, Ordering::SeqCst);
        let counters = server.join().unwrap();
        assert_eq!(counters.requests, 3);
    }

    #[test]
    fn an_oversized_request_head_is_cut_off() {
        let (addr, stop, server) = echo_server();
        let mut s = TcpStream::connect(addr).unwrap();
        let junk = vec![b'a'; MAX_REQUEST + 2048];
        let _ = s.write_all(b"GET /");
        let _ = s.write_all(&junk);
        let mut raw = Vec::new();
        let _ = s.read_to_end(&mut raw);
        assert!(String::from_utf8_lossy(&raw).starts_with("HTTP/1.1 431"));
        stop.store(true, Ordering::SeqCst);
        server.join().unwrap();
    }
}
