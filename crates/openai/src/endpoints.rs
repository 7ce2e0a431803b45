//! Several endpoints for one role: [`BaseUrls`], the configuration's `base_url` (one URL or a
//! list), and [`Endpoints`], which spreads a client's requests over them: each attempt goes to
//! the endpoint with the fewest requests in flight (ties in turn), and a retry goes to another
//! endpoint than the ones that failed it (failover), while one is left.

use std::fmt;
use std::sync::atomic::{AtomicUsize, Ordering};

use serde::{Deserialize, Serialize};

/// The `base_url` of a server: one URL, or a list of URLs of equivalent servers that share the
/// load (TOML `base_url = "http://a/v1"` or `base_url = ["http://a/v1", "http://b/v1"]`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum BaseUrls {
    /// One server.
    One(String),
    /// Several equivalent servers.
    Many(Vec<String>),
}

impl BaseUrls {
    /// Every URL, without trailing slashes.
    pub fn all(&self) -> Vec<&str> {
        fn clean(u: &str) -> &str {
            u.trim().trim_end_matches('/')
        }
        match self {
            BaseUrls::One(u) => vec![clean(u)],
            BaseUrls::Many(list) => list.iter().map(|u| clean(u)).collect(),
        }
    }

    /// The first URL, without trailing slashes ("" for an empty list).
    pub fn first(&self) -> &str {
        self.all().first().copied().unwrap_or_default()
    }
}

impl From<String> for BaseUrls {
    fn from(url: String) -> Self {
        BaseUrls::One(url)
    }
}

impl From<&str> for BaseUrls {
    fn from(url: &str) -> Self {
        BaseUrls::One(url.to_string())
    }
}

impl PartialEq<&str> for BaseUrls {
    fn eq(&self, other: &&str) -> bool {
        matches!(self, BaseUrls::One(u) if u == other)
    }
}

impl fmt::Display for BaseUrls {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.all().join(", "))
    }
}

/// A client's endpoints and their requests in flight.
#[derive(Debug)]
pub struct Endpoints {
    urls: Vec<String>,
    in_flight: Vec<AtomicUsize>,
    turn: AtomicUsize,
}

/// An attempt's hold on an endpoint: its index; dropping it ends the attempt.
pub struct Lease<'a> {
    endpoints: &'a Endpoints,
    /// The endpoint's index.
    pub index: usize,
}

impl Drop for Lease<'_> {
    fn drop(&mut self) {
        self.endpoints.in_flight[self.index].fetch_sub(1, Ordering::SeqCst);
    }
}

impl Endpoints {
    /// The endpoints of `urls` (at least one).
    pub fn new(urls: &BaseUrls) -> Endpoints {
        let urls: Vec<String> = urls.all().into_iter().map(str::to_string).collect();
        let in_flight = urls.iter().map(|_| AtomicUsize::new(0)).collect();
        Endpoints { urls, in_flight, turn: AtomicUsize::new(0) }
    }

    /// The URL of endpoint `index`.
    pub fn url(&self, index: usize) -> &str {
        &self.urls[index]
    }

    /// How many endpoints there are.
    pub fn len(&self) -> usize {
        self.urls.len()
    }

    /// Whether there are none (never, for a validated configuration).
    pub fn is_empty(&self) -> bool {
        self.urls.is_empty()
    }

    /// The endpoint for an attempt: the fewest in flight among those not in `failed` (all, when
    /// every one has failed this call), ties in turn.
    pub fn pick(&self, failed: &[usize]) -> Lease<'_> {
        let n = self.urls.len();
        let start = self.turn.fetch_add(1, Ordering::SeqCst);
        let open: Vec<usize> = (0..n).map(|k| (start + k) % n).filter(|i| !failed.contains(i)).collect();
        let pool = if open.is_empty() { (0..n).map(|k| (start + k) % n).collect() } else { open };
        let index = pool.into_iter().min_by_key(|&i| self.in_flight[i].load(Ordering::SeqCst)).unwrap_or(0);
        self.in_flight[index].fetch_add(1, Ordering::SeqCst);
        Lease { endpoints: self, index }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn least_in_flight_in_turn_and_failover() {
        let e = Endpoints::new(&BaseUrls::Many(vec!["http://a/v1/".into(), "http://b/v1".into()]));
        assert_eq!((e.url(0), e.url(1)), ("http://a/v1", "http://b/v1"));
        let first = e.pick(&[]);
        let second = e.pick(&[]);
        assert_ne!(first.index, second.index, "the idle one");
        drop(first);
        let third = e.pick(&[]);
        assert_ne!(third.index, second.index);
        drop((second, third));
        assert_eq!(e.pick(&[0]).index, 1, "not the one that failed");
        assert!([0, 1].contains(&e.pick(&[0, 1]).index), "all failed: any");
        let one: BaseUrls = serde_json::from_str("\"http://x/v1\"").unwrap();
        assert_eq!(one, "http://x/v1");
        let many: BaseUrls = serde_json::from_str("[\"http://x/v1\", \"http://y/v1\"]").unwrap();
        assert_eq!(many.to_string(), "http://x/v1, http://y/v1");
    }
}
