//! What the service's tests share: the example request, a bare HTTP client on loopback, and a
//! service started on a free port.

#![allow(dead_code)]

use colmin_service::http::{Running, Server, ServerConfig};
use colmin_service::ServiceContext;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::sync::Arc;
use std::time::Duration;

/// The example request of the docs and the Python client (a crossing of two CAVs and a third
/// one out of their way).
pub fn crossing() -> String {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../examples/python/crossing.json");
    std::fs::read_to_string(path).expect("examples/python/crossing.json")
}

pub fn crossing_value() -> serde_json::Value {
    serde_json::from_str(&crossing()).expect("the example is JSON")
}

/// Small timeouts so that the tests of slow clients take a fraction of a second.
pub fn quick() -> ServerConfig {
    ServerConfig {
        workers: 2,
        queue: 8,
        read_timeout: Duration::from_millis(400),
        keep_alive: Duration::from_millis(400),
        ..ServerConfig::default()
    }
}

pub fn serve(ctx: ServiceContext, config: ServerConfig) -> Running {
    Server::bind("127.0.0.1:0", Arc::new(ctx), config).expect("bind").spawn().expect("spawn")
}

/// A response as read off the wire.
#[derive(Debug)]
pub struct Reply {
    pub status: u16,
    pub headers: Vec<(String, String)>,
    pub body: String,
}

impl Reply {
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers.iter().find(|(k, _)| k.eq_ignore_ascii_case(name)).map(|(_, v)| v.as_str())
    }
    pub fn json(&self) -> serde_json::Value {
        serde_json::from_str(&self.body).unwrap_or_else(|e| panic!("not JSON ({e}): {}", self.body))
    }
    /// The `error.field` of an error body.
    pub fn field(&self) -> String {
        self.json()["error"]["field"].as_str().unwrap_or("").to_string()
    }
}

pub fn connect(addr: SocketAddr) -> TcpStream {
    let s = TcpStream::connect(addr).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(20))).expect("timeout");
    s
}

/// Reads one response from `s` (by its Content-Length).
pub fn read_reply(s: &mut TcpStream) -> Option<Reply> {
    let mut buf = Vec::new();
    let mut byte = [0u8; 1];
    while !buf.ends_with(b"\r\n\r\n") {
        match s.read(&mut byte) {
            Ok(1) => buf.push(byte[0]),
            _ => return None,
        }
        assert!(buf.len() < 64 * 1024, "response head too long");
    }
    let head = String::from_utf8(buf).expect("UTF-8 head");
    let mut lines = head.split("\r\n");
    let status: u16 = lines.next()?.split(' ').nth(1)?.parse().ok()?;
    let headers: Vec<(String, String)> = lines
        .filter(|l| !l.is_empty())
        .filter_map(|l| l.split_once(':').map(|(k, v)| (k.trim().to_string(), v.trim().to_string())))
        .collect();
    let len: usize = headers
        .iter()
        .find(|(k, _)| k.eq_ignore_ascii_case("content-length"))
        .and_then(|(_, v)| v.parse().ok())
        .unwrap_or(0);
    let mut body = vec![0u8; len];
    s.read_exact(&mut body).ok()?;
    Some(Reply { status, headers, body: String::from_utf8(body).expect("UTF-8 body") })
}

/// Sends raw bytes on a new connection and reads one response.
pub fn raw(addr: SocketAddr, bytes: &[u8]) -> Reply {
    let mut s = connect(addr);
    s.write_all(bytes).expect("write");
    read_reply(&mut s).expect("a response")
}

pub fn post_bytes(path: &str, body: &str) -> Vec<u8> {
    format!(
        "POST {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    )
    .into_bytes()
}

pub fn post(addr: SocketAddr, body: &str) -> Reply {
    raw(addr, &post_bytes("/v1/negotiate", body))
}

pub fn get(addr: SocketAddr, path: &str) -> Reply {
    raw(addr, format!("GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n").as_bytes())
}

/// The service still answers.
pub fn assert_serving(addr: SocketAddr) {
    let r = get(addr, "/health");
    assert_eq!(r.status, 200, "{}", r.body);
    assert_eq!(r.json()["status"], "ok");
}
