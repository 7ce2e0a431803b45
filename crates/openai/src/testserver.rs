//! [`FakeServer`]: a real HTTP/1.1 server on the loopback interface, for testing HTTP backends
//! without a language model.
//!
//! It binds `127.0.0.1:0` (a free port), accepts connections on its own thread and answers
//! each request on a thread of its own with whatever the handler, a closure of the
//! [`FakeRequest`], returns as a [`FakeReply`]: JSON or raw text with any status, headers and
//! delay, a connection that hangs until the server stops (or until the client gives up), one
//! closed without an answer, or an answer cut off after part of its body. It
//! speaks just enough HTTP for an OpenAI-style API: request bodies with `Content-Length`, one
//! request per connection (every answer says `Connection: close`). It uses only `std` (and
//! `serde_json` for the bodies).
//!
//! Every request is recorded ([`FakeServer::requests`]) unless [`FakeServerOptions`] says not
//! to, which also names the port to listen on. [`FakeServer::stop`] (or dropping the
//! server) closes the listening socket, so later connections are refused, wakes hanging
//! connections and waits for the connection threads. Reads time out after
//! [`READ_TIMEOUT`], so a client that stalls cannot hold a thread for ever.
//!
//! ```
//! use colmin_llm::{ChatModel, ChatRequest, Message, Role};
//! use colmin_openai::testserver::{FakeReply, FakeServer};
//! use colmin_openai::{ServerConfig, ServerModel};
//!
//! let server = FakeServer::start(|request| match request.path.as_str() {
//!     "/v1/models" => FakeReply::models(&["tiny"]),
//!     _ => FakeReply::chat("{\"ok\": true}"),
//! });
//! let model = ServerModel::new(ServerConfig::new(server.url(), "tiny"))?;
//! assert_eq!(model.list_models()?, vec!["tiny".to_string()]);
//! let answer = model.chat(&ChatRequest::new(Role::Negotiator, vec![Message::user("hi")]))?;
//! assert_eq!(answer.text, "{\"ok\": true}");
//! assert_eq!(server.requests().len(), 2);
//! # Ok::<(), colmin_llm::ChatError>(())
//! ```

use std::io::{self, BufRead, BufReader, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde_json::{json, Value};

/// How long a connection thread waits for the client's next bytes before giving up.
pub const READ_TIMEOUT: Duration = Duration::from_secs(5);

/// The largest request head (request line and headers) the server reads, in bytes.
const MAX_HEAD_BYTES: usize = 64 * 1024;

/// The largest request body the server reads, in bytes.
const MAX_BODY_BYTES: usize = 16 * 1024 * 1024;

/// A request the server received.
#[derive(Debug, Clone, PartialEq)]
pub struct FakeRequest {
    /// The method, as sent (`GET`, `POST`, ...).
    pub method: String,
    /// The path with any query string, as sent (`/v1/chat/completions`).
    pub path: String,
    /// The headers in the order sent, names lowercased, values trimmed.
    pub headers: Vec<(String, String)>,
    /// The body parsed as JSON; `Value::Null` when it is empty or not JSON.
    pub body: Value,
    /// The body as text (invalid UTF-8 replaced).
    pub raw_body: String,
}

impl FakeRequest {
    /// The value of the first header called `name` (case-insensitive).
    pub fn header(&self, name: &str) -> Option<&str> {
        let name = name.to_ascii_lowercase();
        self.headers.iter().find(|(k, _)| *k == name).map(|(_, v)| v.as_str())
    }
}

/// What the server does with a request.
#[derive(Debug, Clone, PartialEq)]
pub enum FakeReply {
    /// Answer `body` as JSON with `status` and extra `headers`, after `delay`.
    Json {
        /// The HTTP status code.
        status: u16,
        /// The JSON body.
        body: Value,
        /// Extra headers (`Content-Type`, `Content-Length` and `Connection` are set already).
        headers: Vec<(String, String)>,
        /// How long to wait before answering.
        delay: Duration,
    },
    /// Answer `body` verbatim with `status` and extra `headers`, after `delay`.
    Raw {
        /// The HTTP status code.
        status: u16,
        /// The body, sent as it is (`Content-Type: text/plain` unless a header says otherwise).
        body: String,
        /// Extra headers (`Content-Length` and `Connection` are set already).
        headers: Vec<(String, String)>,
        /// How long to wait before answering.
        delay: Duration,
    },
    /// Keep the connection open and never answer, until the server stops.
    Hang,
    /// Keep the connection open and never answer, until the client closes it (gives up) or the
    /// server stops: a hang whose thread ends with the client's patience, for servers that
    /// hang many times in a long run.
    Stall,
    /// Close the connection without answering.
    Close,
    /// Send a `200` head announcing all of `body` (`Content-Length`), then only its first
    /// `sent` bytes, then close: an answer cut off mid-way.
    Truncated {
        /// The whole body the head announces.
        body: String,
        /// How many of its bytes are sent (at most its length).
        sent: usize,
    },
}

impl FakeReply {
    /// A `200` JSON answer with `body`.
    pub fn json(body: Value) -> FakeReply {
        FakeReply::Json { status: 200, body, headers: Vec::new(), delay: Duration::ZERO }
    }

    /// A proper chat completion whose message content is `text`, from model `fake-server`, with
    /// usage 11 prompt and 7 completion tokens.
    pub fn chat(text: &str) -> FakeReply {
        FakeReply::json(json!({
            "id": "chatcmpl-fake",
            "object": "chat.completion",
            "created": 0,
            "model": "fake-server",
            "choices": [{
                "index": 0,
                "message": {"role": "assistant", "content": text},
                "finish_reason": "stop"
            }],
            "usage": {"prompt_tokens": 11, "completion_tokens": 7, "total_tokens": 18}
        }))
    }

    /// A chat completion with content `text` and no `usage`, `model` or `finish_reason` (what
    /// some minimal servers send).
    pub fn chat_no_usage(text: &str) -> FakeReply {
        FakeReply::json(json!({"choices": [{"message": {"role": "assistant", "content": text}}]}))
    }

    /// An OpenAI-style model list (`GET /v1/models`) of `ids`.
    pub fn models(ids: &[&str]) -> FakeReply {
        let data: Vec<Value> = ids.iter().map(|id| json!({"id": id, "object": "model", "owned_by": "fake"})).collect();
        FakeReply::json(json!({"object": "list", "data": data}))
    }

    /// An OpenAI-style error answer: `status` with `{"error": {"message": msg, ...}}`.
    pub fn status(code: u16, msg: &str) -> FakeReply {
        FakeReply::Json {
            status: code,
            body: json!({"error": {"message": msg, "type": "fake_error", "code": code}}),
            headers: Vec::new(),
            delay: Duration::ZERO,
        }
    }

    /// The same reply with an extra header (no effect on `Hang`, `Stall`, `Close` and
    /// `Truncated`).
    pub fn with_header(mut self, name: &str, value: &str) -> FakeReply {
        if let FakeReply::Json { headers, .. } | FakeReply::Raw { headers, .. } = &mut self {
            headers.push((name.to_string(), value.to_string()));
        }
        self
    }

    /// The same reply sent after `delay` (no effect on `Hang`, `Stall`, `Close` and
    /// `Truncated`).
    pub fn with_delay(mut self, wait: Duration) -> FakeReply {
        if let FakeReply::Json { delay, .. } | FakeReply::Raw { delay, .. } = &mut self {
            *delay = wait;
        }
        self
    }
}

type Handler = dyn Fn(&FakeRequest) -> FakeReply + Send + Sync;

/// How a [`FakeServer`] listens and what it keeps ([`FakeServer::try_start_with`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FakeServerOptions {
    /// The loopback port to listen on; 0 (the default) picks a free one.
    pub port: u16,
    /// Whether every request is kept for [`FakeServer::requests`] (default `true`; a
    /// long-running server turns it off so that its memory stays flat).
    pub record_requests: bool,
}

impl Default for FakeServerOptions {
    fn default() -> Self {
        FakeServerOptions { port: 0, record_requests: true }
    }
}

struct Shared {
    handler: Box<Handler>,
    stopping: AtomicBool,
    /// Notified when the server stops (wakes `Hang` and delays).
    stop_lock: Mutex<()>,
    stop_signal: Condvar,
    requests: Mutex<Vec<FakeRequest>>,
    record_requests: bool,
    /// Open connections (clones), shut down on stop so blocked reads return.
    connections: Mutex<Vec<(u64, TcpStream)>>,
    next_connection: std::sync::atomic::AtomicU64,
    workers: Mutex<Vec<JoinHandle<()>>>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

impl Shared {
    fn stopping(&self) -> bool {
        self.stopping.load(Ordering::SeqCst)
    }

    /// Sleeps for `duration` or until the server stops; `true` if it stopped.
    fn wait(&self, duration: Option<Duration>) -> bool {
        let deadline = duration.map(|d| Instant::now() + d);
        let mut guard = lock(&self.stop_lock);
        loop {
            if self.stopping() {
                return true;
            }
            let step = match deadline {
                Some(deadline) => {
                    let now = Instant::now();
                    if now >= deadline {
                        return false;
                    }
                    (deadline - now).min(Duration::from_millis(100))
                }
                None => Duration::from_millis(100),
            };
            guard = match self.stop_signal.wait_timeout(guard, step) {
                Ok((g, _)) => g,
                Err(poisoned) => poisoned.into_inner().0,
            };
        }
    }
}

/// A scripted HTTP server on `127.0.0.1` (see the [module docs](self)).
pub struct FakeServer {
    addr: SocketAddr,
    shared: Arc<Shared>,
    acceptor: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for FakeServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FakeServer").field("addr", &self.addr).field("stopped", &self.shared.stopping()).finish()
    }
}

impl FakeServer {
    /// Starts a server on a free loopback port that answers every request with
    /// `handler(request)`.
    ///
    /// # Panics
    /// If no loopback port can be bound (this is test support: there is nothing to test then).
    pub fn start<F>(handler: F) -> FakeServer
    where
        F: Fn(&FakeRequest) -> FakeReply + Send + Sync + 'static,
    {
        match FakeServer::try_start(handler) {
            Ok(server) => server,
            Err(e) => panic!("FakeServer: cannot listen on 127.0.0.1: {e}"),
        }
    }

    /// [`FakeServer::start`], returning the error if no loopback port can be bound.
    pub fn try_start<F>(handler: F) -> io::Result<FakeServer>
    where
        F: Fn(&FakeRequest) -> FakeReply + Send + Sync + 'static,
    {
        FakeServer::try_start_with(FakeServerOptions::default(), handler)
    }

    /// [`FakeServer::try_start`] on the port `options` names (0: a free one), keeping the
    /// requests or not.
    pub fn try_start_with<F>(options: FakeServerOptions, handler: F) -> io::Result<FakeServer>
    where
        F: Fn(&FakeRequest) -> FakeReply + Send + Sync + 'static,
    {
        let listener = TcpListener::bind(("127.0.0.1", options.port))?;
        let addr = listener.local_addr()?;
        let shared = Arc::new(Shared {
            handler: Box::new(handler),
            stopping: AtomicBool::new(false),
            stop_lock: Mutex::new(()),
            stop_signal: Condvar::new(),
            requests: Mutex::new(Vec::new()),
            record_requests: options.record_requests,
            connections: Mutex::new(Vec::new()),
            next_connection: std::sync::atomic::AtomicU64::new(0),
            workers: Mutex::new(Vec::new()),
        });
        let accept_shared = Arc::clone(&shared);
        let acceptor = std::thread::Builder::new()
            .name("fake-server-accept".into())
            .spawn(move || accept_loop(listener, accept_shared))?;
        Ok(FakeServer { addr, shared, acceptor: Some(acceptor) })
    }

    /// The base URL of the OpenAI-style API: `http://127.0.0.1:PORT/v1`.
    pub fn url(&self) -> String {
        format!("http://{}/v1", self.addr)
    }

    /// The address the server listens on.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// How many connections are open now (being read, answered, delayed or hanging).
    pub fn open_connections(&self) -> usize {
        lock(&self.shared.connections).len()
    }

    /// Every request received so far, oldest first (none when started with
    /// [`FakeServerOptions::record_requests`] off).
    pub fn requests(&self) -> Vec<FakeRequest> {
        lock(&self.shared.requests).clone()
    }

    /// Stops the server: later connections are refused, hanging and delayed answers are
    /// abandoned (their connections closed), and the server's threads have ended when this
    /// returns. Stopping twice is harmless.
    pub fn stop(&mut self) {
        self.shared.stopping.store(true, Ordering::SeqCst);
        {
            let _guard = lock(&self.shared.stop_lock);
            self.shared.stop_signal.notify_all();
        }
        if let Some(acceptor) = self.acceptor.take() {
            // Wake the blocking accept so the thread sees the flag and drops the listener.
            let _ = TcpStream::connect_timeout(&self.addr, Duration::from_secs(1));
            let _ = acceptor.join();
        }
        // No connection is accepted any more: close the open ones so blocked reads return.
        for (_, stream) in lock(&self.shared.connections).drain(..) {
            let _ = stream.shutdown(Shutdown::Both);
        }
        let workers: Vec<JoinHandle<()>> = lock(&self.shared.workers).drain(..).collect();
        for worker in workers {
            let _ = worker.join();
        }
    }
}

impl Drop for FakeServer {
    fn drop(&mut self) {
        self.stop();
    }
}

fn accept_loop(listener: TcpListener, shared: Arc<Shared>) {
    for stream in listener.incoming() {
        if shared.stopping() {
            break;
        }
        let Ok(stream) = stream else { continue };
        let id = shared.next_connection.fetch_add(1, Ordering::SeqCst);
        if let Ok(clone) = stream.try_clone() {
            lock(&shared.connections).push((id, clone));
        }
        let worker_shared = Arc::clone(&shared);
        let spawned = std::thread::Builder::new().name("fake-server-conn".into()).spawn(move || {
            serve(stream, &worker_shared);
            lock(&worker_shared.connections).retain(|(other, _)| *other != id);
        });
        if let Ok(handle) = spawned {
            let mut workers = lock(&shared.workers);
            workers.retain(|h| !h.is_finished());
            workers.push(handle);
        }
    }
    // The listener is dropped here: new connections are refused from now on.
}

fn serve(stream: TcpStream, shared: &Shared) {
    let _ = stream.set_read_timeout(Some(READ_TIMEOUT));
    let _ = stream.set_write_timeout(Some(READ_TIMEOUT));
    let _ = stream.set_nodelay(true);
    let request = match read_request(&stream) {
        Ok(Some(request)) => request,
        Ok(None) | Err(_) => return,
    };
    if shared.stopping() {
        return;
    }
    if shared.record_requests {
        lock(&shared.requests).push(request.clone());
    }
    let reply = catch_unwind(AssertUnwindSafe(|| (shared.handler)(&request))).unwrap_or_else(|_| FakeReply::Raw {
        status: 500,
        body: "the FakeServer handler panicked".into(),
        headers: Vec::new(),
        delay: Duration::ZERO,
    });
    let (status, body, content_type, headers, delay) = match reply {
        FakeReply::Hang => {
            shared.wait(None);
            let _ = stream.shutdown(Shutdown::Both);
            return;
        }
        FakeReply::Stall => {
            stall(&stream, shared);
            let _ = stream.shutdown(Shutdown::Both);
            return;
        }
        FakeReply::Close => {
            let _ = stream.shutdown(Shutdown::Both);
            return;
        }
        FakeReply::Truncated { body, sent } => {
            let head = format!(
                "HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
                body.len()
            );
            let part = &body.as_bytes()[..sent.min(body.len())];
            let mut out = &stream;
            let _ = out.write_all(head.as_bytes()).and_then(|_| out.write_all(part)).and_then(|_| out.flush());
            let _ = stream.shutdown(Shutdown::Both);
            return;
        }
        FakeReply::Json { status, body, headers, delay } => {
            (status, body.to_string(), "application/json", headers, delay)
        }
        FakeReply::Raw { status, body, headers, delay } => (status, body, "text/plain; charset=utf-8", headers, delay),
    };
    if !delay.is_zero() && shared.wait(Some(delay)) {
        let _ = stream.shutdown(Shutdown::Both);
        return;
    }
    let mut head = format!("HTTP/1.1 {status} {}\r\n", reason(status));
    if !headers.iter().any(|(k, _)| k.eq_ignore_ascii_case("content-type")) {
        head.push_str(&format!("Content-Type: {content_type}\r\n"));
    }
    for (name, value) in &headers {
        head.push_str(&format!("{name}: {value}\r\n"));
    }
    head.push_str(&format!("Content-Length: {}\r\nConnection: close\r\n\r\n", body.len()));
    let mut out = &stream;
    let _ = out.write_all(head.as_bytes()).and_then(|_| out.write_all(body.as_bytes())).and_then(|_| out.flush());
    let _ = stream.shutdown(Shutdown::Write);
    // Let the client read the answer before the socket goes: drain until it closes (bounded by
    // the read timeout).
    let mut sink = [0u8; 1024];
    let mut reader = &stream;
    while let Ok(n) = reader.read(&mut sink) {
        if n == 0 {
            break;
        }
    }
}

/// Waits without answering until the client closes the connection (a read sees its end or an
/// error) or the server stops.
fn stall(stream: &TcpStream, shared: &Shared) {
    let _ = stream.set_read_timeout(Some(Duration::from_millis(100)));
    let mut sink = [0u8; 1024];
    let mut reader = stream;
    while !shared.stopping() {
        match reader.read(&mut sink) {
            Ok(0) => return,
            Ok(_) => {}
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut | io::ErrorKind::Interrupted
                ) => {}
            Err(_) => return,
        }
    }
}

/// Reads one request; `None` when the client closed before sending one.
fn read_request(stream: &TcpStream) -> io::Result<Option<FakeRequest>> {
    let mut reader = BufReader::new(stream);
    let mut head_bytes = 0usize;
    let mut request_line = String::new();
    loop {
        request_line.clear();
        let n = reader.read_line(&mut request_line)?;
        if n == 0 {
            return Ok(None);
        }
        head_bytes += n;
        if !request_line.trim().is_empty() {
            break;
        }
        if head_bytes > MAX_HEAD_BYTES {
            return Err(io::Error::new(io::ErrorKind::InvalidData, "request head too large"));
        }
    }
    let mut parts = request_line.split_whitespace();
    let method = parts.next().unwrap_or_default().to_string();
    let path = parts.next().unwrap_or_default().to_string();
    let mut headers = Vec::new();
    loop {
        let mut line = String::new();
        let n = reader.read_line(&mut line)?;
        head_bytes += n;
        if n == 0 || head_bytes > MAX_HEAD_BYTES {
            return Err(io::Error::new(io::ErrorKind::InvalidData, "request head cut off or too large"));
        }
        let line = line.trim_end_matches(['\r', '\n']);
        if line.is_empty() {
            break;
        }
        if let Some((name, value)) = line.split_once(':') {
            headers.push((name.trim().to_ascii_lowercase(), value.trim().to_string()));
        }
    }
    let header = |name: &str| headers.iter().find(|(k, _)| k == name).map(|(_, v)| v.as_str());
    if header("expect").is_some_and(|v| v.eq_ignore_ascii_case("100-continue")) {
        let mut out = stream;
        out.write_all(b"HTTP/1.1 100 Continue\r\n\r\n")?;
    }
    let length: usize = header("content-length").and_then(|v| v.parse().ok()).unwrap_or(0);
    if length > MAX_BODY_BYTES {
        return Err(io::Error::new(io::ErrorKind::InvalidData, "request body too large"));
    }
    let mut body = vec![0u8; length];
    reader.read_exact(&mut body)?;
    let raw_body = String::from_utf8_lossy(&body).into_owned();
    let body = serde_json::from_str(&raw_body).unwrap_or(Value::Null);
    Ok(Some(FakeRequest { method, path, headers, body, raw_body }))
}

fn reason(status: u16) -> &'static str {
    match crate::client::reason(status) {
        "" => "Status",
        r => r,
    }
}

/// How a real server family takes (or refuses) each structured-output form, imitated with the
/// error bodies those servers send ([`Dialect::judge`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dialect {
    /// OpenAI, vLLM, SGLang, llama.cpp's `llama-server`: `json_schema` constrains; an unknown
    /// parameter (`guided_json`) is a 400.
    OpenAi,
    /// llama-cpp-python 0.3.x's server: a `response_format` type other than `text` or
    /// `json_object` fails its request validation, which it answers with a 500 naming the field
    /// (the body 0.3.38 sends, less its file path);
    /// `json_object` with a `schema` constrains, unless a string's `maxLength` is over 256: then
    /// its grammar fails to parse and the server dies mid-request (the connection closes
    /// unanswered); unknown parameters are ignored.
    LlamaCppPython,
    /// An older vLLM: `response_format` of type `json_schema` is a 400, `json_object` is plain
    /// JSON mode (the schema unread), `guided_json` constrains.
    GuidedJsonOnly,
    /// A minimal FastAPI server without structured output: any `response_format` or
    /// `guided_json` is a 422 naming it.
    Plain,
}

impl Dialect {
    /// What this dialect makes of a chat request's body: `Ok(true)` when it answers under the
    /// schema, `Ok(false)` when it answers unconstrained, `Err` with the refusal it sends.
    pub fn judge(self, body: &Value) -> Result<bool, FakeReply> {
        let kind = body.get("response_format").and_then(|f| f.get("type")).and_then(Value::as_str);
        let has_schema = body.get("response_format").and_then(|f| f.get("schema")).is_some();
        let guided = body.get("guided_json").is_some();
        match self {
            Dialect::OpenAi => match (kind, guided) {
                (_, true) => Err(FakeReply::Json {
                    status: 400,
                    body: json!({"error": {"message": "Unrecognized request argument supplied: guided_json", "type": "invalid_request_error", "param": null, "code": null}}),
                    headers: Vec::new(),
                    delay: Duration::ZERO,
                }),
                (Some("json_schema"), _) => Ok(true),
                _ => Ok(false),
            },
            Dialect::LlamaCppPython => match kind {
                Some("json_object") if body["response_format"].get("schema").is_some_and(too_long) => {
                    Err(FakeReply::Close)
                }
                Some("json_object") => Ok(has_schema),
                None | Some("text") => Ok(false),
                Some(other) => Err(FakeReply::Json {
                    status: 500,
                    body: json!({"error": {
                        "message": format!("1 validation error:\n  {{'type': 'literal_error', 'loc': ('body', 'response_format', 'type'), 'msg': \"Input should be 'text' or 'json_object'\", 'input': '{other}', 'ctx': {{'expected': \"'text' or 'json_object'\"}}}}\n\n  File \"llama_cpp/server/app.py\", line 376, in create_chat_completion\n    POST /v1/chat/completions"),
                        "type": "internal_server_error", "param": null, "code": null
                    }}),
                    headers: Vec::new(),
                    delay: Duration::ZERO,
                }),
            },
            Dialect::GuidedJsonOnly => match (kind, guided) {
                (Some("json_schema"), _) => Err(FakeReply::Json {
                    status: 400,
                    body: json!({"object": "error", "message": "response_format json_schema is not supported; use guided_json", "type": "BadRequestError", "code": 400}),
                    headers: Vec::new(),
                    delay: Duration::ZERO,
                }),
                (_, true) => Ok(true),
                _ => Ok(false),
            },
            Dialect::Plain => {
                let field = if kind.is_some() { Some("response_format") } else { guided.then_some("guided_json") };
                match field {
                    Some(field) => Err(FakeReply::Json {
                        status: 422,
                        body: json!({"detail": [{"loc": ["body", field], "msg": "extra fields not permitted", "type": "value_error.extra"}]}),
                        headers: Vec::new(),
                        delay: Duration::ZERO,
                    }),
                    None => Ok(false),
                }
            }
        }
    }
}

/// The JSON schema a chat request's body carries, in whichever form it is sent:
/// `response_format.json_schema.schema`, `response_format.schema` (`json_object`) or
/// `guided_json`; `None` when it carries none.
pub fn schema_sent(body: &Value) -> Option<&Value> {
    let format = body.get("response_format");
    format
        .and_then(|f| f.get("json_schema"))
        .and_then(|j| j.get("schema"))
        .or_else(|| format.and_then(|f| f.get("schema")))
        .or_else(|| body.get("guided_json"))
}

/// A small value that fits `schema` (the subset [`crate::forms::conforms`] checks): what a
/// server whose decoding the schema constrains could answer. Objects get their required
/// properties, arrays their `minItems` (or `prefixItems`) items, strings are `minLength` `x`s
/// (at least one, where `maxLength` allows),
/// the first `enum` value or the `const` is taken, numbers are their `minimum` or 0.
pub fn instance(schema: &Value) -> Value {
    if let Some(c) = schema.get("const") {
        return c.clone();
    }
    if let Some(first) = schema.get("enum").and_then(Value::as_array).and_then(|e| e.first()) {
        return first.clone();
    }
    if let Some(first) = schema.get("anyOf").and_then(Value::as_array).and_then(|e| e.first()) {
        return instance(first);
    }
    let kind = match schema.get("type") {
        Some(Value::Array(types)) => types.first().and_then(Value::as_str),
        other => other.and_then(Value::as_str),
    };
    match kind {
        Some("object") => {
            let props = schema.get("properties").and_then(Value::as_object);
            let required = schema.get("required").and_then(Value::as_array).into_iter().flatten();
            let object: serde_json::Map<String, Value> = required
                .filter_map(Value::as_str)
                .map(|k| (k.to_string(), props.and_then(|p| p.get(k)).map(instance).unwrap_or(Value::Null)))
                .collect();
            Value::Object(object)
        }
        Some("array") => {
            let prefix = schema.get("prefixItems").and_then(Value::as_array);
            let n = schema.get("minItems").and_then(Value::as_u64).unwrap_or(0) as usize;
            let n = n.max(prefix.map_or(0, Vec::len));
            let item = |i: usize| match prefix.and_then(|p| p.get(i)) {
                Some(s) => instance(s),
                None => schema.get("items").map(instance).unwrap_or(Value::Null),
            };
            Value::Array((0..n).map(item).collect())
        }
        Some("string") => {
            let min = schema.get("minLength").and_then(Value::as_u64).unwrap_or(0).max(1);
            let n = schema.get("maxLength").and_then(Value::as_u64).map_or(min, |max| min.min(max));
            json!("x".repeat(n as usize))
        }
        Some("integer") => json!(schema.get("minimum").and_then(Value::as_i64).unwrap_or(0)),
        Some("number") => json!(schema.get("minimum").and_then(Value::as_f64).unwrap_or(0.0)),
        Some("boolean") => json!(true),
        _ => Value::Null,
    }
}

/// Whether a schema has a string `maxLength` above llama-cpp-python's limit (256).
fn too_long(schema: &Value) -> bool {
    match schema {
        Value::Object(map) => map.iter().any(|(k, v)| {
            (k == "maxLength" && v.as_u64().is_some_and(|n| n > crate::forms::LLAMA_CPP_PYTHON_MAX_LENGTH))
                || too_long(v)
        }),
        Value::Array(items) => items.iter().any(too_long),
        _ => false,
    }
}

/// The model id the test helpers below configure.
pub const MODEL: &str = "test-model";

/// A configuration for `url` with no API key, quick timeouts and tiny backoffs (for tests).
pub fn config_for(url: &str) -> crate::ServerConfig {
    let mut c = crate::ServerConfig::new(url, MODEL);
    c.api_key_env = "COLMIN_TEST_KEY_THAT_IS_NEVER_SET".into();
    c.timeout_s = 5.0;
    c.max_retries = 2;
    c.backoff_initial_s = 0.01;
    c.backoff_max_s = 0.02;
    c
}

/// A client of `server` with [`config_for`]'s settings.
///
/// # Panics
/// When the client cannot be built (a test's own setup failing).
pub fn model_for(server: &FakeServer) -> crate::ServerModel {
    crate::ServerModel::new(config_for(&server.url())).expect("a client of the test server")
}

/// A small negotiator request.
pub fn request() -> colmin_llm::ChatRequest {
    use colmin_llm::{ChatRequest, Message, Role};
    ChatRequest::new(Role::Negotiator, vec![Message::system("You negotiate."), Message::user("cav1 and cav2 meet.")])
}

/// [`request`] with a JSON schema for its answer.
pub fn schema_request() -> colmin_llm::ChatRequest {
    let mut r = request();
    r.response_schema =
        Some(json!({"type": "object", "properties": {"go": {"type": "boolean"}}, "required": ["go"]}).into());
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    fn raw_exchange(addr: SocketAddr, request: &str) -> String {
        let mut stream = TcpStream::connect(addr).unwrap();
        stream.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        stream.write_all(request.as_bytes()).unwrap();
        let mut answer = String::new();
        let _ = stream.read_to_string(&mut answer);
        answer
    }

    #[test]
    fn answers_and_records() {
        let server = FakeServer::start(|req| {
            if req.method == "POST" {
                FakeReply::json(req.body.clone()).with_header("X-Echo", "yes")
            } else {
                FakeReply::status(404, "nothing here")
            }
        });
        let body = r#"{"a": 1}"#;
        let answer = raw_exchange(
            server.addr(),
            &format!(
                "POST /v1/echo HTTP/1.1\r\nHost: x\r\nX-Thing: Value\r\nContent-Length: {}\r\n\r\n{body}",
                body.len()
            ),
        );
        assert!(answer.starts_with("HTTP/1.1 200 OK\r\n"), "{answer}");
        assert!(answer.contains("X-Echo: yes\r\n"));
        assert!(answer.ends_with("{\"a\":1}"));
        let answer = raw_exchange(server.addr(), "GET /v1/x HTTP/1.1\r\nHost: x\r\n\r\n");
        assert!(answer.starts_with("HTTP/1.1 404 Not Found\r\n"));
        let requests = server.requests();
        assert_eq!(requests.len(), 2);
        assert_eq!(requests[0].path, "/v1/echo");
        assert_eq!(requests[0].header("X-THING"), Some("Value"));
        assert_eq!(requests[0].body, json!({"a": 1}));
        assert_eq!(requests[1].method, "GET");
        assert_eq!(requests[1].body, Value::Null);
    }

    #[test]
    fn stop_refuses_and_wakes_hangs() {
        let mut server = FakeServer::start(|_| FakeReply::Hang);
        let addr = server.addr();
        let waiter = std::thread::spawn(move || raw_exchange(addr, "GET / HTTP/1.1\r\n\r\n"));
        // Wait until the request has arrived, then stop.
        let t0 = Instant::now();
        while server.requests().is_empty() && t0.elapsed() < Duration::from_secs(5) {
            std::thread::sleep(Duration::from_millis(5));
        }
        server.stop();
        assert_eq!(waiter.join().unwrap(), "");
        assert!(t0.elapsed() < Duration::from_secs(4));
        assert!(TcpStream::connect(addr).is_err());
        server.stop();
    }

    #[test]
    fn a_stall_ends_when_the_client_gives_up_and_a_truncated_answer_is_cut() {
        let server = FakeServer::start(|req| {
            if req.path == "/stall" {
                FakeReply::Stall
            } else {
                FakeReply::Truncated { body: "{\"choices\": []}".into(), sent: 5 }
            }
        });
        let mut stream = TcpStream::connect(server.addr()).unwrap();
        stream.write_all(b"GET /stall HTTP/1.1\r\n\r\n").unwrap();
        let t0 = Instant::now();
        while server.requests().is_empty() && t0.elapsed() < Duration::from_secs(5) {
            std::thread::sleep(Duration::from_millis(5));
        }
        assert_eq!(server.open_connections(), 1);
        // Nothing comes back while the client waits...
        stream.set_read_timeout(Some(Duration::from_millis(300))).unwrap();
        let mut buf = [0u8; 16];
        assert!(stream.read(&mut buf).is_err(), "a stall answers nothing");
        // ... and the server's side goes once the client hangs up, the server still running.
        drop(stream);
        let t0 = Instant::now();
        while server.open_connections() > 0 && t0.elapsed() < Duration::from_secs(5) {
            std::thread::sleep(Duration::from_millis(10));
        }
        assert_eq!(server.open_connections(), 0);
        let answer = raw_exchange(server.addr(), "GET /cut HTTP/1.1\r\n\r\n");
        assert!(answer.starts_with("HTTP/1.1 200 OK\r\n"), "{answer}");
        assert!(answer.contains("Content-Length: 15\r\n"), "{answer}");
        assert!(answer.ends_with("\r\n\r\n{\"cho"), "{answer}");
    }

    #[test]
    fn a_chosen_port_and_no_recording() {
        let first = FakeServer::start(|_| FakeReply::json(json!({})));
        let port = first.addr().port();
        drop(first);
        let options = FakeServerOptions { port, record_requests: false };
        let server = FakeServer::try_start_with(options, |_| FakeReply::json(json!({"n": 1}))).unwrap();
        assert_eq!(server.addr().port(), port);
        assert!(raw_exchange(server.addr(), "GET / HTTP/1.1\r\n\r\n").ends_with("{\"n\":1}"));
        assert!(server.requests().is_empty());
    }

    #[test]
    fn instances_fit_their_schemas_wherever_the_schema_is_sent() {
        let schema = json!({"type": "object", "required": ["messages", "n", "go", "why"], "properties": {
            "messages": {"type": "array", "prefixItems": [{"const": "safe"}], "items": false, "minItems": 1},
            "n": {"type": "integer", "minimum": 3},
            "go": {"type": "boolean"},
            "why": {"type": "string", "minLength": 2},
            "plans": {"type": "array", "items": {"enum": ["STOP"]}, "minItems": 2}
        }, "additionalProperties": false});
        let v = instance(&schema);
        assert_eq!(v, json!({"messages": ["safe"], "n": 3, "go": true, "why": "xx"}));
        assert_eq!(crate::forms::conforms(&v, &schema), Ok(()));
        let plans = &schema["properties"]["plans"];
        assert_eq!(instance(plans), json!(["STOP", "STOP"]));
        for form in [crate::OutputForm::JsonSchema, crate::OutputForm::JsonObject, crate::OutputForm::GuidedJson] {
            let mut body = json!({"model": "m"});
            form.apply(&mut body, "negotiator", &schema);
            assert_eq!(schema_sent(&body), Some(&schema), "{form:?}");
        }
        assert_eq!(schema_sent(&json!({"model": "m"})), None);
    }

    #[test]
    fn close_and_panics() {
        let server = FakeServer::start(|req| if req.path == "/close" { FakeReply::Close } else { panic!("boom") });
        assert_eq!(raw_exchange(server.addr(), "GET /close HTTP/1.1\r\n\r\n"), "");
        let answer = raw_exchange(server.addr(), "GET /panic HTTP/1.1\r\n\r\n");
        assert!(answer.starts_with("HTTP/1.1 500 "), "{answer}");
    }
}
