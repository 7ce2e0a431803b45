//! Load on the negotiation service: `--clients N` clients, each on one kept-alive connection,
//! post the example crossing (`examples/python/crossing.json`: the colmin method, the embedded
//! model) back to back for `--seconds S`; prints negotiations per second and the latency
//! percentiles. The service runs in this process on 127.0.0.1 (or is the one at `--url`).
//!
//! ```sh
//! cargo run --release -p colmin-service --example load -- --clients 32 --seconds 10
//! cargo run --release -p colmin-service --example load -- --clients 1,32 --seconds 10
//! ```

use colmin_service::http::{Server, ServerConfig};
use colmin_service::ServiceContext;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::sync::Arc;
use std::time::{Duration, Instant};

struct Args {
    clients: Vec<usize>,
    seconds: f64,
    workers: Option<usize>,
    method: String,
    addr: Option<SocketAddr>,
}

fn args() -> Result<Args, String> {
    let mut a = Args { clients: vec![32], seconds: 10.0, workers: None, method: "colmin".into(), addr: None };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().ok_or_else(|| format!("{flag} needs a value"));
        match flag.as_str() {
            "--clients" => {
                a.clients = value()?
                    .split(',')
                    .map(|c| c.trim().parse::<usize>().map_err(|e| format!("--clients: {e}")))
                    .collect::<Result<_, _>>()?;
                if a.clients.iter().any(|&c| c == 0 || c > 4096) {
                    return Err("--clients: 1 to 4096 each".into());
                }
            }
            "--seconds" => a.seconds = value()?.parse().map_err(|e| format!("--seconds: {e}"))?,
            "--workers" => a.workers = Some(value()?.parse().map_err(|e| format!("--workers: {e}"))?),
            "--method" => a.method = value()?,
            "--url" => {
                let v = value()?;
                let hostport = v.trim_start_matches("http://").trim_end_matches('/');
                a.addr = Some(hostport.parse().map_err(|e| format!("--url {v}: {e} (expected http://IP:PORT)"))?);
            }
            other => {
                return Err(format!(
                    "unknown argument {other} (--clients N[,M], --seconds S, --workers W, --method M, --url URL)"
                ))
            }
        }
    }
    if !(a.seconds > 0.0 && a.seconds <= 3600.0) {
        return Err("--seconds: more than 0, at most 3600".into());
    }
    Ok(a)
}

/// One request and its answer on a kept-alive connection: the answer's status, and whether the
/// service closes the connection after it (`Connection: close`, as it does after
/// `max_requests_per_connection` answers: the client then reconnects, which is no error).
fn exchange(c: &mut TcpStream, request: &[u8], buf: &mut Vec<u8>) -> std::io::Result<(u16, bool)> {
    c.write_all(request)?;
    buf.clear();
    let mut chunk = [0u8; 64 * 1024];
    loop {
        let n = c.read(&mut chunk)?;
        if n == 0 {
            return Err(std::io::Error::new(std::io::ErrorKind::UnexpectedEof, "closed"));
        }
        buf.extend_from_slice(&chunk[..n]);
        let Some(end) = buf.windows(4).position(|w| w == b"\r\n\r\n") else { continue };
        let head = String::from_utf8_lossy(&buf[..end]).to_string();
        let len: usize = head
            .lines()
            .find_map(|l| l.to_ascii_lowercase().strip_prefix("content-length:").map(|v| v.trim().parse().unwrap_or(0)))
            .unwrap_or(0);
        while buf.len() < end + 4 + len {
            let n = c.read(&mut chunk)?;
            if n == 0 {
                return Err(std::io::Error::new(std::io::ErrorKind::UnexpectedEof, "closed"));
            }
            buf.extend_from_slice(&chunk[..n]);
        }
        let status = head.split(' ').nth(1).and_then(|s| s.parse().ok()).unwrap_or(0);
        let closes = head.lines().any(|l| l.eq_ignore_ascii_case("connection: close"));
        return Ok((status, closes));
    }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((p / 100.0) * (sorted.len() - 1) as f64).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// One client: requests one after another on a kept-alive connection until `until`, opening a
/// new one when the service closes it. Its latencies of answered requests (ms) and its errors.
fn client(addr: SocketAddr, request: &[u8], until: Instant) -> (Vec<f64>, usize) {
    let mut lat = Vec::new();
    let mut errors = 0usize;
    let mut buf = Vec::new();
    let mut conn: Option<TcpStream> = None;
    while Instant::now() < until {
        if conn.is_none() {
            conn = TcpStream::connect(addr).ok();
            if let Some(c) = &conn {
                let _ = c.set_nodelay(true);
            }
        }
        let Some(c) = conn.as_mut() else {
            errors += 1;
            std::thread::sleep(Duration::from_millis(10));
            continue;
        };
        let t0 = Instant::now();
        match exchange(c, request, &mut buf) {
            Ok((status, closes)) => {
                if status == 200 {
                    lat.push(t0.elapsed().as_secs_f64() * 1e3);
                } else {
                    errors += 1;
                }
                if closes {
                    conn = None;
                }
            }
            Err(_) => {
                errors += 1;
                conn = None;
            }
        }
    }
    (lat, errors)
}

fn main() {
    let a = match args() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("load: {e}");
            std::process::exit(2);
        }
    };
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../examples/python/crossing.json");
    let mut body: serde_json::Value = match std::fs::read_to_string(path).map(|t| serde_json::from_str(&t)) {
        Ok(Ok(v)) => v,
        _ => {
            eprintln!("load: cannot read {path}");
            std::process::exit(2);
        }
    };
    body["method"] = serde_json::Value::String(a.method.clone());
    let body = body.to_string();
    let request = format!(
        "POST /v1/negotiate HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    )
    .into_bytes();
    let max_clients = a.clients.iter().copied().max().unwrap_or(1);
    let config = ServerConfig {
        workers: a.workers.unwrap_or_else(|| ServerConfig::default().workers),
        queue: max_clients.max(64),
        max_connections: max_clients + 16,
        ..ServerConfig::default()
    };
    let workers = config.workers;
    let running = match a.addr {
        Some(_) => None,
        None => Some(
            Server::bind("127.0.0.1:0", Arc::new(ServiceContext::embedded()), config)
                .and_then(|s| s.spawn())
                .unwrap_or_else(|e| {
                    eprintln!("load: cannot start the service: {e}");
                    std::process::exit(1);
                }),
        ),
    };
    let addr = a.addr.or(running.as_ref().map(|r| r.addr())).unwrap_or_else(|| unreachable!());
    println!(
        "method {}, {} s per run, service {} ({})",
        a.method,
        a.seconds,
        addr,
        if running.is_some() { format!("in this process, {workers} workers") } else { "external".into() }
    );
    println!("clients  negotiations/s  p50 ms  p90 ms  p99 ms  errors");
    for &clients in &a.clients {
        let until = Instant::now() + Duration::from_secs_f64(a.seconds);
        let started = Instant::now();
        let results: Vec<(Vec<f64>, usize)> = std::thread::scope(|scope| {
            let hs: Vec<_> = (0..clients)
                .map(|_| {
                    let request = &request;
                    scope.spawn(move || client(addr, request, until))
                })
                .collect();
            hs.into_iter().map(|h| h.join().unwrap_or_default()).collect()
        });
        let wall = started.elapsed().as_secs_f64();
        let mut lat: Vec<f64> = results.iter().flat_map(|r| r.0.iter().copied()).collect();
        let errors: usize = results.iter().map(|r| r.1).sum();
        lat.sort_by(f64::total_cmp);
        println!(
            "{clients:>7}  {:>15.0}  {:>6.1}  {:>6.1}  {:>6.1}  {errors:>6}",
            lat.len() as f64 / wall,
            percentile(&lat, 50.0),
            percentile(&lat, 90.0),
            percentile(&lat, 99.0),
        );
    }
    if let Some(r) = running {
        r.stop();
    }
}
