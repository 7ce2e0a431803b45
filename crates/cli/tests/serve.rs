//! `colmin negotiate FILE` and `colmin serve`: the command answers a request file with the
//! same bytes as the service does over HTTP, refuses a bad one naming its field, and the served
//! binary answers on loopback what the command prints.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::Duration;

const EXAMPLE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../examples/python/crossing.json");

fn colmin(args: &[&str], stdin: &str) -> std::process::Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_colmin"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("colmin runs");
    if let Some(mut i) = child.stdin.take() {
        i.write_all(stdin.as_bytes()).expect("stdin");
    }
    child.wait_with_output().expect("colmin ends")
}

/// POSTs `body` to the service at `addr` and returns the response body.
fn post(addr: &str, body: &str) -> String {
    let mut s = TcpStream::connect(addr).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    write!(s, "POST /v1/negotiate HTTP/1.1\r\nConnection: close\r\nContent-Length: {}\r\n\r\n{body}", body.len())
        .unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).expect("a response");
    let (head, body) = out.split_once("\r\n\r\n").expect("a head");
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    body.to_string()
}

#[test]
fn negotiate_prints_what_the_service_answers() {
    let o = colmin(&["negotiate", EXAMPLE], "");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let printed = String::from_utf8_lossy(&o.stdout).trim_end().to_string();
    let ctx = Arc::new(colmin_service::ServiceContext::embedded());
    let server = colmin_service::http::Server::bind("127.0.0.1:0", ctx, Default::default()).unwrap().spawn().unwrap();
    let body = std::fs::read_to_string(EXAMPLE).unwrap();
    assert_eq!(post(&server.addr().to_string(), &body), printed, "byte for byte");
    // From stdin too, and --pretty is the same answer indented.
    let o = colmin(&["negotiate", "-", "--pretty"], &body);
    assert!(o.status.success());
    let pretty: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(pretty, serde_json::from_str::<serde_json::Value>(&printed).unwrap());
    // A bad request: exit 1, the field named.
    let o = colmin(&["negotiate", "-"], "{\"members\": [{\"name\": \"a b\"}, {}]}");
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("members[0].name"), "{err}");
}

#[test]
fn serve_answers_on_loopback_what_negotiate_prints() {
    let mut child = Command::new(env!("CARGO_BIN_EXE_colmin"))
        .args(["serve", "--addr", "127.0.0.1:0", "--workers", "2", "--llm", "builtin:embedded"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("colmin serve runs");
    let mut line = String::new();
    let read = child.stdout.take().map(|o| BufReader::new(o).read_line(&mut line));
    let url = line.trim().to_string();
    let printed = matches!(read, Some(Ok(n)) if n > 0);
    let result = std::panic::catch_unwind(|| {
        assert!(printed, "colmin serve printed its URL");
        let addr = url.strip_prefix("http://").expect("an http URL");
        let body = std::fs::read_to_string(EXAMPLE).unwrap();
        let served = post(addr, &body);
        let o = colmin(&["negotiate", EXAMPLE], "");
        assert_eq!(served, String::from_utf8_lossy(&o.stdout).trim_end());
    });
    child.kill().expect("stop the service we started");
    let _ = child.wait();
    if let Err(e) = result {
        std::panic::resume_unwind(e);
    }
}
