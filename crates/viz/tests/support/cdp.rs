//! A small, blocking Chrome DevTools Protocol client for browser tests.
//!
//! One [`Browser`] is one headless Chromium process with its own empty profile (a temporary
//! directory) and its own DevTools port, so tests running in parallel never share a browser.
//! A [`Page`] is one tab, attached with a flattened session on the browser's single websocket.
//!
//! Every wait has a deadline: a command that gets no answer, a page that never fires `load`, a
//! condition that never becomes true all end in a [`CdpError`] that says what was awaited.
//!
//! ```ignore
//! mod support;
//! use support::cdp::{browser_or_skip, file_url};
//!
//! let Some(browser) = browser_or_skip("my_test") else { return };
//! let page = browser.new_page().expect("new page");
//! page.goto(&file_url(&path)).expect("load");
//! assert_eq!(page.eval("1 + 1").expect("eval"), 2);
//! assert!(page.errors().is_empty(), "{:?}", page.errors());
//! ```

// Each test crate that declares `mod support;` compiles this file and uses only part of it.
#![allow(dead_code)]

use std::cell::{Cell, RefCell};
use std::collections::{HashMap, VecDeque};
use std::ffi::OsString;
use std::fmt;
use std::io::{BufRead, BufReader, Cursor, ErrorKind, Read};
use std::net::{Ipv4Addr, SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::rc::Rc;
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::{Duration, Instant};

use serde_json::{json, Value};
use tungstenite::protocol::WebSocketConfig;
use tungstenite::{HandshakeError, Message, WebSocket};

/// The browser window's size in CSS pixels (and screenshot pixels: the device scale factor is 1).
pub const WINDOW_SIZE: (u32, u32) = (1400, 900);
/// How long [`Browser::launch`] waits for Chromium to open its DevTools port.
pub const STARTUP_TIMEOUT: Duration = Duration::from_secs(30);
/// The default limit for one command, a page load or an event wait.
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(30);

/// Lines of Chromium's stderr kept for error messages.
const STDERR_TAIL_LINES: usize = 40;
/// Events kept per page for [`Page::wait_for_event`]; older ones are dropped first.
const MAX_BUFFERED_EVENTS: usize = 2000;
/// How long `Drop` lets Chromium shut down by itself before killing it.
const CLOSE_GRACE: Duration = Duration::from_secs(3);

pub type Result<T, E = CdpError> = std::result::Result<T, E>;

/// Everything that can go wrong while driving the browser.
#[derive(Debug, Clone, PartialEq)]
pub enum CdpError {
    /// Chromium could not be started or did not open its DevTools endpoint (with its stderr tail).
    Launch(String),
    /// The websocket failed or the browser went away.
    Connection(String),
    /// A deadline passed; the text says what was awaited.
    Timeout(String),
    /// Chromium answered a command with an error.
    Protocol { method: String, code: i64, message: String },
    /// Evaluated JavaScript threw (or its promise rejected); the exception's description.
    Js(String),
    /// A page-level failure: navigation failed, element missing, zero-size element, ...
    Page(String),
    /// A PNG (or its base64 transport) could not be decoded.
    Image(String),
}

impl fmt::Display for CdpError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CdpError::Launch(m) => write!(f, "chromium launch failed: {m}"),
            CdpError::Connection(m) => write!(f, "devtools connection failed: {m}"),
            CdpError::Timeout(m) => write!(f, "timed out: {m}"),
            CdpError::Protocol { method, code, message } => write!(f, "{method} failed: {message} (code {code})"),
            CdpError::Js(m) => write!(f, "javascript exception: {m}"),
            CdpError::Page(m) => write!(f, "page error: {m}"),
            CdpError::Image(m) => write!(f, "image error: {m}"),
        }
    }
}

impl std::error::Error for CdpError {}

// ---------------------------------------------------------------------------------------------
// Finding and launching Chromium
// ---------------------------------------------------------------------------------------------

/// The Chromium binary to use: env `COLMIN_CHROMIUM` (taken as given, so a wrong value fails
/// loudly), else `chromium`, `chromium-browser` or `google-chrome` on `PATH`, else
/// `/usr/bin/chromium` when it exists.
pub fn chromium() -> Option<PathBuf> {
    chromium_from(std::env::var_os("COLMIN_CHROMIUM"), std::env::var_os("PATH"), Path::new("/usr/bin/chromium"))
}

/// [`chromium`]'s search with its inputs given: the override, a `PATH`-style list, the fallback.
pub fn chromium_from(explicit: Option<OsString>, path: Option<OsString>, fallback: &Path) -> Option<PathBuf> {
    if let Some(explicit) = explicit.filter(|v| !v.is_empty()) {
        return Some(PathBuf::from(explicit));
    }
    let path = path.unwrap_or_default();
    for name in ["chromium", "chromium-browser", "google-chrome"] {
        for dir in std::env::split_paths(&path) {
            let candidate = dir.join(name);
            if is_executable(&candidate) {
                return Some(candidate);
            }
        }
    }
    is_executable(fallback).then(|| fallback.to_path_buf())
}

fn is_executable(path: &Path) -> bool {
    use std::os::unix::fs::PermissionsExt;
    std::fs::metadata(path).map(|m| m.is_file() && m.permissions().mode() & 0o111 != 0).unwrap_or(false)
}

/// A fresh browser for `test`, or `None` (after printing `SKIPPED <test>: ...`) when no Chromium
/// is installed. With env `COLMIN_REQUIRE_BROWSER=1` a missing Chromium panics instead. A
/// Chromium that is found but fails to start always panics: that is a real failure.
pub fn browser_or_skip(test: &str) -> Option<Browser> {
    let Some(binary) = chromium() else {
        let message = format!("SKIPPED {test}: no chromium found (apt-get install chromium)");
        if std::env::var("COLMIN_REQUIRE_BROWSER").map(|v| v.trim() == "1").unwrap_or(false) {
            panic!("{message} (COLMIN_REQUIRE_BROWSER=1)");
        }
        eprintln!("{message}");
        return None;
    };
    match Browser::launch(&binary) {
        Ok(browser) => Some(browser),
        Err(e) => panic!("{test}: chromium at {} did not start: {e}", binary.display()),
    }
}

/// `file://` URL of a local file (made absolute; characters outside the URL-safe set are
/// percent-encoded).
pub fn file_url(path: &Path) -> String {
    let absolute = if path.is_absolute() {
        path.to_path_buf()
    } else {
        std::env::current_dir().map(|d| d.join(path)).unwrap_or_else(|_| path.to_path_buf())
    };
    let mut url = String::from("file://");
    for &b in absolute.to_string_lossy().as_bytes() {
        if b.is_ascii_alphanumeric() || b"/-_.~!$&'()*+,;=:@".contains(&b) {
            url.push(b as char);
        } else {
            url.push_str(&format!("%{b:02X}"));
        }
    }
    url
}

/// Last lines Chromium wrote to stderr, shared with the thread that reads them.
#[derive(Clone, Default)]
struct StderrTail {
    lines: Arc<Mutex<VecDeque<String>>>,
    ws_url: Arc<Mutex<Option<String>>>,
}

impl StderrTail {
    fn push(&self, line: String) {
        if let Some(rest) = line.split("DevTools listening on ").nth(1) {
            if let Ok(mut url) = self.ws_url.lock() {
                *url = Some(rest.trim().to_string());
            }
        }
        if let Ok(mut lines) = self.lines.lock() {
            if lines.len() == STDERR_TAIL_LINES {
                lines.pop_front();
            }
            lines.push_back(line);
        }
    }

    fn ws_url(&self) -> Option<String> {
        self.ws_url.lock().ok().and_then(|u| u.clone())
    }

    /// The tail as one indented block, or a note that there was none.
    fn render(&self) -> String {
        let lines = self.lines.lock().map(|l| l.iter().cloned().collect::<Vec<_>>()).unwrap_or_default();
        if lines.is_empty() {
            "chromium wrote nothing to stderr".to_string()
        } else {
            format!("chromium's stderr (last {} lines):\n    {}", lines.len(), lines.join("\n    "))
        }
    }
}

fn spawn_stderr_reader(stderr: impl Read + Send + 'static, tail: StderrTail) {
    // Detached: it ends when the last Chromium process closes the pipe.
    let spawned = thread::Builder::new().name("chromium-stderr".into()).spawn(move || {
        let mut reader = BufReader::new(stderr);
        let mut buf = Vec::new();
        loop {
            buf.clear();
            match reader.read_until(b'\n', &mut buf) {
                Ok(0) | Err(_) => break,
                Ok(_) => tail.push(String::from_utf8_lossy(&buf).trim_end().to_string()),
            }
        }
    });
    if let Err(e) = spawned {
        eprintln!("cdp: could not start the chromium stderr reader: {e}");
    }
}

/// The Chromium process; dropping it kills its whole process group and reaps it.
struct ChromiumProcess {
    child: Child,
}

impl ChromiumProcess {
    fn exited(&mut self) -> Option<ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    fn wait_exit(&mut self, grace: Duration) -> Option<ExitStatus> {
        let deadline = Instant::now() + grace;
        loop {
            if let Some(status) = self.exited() {
                return Some(status);
            }
            if Instant::now() >= deadline {
                return None;
            }
            thread::sleep(Duration::from_millis(10));
        }
    }
}

extern "C" {
    fn kill(pid: i32, sig: i32) -> i32;
}

impl Drop for ChromiumProcess {
    fn drop(&mut self) {
        const SIGKILL: i32 = 9;
        // Chromium runs in its own process group (see `launch`): kill the helpers with it.
        if let Ok(pid) = i32::try_from(self.child.id()) {
            // SAFETY: kill(2) with a negative pid signals that process group; no memory involved.
            unsafe {
                kill(-pid, SIGKILL);
            }
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
        // SIGKILL takes effect asynchronously: wait (briefly) until no helper is still running.
        // Dead helpers whose parent died first are reaped by init.
        let deadline = Instant::now() + Duration::from_secs(2);
        while live_group_members(self.child.id()) > 0 && Instant::now() < deadline {
            thread::sleep(Duration::from_millis(5));
        }
    }
}

/// Processes in process group `pgid` that are not yet dead (zombies excluded), from `/proc`.
fn live_group_members(pgid: u32) -> usize {
    let Ok(entries) = std::fs::read_dir("/proc") else { return 0 };
    entries
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().bytes().all(|b| b.is_ascii_digit()))
        .filter_map(|e| std::fs::read_to_string(e.path().join("stat")).ok())
        .filter(|stat| {
            // "pid (comm) state ppid pgrp ...": comm may contain spaces and parentheses.
            let fields: Vec<&str> = stat.rsplit(')').next().unwrap_or_default().split_whitespace().collect();
            fields.len() > 2 && fields[2] == pgid.to_string() && fields[0] != "Z" && fields[0] != "X"
        })
        .count()
}

/// One headless Chromium. Dropping it closes the browser, kills what is left of its processes,
/// waits for them and removes its temporary profile.
pub struct Browser {
    conn: Rc<RefCell<Connection>>,
    // Field order matters: the process is killed before the profile directory is removed.
    process: ChromiumProcess,
    profile: tempfile::TempDir,
    ws_url: String,
    binary: PathBuf,
    /// The tab Chromium opened at start, handed out by the first `new_page` (its renderer is
    /// already running, which saves a few hundred milliseconds).
    initial_tab: RefCell<Option<String>>,
}

impl Browser {
    /// Starts `binary` headless with a new empty profile and connects to its DevTools websocket.
    pub fn launch(binary: impl AsRef<Path>) -> Result<Browser> {
        let binary = binary.as_ref().to_path_buf();
        // A tmpfs profile where there is one: removing ~200 files on a disk mounted with
        // `discard` takes a noticeable fraction of a second per browser.
        let shm = Path::new("/dev/shm");
        let mut builder = tempfile::Builder::new();
        builder.prefix("colmin-chromium-");
        let profile =
            if shm.is_dir() { builder.tempdir_in(shm).or_else(|_| builder.tempdir()) } else { builder.tempdir() }
                .map_err(|e| CdpError::Launch(format!("cannot create a profile directory: {e}")))?;
        let (width, height) = WINDOW_SIZE;
        let mut command = Command::new(&binary);
        command
            .args([
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-quic",
                "--no-first-run",
                "--no-default-browser-check",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--disable-extensions",
                "--mute-audio",
                "--disable-dev-shm-usage",
                "--password-store=basic",
                "--hide-scrollbars",
                "--force-device-scale-factor=1",
                "--disable-background-timer-throttling",
                "--disable-backgrounding-occluded-windows",
                "--disable-renderer-backgrounding",
                // Headless Chromium 156 preloads the omnibox popup's WebUI in a renderer of its own,
                // the costliest part of a start; no test sees it. (Unknown names are ignored.)
                "--disable-features=WebUIOmniboxPopup,WebUIOmniboxAimPopup",
                "--remote-debugging-address=127.0.0.1",
                "--remote-debugging-port=0",
            ])
            .arg(format!("--user-data-dir={}", profile.path().display()))
            .arg(format!("--window-size={width},{height}"))
            .arg("about:blank")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        {
            use std::os::unix::process::CommandExt;
            command.process_group(0);
        }
        let mut child =
            command.spawn().map_err(|e| CdpError::Launch(format!("cannot start {}: {e}", binary.display())))?;
        let tail = StderrTail::default();
        if let Some(stderr) = child.stderr.take() {
            spawn_stderr_reader(stderr, tail.clone());
        }
        let mut process = ChromiumProcess { child };

        let deadline = Instant::now() + STARTUP_TIMEOUT;
        let ws_url = wait_for_devtools_url(&mut process, profile.path(), &tail, deadline, &binary)?;
        let ws = connect_websocket(&ws_url, deadline).map_err(|e| {
            CdpError::Launch(format!(
                "{} opened {ws_url} but connecting failed: {e}\n{}",
                binary.display(),
                tail.render()
            ))
        })?;
        let conn = Connection { ws, next_id: 1, next_seq: 0, sessions: HashMap::new(), closed: None, stderr: tail };
        let browser = Browser {
            conn: Rc::new(RefCell::new(conn)),
            process,
            profile,
            ws_url,
            binary,
            initial_tab: RefCell::new(None),
        };
        if let Ok(targets) = browser.call("Target.getTargets", json!({})) {
            let tabs = targets.get("targetInfos").and_then(Value::as_array).map(Vec::as_slice).unwrap_or_default();
            let blank = tabs.iter().find(|t| {
                t.get("type").and_then(Value::as_str) == Some("page")
                    && t.get("url").and_then(Value::as_str) == Some("about:blank")
                    && t.get("attached").and_then(Value::as_bool) != Some(true)
            });
            *browser.initial_tab.borrow_mut() =
                blank.and_then(|t| t.get("targetId")).and_then(Value::as_str).map(str::to_string);
        }
        Ok(browser)
    }

    /// The browser-level websocket URL (`ws://127.0.0.1:PORT/devtools/browser/...`).
    pub fn ws_url(&self) -> &str {
        &self.ws_url
    }

    /// The binary this browser was started from.
    pub fn binary(&self) -> &Path {
        &self.binary
    }

    /// The temporary profile directory (removed on drop).
    pub fn profile_dir(&self) -> &Path {
        self.profile.path()
    }

    /// The process id of the main Chromium process.
    pub fn pid(&self) -> u32 {
        self.process.child.id()
    }

    /// Sends a browser-level command (no session) and returns its `result`.
    pub fn call(&self, method: &str, params: Value) -> Result<Value> {
        self.conn.borrow_mut().command(None, method, params, DEFAULT_TIMEOUT)
    }

    /// `Browser.getVersion`'s product string, e.g. `Chrome/156.0.8078.149` (`HeadlessChrome/...`).
    pub fn version(&self) -> Result<String> {
        let v = self.call("Browser.getVersion", json!({}))?;
        Ok(v.get("product").and_then(Value::as_str).unwrap_or_default().to_string())
    }

    /// Opens a new tab on `about:blank`, attached with a flattened session, with the `Page`,
    /// `Runtime` and `Log` domains enabled so that its errors are collected from the start.
    pub fn new_page(&self) -> Result<Page> {
        let reused = self.initial_tab.borrow_mut().take();
        let target_id = match reused {
            Some(target_id) => target_id,
            None => {
                let created = self.call("Target.createTarget", json!({ "url": "about:blank" }))?;
                str_field(&created, "targetId", "Target.createTarget")?
            }
        };
        let attached = self
            .call("Target.attachToTarget", json!({ "targetId": target_id, "flatten": true }))
            .and_then(|attached| str_field(&attached, "sessionId", "Target.attachToTarget"));
        let session_id = match attached {
            Ok(session_id) => session_id,
            Err(e) => {
                let _ = self.call("Target.closeTarget", json!({ "targetId": target_id }));
                return Err(e);
            }
        };
        self.conn.borrow_mut().sessions.insert(session_id.clone(), SessionState::default());
        // From here on, dropping `page` closes the tab, also on the error paths below.
        let page = Page {
            conn: Rc::clone(&self.conn),
            session_id,
            target_id,
            timeout: Cell::new(DEFAULT_TIMEOUT),
            closed: Cell::new(false),
        };
        for domain in ["Page.enable", "Runtime.enable", "Log.enable"] {
            page.call(domain, json!({}))?;
        }
        // New headless keeps room for browser chrome it does not draw, so the viewport would be
        // shorter than the window: pin it to exactly WINDOW_SIZE at scale 1.
        let (width, height) = WINDOW_SIZE;
        page.call(
            "Emulation.setDeviceMetricsOverride",
            json!({ "width": width, "height": height, "deviceScaleFactor": 1, "mobile": false }),
        )?;
        // Nice to have, not essential: crash reports, focus for key events, the tab in front.
        let _ = page.call("Inspector.enable", json!({}));
        let _ = page.call("Emulation.setFocusEmulationEnabled", json!({ "enabled": true }));
        let _ = page.call("Page.bringToFront", json!({}));
        Ok(page)
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        // Ask Chromium to quit, so that it ends and reaps its own helper processes; whatever is
        // still running after the grace period is killed by `ChromiumProcess::drop`.
        if let Ok(mut conn) = self.conn.try_borrow_mut() {
            if conn.closed.is_none() {
                let _ = conn.command(None, "Browser.close", json!({}), Duration::from_secs(2));
            }
            conn.closed = Some("the browser was closed (Browser dropped)".to_string());
        }
        self.process.wait_exit(CLOSE_GRACE);
    }
}

fn wait_for_devtools_url(
    process: &mut ChromiumProcess,
    profile: &Path,
    tail: &StderrTail,
    deadline: Instant,
    binary: &Path,
) -> Result<String> {
    let port_file = profile.join("DevToolsActivePort");
    loop {
        if let Ok(text) = std::fs::read_to_string(&port_file) {
            let mut lines = text.lines();
            if let (Some(port), Some(path)) = (lines.next(), lines.next()) {
                if let (Ok(port), true) = (port.trim().parse::<u16>(), path.starts_with("/devtools/")) {
                    return Ok(format!("ws://127.0.0.1:{port}{}", path.trim()));
                }
            }
        }
        if let Some(url) = tail.ws_url() {
            return Ok(url);
        }
        if let Some(status) = process.exited() {
            // Give the reader thread a moment to collect the last words.
            thread::sleep(Duration::from_millis(100));
            return Err(CdpError::Launch(format!(
                "{} exited ({status}) before opening its DevTools port\n{}",
                binary.display(),
                tail.render()
            )));
        }
        if Instant::now() >= deadline {
            return Err(CdpError::Launch(format!(
                "{} did not open its DevTools port within {STARTUP_TIMEOUT:?} (no {} and no \
                 'DevTools listening on' line)\n{}",
                binary.display(),
                port_file.display(),
                tail.render()
            )));
        }
        thread::sleep(Duration::from_millis(20));
    }
}

fn connect_websocket(url: &str, deadline: Instant) -> Result<WebSocket<TcpStream>, String> {
    let rest = url.strip_prefix("ws://").ok_or_else(|| format!("not a ws:// URL: {url}"))?;
    let host_port = rest.split('/').next().unwrap_or_default();
    let port: u16 =
        host_port.rsplit(':').next().and_then(|p| p.parse().ok()).ok_or_else(|| format!("no port in {url}"))?;
    let addr = SocketAddr::from((Ipv4Addr::LOCALHOST, port));
    loop {
        match handshake(url, addr, deadline) {
            Ok(ws) => return Ok(ws),
            // A signal interrupted the handshake's socket I/O: its state is gone, so start over.
            Err(Handshake::Interrupted) if Instant::now() < deadline => {}
            Err(Handshake::Interrupted) => return Err("websocket handshake interrupted".to_string()),
            Err(Handshake::Failed(e)) => return Err(e),
        }
    }
}

enum Handshake {
    Interrupted,
    Failed(String),
}

fn handshake(url: &str, addr: SocketAddr, deadline: Instant) -> Result<WebSocket<TcpStream>, Handshake> {
    let stream = loop {
        match TcpStream::connect_timeout(&addr, Duration::from_secs(2)) {
            Ok(stream) => break stream,
            Err(e) if Instant::now() >= deadline => {
                return Err(Handshake::Failed(format!("cannot connect to {addr}: {e}")));
            }
            Err(_) => thread::sleep(Duration::from_millis(20)),
        }
    };
    let io = |e: std::io::Error| Handshake::Failed(e.to_string());
    stream.set_nodelay(true).map_err(io)?;
    stream.set_read_timeout(Some(Duration::from_secs(10))).map_err(io)?;
    stream.set_write_timeout(Some(Duration::from_secs(10))).map_err(io)?;
    // Screenshots arrive as one big base64 message: allow far more than tungstenite's default.
    let config = WebSocketConfig::default().max_message_size(Some(512 << 20)).max_frame_size(Some(512 << 20));
    let mut attempt = tungstenite::client::client_with_config(url, stream, Some(config));
    loop {
        match attempt {
            Ok((ws, _response)) => return Ok(ws),
            Err(HandshakeError::Interrupted(mid)) if Instant::now() < deadline => attempt = mid.handshake(),
            Err(HandshakeError::Interrupted(_)) => {
                return Err(Handshake::Failed("websocket handshake timed out".into()))
            }
            Err(HandshakeError::Failure(tungstenite::Error::Io(e))) if e.kind() == ErrorKind::Interrupted => {
                return Err(Handshake::Interrupted);
            }
            Err(HandshakeError::Failure(e)) => {
                return Err(Handshake::Failed(format!("websocket handshake failed: {e}")))
            }
        }
    }
}

/// Socket errors after which the same read or write can simply be tried again.
fn retryable(kind: ErrorKind) -> bool {
    matches!(kind, ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted)
}

// ---------------------------------------------------------------------------------------------
// The connection: one websocket, responses matched by id, events buffered per session
// ---------------------------------------------------------------------------------------------

#[derive(Default)]
struct SessionState {
    /// (sequence number, event) in arrival order.
    events: VecDeque<(u64, Value)>,
    /// Every error the page reported, in arrival order.
    errors: Vec<String>,
}

struct Connection {
    ws: WebSocket<TcpStream>,
    next_id: u64,
    next_seq: u64,
    sessions: HashMap<String, SessionState>,
    /// Why the connection is unusable, once it is.
    closed: Option<String>,
    stderr: StderrTail,
}

impl Connection {
    fn closed_error(&self) -> Option<CdpError> {
        self.closed.as_ref().map(|why| CdpError::Connection(why.clone()))
    }

    fn fail(&mut self, what: String) -> CdpError {
        let why = format!("{what}\n{}", self.stderr.render());
        self.closed = Some(why.clone());
        CdpError::Connection(why)
    }

    /// Sends `method` and waits for its response, buffering the events that arrive meanwhile.
    fn command(&mut self, session: Option<&str>, method: &str, params: Value, timeout: Duration) -> Result<Value> {
        if let Some(e) = self.closed_error() {
            return Err(e);
        }
        let id = self.next_id;
        self.next_id += 1;
        let mut message = json!({ "id": id, "method": method, "params": params });
        if let Some(session) = session {
            message["sessionId"] = Value::String(session.to_string());
        }
        let deadline = Instant::now() + timeout;
        // An interrupted or timed-out write leaves the message in tungstenite's buffer: flush it.
        let mut sent = self.ws.send(Message::text(message.to_string()));
        while let Err(tungstenite::Error::Io(e)) = &sent {
            if !retryable(e.kind()) || Instant::now() >= deadline {
                break;
            }
            sent = self.ws.flush();
        }
        if let Err(e) = sent {
            return Err(self.fail(format!("cannot send {method}: {e}")));
        }
        loop {
            let Some(incoming) = self.read_one(deadline)? else {
                return Err(CdpError::Timeout(format!("no response to {method} within {timeout:?}")));
            };
            match incoming.get("id").and_then(Value::as_u64) {
                Some(got) if got == id => return response_result(method, incoming),
                // A late answer to a command that already timed out.
                Some(_) => {}
                None => self.dispatch_event(incoming),
            }
        }
    }

    /// Reads one message; `Ok(None)` once `deadline` has passed. Checked before every read, so
    /// that a page flooding the socket with events cannot keep a caller past its deadline.
    fn read_one(&mut self, deadline: Instant) -> Result<Option<Value>> {
        loop {
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            let remaining = (deadline - now).max(Duration::from_millis(1));
            if let Err(e) = self.ws.get_mut().set_read_timeout(Some(remaining)) {
                return Err(self.fail(format!("cannot set the socket's read timeout: {e}")));
            }
            let text = match self.ws.read() {
                Ok(Message::Text(text)) => text.as_str().to_string(),
                Ok(Message::Binary(bytes)) => String::from_utf8_lossy(&bytes).into_owned(),
                Ok(Message::Close(frame)) => {
                    return Err(self.fail(format!("chromium closed the websocket ({frame:?})")));
                }
                Ok(_) => continue, // ping, pong
                // A signal during a read with a socket timeout set fails it with EINTR even under
                // SA_RESTART (signal(7)); tungstenite keeps the partial frame, so read again.
                Err(tungstenite::Error::Io(e)) if retryable(e.kind()) => continue,
                Err(e) => return Err(self.fail(format!("websocket read failed: {e}"))),
            };
            match serde_json::from_str::<Value>(&text) {
                Ok(value) => return Ok(Some(value)),
                Err(e) => eprintln!("cdp: ignoring a message that is not JSON ({e}): {:.200}", text),
            }
        }
    }

    fn dispatch_event(&mut self, event: Value) {
        let Some(session) = event.get("sessionId").and_then(Value::as_str) else {
            return; // browser-level events: nothing waits for them
        };
        let seq = self.next_seq;
        let Some(state) = self.sessions.get_mut(session) else {
            return; // a page already closed
        };
        self.next_seq += 1;
        let method = event.get("method").and_then(Value::as_str).unwrap_or_default();
        if let Some(error) = error_from_event(method, event.get("params").unwrap_or(&Value::Null)) {
            state.errors.push(error);
        }
        if state.events.len() >= MAX_BUFFERED_EVENTS {
            state.events.pop_front();
        }
        state.events.push_back((seq, event));
    }

    /// Reads and buffers whatever has already arrived, waiting at most `wait`.
    fn pump(&mut self, wait: Duration) -> Result<()> {
        let deadline = Instant::now() + wait;
        while let Some(incoming) = self.read_one(deadline)? {
            if incoming.get("id").is_none() {
                self.dispatch_event(incoming);
            }
        }
        Ok(())
    }

    /// Removes and returns the first buffered event of `session` named `method`, after sequence
    /// number `after`, for which `accept` holds.
    fn take_event(
        &mut self,
        session: &str,
        method: &str,
        after: Option<u64>,
        accept: &dyn Fn(&Value) -> bool,
    ) -> Option<(u64, Value)> {
        let state = self.sessions.get_mut(session)?;
        let position = state.events.iter().position(|(seq, event)| {
            after.map(|a| *seq > a).unwrap_or(true)
                && event.get("method").and_then(Value::as_str) == Some(method)
                && accept(event.get("params").unwrap_or(&Value::Null))
        })?;
        state.events.remove(position)
    }

    fn wait_event(
        &mut self,
        session: &str,
        method: &str,
        after: Option<u64>,
        accept: &dyn Fn(&Value) -> bool,
        timeout: Duration,
    ) -> Result<Option<(u64, Value)>> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(found) = self.take_event(session, method, after, accept) {
                return Ok(Some(found));
            }
            match self.read_one(deadline)? {
                None => return Ok(None),
                Some(incoming) if incoming.get("id").is_none() => self.dispatch_event(incoming),
                Some(_) => {} // a late response
            }
        }
    }
}

fn response_result(method: &str, response: Value) -> Result<Value> {
    if let Some(error) = response.get("error") {
        let message = error.get("message").and_then(Value::as_str).unwrap_or("unknown error");
        let data = error.get("data").and_then(Value::as_str).map(|d| format!(": {d}")).unwrap_or_default();
        return Err(CdpError::Protocol {
            method: method.to_string(),
            code: error.get("code").and_then(Value::as_i64).unwrap_or(0),
            message: format!("{message}{data}"),
        });
    }
    Ok(response.get("result").cloned().unwrap_or(Value::Null))
}

fn str_field(value: &Value, field: &str, method: &str) -> Result<String> {
    value.get(field).and_then(Value::as_str).map(str::to_string).ok_or_else(|| CdpError::Protocol {
        method: method.to_string(),
        code: 0,
        message: format!("response has no {field}: {value}"),
    })
}

/// A `Runtime.RemoteObject` as text: primitives by value (strings unquoted), plain objects and
/// arrays by their preview (`{a: 1, b: "x"}`), others by description.
fn remote_object_text(object: &Value) -> String {
    if let Some(preview) = object.get("preview").filter(|_| object.get("value").is_none()) {
        let kind = object.get("subtype").and_then(Value::as_str).unwrap_or_default();
        let class = object.get("className").and_then(Value::as_str).unwrap_or_default();
        if let (Some(properties), true) =
            (preview.get("properties").and_then(Value::as_array), kind == "array" || class == "Object")
        {
            let field = |p: &Value| {
                let value = p.get("value").and_then(Value::as_str).unwrap_or("?");
                let value = if p.get("type").and_then(Value::as_str) == Some("string") {
                    format!("{value:?}")
                } else {
                    value.into()
                };
                if kind == "array" {
                    value
                } else {
                    format!("{}: {value}", p.get("name").and_then(Value::as_str).unwrap_or("?"))
                }
            };
            let mut inner = properties.iter().map(field).collect::<Vec<_>>().join(", ");
            if preview.get("overflow").and_then(Value::as_bool) == Some(true) {
                inner.push_str(", ...");
            }
            return if kind == "array" { format!("[{inner}]") } else { format!("{{{inner}}}") };
        }
    }
    if let Some(value) = object.get("value") {
        return match value {
            Value::String(s) => s.clone(),
            other => other.to_string(),
        };
    }
    if let Some(s) = object.get("unserializableValue").and_then(Value::as_str) {
        return s.to_string();
    }
    if let Some(s) = object.get("description").and_then(Value::as_str) {
        return s.to_string();
    }
    object.get("type").and_then(Value::as_str).unwrap_or("undefined").to_string()
}

/// ` (url:line:column)` from an object with `url`, `lineNumber`, `columnNumber` (0-based).
fn location(at: &Value) -> String {
    let url = at.get("url").and_then(Value::as_str).unwrap_or_default();
    if url.is_empty() {
        return String::new();
    }
    match at.get("lineNumber").and_then(Value::as_u64) {
        Some(line) => match at.get("columnNumber").and_then(Value::as_u64) {
            Some(column) => format!(" ({url}:{}:{})", line + 1, column + 1),
            None => format!(" ({url}:{})", line + 1),
        },
        None => format!(" ({url})"),
    }
}

/// `exceptionDetails` as one message: the exception's description (with its stack) or the text.
fn describe_exception(details: &Value) -> String {
    let text = details.get("text").and_then(Value::as_str).unwrap_or("exception");
    let message = match details.get("exception") {
        Some(exception) => {
            let described = remote_object_text(exception);
            if text == "Uncaught" || text.is_empty() || described.contains(text) {
                format!("Uncaught {described}")
            } else {
                format!("{text} {described}")
            }
        }
        None => text.to_string(),
    };
    // The stack in the description usually names the place already.
    let at = location(details);
    if at.len() > 3 && message.contains(&at[2..at.len() - 1]) {
        message
    } else {
        format!("{message}{at}")
    }
}

/// The error an event reports, if it reports one.
fn error_from_event(method: &str, params: &Value) -> Option<String> {
    match method {
        "Runtime.exceptionThrown" => {
            let details = params.get("exceptionDetails")?;
            Some(format!("exception: {}", describe_exception(details)))
        }
        "Runtime.consoleAPICalled" => {
            let kind = params.get("type").and_then(Value::as_str)?;
            if kind != "error" && kind != "assert" {
                return None;
            }
            let args = params.get("args").and_then(Value::as_array).map(Vec::as_slice).unwrap_or_default();
            let mut text = args.iter().map(remote_object_text).collect::<Vec<_>>().join(" ");
            if kind == "assert" {
                text = if text.is_empty() { "Assertion failed".into() } else { format!("Assertion failed: {text}") };
            }
            let at = params.get("stackTrace").and_then(|s| s.get("callFrames")).and_then(|f| f.get(0));
            Some(format!("console.{kind}: {text}{}", at.map(location).unwrap_or_default()))
        }
        "Log.entryAdded" => {
            let entry = params.get("entry")?;
            if entry.get("level").and_then(Value::as_str) != Some("error") {
                return None;
            }
            let source = entry.get("source").and_then(Value::as_str).unwrap_or("other");
            let text = entry.get("text").and_then(Value::as_str).unwrap_or_default();
            Some(format!("log ({source}): {text}{}", location(entry)))
        }
        "Inspector.targetCrashed" => Some("the page crashed (Inspector.targetCrashed)".to_string()),
        _ => None,
    }
}

// ---------------------------------------------------------------------------------------------
// Pages
// ---------------------------------------------------------------------------------------------

/// One tab of a [`Browser`]. Dropping it closes the tab.
pub struct Page {
    conn: Rc<RefCell<Connection>>,
    session_id: String,
    target_id: String,
    timeout: Cell<Duration>,
    closed: Cell<bool>,
}

impl Page {
    /// The limit for each command, page load and event wait on this page (default 30 s).
    pub fn set_timeout(&self, timeout: Duration) {
        self.timeout.set(timeout);
    }

    pub fn timeout(&self) -> Duration {
        self.timeout.get()
    }

    pub fn target_id(&self) -> &str {
        &self.target_id
    }

    pub fn session_id(&self) -> &str {
        &self.session_id
    }

    /// Sends any CDP command on this page's session and returns its `result`.
    pub fn call(&self, method: &str, params: Value) -> Result<Value> {
        self.conn.borrow_mut().command(Some(&self.session_id), method, params, self.timeout.get())
    }

    /// Waits for the next event `method` on this page (buffered ones included) and returns its
    /// `params`.
    pub fn wait_for_event(&self, method: &str, timeout: Duration) -> Result<Value> {
        let found = self.conn.borrow_mut().wait_event(&self.session_id, method, None, &|_| true, timeout)?;
        match found {
            Some((_, event)) => Ok(event.get("params").cloned().unwrap_or(Value::Null)),
            None => Err(CdpError::Timeout(format!("no {method} event within {timeout:?}"))),
        }
    }

    /// Navigates to `url` and waits for that document's `Page.loadEventFired`.
    pub fn goto(&self, url: &str) -> Result<()> {
        let timeout = self.timeout.get();
        let started = Instant::now();
        let navigated = self.call("Page.navigate", json!({ "url": url }))?;
        if let Some(error) = navigated.get("errorText").and_then(Value::as_str).filter(|e| !e.is_empty()) {
            return Err(CdpError::Page(format!("navigation to {url} failed: {error}")));
        }
        let Some(loader) = navigated.get("loaderId").and_then(Value::as_str).map(str::to_string) else {
            return Ok(()); // a same-document navigation (only the fragment changed): no load event
        };
        let remaining = || timeout.saturating_sub(started.elapsed());
        let mut conn = self.conn.borrow_mut();
        // The load event that counts is the first one after this loader's document committed.
        let is_ours = |p: &Value| {
            let frame = p.get("frame").unwrap_or(&Value::Null);
            frame.get("parentId").is_none() && frame.get("loaderId").and_then(Value::as_str) == Some(loader.as_str())
        };
        let committed = conn.wait_event(&self.session_id, "Page.frameNavigated", None, &is_ours, remaining())?;
        let Some((seq, _)) = committed else {
            return Err(CdpError::Timeout(format!("{url} did not commit within {timeout:?}")));
        };
        match conn.wait_event(&self.session_id, "Page.loadEventFired", Some(seq), &|_| true, remaining())? {
            Some(_) => Ok(()),
            None => Err(CdpError::Timeout(format!("{url} did not fire its load event within {timeout:?}"))),
        }
    }

    /// Evaluates `js` (promises awaited) and returns its value as JSON. `undefined`, functions
    /// and symbols give `null`; `NaN`, `Infinity`, `-0` and BigInts give their text as a string.
    /// A thrown exception or a rejected promise is `Err(CdpError::Js(description))`.
    pub fn eval(&self, js: &str) -> Result<Value> {
        let r = self.call(
            "Runtime.evaluate",
            json!({ "expression": js, "returnByValue": true, "awaitPromise": true, "userGesture": true }),
        )?;
        if let Some(details) = r.get("exceptionDetails") {
            return Err(CdpError::Js(describe_exception(details)));
        }
        let result = r.get("result").unwrap_or(&Value::Null);
        if let Some(value) = result.get("value") {
            return Ok(value.clone());
        }
        if let Some(text) = result.get("unserializableValue").and_then(Value::as_str) {
            return Ok(Value::String(text.to_string()));
        }
        Ok(Value::Null)
    }

    /// Polls `condition` (a JS expression) until it is truthy. An expression that throws, or an
    /// evaluation that fails because the page is navigating, counts as false; the last such
    /// problem is reported if time runs out. Only a dead connection ends the wait early.
    pub fn wait_for(&self, condition: &str, timeout: Duration) -> Result<()> {
        let deadline = Instant::now() + timeout;
        let expression = format!("!!({condition})");
        let mut last_problem = None;
        let saved = self.timeout.get();
        loop {
            let remaining = deadline.saturating_duration_since(Instant::now()).max(Duration::from_millis(50));
            self.timeout.set(remaining.min(saved));
            let outcome = self.eval(&expression);
            self.timeout.set(saved);
            match outcome {
                Ok(Value::Bool(true)) => return Ok(()),
                Ok(_) => {}
                Err(e @ CdpError::Connection(_)) => return Err(e),
                Err(CdpError::Js(e)) | Err(CdpError::Timeout(e)) => last_problem = Some(e),
                Err(other) => last_problem = Some(other.to_string()),
            }
            if Instant::now() >= deadline {
                let why = last_problem.map(|p| format!(" (last problem: {p})")).unwrap_or_default();
                return Err(CdpError::Timeout(format!("`{condition}` still not true after {timeout:?}{why}")));
            }
            thread::sleep(Duration::from_millis(20));
        }
    }

    /// A real left click at CSS pixel `(x, y)` of the viewport: mouse moved, pressed, released.
    pub fn click(&self, x: f64, y: f64) -> Result<()> {
        self.call("Input.dispatchMouseEvent", json!({ "type": "mouseMoved", "x": x, "y": y, "button": "none" }))?;
        for (kind, buttons) in [("mousePressed", 1), ("mouseReleased", 0)] {
            self.call(
                "Input.dispatchMouseEvent",
                json!({ "type": kind, "x": x, "y": y, "button": "left", "buttons": buttons, "clickCount": 1 }),
            )?;
        }
        Ok(())
    }

    /// Scrolls the first element matching `selector` into view and clicks the centre of its
    /// visible part. Errors if nothing matches, the element has no size, or another element
    /// covers that point. Returns the clicked point.
    pub fn click_selector(&self, selector: &str) -> Result<(f64, f64)> {
        let selector_js = Value::String(selector.to_string()).to_string();
        let script = format!(
            r##"(() => {{
  const el = document.querySelector({selector_js});
  if (!el) return {{ problem: "is missing (nothing matches)" }};
  el.scrollIntoView({{ block: "center", inline: "center", behavior: "instant" }});
  const r = el.getBoundingClientRect();
  if (r.width <= 0 || r.height <= 0) return {{ problem: `has zero size (${{r.width}} x ${{r.height}})` }};
  const left = Math.max(r.left, 0), right = Math.min(r.right, window.innerWidth);
  const top = Math.max(r.top, 0), bottom = Math.min(r.bottom, window.innerHeight);
  if (right <= left || bottom <= top) return {{ problem: "is outside the viewport after scrolling" }};
  const x = (left + right) / 2, y = (top + bottom) / 2;
  const hit = document.elementFromPoint(x, y);
  if (hit && hit !== el && !el.contains(hit)) {{
    const name = hit.tagName.toLowerCase() + (hit.id ? "#" + hit.id : "") +
      (typeof hit.className === "string" && hit.className ? "." + hit.className.trim().split(/\s+/).join(".") : "");
    return {{ problem: `is covered by ${{name}} at (${{x}}, ${{y}})` }};
  }}
  return {{ x, y }};
}})()"##
        );
        let found = self.eval(&script)?;
        if let Some(problem) = found.get("problem").and_then(Value::as_str) {
            return Err(CdpError::Page(format!("cannot click `{selector}`: the element {problem}")));
        }
        let coordinate = |k: &str| found.get(k).and_then(Value::as_f64);
        let (Some(x), Some(y)) = (coordinate("x"), coordinate("y")) else {
            return Err(CdpError::Page(format!("cannot click `{selector}`: no position in {found}")));
        };
        self.click(x, y)?;
        Ok((x, y))
    }

    /// Presses and releases one key, named as in `KeyboardEvent.key`: a single character
    /// (`"a"`, `" "`, `"7"`) or a name such as `"Enter"`, `"Escape"`, `"Tab"`, `"Backspace"`,
    /// `"ArrowRight"`, `"Home"`, `"PageDown"`.
    pub fn key(&self, key: &str) -> Result<()> {
        let (code, key_code, text) = key_description(key).ok_or_else(|| {
            CdpError::Page(format!("unknown key {key:?} (use a character or a KeyboardEvent.key name)"))
        })?;
        let mut down = json!({
            "type": if text.is_some() { "keyDown" } else { "rawKeyDown" },
            "key": key,
            "code": code,
            "windowsVirtualKeyCode": key_code,
            "nativeVirtualKeyCode": key_code,
        });
        if let Some(text) = &text {
            down["text"] = Value::String(text.clone());
            down["unmodifiedText"] = Value::String(text.clone());
        }
        self.call("Input.dispatchKeyEvent", down)?;
        self.call(
            "Input.dispatchKeyEvent",
            json!({ "type": "keyUp", "key": key, "code": code, "windowsVirtualKeyCode": key_code,
                    "nativeVirtualKeyCode": key_code }),
        )?;
        Ok(())
    }

    /// A PNG screenshot of the viewport.
    pub fn screenshot(&self) -> Result<Vec<u8>> {
        let r = self.call("Page.captureScreenshot", json!({ "format": "png", "fromSurface": true }))?;
        let data = r
            .get("data")
            .and_then(Value::as_str)
            .ok_or_else(|| CdpError::Image("Page.captureScreenshot returned no data".to_string()))?;
        decode_base64(data)
    }

    /// Every error the page reported since it was created: uncaught exceptions and unhandled
    /// rejections, `console.error` and failed `console.assert` calls, and error-level log
    /// entries (failed resource loads, ...), each with its `url:line:column` where known.
    pub fn errors(&self) -> Vec<String> {
        let mut conn = self.conn.borrow_mut();
        // Take in what has already arrived; a dead connection still leaves what was collected.
        let _ = conn.pump(Duration::from_millis(10));
        conn.sessions.get(&self.session_id).map(|s| s.errors.clone()).unwrap_or_default()
    }

    /// Closes the tab now (also done on drop).
    pub fn close(self) -> Result<()> {
        self.close_target(self.timeout.get())
    }

    fn close_target(&self, timeout: Duration) -> Result<()> {
        if self.closed.replace(true) {
            return Ok(());
        }
        let Ok(mut conn) = self.conn.try_borrow_mut() else { return Ok(()) };
        conn.sessions.remove(&self.session_id);
        if conn.closed.is_some() {
            return Ok(());
        }
        conn.command(None, "Target.closeTarget", json!({ "targetId": self.target_id }), timeout).map(|_| ())
    }
}

impl Drop for Page {
    fn drop(&mut self) {
        let _ = self.close_target(Duration::from_secs(2));
    }
}

/// `(code, windowsVirtualKeyCode, text)` for a `KeyboardEvent.key` value.
fn key_description(key: &str) -> Option<(String, i64, Option<String>)> {
    let named =
        |code: &str, key_code: i64, text: Option<&str>| Some((code.to_string(), key_code, text.map(String::from)));
    match key {
        " " => named("Space", 32, Some(" ")),
        "Enter" => named("Enter", 13, Some("\r")),
        "Tab" => named("Tab", 9, None),
        "Escape" => named("Escape", 27, None),
        "Backspace" => named("Backspace", 8, None),
        "Delete" => named("Delete", 46, None),
        "ArrowLeft" => named("ArrowLeft", 37, None),
        "ArrowUp" => named("ArrowUp", 38, None),
        "ArrowRight" => named("ArrowRight", 39, None),
        "ArrowDown" => named("ArrowDown", 40, None),
        "Home" => named("Home", 36, None),
        "End" => named("End", 35, None),
        "PageUp" => named("PageUp", 33, None),
        "PageDown" => named("PageDown", 34, None),
        _ => {
            let mut chars = key.chars();
            let (Some(c), None) = (chars.next(), chars.next()) else { return None };
            let text = Some(c.to_string());
            if c.is_ascii_alphabetic() {
                let upper = c.to_ascii_uppercase();
                Some((format!("Key{upper}"), upper as i64, text))
            } else if c.is_ascii_digit() {
                Some((format!("Digit{c}"), c as i64, text))
            } else {
                Some((String::new(), 0, text))
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Images
// ---------------------------------------------------------------------------------------------

/// Standard base64 (with or without padding; whitespace ignored).
fn decode_base64(text: &str) -> Result<Vec<u8>> {
    let mut out = Vec::with_capacity(text.len() / 4 * 3);
    let mut acc: u32 = 0;
    let mut bits = 0;
    for (i, b) in text.bytes().enumerate() {
        let v = match b {
            b'A'..=b'Z' => b - b'A',
            b'a'..=b'z' => b - b'a' + 26,
            b'0'..=b'9' => b - b'0' + 52,
            b'+' => 62,
            b'/' => 63,
            b'=' => break,
            b' ' | b'\n' | b'\r' | b'\t' => continue,
            other => return Err(CdpError::Image(format!("invalid base64 byte {other:#04x} at {i}"))),
        };
        acc = (acc << 6) | u32::from(v);
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
            acc &= (1 << bits) - 1;
        }
    }
    Ok(out)
}

/// Decodes a PNG into `(width, height, RGBA8 pixels)`, whatever its colour type and depth.
pub fn decode_png(bytes: &[u8]) -> Result<(u32, u32, Vec<u8>)> {
    let mut decoder = png::Decoder::new(Cursor::new(bytes));
    // 8 bits per sample, palettes expanded, an alpha channel added: RGB (what Chromium sends)
    // comes out as RGBA straight from the (optimised) decoder; only grey needs converting here.
    decoder.set_transformations(png::Transformations::normalize_to_color8() | png::Transformations::ALPHA);
    let mut reader = decoder.read_info().map_err(|e| CdpError::Image(format!("not a PNG: {e}")))?;
    let size = reader.output_buffer_size().ok_or_else(|| CdpError::Image("PNG too large".to_string()))?;
    let mut buf = vec![0; size];
    let info = reader.next_frame(&mut buf).map_err(|e| CdpError::Image(format!("bad PNG data: {e}")))?;
    if info.bit_depth != png::BitDepth::Eight {
        return Err(CdpError::Image(format!("unexpected bit depth {:?} after normalising", info.bit_depth)));
    }
    let channels = match info.color_type {
        png::ColorType::Grayscale => 1,
        png::ColorType::GrayscaleAlpha => 2,
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        png::ColorType::Indexed => {
            return Err(CdpError::Image("indexed colour left after normalising".to_string()));
        }
    };
    let (width, height) = (info.width as usize, info.height as usize);
    let row_len = width * channels;
    if width == 0 || height == 0 {
        return Ok((info.width, info.height, Vec::new()));
    }
    if channels == 4 && info.line_size == row_len && buf.len() >= row_len * height {
        buf.truncate(row_len * height);
        return Ok((info.width, info.height, buf)); // already RGBA8, nothing to convert
    }
    // Test code is built without optimisation: keep the per-pixel work to plain slice copies.
    let mut rgba = vec![255u8; width * height * 4];
    for (row, out) in buf.chunks(info.line_size.max(1)).take(height).zip(rgba.chunks_exact_mut(width * 4)) {
        let Some(pixels) = row.get(..row_len) else { break };
        match channels {
            4 => out.copy_from_slice(pixels),
            3 => {
                for (o, p) in out.chunks_exact_mut(4).zip(pixels.chunks_exact(3)) {
                    o[..3].copy_from_slice(p);
                }
            }
            2 => {
                for (o, p) in out.chunks_exact_mut(4).zip(pixels.chunks_exact(2)) {
                    o.copy_from_slice(&[p[0], p[0], p[0], p[1]]);
                }
            }
            _ => {
                for (o, &g) in out.chunks_exact_mut(4).zip(pixels) {
                    o[..3].fill(g);
                }
            }
        }
    }
    let filled = buf.chunks(info.line_size.max(1)).take(height).filter(|row| row.len() >= row_len).count();
    if filled != height {
        return Err(CdpError::Image(format!("PNG data ends early: {filled} of {height} rows")));
    }
    Ok((info.width, info.height, rgba))
}
