//! [`CachedModel`]: record a model's answers to files, and replay them without the model.
//!
//! A run against a real server is recorded once ([`CachedModel::record`]); the same run can
//! then be repeated anywhere, bit for bit, with no server ([`CachedModel::replay`]). Each answer
//! is one file, `DIR/<first 2 hex digits>/<key>.json`, where the key is [`request_key`]: the
//! SHA-256 of a canonical JSON of the model's name, the role, the messages, the sampling and the
//! response schema (not the typed context, which does not reach a server). The file holds
//!
//! ```json
//! {"key": "...", "model": "...", "role": "negotiator",
//!  "request": {"messages": [...], "sampling": {...}, "response_schema": null},
//!  "response": {"text": "...", "usage": {...}, "usage_source": "server", "model": "..."}}
//! ```
//!
//! Files are written atomically (a temporary file in the same folder, then a rename), so
//! concurrent writers of the same key are safe and a reader never sees half a file. Only
//! answers are recorded, never errors, and nothing of the server's configuration (its API key
//! in particular) is part of a key or a file.
//!
//! ```
//! use std::sync::Arc;
//! use colmin_llm::{ChatModel, ChatRequest, Message, Role, ScriptedModel};
//! use colmin_models::CachedModel;
//!
//! let dir = std::env::temp_dir().join(format!("colmin-cache-doc-{}", std::process::id()));
//! let live = Arc::new(ScriptedModel::new("m").with_reply(Role::Consensus, "{\"score\": 80}"));
//! let request = ChatRequest::new(Role::Consensus, vec![Message::user("Agreed?")]);
//! let first = CachedModel::record(live, &dir)?.chat(&request)?;
//! let again = CachedModel::replay("m", &dir)?.chat(&request)?; // no model behind it
//! assert_eq!(first, again);
//! # std::fs::remove_dir_all(&dir).ok();
//! # Ok::<(), colmin_llm::ChatError>(())
//! ```

use std::fmt;
use std::fs;
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use sha2::{Digest, Sha256};

use colmin_llm::{ChatError, ChatModel, ChatRequest, ChatResponse, Message, Role, SamplingParams};

/// Whether a [`CachedModel`] may ask its model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CacheMode {
    /// Answer from the cache where it has the answer, else from the model, recording it.
    Record,
    /// Answer from the cache only.
    Replay,
}

/// The request part of a [`CacheEntry`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordedRequest {
    /// The messages sent.
    pub messages: Vec<Message>,
    /// The sampling asked for.
    pub sampling: SamplingParams,
    /// The response schema, if any.
    #[serde(default)]
    pub response_schema: Option<Value>,
}

/// One cache file: the key, what was asked and what came back.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CacheEntry {
    /// [`request_key`] of the request.
    pub key: String,
    /// The model's name (as the cache knows it).
    pub model: String,
    /// The request's role.
    pub role: Role,
    /// The request.
    pub request: RecordedRequest,
    /// The answer.
    pub response: ChatResponse,
}

impl CacheEntry {
    /// Reads the cache file at `path`: `Ok(None)` if there is none, an error naming the file
    /// if it cannot be read or is not a cache entry.
    pub fn read(path: &Path) -> Result<Option<CacheEntry>, ChatError> {
        let bytes = match fs::read(path) {
            Ok(bytes) => bytes,
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(ChatError::BadResponse(format!("cannot read cache file {}: {e}", path.display()))),
        };
        serde_json::from_slice(&bytes)
            .map(Some)
            .map_err(|e| ChatError::BadResponse(format!("corrupt cache file {}: {e}", path.display())))
    }
}

/// Writes `value` as canonical JSON: object keys sorted (whatever the map's own order), no
/// whitespace.
fn canonical_json(value: &Value, out: &mut String) {
    match value {
        Value::Object(map) => {
            let mut entries: Vec<(&String, &Value)> = map.iter().collect();
            entries.sort_by(|a, b| a.0.cmp(b.0));
            out.push('{');
            for (i, (k, v)) in entries.into_iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                out.push_str(&Value::String(k.clone()).to_string());
                out.push(':');
                canonical_json(v, out);
            }
            out.push('}');
        }
        Value::Array(items) => {
            out.push('[');
            for (i, v) in items.iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                canonical_json(v, out);
            }
            out.push(']');
        }
        other => out.push_str(&other.to_string()),
    }
}

/// The cache key of `request` to the model called `model_name`: the lowercase hex SHA-256 of
/// the canonical JSON (sorted keys, no whitespace) of `{"model", "role", "messages",
/// "sampling", "response_schema"}`. The typed and JSON contexts are not part of it.
///
/// ```
/// use colmin_llm::{ChatRequest, Message, Role};
/// use colmin_models::request_key;
/// let a = ChatRequest::new(Role::Negotiator, vec![Message::user("go?")]);
/// assert_eq!(request_key("m", &a).len(), 64);
/// assert_eq!(request_key("m", &a), request_key("m", &a.clone().with_context(serde_json::json!({"x": 1}))));
/// assert_ne!(request_key("m", &a), request_key("other", &a));
/// ```
pub fn request_key(model_name: &str, request: &ChatRequest) -> String {
    let material = json!({
        "model": model_name,
        "role": request.role,
        "messages": request.messages,
        "sampling": request.sampling,
        "response_schema": request.response_schema,
    });
    let mut text = String::new();
    canonical_json(&material, &mut text);
    let digest = Sha256::digest(text.as_bytes());
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

/// A [`ChatModel`] that answers from recorded files, and in [`CacheMode::Record`] asks its
/// model for what is not recorded yet (see the [module docs](self)).
pub struct CachedModel {
    inner: Option<Arc<dyn ChatModel>>,
    name: String,
    dir: PathBuf,
    mode: CacheMode,
    hits: AtomicU64,
    misses: AtomicU64,
}

impl fmt::Debug for CachedModel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("CachedModel")
            .field("name", &self.name)
            .field("dir", &self.dir)
            .field("mode", &self.mode)
            .field("hits", &self.hits())
            .field("misses", &self.misses())
            .finish_non_exhaustive()
    }
}

/// A counter for unique temporary file names within the process.
static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

impl CachedModel {
    /// Records `inner`'s answers under `dir` (created if missing): every request is answered
    /// from the cache when it has the answer, else by `inner`, whose answer is written.
    pub fn record(inner: Arc<dyn ChatModel>, dir: &Path) -> Result<Self, ChatError> {
        fs::create_dir_all(dir)
            .map_err(|e| ChatError::Refused(format!("cache: cannot create {}: {e}", dir.display())))?;
        Ok(CachedModel {
            name: inner.name().to_string(),
            inner: Some(inner),
            dir: dir.to_path_buf(),
            mode: CacheMode::Record,
            hits: AtomicU64::new(0),
            misses: AtomicU64::new(0),
        })
    }

    /// Replays the answers recorded under `dir` for the model called `model_name` (the name
    /// the recorded model had). A request with no recorded answer is [`ChatError::Refused`].
    pub fn replay(model_name: &str, dir: &Path) -> Result<Self, ChatError> {
        if !dir.is_dir() {
            return Err(ChatError::Refused(format!("replay: cache directory {} does not exist", dir.display())));
        }
        Ok(CachedModel {
            inner: None,
            name: model_name.to_string(),
            dir: dir.to_path_buf(),
            mode: CacheMode::Replay,
            hits: AtomicU64::new(0),
            misses: AtomicU64::new(0),
        })
    }

    /// Record or replay.
    pub fn mode(&self) -> CacheMode {
        self.mode
    }

    /// The cache directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// How many requests were answered from the cache.
    pub fn hits(&self) -> u64 {
        self.hits.load(Ordering::Relaxed)
    }

    /// How many requests the cache had no answer for (asked of the model when recording).
    pub fn misses(&self) -> u64 {
        self.misses.load(Ordering::Relaxed)
    }

    /// The file that holds (or would hold) the answer to `request`.
    pub fn path_for(&self, request: &ChatRequest) -> PathBuf {
        self.path_of(&request_key(&self.name, request))
    }

    fn path_of(&self, key: &str) -> PathBuf {
        self.dir.join(key.get(..2).unwrap_or("xx")).join(format!("{key}.json"))
    }

    /// The recorded answer for `key`, if any.
    fn lookup(&self, key: &str) -> Result<Option<ChatResponse>, ChatError> {
        let path = self.path_of(key);
        match CacheEntry::read(&path)? {
            None => Ok(None),
            Some(entry) if entry.key == key => Ok(Some(entry.response)),
            Some(entry) => Err(ChatError::BadResponse(format!(
                "corrupt cache file {}: it holds key {}, not {key}",
                path.display(),
                entry.key
            ))),
        }
    }

    /// Writes `entry` atomically.
    fn store(&self, entry: &CacheEntry) -> Result<(), ChatError> {
        let path = self.path_of(&entry.key);
        let write_error = |e: io::Error| ChatError::Refused(format!("cache: cannot write {}: {e}", path.display()));
        let folder = path.parent().unwrap_or(&self.dir);
        fs::create_dir_all(folder).map_err(write_error)?;
        let bytes = serde_json::to_vec_pretty(entry)
            .map_err(|e| ChatError::BadResponse(format!("cache: cannot encode the answer: {e}")))?;
        let temp = folder.join(format!(
            ".{}.{}.{}.tmp",
            entry.key,
            std::process::id(),
            TEMP_COUNTER.fetch_add(1, Ordering::Relaxed)
        ));
        let written = (|| {
            let mut file = fs::File::create(&temp)?;
            file.write_all(&bytes)?;
            file.write_all(b"\n")?;
            file.sync_all()
        })();
        if let Err(e) = written {
            let _ = fs::remove_file(&temp);
            return Err(write_error(e));
        }
        if let Err(e) = fs::rename(&temp, &path) {
            let _ = fs::remove_file(&temp);
            // Another writer may have put the same answer there first (renaming over an
            // existing file fails on some platforms).
            if !path.is_file() {
                return Err(write_error(e));
            }
        }
        Ok(())
    }
}

impl ChatModel for CachedModel {
    /// The model's name: the recorded model's, or the one given to [`CachedModel::replay`].
    fn name(&self) -> &str {
        &self.name
    }

    /// What the recorded model does (a replay gets the schema it would have been sent).
    fn constrains_output(&self) -> bool {
        self.inner.as_ref().is_none_or(|m| m.constrains_output())
    }

    /// What the recorded model does (a replay answers from files: at once on the caller's
    /// thread would do, but a replay should run as its recording did).
    fn concurrent(&self) -> bool {
        self.inner.as_ref().is_none_or(|m| m.concurrent())
    }

    fn chat(&self, request: &ChatRequest) -> Result<ChatResponse, ChatError> {
        let key = request_key(&self.name, request);
        if let Some(response) = self.lookup(&key)? {
            self.hits.fetch_add(1, Ordering::Relaxed);
            return Ok(response);
        }
        self.misses.fetch_add(1, Ordering::Relaxed);
        let Some(inner) = &self.inner else {
            return Err(ChatError::Refused(format!(
                "replay: no recorded answer for key {key} (role {}, model {}) in {}",
                request.role,
                self.name,
                self.dir.display()
            )));
        };
        let response = inner.chat(request)?;
        self.store(&CacheEntry {
            key,
            model: self.name.clone(),
            role: request.role,
            request: RecordedRequest {
                messages: request.messages.clone(),
                sampling: request.sampling.clone(),
                response_schema: request.response_schema.as_deref().cloned(),
            },
            response: response.clone(),
        })?;
        Ok(response)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn canonical_json_sorts_keys() {
        let mut out = String::new();
        canonical_json(&json!({"b": [1, {"z": null, "a": "x\"y"}], "a": 1.5}), &mut out);
        assert_eq!(out, r#"{"a":1.5,"b":[1,{"a":"x\"y","z":null}]}"#);
    }

    #[test]
    fn key_is_stable() {
        // A fixed request has a fixed key: changing it invalidates every recorded cache.
        let request = ChatRequest::new(Role::Negotiator, vec![Message::system("s"), Message::user("u")]);
        let key = request_key("m", &request);
        assert_eq!(key.len(), 64);
        assert!(key.bytes().all(|b| b.is_ascii_hexdigit() && !b.is_ascii_uppercase()));
        let mut material = String::new();
        canonical_json(
            &json!({
                "messages": [{"content": "s", "role": "system"}, {"content": "u", "role": "user"}],
                "model": "m",
                "response_schema": null,
                "role": "negotiator",
                "sampling": {"max_tokens": 256, "temperature": 0.0, "top_p": 1.0},
            }),
            &mut material,
        );
        let expected: String = Sha256::digest(material.as_bytes()).iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(key, expected);
    }
}
