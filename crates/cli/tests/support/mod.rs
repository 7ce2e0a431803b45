//! What several of the binary's integration tests share: a `colmin fake-server` process.
//! Each test file includes it with `mod support;` and uses what it needs of it.
#![allow(dead_code)]

use std::io::{BufRead, BufReader, Read};
use std::process::{Child, ChildStdin, Command, Stdio};

/// A `colmin fake-server` process on a loopback port. It stops when its stdin closes: at
/// [`Server::stop`], or killed when dropped.
pub struct Server {
    child: Child,
    stdin: Option<ChildStdin>,
    /// Its base URL, `http://127.0.0.1:PORT/v1`.
    pub url: String,
}

impl Server {
    /// Starts `colmin fake-server EXTRA...` and reads the URL it prints.
    pub fn start(extra: &[&str]) -> Server {
        let mut child = Command::new(env!("CARGO_BIN_EXE_colmin"))
            .arg("fake-server")
            .args(extra)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("colmin fake-server starts");
        let stdin = child.stdin.take();
        let mut line = String::new();
        BufReader::new(child.stdout.take().expect("stdout")).read_line(&mut line).expect("the URL line");
        let url = line.trim().to_string();
        assert!(url.starts_with("http://127.0.0.1:") && url.ends_with("/v1"), "{url}");
        Server { child, stdin, url }
    }

    /// Its port.
    pub fn port(&self) -> String {
        self.url.trim_start_matches("http://127.0.0.1:").trim_end_matches("/v1").to_string()
    }

    /// Closes its stdin (which stops it) and returns what it printed on stderr.
    pub fn stop(mut self) -> String {
        drop(self.stdin.take());
        let status = self.child.wait().expect("fake-server exits");
        let mut err = String::new();
        if let Some(mut e) = self.child.stderr.take() {
            let _ = e.read_to_string(&mut err);
        }
        assert!(status.success(), "fake-server failed: {err}");
        err
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        if self.stdin.is_some() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}
