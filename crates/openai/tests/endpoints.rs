//! Several base URLs behind one [`ServerModel`] (`base_url = [...]`), against real HTTP servers
//! on loopback ([`FakeServer`]): the load goes to the endpoint with the fewest requests in
//! flight (in turn when they tie), and a retry fails over from a dead endpoint to a live one.

use std::net::TcpListener;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use colmin_llm::{ChatModel, ChatRequest, Message, Role};
use colmin_openai::testserver::{config_for, request, FakeReply, FakeServer};
use colmin_openai::{BaseUrls, ServerConfig, ServerModel};

/// A port nothing listens on.
fn dead_url() -> String {
    let listener = TcpListener::bind("127.0.0.1:0").expect("a free port");
    let port = listener.local_addr().expect("its address").port();
    drop(listener);
    format!("http://127.0.0.1:{port}/v1")
}

/// How long the servers take over a request whose first message is `slow`.
const SLOW: Duration = Duration::from_millis(1500);

/// Two servers that answer `server <i>` after `delay` ([`SLOW`] for a request whose first
/// message is `slow`), each arrival logged (by server index) in the shared log, and the most
/// requests each held at once.
struct Pair {
    servers: Vec<FakeServer>,
    log: Arc<Mutex<Vec<usize>>>,
    peaks: Vec<Arc<AtomicUsize>>,
}

fn pair(delay: Duration) -> Pair {
    let log = Arc::new(Mutex::new(Vec::new()));
    let mut servers = Vec::new();
    let mut peaks = Vec::new();
    for i in 0..2 {
        let (log, now, peak) = (Arc::clone(&log), Arc::new(AtomicUsize::new(0)), Arc::new(AtomicUsize::new(0)));
        peaks.push(Arc::clone(&peak));
        servers.push(FakeServer::start(move |req| {
            log.lock().expect("the log").push(i);
            peak.fetch_max(now.fetch_add(1, Ordering::SeqCst) + 1, Ordering::SeqCst);
            let slow = req.body["messages"][0]["content"] == "slow";
            std::thread::sleep(if slow { SLOW } else { delay });
            now.fetch_sub(1, Ordering::SeqCst);
            FakeReply::chat(&format!("server {i}"))
        }));
    }
    Pair { servers, log, peaks }
}

fn config_of(urls: Vec<String>) -> ServerConfig {
    let mut c = config_for(&urls[0]);
    c.base_url = BaseUrls::Many(urls);
    c
}

impl Pair {
    fn config(&self) -> ServerConfig {
        config_of(self.servers.iter().map(FakeServer::url).collect())
    }

    fn log(&self) -> Vec<usize> {
        self.log.lock().expect("the log").clone()
    }

    fn count(&self, i: usize) -> usize {
        self.log().iter().filter(|&&j| j == i).count()
    }
}

#[test]
fn sequential_calls_alternate_between_the_endpoints() {
    let p = pair(Duration::ZERO);
    let model = ServerModel::new(p.config()).expect("a client");
    let texts: Vec<String> = (0..6).map(|_| model.chat(&request()).expect("an answer").text).collect();
    let log = p.log();
    assert_eq!(log.len(), 6);
    assert!(log.windows(2).all(|w| w[0] != w[1]), "not in turn: {log:?}");
    assert_eq!((p.count(0), p.count(1)), (3, 3));
    // Each answer came from the server the request went to.
    let from: Vec<String> = log.iter().map(|i| format!("server {i}")).collect();
    assert_eq!(texts, from);
}

#[test]
fn concurrent_calls_spread_over_the_endpoints() {
    let p = pair(Duration::from_millis(300));
    let mut c = p.config();
    c.max_in_flight = 8;
    let model = Arc::new(ServerModel::new(c).expect("a client"));
    let threads: Vec<_> = (0..8)
        .map(|_| {
            let model = Arc::clone(&model);
            std::thread::spawn(move || model.chat(&request()).map(|r| r.text))
        })
        .collect();
    for t in threads {
        assert!(t.join().expect("the thread").is_ok());
    }
    let (a, b) = (p.count(0), p.count(1));
    assert_eq!(a + b, 8);
    // The fewest in flight: an even split, give or take a race between two picks.
    assert!(a.abs_diff(b) <= 2, "{a} and {b}");
    for (i, peak) in p.peaks.iter().enumerate() {
        assert!(peak.load(Ordering::SeqCst) >= 2, "server {i} never held two at once");
    }
}

#[test]
fn a_busy_endpoint_is_passed_over_for_an_idle_one() {
    let p = pair(Duration::ZERO);
    let model = Arc::new(ServerModel::new(p.config()).expect("a client"));
    let slow = {
        let model = Arc::clone(&model);
        std::thread::spawn(move || model.chat(&ChatRequest::new(Role::Consensus, vec![Message::user("slow")])))
    };
    let t0 = std::time::Instant::now();
    while p.log().is_empty() && t0.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(5));
    }
    let busy = p.log()[0];
    // While that one is in flight, quick calls in a row all go to the other endpoint (in turn
    // alone, every other one would queue behind it).
    for _ in 0..4 {
        model.chat(&request()).expect("an answer");
    }
    assert!(t0.elapsed() < SLOW, "the slow request must still be in flight");
    assert_eq!(p.log()[1..], [1 - busy; 4], "{:?}", p.log());
    assert!(slow.join().expect("the thread").is_ok());
}

#[test]
fn with_one_endpoint_dead_every_call_succeeds_by_failover() {
    let p = pair(Duration::from_millis(150));
    let live = &p.servers[0];
    let urls = vec![dead_url(), live.url()];
    let retries = Arc::new(AtomicUsize::new(0));
    let counter = Arc::clone(&retries);
    let mut c = config_of(urls.clone());
    // One retry: after the dead endpoint, the next attempt must go to the live one.
    c.max_retries = 1;
    c.max_in_flight = 8;
    let model = ServerModel::new(c).expect("a client").with_sleep(move |_| {
        counter.fetch_add(1, Ordering::SeqCst);
    });
    for call in 0..4 {
        let r = model.chat(&request()).unwrap_or_else(|e| panic!("sequential call {call}: {e}"));
        assert_eq!(r.text, "server 0");
    }
    assert!(retries.load(Ordering::SeqCst) >= 1, "the dead endpoint was never tried");
    // Concurrent calls: the live endpoint is busy (more in flight) when a call's first attempt
    // fails on the idle dead one; the retry still goes to the live one.
    let model = Arc::new(model);
    let threads: Vec<_> = (0..6)
        .map(|_| {
            let model = Arc::clone(&model);
            std::thread::spawn(move || model.chat(&request()).map(|r| r.text))
        })
        .collect();
    for (k, t) in threads.into_iter().enumerate() {
        let text = t.join().expect("the thread").unwrap_or_else(|e| panic!("concurrent call {k}: {e}"));
        assert_eq!(text, "server 0");
    }
    assert_eq!(p.count(0), 10, "every call answered by the live endpoint, once each");
    // Both orders of the list work.
    let mut c = config_of(urls.into_iter().rev().collect());
    c.max_retries = 1;
    let model = ServerModel::new(c).expect("a client").with_sleep(|_| {});
    for _ in 0..3 {
        assert_eq!(model.chat(&request()).expect("an answer").text, "server 0");
    }
}
