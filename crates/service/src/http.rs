//! The negotiation as an HTTP/1.1 service on `std::net::TcpListener`: `POST /v1/negotiate`
//! ([`crate::negotiate`] on the body), `GET /health`, `GET /openapi.json`.
//!
//! Each connection gets a thread of its own for its input and output (at most
//! [`ServerConfig::max_connections`]; beyond that a connection gets 503 at once); the
//! negotiations run on [`ServerConfig::workers`] worker threads fed by a queue of
//! [`ServerConfig::queue`] places: a request that finds it full is answered 503 with
//! `Retry-After` at once, so a slow client or a full queue never holds up the others. What a
//! client sends is bounded: the head (request line and headers) at most 16 KiB (431), the body
//! at most 4 MiB (413), a POST needs `Content-Length` (411, also for `Transfer-Encoding:
//! chunked`), the whole request must arrive within [`ServerConfig::read_timeout`] (408); a
//! body the negotiation refuses gets 400 with the field named; a panic while negotiating is
//! caught and answered 500 for that request alone; a negotiation that runs past the request's
//! time budget is answered 504. Connections are kept alive (HTTP/1.1's default, HTTP/1.0 with
//! `Connection: keep-alive`) until idle for [`ServerConfig::keep_alive`].

use crate::{RequestError, ServiceContext};
use serde_json::{json, Value};
use std::io::{self, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream, ToSocketAddrs};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The service's limits and threads.
#[derive(Debug, Clone, PartialEq)]
pub struct ServerConfig {
    /// Negotiation worker threads (default: the machine's cores).
    pub workers: usize,
    /// Requests waiting for a worker at most: 64 (a request beyond is answered 503).
    pub queue: usize,
    /// Open connections at most: 256 (a connection beyond is answered 503 and closed).
    pub max_connections: usize,
    /// Longest request head (request line and headers): 16 KiB (431 beyond).
    pub max_head_bytes: usize,
    /// Longest body: 4 MiB (413 beyond).
    pub max_body_bytes: usize,
    /// Time for a whole request to arrive once its first byte has: 10 s (408 beyond).
    pub read_timeout: Duration,
    /// How long a kept-alive connection may stay idle between requests: 5 s.
    pub keep_alive: Duration,
    /// Requests served on one connection before it is closed: 1,000.
    pub max_requests_per_connection: usize,
    /// The `Retry-After` of a 503, seconds: 1.
    pub retry_after_s: u64,
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            workers: std::thread::available_parallelism().map_or(2, |n| n.get()),
            queue: 64,
            max_connections: 256,
            max_head_bytes: 16 * 1024,
            max_body_bytes: 4 * 1024 * 1024,
            read_timeout: Duration::from_secs(10),
            keep_alive: Duration::from_secs(5),
            max_requests_per_connection: 1000,
            retry_after_s: 1,
        }
    }
}

impl ServerConfig {
    /// Checks the values; the message names the setting.
    pub fn validate(&self) -> Result<(), String> {
        if self.workers == 0 || self.workers > 1024 {
            return Err(format!("workers = {}: must be 1 to 1024", self.workers));
        }
        if self.queue > 1_000_000 {
            return Err(format!("queue = {}: at most 1000000", self.queue));
        }
        if self.max_connections == 0 {
            return Err("max_connections must be at least 1".into());
        }
        if self.read_timeout.is_zero() || self.keep_alive.is_zero() {
            return Err("read_timeout and keep_alive must be more than 0 s".into());
        }
        Ok(())
    }
}

/// A negotiation waiting for a worker.
struct Job {
    body: Vec<u8>,
    queued: Instant,
    reply: mpsc::Sender<Reply>,
}

/// A worker's answer: the status and the JSON body.
struct Reply {
    status: u16,
    body: String,
}

/// What the acceptor, the connections and the workers share.
struct Shared {
    ctx: Arc<ServiceContext>,
    config: ServerConfig,
    jobs: Mutex<Option<SyncSender<Job>>>,
    stop: AtomicBool,
    connections: AtomicUsize,
    queued: AtomicUsize,
    served: AtomicU64,
    rejected: AtomicU64,
    started: Instant,
}

/// A bound service, not yet serving.
pub struct Server {
    listener: TcpListener,
    shared: Arc<Shared>,
    receiver: Receiver<Job>,
}

/// A service serving on threads of its own ([`Server::spawn`]).
pub struct Running {
    addr: SocketAddr,
    shared: Arc<Shared>,
    acceptor: Option<std::thread::JoinHandle<()>>,
}

impl Server {
    /// Binds `addr` (`127.0.0.1:0` picks a free port) for `ctx`.
    pub fn bind(addr: impl ToSocketAddrs, ctx: Arc<ServiceContext>, config: ServerConfig) -> io::Result<Server> {
        config.validate().map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, e))?;
        let listener = TcpListener::bind(addr)?;
        let (tx, rx) = mpsc::sync_channel(config.queue);
        let shared = Arc::new(Shared {
            ctx,
            config,
            jobs: Mutex::new(Some(tx)),
            stop: AtomicBool::new(false),
            connections: AtomicUsize::new(0),
            queued: AtomicUsize::new(0),
            served: AtomicU64::new(0),
            rejected: AtomicU64::new(0),
            started: Instant::now(),
        });
        Ok(Server { listener, shared, receiver: rx })
    }

    /// The address it is bound to.
    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.listener.local_addr()
    }

    /// Serves until [`Running::stop`] (never, when called directly).
    pub fn run(self) {
        let Server { listener, shared, receiver } = self;
        let receiver = Arc::new(Mutex::new(receiver));
        for k in 0..shared.config.workers {
            let (shared, receiver) = (shared.clone(), receiver.clone());
            let spawned = std::thread::Builder::new().name(format!("colmin-worker-{k}")).spawn(move || {
                worker(&shared, &receiver);
            });
            if let Err(e) = spawned {
                eprintln!("colmin serve: cannot start worker {k}: {e}");
            }
        }
        for conn in listener.incoming() {
            if shared.stop.load(Ordering::SeqCst) {
                break;
            }
            let Ok(stream) = conn else { continue };
            accept(&shared, stream);
        }
        // No new negotiations: the workers end once the queue is drained and the last
        // connection has gone.
        let sender = shared.jobs.lock().map(|mut jobs| jobs.take());
        drop(sender);
    }

    /// Serves on threads of its own.
    pub fn spawn(self) -> io::Result<Running> {
        let addr = self.local_addr()?;
        let shared = self.shared.clone();
        let acceptor = std::thread::Builder::new().name("colmin-acceptor".into()).spawn(move || self.run())?;
        Ok(Running { addr, shared, acceptor: Some(acceptor) })
    }
}

impl Running {
    /// The address it serves on.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Negotiations answered so far (any status), and requests refused with 503.
    pub fn counts(&self) -> (u64, u64) {
        (self.shared.served.load(Ordering::SeqCst), self.shared.rejected.load(Ordering::SeqCst))
    }

    /// Stops accepting connections; the open ones close after their current request.
    pub fn stop(mut self) {
        self.halt();
    }

    fn halt(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        // Wake the acceptor.
        let _ = TcpStream::connect_timeout(&self.addr, Duration::from_secs(1));
        if let Some(h) = self.acceptor.take() {
            let _ = h.join();
        }
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        if self.acceptor.is_some() {
            self.halt();
        }
    }
}

/// Decrements the open connections when a connection's thread ends, however it ends.
struct ConnectionSlot(Arc<Shared>);

impl Drop for ConnectionSlot {
    fn drop(&mut self) {
        self.0.connections.fetch_sub(1, Ordering::SeqCst);
    }
}

/// A new connection: a thread of its own, or 503 when too many are open.
fn accept(shared: &Arc<Shared>, mut stream: TcpStream) {
    let open = shared.connections.fetch_add(1, Ordering::SeqCst);
    let slot = ConnectionSlot(shared.clone());
    if open >= shared.config.max_connections {
        shared.rejected.fetch_add(1, Ordering::SeqCst);
        let r = Response::error(503, None, "too many open connections; retry later")
            .retry_after(shared.config.retry_after_s);
        let _ = stream.set_write_timeout(Some(Duration::from_millis(500)));
        let _ = stream.write_all(&r.bytes(false));
        let _ = stream.shutdown(Shutdown::Write);
        // Take what the client already sent, so that closing does not reset the connection
        // before it has read the answer.
        let _ = stream.set_read_timeout(Some(Duration::from_millis(20)));
        let _ = stream.read(&mut [0u8; 16 * 1024]);
        return;
    }
    let spawned = std::thread::Builder::new().name("colmin-connection".into()).spawn(move || {
        let slot = slot;
        connection(&slot.0, stream);
    });
    if let Err(e) = spawned {
        eprintln!("colmin serve: cannot start a connection thread: {e}");
    }
}

/// A worker: takes negotiations off the queue until it is closed.
fn worker(shared: &Shared, receiver: &Mutex<Receiver<Job>>) {
    loop {
        let job = {
            let Ok(rx) = receiver.lock() else { return };
            match rx.recv() {
                Ok(job) => job,
                Err(_) => return,
            }
        };
        shared.queued.fetch_sub(1, Ordering::SeqCst);
        let reply = run_job(&shared.ctx, &job);
        shared.served.fetch_add(1, Ordering::SeqCst);
        let _ = job.reply.send(reply);
    }
}

/// One negotiation, with a panic contained to it.
fn run_job(ctx: &ServiceContext, job: &Job) -> Reply {
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let body = std::str::from_utf8(&job.body).map_err(|e| RequestError::new("body", format!("not UTF-8: {e}")))?;
        let request = crate::parse_request(body, ctx)?;
        Ok::<_, RequestError>(crate::negotiate_since(&request, ctx, job.queued))
    }));
    match outcome {
        Ok(Ok(answer)) => match serde_json::to_string(&answer) {
            Ok(body) => Reply { status: 200, body },
            Err(e) => {
                Reply { status: 500, body: error_body(500, None, &format!("the answer could not be written: {e}")) }
            }
        },
        Ok(Err(e)) => Reply { status: 400, body: error_body(400, Some(&e.field), &e.message) },
        Err(panic) => {
            let what = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown".into());
            Reply {
                status: 500,
                body: error_body(500, None, &format!("internal error while negotiating ({what}); the service goes on")),
            }
        }
    }
}

/// A parsed request head.
#[derive(Debug)]
struct Head {
    method: String,
    path: String,
    content_length: Option<usize>,
    keep_alive: bool,
    expect_continue: bool,
}

/// A request that cannot be read: answered with `status` and the connection closed.
#[derive(Debug)]
struct Refusal {
    status: u16,
    message: String,
}

impl Refusal {
    fn new(status: u16, message: impl Into<String>) -> Self {
        Refusal { status, message: message.into() }
    }
}

/// What reading a request came to.
enum Read1 {
    /// A whole request.
    Request(Head, Vec<u8>),
    /// The connection closed, or stayed idle, before a request began.
    Closed,
    /// A request that cannot be served; answer and close.
    Refused(Refusal),
    /// The connection broke mid-request: nothing to answer.
    Broken,
}

/// Serves one connection: request after request while it is kept alive.
fn connection(shared: &Arc<Shared>, mut stream: TcpStream) {
    let cfg = &shared.config;
    let _ = stream.set_nodelay(true);
    let _ = stream.set_write_timeout(Some(cfg.read_timeout));
    let mut buf: Vec<u8> = Vec::new();
    let mut served = 0usize;
    loop {
        let idle = if served == 0 { cfg.read_timeout } else { cfg.keep_alive };
        let (head, body) = match read_request(&mut stream, &mut buf, cfg, idle) {
            Read1::Request(h, b) => (h, b),
            Read1::Closed | Read1::Broken => return,
            Read1::Refused(r) => {
                let resp = Response::error(r.status, None, &r.message);
                let _ = stream.write_all(&resp.bytes(false));
                let _ = stream.shutdown(Shutdown::Write);
                drain(&mut stream);
                return;
            }
        };
        served += 1;
        let response = route(shared, &head, body);
        let keep = head.keep_alive
            && !shared.stop.load(Ordering::SeqCst)
            && served < cfg.max_requests_per_connection
            && response.status != 408;
        if stream.write_all(&response.bytes(keep)).is_err() || !keep {
            let _ = stream.shutdown(Shutdown::Write);
            return;
        }
    }
}

/// Reads (and drops) what a refused client still sends, briefly, so that closing does not
/// reset the connection before it has read the answer.
fn drain(stream: &mut TcpStream) {
    let _ = stream.set_read_timeout(Some(Duration::from_millis(50)));
    let mut sink = [0u8; 16 * 1024];
    for _ in 0..64 {
        match stream.read(&mut sink) {
            Ok(0) | Err(_) => return,
            Ok(_) => {}
        }
    }
}

/// Reads one request: its head within `max_head_bytes`, then its body by `Content-Length`;
/// `buf` carries bytes already received (a pipelined next request) from call to call. Waits
/// `idle` for the request's first byte, then `read_timeout` for the whole of it.
fn read_request(stream: &mut TcpStream, buf: &mut Vec<u8>, cfg: &ServerConfig, idle: Duration) -> Read1 {
    let mut chunk = vec![0u8; 16 * 1024];
    let mut deadline = if buf.is_empty() { None } else { Some(Instant::now() + cfg.read_timeout) };
    let idle_until = Instant::now() + idle;
    let head_end = loop {
        if let Some(i) = find(buf, b"\r\n\r\n") {
            break i;
        }
        if buf.len() > cfg.max_head_bytes {
            return Read1::Refused(Refusal::new(431, format!("request head over {} bytes", cfg.max_head_bytes)));
        }
        match read_some(stream, &mut chunk, deadline.unwrap_or(idle_until)) {
            Ok(0) => return if buf.is_empty() { Read1::Closed } else { Read1::Broken },
            Ok(n) => {
                buf.extend_from_slice(&chunk[..n]);
                if deadline.is_none() {
                    deadline = Some(Instant::now() + cfg.read_timeout);
                }
            }
            Err(Timeout) if buf.is_empty() => return Read1::Closed,
            Err(Timeout) => return Read1::Refused(Refusal::new(408, "the request did not arrive in time")),
            Err(_) => return Read1::Broken,
        }
    };
    if head_end > cfg.max_head_bytes {
        return Read1::Refused(Refusal::new(431, format!("request head over {} bytes", cfg.max_head_bytes)));
    }
    let head = match parse_head(&buf[..head_end]) {
        Ok(h) => h,
        Err(r) => return Read1::Refused(r),
    };
    buf.drain(..head_end + 4);
    let deadline = deadline.unwrap_or_else(|| Instant::now() + cfg.read_timeout);
    let length = match (head.method.as_str(), head.content_length) {
        (_, Some(n)) if n > cfg.max_body_bytes => {
            return Read1::Refused(Refusal::new(413, format!("body of {n} bytes: at most {}", cfg.max_body_bytes)));
        }
        (_, Some(n)) => n,
        ("POST" | "PUT" | "PATCH", None) => {
            return Read1::Refused(Refusal::new(411, "a body needs Content-Length"));
        }
        _ => 0,
    };
    if head.expect_continue && length > buf.len() && stream.write_all(b"HTTP/1.1 100 Continue\r\n\r\n").is_err() {
        return Read1::Broken;
    }
    while buf.len() < length {
        match read_some(stream, &mut chunk, deadline) {
            Ok(0) => return Read1::Broken,
            Ok(n) => buf.extend_from_slice(&chunk[..n]),
            Err(Timeout) => return Read1::Refused(Refusal::new(408, "the body did not arrive in time")),
            Err(_) => return Read1::Broken,
        }
    }
    let body: Vec<u8> = buf.drain(..length).collect();
    Read1::Request(head, body)
}

/// A read that timed out, or failed otherwise.
enum ReadError {
    Timeout,
    Other,
}
use ReadError::Timeout;

/// One read, waiting until `deadline` at most.
fn read_some(stream: &mut TcpStream, chunk: &mut [u8], deadline: Instant) -> Result<usize, ReadError> {
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Err(Timeout);
        }
        if stream.set_read_timeout(Some(left)).is_err() {
            return Err(ReadError::Other);
        }
        match stream.read(chunk) {
            Ok(n) => return Ok(n),
            Err(e) if matches!(e.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut) => continue,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            Err(_) => return Err(ReadError::Other),
        }
    }
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

/// Parses a request line and headers (without the blank line that ends them).
fn parse_head(raw: &[u8]) -> Result<Head, Refusal> {
    let text = std::str::from_utf8(raw).map_err(|_| Refusal::new(400, "the request head is not UTF-8"))?;
    let mut lines = text.split("\r\n");
    let line = lines.next().unwrap_or("");
    let parts: Vec<&str> = line.split(' ').collect();
    let &[method, target, version] = parts.as_slice() else {
        return Err(Refusal::new(400, "malformed request line (expected METHOD TARGET HTTP/1.1)"));
    };
    if method.is_empty() || !method.bytes().all(|b| b.is_ascii_uppercase()) {
        return Err(Refusal::new(400, "malformed method"));
    }
    if !target.starts_with('/') || target.bytes().any(|b| b <= b' ' || b == 0x7f) {
        return Err(Refusal::new(400, "malformed request target (expected a path such as /v1/negotiate)"));
    }
    let http10 = match version {
        "HTTP/1.1" => false,
        "HTTP/1.0" => true,
        v if v.starts_with("HTTP/") => return Err(Refusal::new(505, format!("{v} is not served: use HTTP/1.1"))),
        _ => return Err(Refusal::new(400, "malformed HTTP version")),
    };
    let mut content_length: Option<usize> = None;
    let mut connection = String::new();
    let mut expect_continue = false;
    for h in lines {
        if h.starts_with([' ', '\t']) {
            return Err(Refusal::new(400, "folded header lines are not accepted"));
        }
        let (name, value) = h.split_once(':').ok_or_else(|| Refusal::new(400, "malformed header line"))?;
        if name.is_empty() || !name.bytes().all(|b| b.is_ascii_alphanumeric() || b"!#$%&'*+-.^_`|~".contains(&b)) {
            return Err(Refusal::new(400, "malformed header name"));
        }
        let value = value.trim_matches([' ', '\t']);
        match name.to_ascii_lowercase().as_str() {
            "content-length" => {
                if value.is_empty() || value.len() > 19 || !value.bytes().all(|b| b.is_ascii_digit()) {
                    return Err(Refusal::new(400, "malformed Content-Length"));
                }
                let n: usize = value.parse().map_err(|_| Refusal::new(400, "malformed Content-Length"))?;
                if content_length.is_some_and(|m| m != n) {
                    return Err(Refusal::new(400, "conflicting Content-Length headers"));
                }
                content_length = Some(n);
            }
            "transfer-encoding" => {
                return Err(Refusal::new(411, "Transfer-Encoding is not accepted: send the body with Content-Length"));
            }
            "connection" => connection = value.to_ascii_lowercase(),
            "expect" if value.eq_ignore_ascii_case("100-continue") => expect_continue = true,
            "expect" => return Err(Refusal::new(417, "only Expect: 100-continue is understood")),
            _ => {}
        }
    }
    let tokens: Vec<&str> = connection.split(',').map(str::trim).collect();
    let keep_alive = if http10 { tokens.contains(&"keep-alive") } else { !tokens.contains(&"close") };
    let path = target.split('?').next().unwrap_or(target).to_string();
    Ok(Head { method: method.to_string(), path, content_length, keep_alive, expect_continue })
}

/// A response to write.
struct Response {
    status: u16,
    body: String,
    headers: Vec<(&'static str, String)>,
}

impl Response {
    fn json(status: u16, body: String) -> Response {
        Response { status, body, headers: Vec::new() }
    }

    fn error(status: u16, field: Option<&str>, message: &str) -> Response {
        Response::json(status, error_body(status, field, message))
    }

    fn retry_after(mut self, s: u64) -> Response {
        self.headers.push(("Retry-After", s.to_string()));
        self
    }

    fn header(mut self, name: &'static str, value: &str) -> Response {
        self.headers.push((name, value.to_string()));
        self
    }

    fn bytes(&self, keep_alive: bool) -> Vec<u8> {
        let mut out = format!(
            "HTTP/1.1 {} {}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: {}\r\nServer: colmin/{}\r\n",
            self.status,
            reason(self.status),
            self.body.len(),
            if keep_alive { "keep-alive" } else { "close" },
            env!("CARGO_PKG_VERSION"),
        );
        for (k, v) in &self.headers {
            out.push_str(&format!("{k}: {v}\r\n"));
        }
        out.push_str("\r\n");
        let mut bytes = out.into_bytes();
        bytes.extend_from_slice(self.body.as_bytes());
        bytes
    }
}

/// The JSON body of an error: `{"error": {"status": 400, "field": "members[0].speed", "message": "..."}}`.
pub fn error_body(status: u16, field: Option<&str>, message: &str) -> String {
    let mut e = json!({"status": status, "message": message});
    if let Some(f) = field {
        e["field"] = Value::String(f.to_string());
    }
    json!({ "error": e }).to_string()
}

fn reason(status: u16) -> &'static str {
    match status {
        200 => "OK",
        400 => "Bad Request",
        404 => "Not Found",
        405 => "Method Not Allowed",
        408 => "Request Timeout",
        411 => "Length Required",
        413 => "Content Too Large",
        417 => "Expectation Failed",
        431 => "Request Header Fields Too Large",
        500 => "Internal Server Error",
        503 => "Service Unavailable",
        504 => "Gateway Timeout",
        505 => "HTTP Version Not Supported",
        _ => "Unknown",
    }
}

/// The endpoints.
fn route(shared: &Arc<Shared>, head: &Head, body: Vec<u8>) -> Response {
    match (head.path.as_str(), head.method.as_str()) {
        ("/v1/negotiate", "POST") => submit(shared, body),
        ("/health", "GET") => Response::json(200, health(shared).to_string()),
        ("/openapi.json", "GET") => Response::json(200, crate::openapi::document().to_string()),
        ("/v1/negotiate", _) => Response::error(405, None, "use POST").header("Allow", "POST"),
        ("/health" | "/openapi.json", _) => Response::error(405, None, "use GET").header("Allow", "GET"),
        _ => Response::error(404, None, "no such endpoint (POST /v1/negotiate, GET /health, GET /openapi.json)"),
    }
}

/// Queues a negotiation and waits for its answer: 503 at once when the queue is full, 504 when
/// it runs past the longest time budget.
fn submit(shared: &Arc<Shared>, body: Vec<u8>) -> Response {
    let (tx, rx) = mpsc::channel();
    let job = Job { body, queued: Instant::now(), reply: tx };
    let sent = match shared.jobs.lock() {
        Ok(jobs) => match jobs.as_ref() {
            Some(s) => {
                shared.queued.fetch_add(1, Ordering::SeqCst);
                let r = s.try_send(job);
                if r.is_err() {
                    shared.queued.fetch_sub(1, Ordering::SeqCst);
                }
                r.map_err(|e| matches!(e, TrySendError::Full(_)))
            }
            None => Err(false),
        },
        Err(_) => Err(false),
    };
    match sent {
        Ok(()) => {}
        Err(full) => {
            shared.rejected.fetch_add(1, Ordering::SeqCst);
            let why = if full { "the queue is full; retry later" } else { "the service is stopping" };
            return Response::error(503, None, why).retry_after(shared.config.retry_after_s);
        }
    }
    let wait = Duration::from_secs_f64(shared.ctx.limits.max_budget_s.max(0.0) + 5.0);
    match rx.recv_timeout(wait) {
        Ok(r) => Response::json(r.status, r.body),
        Err(mpsc::RecvTimeoutError::Timeout) => Response::error(
            504,
            None,
            &format!("the negotiation ran past the time budget ({} s)", shared.ctx.limits.max_budget_s),
        ),
        Err(mpsc::RecvTimeoutError::Disconnected) => Response::error(500, None, "the worker was lost"),
    }
}

fn health(shared: &Shared) -> Value {
    let ctx = &shared.ctx;
    let cfg = &shared.config;
    json!({
        "status": "ok",
        "version": env!("CARGO_PKG_VERSION"),
        "uptime_s": (shared.started.elapsed().as_secs_f64() * 10.0).round() / 10.0,
        "workers": cfg.workers,
        "queue": cfg.queue,
        "queued": shared.queued.load(Ordering::SeqCst),
        "connections": shared.connections.load(Ordering::SeqCst),
        "served": shared.served.load(Ordering::SeqCst),
        "rejected": shared.rejected.load(Ordering::SeqCst),
        "methods": colmin_negotiate::METHODS,
        "models": ctx.model_names(),
        "limits": {
            "max_members": ctx.limits.max_members,
            "max_objects": ctx.limits.max_objects,
            "max_budget_s": ctx.limits.max_budget_s,
            "max_head_bytes": cfg.max_head_bytes,
            "max_body_bytes": cfg.max_body_bytes,
        },
    })
}
