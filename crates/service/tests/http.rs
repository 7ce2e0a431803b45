//! The HTTP service on 127.0.0.1: its endpoints, hostile and broken clients (with the service
//! still serving after each), concurrent clients, a full queue, a panic and the time budget.

mod common;

use colmin_bench::config::Config;
use colmin_llm::{ChatError, ChatModel, ChatRequest, ChatResponse};
use colmin_negotiate::{Backends, EmbeddedModel, RoleModels};
use colmin_service::http::ServerConfig;
use colmin_service::{negotiate, ServiceContext};
use common::*;
use std::io::{Read, Write};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

#[test]
fn negotiate_health_and_the_openapi_document() {
    let s = serve(ServiceContext::embedded(), quick());
    let r = post(s.addr(), &crossing());
    assert_eq!(r.status, 200, "{}", r.body);
    assert_eq!(r.header("content-type"), Some("application/json"));
    let expected = serde_json::to_value(negotiate(&crossing(), &ServiceContext::embedded()).unwrap()).unwrap();
    assert_eq!(r.json(), expected, "the service answers what the library does");
    let h = get(s.addr(), "/health").json();
    assert_eq!(h["status"], "ok");
    assert_eq!(h["models"]["negotiator"], "embedded-rules");
    assert!(h["served"].as_u64().is_some_and(|n| n >= 1));
    let doc = get(s.addr(), "/openapi.json").json();
    assert!(doc["openapi"].as_str().is_some_and(|v| v.starts_with("3.")));
    for p in ["/v1/negotiate", "/health", "/openapi.json"] {
        assert!(doc["paths"][p].is_object(), "{p}");
    }
    // Every reference resolves.
    let text = doc.to_string();
    let mut refs = 0;
    for part in text.split("\"$ref\":\"#/components/schemas/").skip(1) {
        let name = part.split('"').next().unwrap_or("");
        assert!(doc["components"]["schemas"][name].is_object(), "{name}");
        refs += 1;
    }
    assert!(refs >= 8);
    // The document lists what the request reader accepts.
    let member = &doc["components"]["schemas"]["Member"]["properties"];
    for f in colmin_service::request::MEMBER_FIELDS {
        assert!(member[f].is_object(), "{f}");
    }
    let request = &doc["components"]["schemas"]["NegotiateRequest"]["properties"];
    for f in colmin_service::request::REQUEST_FIELDS {
        assert!(request[f].is_object(), "{f}");
    }
}

#[test]
fn a_bad_field_is_a_400_naming_it() {
    let s = serve(ServiceContext::embedded(), quick());
    let mut v = crossing_value();
    v["members"][1]["speed"] = serde_json::json!(-3);
    let r = post(s.addr(), &v.to_string());
    assert_eq!(r.status, 400);
    assert_eq!(r.field(), "members[1].speed");
    assert_eq!(r.json()["error"]["status"], 400);
    let r = post(s.addr(), "{not json");
    assert_eq!((r.status, r.field().as_str()), (400, "body"));
    let r = raw(s.addr(), b"POST /v1/negotiate HTTP/1.1\r\nContent-Length: 2\r\n\r\n\xff\xfe");
    assert_eq!((r.status, r.field().as_str()), (400, "body"));
    assert_serving(s.addr());
}

#[test]
fn hostile_requests_get_their_status_and_the_service_goes_on() {
    let s = serve(ServiceContext::embedded(), quick());
    let a = s.addr();
    let long_header = format!("GET /health HTTP/1.1\r\nX-Long: {}\r\n\r\n", "a".repeat(17 * 1024));
    let cases: Vec<(&str, Vec<u8>, u16)> = vec![
        ("a head over 16 KiB", long_header.into_bytes(), 431),
        ("a head that never ends", vec![b'a'; 20 * 1024], 431),
        ("a body over 4 MiB", b"POST /v1/negotiate HTTP/1.1\r\nContent-Length: 4194305\r\n\r\n".to_vec(), 413),
        ("no Content-Length", b"POST /v1/negotiate HTTP/1.1\r\nHost: x\r\n\r\n{}".to_vec(), 411),
        (
            "chunked",
            b"POST /v1/negotiate HTTP/1.1\r\nTransfer-Encoding: chunked\r\n\r\n2\r\n{}\r\n0\r\n\r\n".to_vec(),
            411,
        ),
        (
            "conflicting lengths",
            b"POST /v1/negotiate HTTP/1.1\r\nContent-Length: 2\r\nContent-Length: 3\r\n\r\n{}".to_vec(),
            400,
        ),
        ("a negative length", b"POST /v1/negotiate HTTP/1.1\r\nContent-Length: -2\r\n\r\n".to_vec(), 400),
        (
            "a huge length",
            b"POST /v1/negotiate HTTP/1.1\r\nContent-Length: 99999999999999999999999\r\n\r\n".to_vec(),
            400,
        ),
        ("a garbage request line", b"HELLO\r\n\r\n".to_vec(), 400),
        ("a lowercase method", b"get /health HTTP/1.1\r\n\r\n".to_vec(), 400),
        ("a target without a slash", b"GET health HTTP/1.1\r\n\r\n".to_vec(), 400),
        ("HTTP/2.0", b"GET /health HTTP/2.0\r\n\r\n".to_vec(), 505),
        ("a header without a colon", b"GET /health HTTP/1.1\r\nNoColon\r\n\r\n".to_vec(), 400),
        ("a folded header", b"GET /health HTTP/1.1\r\nX-A: 1\r\n  folded\r\n\r\n".to_vec(), 400),
        ("a binary head", b"GET /health HTTP/1.1\r\nX-A: \xff\xfe\r\n\r\n".to_vec(), 400),
        ("an unknown expectation", b"GET /health HTTP/1.1\r\nExpect: magic\r\n\r\n".to_vec(), 417),
        ("GET on the negotiation", b"GET /v1/negotiate HTTP/1.1\r\n\r\n".to_vec(), 405),
        ("POST on health", b"POST /health HTTP/1.1\r\nContent-Length: 0\r\n\r\n".to_vec(), 405),
        ("an unknown path", b"GET /admin HTTP/1.1\r\n\r\n".to_vec(), 404),
        ("an empty body", b"POST /v1/negotiate HTTP/1.1\r\nContent-Length: 0\r\n\r\n".to_vec(), 400),
    ];
    for (what, bytes, status) in &cases {
        let r = raw(a, bytes);
        assert_eq!(r.status, *status, "{what}: {}", r.body);
        assert_eq!(r.json()["error"]["status"], *status, "{what}");
        assert_serving(a);
    }
    // 405 says what is allowed; a query string does not change the endpoint.
    let r = raw(a, b"DELETE /v1/negotiate HTTP/1.1\r\n\r\n");
    assert_eq!((r.status, r.header("allow")), (405, Some("POST")));
    assert_eq!(get(a, "/health?verbose=1").status, 200);
    // Random bytes, a bounded number of times.
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
    for _ in 0..40 {
        let bytes: Vec<u8> = (0..200)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                (x & 0xff) as u8
            })
            .collect();
        let mut c = connect(a);
        let _ = c.write_all(&bytes);
        let _ = c.write_all(b"\r\n\r\n");
        let _ = read_reply(&mut c);
    }
    assert_serving(a);
    // Expect: 100-continue is answered before the body is sent.
    let body = crossing();
    let mut c = connect(a);
    c.write_all(
        format!("POST /v1/negotiate HTTP/1.1\r\nExpect: 100-continue\r\nContent-Length: {}\r\n\r\n", body.len())
            .as_bytes(),
    )
    .unwrap();
    let mut cont = [0u8; 25];
    c.read_exact(&mut cont).unwrap();
    assert_eq!(&cont, b"HTTP/1.1 100 Continue\r\n\r\n");
    c.write_all(body.as_bytes()).unwrap();
    assert_eq!(read_reply(&mut c).map(|r| r.status), Some(200));
}

#[test]
fn idle_and_half_sent_connections_time_out_while_others_are_served() {
    let timeout = Duration::from_millis(1000);
    let s = serve(ServiceContext::embedded(), ServerConfig { read_timeout: timeout, keep_alive: timeout, ..quick() });
    let a = s.addr();
    let t0 = Instant::now();
    let mut idle = connect(a);
    let mut half_head = connect(a);
    half_head.write_all(b"POST /v1/negotiate HTTP/1.1\r\nContent-Le").unwrap();
    let mut half_body = connect(a);
    half_body.write_all(b"POST /v1/negotiate HTTP/1.1\r\nContent-Length: 100\r\n\r\n{\"members\"").unwrap();
    // Meanwhile another client is served at once.
    let r = post(a, &crossing());
    assert_eq!(r.status, 200);
    assert!(t0.elapsed() < timeout * 9 / 10, "served while the others wait: {:?}", t0.elapsed());
    assert_eq!(read_reply(&mut half_head).map(|r| r.status), Some(408));
    assert_eq!(read_reply(&mut half_body).map(|r| r.status), Some(408));
    let mut rest = Vec::new();
    assert_eq!(idle.read_to_end(&mut rest).ok(), Some(0), "an idle connection is closed without a word");
    assert!(t0.elapsed() >= timeout && t0.elapsed() < timeout * 3, "{:?}", t0.elapsed());
    assert_serving(a);
    // A slow-loris client sending a byte at a time is cut off by the whole-request deadline.
    let mut slow = connect(a);
    let t1 = Instant::now();
    let mut status = None;
    for b in b"GET /health HTTP/1.1\r\nX-Slow: ".iter().chain([b'a'; 200].iter()) {
        if slow.write_all(&[*b]).is_err() {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
        if t1.elapsed() > timeout * 3 / 2 {
            break;
        }
    }
    slow.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
    if let Some(r) = read_reply(&mut slow) {
        status = Some(r.status);
    }
    assert_eq!(status, Some(408));
    assert_serving(a);
}

#[test]
fn a_kept_alive_connection_serves_request_after_request_and_pipelined_ones() {
    let s = serve(ServiceContext::embedded(), quick());
    let mut c = connect(s.addr());
    for _ in 0..3 {
        c.write_all(&post_bytes("/v1/negotiate", &crossing())).unwrap();
        let r = read_reply(&mut c).expect("a reply");
        assert_eq!((r.status, r.header("connection")), (200, Some("keep-alive")));
    }
    let mut two = b"GET /health HTTP/1.1\r\n\r\n".to_vec();
    two.extend_from_slice(b"GET /openapi.json HTTP/1.1\r\nConnection: close\r\n\r\n");
    c.write_all(&two).unwrap();
    assert_eq!(read_reply(&mut c).map(|r| r.status), Some(200));
    let last = read_reply(&mut c).expect("the pipelined reply");
    assert_eq!((last.status, last.header("connection")), (200, Some("close")));
    let mut rest = Vec::new();
    assert_eq!(c.read_to_end(&mut rest).ok(), Some(0));
    // HTTP/1.0 closes unless asked to keep alive.
    let r = raw(s.addr(), b"GET /health HTTP/1.0\r\n\r\n");
    assert_eq!(r.header("connection"), Some("close"));
}

#[test]
fn thirty_two_concurrent_clients_get_identical_answers() {
    let s = serve(ServiceContext::embedded(), ServerConfig { workers: 4, queue: 64, ..quick() });
    let a = s.addr();
    let body = Arc::new(crossing());
    let answers: Vec<String> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..32)
            .map(|_| {
                let body = body.clone();
                scope.spawn(move || {
                    let mut c = connect(a);
                    let mut got = Vec::new();
                    for _ in 0..2 {
                        c.write_all(&post_bytes("/v1/negotiate", &body)).unwrap();
                        let r = read_reply(&mut c).expect("a reply");
                        assert_eq!(r.status, 200, "{}", r.body);
                        got.push(r.body);
                    }
                    got
                })
            })
            .collect();
        handles.into_iter().flat_map(|h| h.join().expect("client")).collect()
    });
    assert_eq!(answers.len(), 64);
    assert!(answers.iter().all(|x| *x == answers[0]), "every answer is the same");
    let expected = serde_json::to_string(&negotiate(&body, &ServiceContext::embedded()).unwrap()).unwrap();
    assert_eq!(answers[0], expected);
}

/// A model that holds every call until opened (and says when a call is waiting), then answers
/// as the embedded model does.
struct Gate {
    open: Mutex<bool>,
    cv: Condvar,
    waiting: AtomicUsize,
    inner: EmbeddedModel,
}

impl ChatModel for Gate {
    fn name(&self) -> &str {
        "gate"
    }
    fn chat(&self, request: &ChatRequest) -> Result<ChatResponse, ChatError> {
        self.waiting.fetch_add(1, Ordering::SeqCst);
        let guard = self.open.lock().unwrap_or_else(|p| p.into_inner());
        let _unused = self.cv.wait_timeout_while(guard, Duration::from_secs(20), |open| !*open);
        self.inner.chat(request)
    }
}

fn context_with(model: Arc<dyn ChatModel>) -> ServiceContext {
    ServiceContext::new(Config::default(), Backends { models: RoleModels::all(model) })
}

fn wait_for(what: &str, mut ok: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !ok() {
        assert!(t0.elapsed() < Duration::from_secs(10), "waited too long for {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn a_full_queue_is_answered_503_at_once_with_retry_after() {
    let gate = Arc::new(Gate {
        open: Mutex::new(false),
        cv: Condvar::new(),
        waiting: AtomicUsize::new(0),
        inner: EmbeddedModel::default(),
    });
    let s = serve(context_with(gate.clone()), ServerConfig { workers: 1, queue: 1, ..ServerConfig::default() });
    let a = s.addr();
    let body = crossing();
    std::thread::scope(|scope| {
        let first = scope.spawn(|| post(a, &body));
        wait_for("the first negotiation to reach the model", || gate.waiting.load(Ordering::SeqCst) >= 1);
        let second = scope.spawn(|| post(a, &body));
        wait_for("the second to be queued", || get(a, "/health").json()["queued"] == 1);
        let t0 = Instant::now();
        let third = post(a, &body);
        assert_eq!(third.status, 503, "{}", third.body);
        assert_eq!(third.header("retry-after"), Some("1"));
        assert!(t0.elapsed() < Duration::from_secs(1), "at once: {:?}", t0.elapsed());
        assert_serving(a);
        *gate.open.lock().unwrap() = true;
        gate.cv.notify_all();
        assert_eq!(first.join().unwrap().status, 200);
        assert_eq!(second.join().unwrap().status, 200);
    });
    assert_eq!(s.counts().1, 1, "one refused");
}

/// A model that panics on every call.
struct Panicky;

impl ChatModel for Panicky {
    fn name(&self) -> &str {
        "panicky"
    }
    fn chat(&self, _request: &ChatRequest) -> Result<ChatResponse, ChatError> {
        panic!("a model bug")
    }
}

#[test]
fn a_panic_is_a_500_for_its_request_alone() {
    let s = serve(context_with(Arc::new(Panicky)), ServerConfig { workers: 1, ..quick() });
    let a = s.addr();
    for _ in 0..3 {
        let r = post(a, &crossing());
        assert_eq!(r.status, 500, "{}", r.body);
        assert!(r.json()["error"]["message"].as_str().is_some_and(|m| m.contains("a model bug")));
    }
    // The one worker is still there: a request on the built-in models is served.
    let mut v = crossing_value();
    v["models"] = serde_json::json!("builtin:embedded");
    assert_eq!(post(a, &v.to_string()).status, 200);
    assert_serving(a);
}

/// A model that takes its time and counts its calls.
struct Slow {
    calls: AtomicUsize,
    delay: Duration,
    inner: EmbeddedModel,
    respected_deadline: AtomicBool,
}

impl ChatModel for Slow {
    fn name(&self) -> &str {
        "slow"
    }
    fn chat(&self, request: &ChatRequest) -> Result<ChatResponse, ChatError> {
        self.calls.fetch_add(1, Ordering::SeqCst);
        if request.deadline.is_some() {
            self.respected_deadline.store(true, Ordering::SeqCst);
        }
        std::thread::sleep(self.delay);
        self.inner.chat(request)
    }
}

#[test]
fn the_time_budget_reaches_the_models_and_groups_after_it_are_left_unnegotiated() {
    let slow = Arc::new(Slow {
        calls: AtomicUsize::new(0),
        delay: Duration::from_millis(20),
        inner: EmbeddedModel::default(),
        respected_deadline: AtomicBool::new(false),
    });
    let ctx = context_with(slow.clone());
    // Two crossings 500 m apart: two groups.
    let mut v = crossing_value();
    let members = v["members"].as_array().cloned().unwrap();
    fn shift(p: &serde_json::Value) -> serde_json::Value {
        serde_json::json!([p[0].as_f64().unwrap_or(0.0) + 500.0, p[1].as_f64().unwrap_or(0.0)])
    }
    let mut far = Vec::new();
    for (k, m) in members[..2].iter().enumerate() {
        let mut m = m.clone();
        m["name"] = serde_json::json!(format!("far{k}"));
        m["position"] = shift(&m["position"]);
        let pts: Vec<serde_json::Value> = m["route"]["points"].as_array().unwrap().iter().map(shift).collect();
        m["route"]["points"] = serde_json::json!(pts);
        far.push(m);
    }
    v["members"].as_array_mut().unwrap().extend(far);
    // A round takes two sequential calls, 40 ms at least: the first group's first round
    // spends the 30 ms, and it starts no second round, which could not end within them.
    v["budget_s"] = serde_json::json!(0.03);
    let a = colmin_service::negotiate_value(&v, &ctx).unwrap();
    assert_eq!(a.negotiations.len(), 1, "the first group is negotiated");
    assert_eq!(a.over_budget, vec![vec!["far0".to_string(), "far1".to_string()]]);
    assert!(slow.respected_deadline.load(Ordering::SeqCst), "the model calls carry the deadline");
    let t = &a.negotiations[0].transcript;
    assert_eq!(t["rounds"].as_array().map(Vec::len), Some(1), "{t}");
    assert!(t["out_of_time"].as_str().is_some_and(|w| w.starts_with("out of time: 1 round(s) took")), "{t}");
    // With time enough both are.
    v["budget_s"] = serde_json::json!(10);
    let a = colmin_service::negotiate_value(&v, &ctx).unwrap();
    assert_eq!((a.negotiations.len(), a.over_budget.len()), (2, 0));
}

#[test]
fn too_many_connections_are_answered_503_and_closed() {
    let s = serve(ServiceContext::embedded(), ServerConfig { max_connections: 2, ..quick() });
    let a = s.addr();
    let _one = connect(a);
    let _two = connect(a);
    std::thread::sleep(Duration::from_millis(50));
    let mut three = connect(a);
    let r = read_reply(&mut three).expect("a 503");
    assert_eq!((r.status, r.header("retry-after")), (503, Some("1")));
    drop((_one, _two));
    wait_for("the idle connections to go", || {
        let mut c = connect(a);
        c.write_all(b"GET /health HTTP/1.1\r\nConnection: close\r\n\r\n").is_ok()
            && read_reply(&mut c).is_some_and(|r| r.status == 200)
    });
}
