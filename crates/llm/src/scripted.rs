//! [`ScriptedModel`]: a [`ChatModel`] for tests that answers from canned texts.

use std::collections::{BTreeMap, VecDeque};
use std::fmt;
use std::sync::{Mutex, MutexGuard};

use crate::chat::{ChatError, ChatModel, ChatRequest, ChatResponse, Role, Usage, UsageSource};
use crate::tokens::{estimate_prompt_tokens, estimate_tokens};

type Responder = dyn Fn(&ChatRequest) -> Result<String, ChatError> + Send + Sync;

enum Script {
    /// Replies per role, consumed front first.
    Queues(Mutex<BTreeMap<Role, VecDeque<Result<String, ChatError>>>>),
    /// A function of the request.
    Function(Box<Responder>),
}

/// A chat model for tests: it answers from a queue of canned replies per [`Role`] (or from a
/// closure of the request), records every request it receives so tests can inspect the prompts,
/// and reports [estimated](UsageSource::Estimated) token usage.
///
/// A request for a role whose queue is empty fails with [`ChatError::Unavailable`].
///
/// ```
/// use colmin_llm::{ChatModel, ChatRequest, Message, Role, ScriptedModel};
/// let model = ScriptedModel::new("script").with_reply(Role::Consensus, "{\"agreed\": true}");
/// let request = ChatRequest::new(Role::Consensus, vec![Message::user("Agreed?")]);
/// assert_eq!(model.chat(&request).unwrap().text, "{\"agreed\": true}");
/// assert!(model.chat(&request).is_err()); // the queue is empty now
/// assert_eq!(model.requests().len(), 2);
/// ```
pub struct ScriptedModel {
    name: String,
    script: Script,
    requests: Mutex<Vec<ChatRequest>>,
}

/// Locks `m`, carrying on after a panic elsewhere poisoned it (the data are plain records).
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

impl ScriptedModel {
    /// A model called `name` with no replies queued.
    pub fn new(name: impl Into<String>) -> Self {
        ScriptedModel { name: name.into(), script: Script::Queues(Mutex::default()), requests: Mutex::default() }
    }

    /// A model called `name` that answers each request with `respond(request)`.
    pub fn from_fn<F>(name: impl Into<String>, respond: F) -> Self
    where
        F: Fn(&ChatRequest) -> Result<String, ChatError> + Send + Sync + 'static,
    {
        ScriptedModel { name: name.into(), script: Script::Function(Box::new(respond)), requests: Mutex::default() }
    }

    /// The same model with `text` queued as the next reply for `role`.
    pub fn with_reply(self, role: Role, text: impl Into<String>) -> Self {
        self.push(role, Ok(text.into()));
        self
    }

    /// The same model with `texts` queued, in order, as the next replies for `role`.
    pub fn with_replies<I, S>(self, role: Role, texts: I) -> Self
    where
        I: IntoIterator<Item = S>,
        S: Into<String>,
    {
        for text in texts {
            self.push(role, Ok(text.into()));
        }
        self
    }

    /// The same model with `error` queued as the next outcome for `role`.
    pub fn with_error(self, role: Role, error: ChatError) -> Self {
        self.push(role, Err(error));
        self
    }

    /// Queues `text` as the next reply for `role` (on a shared model).
    pub fn push_reply(&self, role: Role, text: impl Into<String>) {
        self.push(role, Ok(text.into()));
    }

    /// Queues `error` as the next outcome for `role` (on a shared model).
    pub fn push_error(&self, role: Role, error: ChatError) {
        self.push(role, Err(error));
    }

    /// Queues an outcome; a closure-driven model ignores queued outcomes.
    fn push(&self, role: Role, outcome: Result<String, ChatError>) {
        if let Script::Queues(queues) = &self.script {
            lock(queues).entry(role).or_default().push_back(outcome);
        }
    }

    /// How many queued outcomes remain for `role` (0 for a closure-driven model).
    pub fn remaining(&self, role: Role) -> usize {
        match &self.script {
            Script::Queues(queues) => lock(queues).get(&role).map_or(0, VecDeque::len),
            Script::Function(_) => 0,
        }
    }

    /// Every request received so far, oldest first (including those that failed).
    pub fn requests(&self) -> Vec<ChatRequest> {
        lock(&self.requests).clone()
    }

    /// The requests received so far for `role`, oldest first.
    pub fn requests_for(&self, role: Role) -> Vec<ChatRequest> {
        lock(&self.requests).iter().filter(|r| r.role == role).cloned().collect()
    }

    /// How many requests were received so far.
    pub fn request_count(&self) -> usize {
        lock(&self.requests).len()
    }

    /// The most recent request, if any.
    pub fn last_request(&self) -> Option<ChatRequest> {
        lock(&self.requests).last().cloned()
    }
}

impl fmt::Debug for ScriptedModel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let script = match &self.script {
            Script::Queues(q) => format!("queues({} replies)", lock(q).values().map(VecDeque::len).sum::<usize>()),
            Script::Function(_) => "function".to_string(),
        };
        f.debug_struct("ScriptedModel")
            .field("name", &self.name)
            .field("script", &script)
            .field("requests", &self.request_count())
            .finish()
    }
}

impl ChatModel for ScriptedModel {
    fn name(&self) -> &str {
        &self.name
    }

    fn chat(&self, request: &ChatRequest) -> Result<ChatResponse, ChatError> {
        lock(&self.requests).push(request.clone());
        let text = match &self.script {
            Script::Queues(queues) => {
                let next = lock(queues).get_mut(&request.role).and_then(VecDeque::pop_front);
                next.unwrap_or_else(|| {
                    Err(ChatError::Unavailable(format!(
                        "scripted model `{}` has no reply left for role {}",
                        self.name, request.role
                    )))
                })?
            }
            Script::Function(respond) => respond(request)?,
        };
        let usage = Usage {
            prompt_tokens: estimate_prompt_tokens(&request.messages),
            completion_tokens: estimate_tokens(&text),
        };
        Ok(ChatResponse { text, usage, usage_source: UsageSource::Estimated, model: self.name.clone() })
    }
}

/// Any model, keeping every request it answered and the text of the answer, oldest first (a
/// failed request is not kept): the traffic of a negotiation, for tests and measurements.
pub struct RecordingModel<M> {
    inner: M,
    seen: Mutex<Vec<(ChatRequest, String)>>,
}

impl<M> RecordingModel<M> {
    /// `inner`, recording from now on.
    pub fn new(inner: M) -> Self {
        RecordingModel { inner, seen: Mutex::new(Vec::new()) }
    }

    /// Every answered request with its answer's text, oldest first.
    pub fn seen(&self) -> Vec<(ChatRequest, String)> {
        lock(&self.seen).clone()
    }
}

impl<M: ChatModel> ChatModel for RecordingModel<M> {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn chat(&self, request: &ChatRequest) -> Result<ChatResponse, ChatError> {
        let answer = self.inner.chat(request)?;
        lock(&self.seen).push((request.clone(), answer.text.clone()));
        Ok(answer)
    }

    fn constrains_output(&self) -> bool {
        self.inner.constrains_output()
    }

    fn concurrent(&self) -> bool {
        self.inner.concurrent()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::chat::Message;
    use std::sync::Arc;

    fn request(role: Role, text: &str) -> ChatRequest {
        ChatRequest::new(role, vec![Message::system("You negotiate."), Message::user(text)])
    }

    #[test]
    fn queues_per_role_in_order() {
        let model = ScriptedModel::new("s")
            .with_replies(Role::Negotiator, ["first", "second"])
            .with_reply(Role::Consensus, "agreed");
        assert_eq!(model.remaining(Role::Negotiator), 2);
        let a = model.chat(&request(Role::Negotiator, "q1")).map(|r| r.text);
        let c = model.chat(&request(Role::Consensus, "q2")).map(|r| r.text);
        let b = model.chat(&request(Role::Negotiator, "q3")).map(|r| r.text);
        assert_eq!((a.ok(), b.ok(), c.ok()), (Some("first".into()), Some("second".into()), Some("agreed".into())));
        assert_eq!(model.remaining(Role::Negotiator), 0);
        let err = model.chat(&request(Role::Negotiator, "q4"));
        assert!(matches!(err, Err(ChatError::Unavailable(ref m)) if m.contains("negotiator")));
        assert!(matches!(model.chat(&request(Role::DeepReflection, "q5")), Err(ChatError::Unavailable(_))));
    }

    #[test]
    fn a_recording_model_keeps_each_answered_request_with_its_answer_and_passes_errors_on() {
        let model = RecordingModel::new(ScriptedModel::new("inner").with_reply(Role::Consensus, "agreed"));
        assert_eq!(model.name(), "inner");
        assert_eq!(model.chat(&request(Role::Consensus, "score")).map(|r| r.text).ok(), Some("agreed".into()));
        assert!(matches!(model.chat(&request(Role::Consensus, "again")), Err(ChatError::Unavailable(_))));
        let seen = model.seen();
        assert_eq!(seen.len(), 1, "the failed request is not kept");
        assert_eq!((seen[0].0.messages[1].content.as_str(), seen[0].1.as_str()), ("score", "agreed"));
        assert!(!model.constrains_output());
    }

    #[test]
    fn records_requests_including_failures() {
        let model = ScriptedModel::new("s").with_reply(Role::Candidates, "ok");
        model.chat(&request(Role::Candidates, "propose")).ok();
        model.chat(&request(Role::Consensus, "judge")).ok();
        assert_eq!(model.request_count(), 2);
        assert_eq!(model.requests()[0].last_user_text(), Some("propose"));
        assert_eq!(model.requests_for(Role::Consensus).len(), 1);
        assert_eq!(model.last_request().map(|r| r.role), Some(Role::Consensus));
    }

    #[test]
    fn queued_errors_come_back() {
        let model = ScriptedModel::new("s").with_error(Role::Negotiator, ChatError::Timeout("slow".into()));
        model.push_reply(Role::Negotiator, "after");
        assert!(matches!(model.chat(&request(Role::Negotiator, "q")), Err(ChatError::Timeout(_))));
        assert_eq!(model.chat(&request(Role::Negotiator, "q")).map(|r| r.text).ok(), Some("after".into()));
        model.push_error(Role::Negotiator, ChatError::Refused("no".into()));
        assert!(matches!(model.chat(&request(Role::Negotiator, "q")), Err(ChatError::Refused(_))));
    }

    #[test]
    fn closure_sees_the_request() {
        let model = ScriptedModel::from_fn("echo", |req| match req.last_user_text() {
            Some(text) => Ok(format!("you said: {text}")),
            None => Err(ChatError::BadResponse("no user message".into())),
        });
        let r = model.chat(&request(Role::ShallowReflection, "STOP"));
        assert_eq!(r.map(|r| r.text).ok(), Some("you said: STOP".into()));
        let empty = ChatRequest::new(Role::Negotiator, vec![]);
        assert!(matches!(model.chat(&empty), Err(ChatError::BadResponse(_))));
        assert_eq!(model.request_count(), 2);
        // Queuing on a closure-driven model is ignored.
        model.push_reply(Role::Negotiator, "ignored");
        assert_eq!(model.remaining(Role::Negotiator), 0);
    }

    #[test]
    fn estimated_usage_and_name() {
        let model = ScriptedModel::new("scripted-1").with_reply(Role::Negotiator, "STOP");
        let req = request(Role::Negotiator, "Hello, world!");
        let response = model.chat(&req);
        let Ok(response) = response else { panic!("scripted reply expected") };
        assert_eq!(response.model, "scripted-1");
        assert_eq!(response.usage_source, UsageSource::Estimated);
        assert_eq!(response.usage.completion_tokens, 1);
        assert_eq!(response.usage.prompt_tokens, estimate_prompt_tokens(&req.messages));
        assert_eq!(model.name(), "scripted-1");
        assert!(format!("{model:?}").contains("scripted-1"));
    }

    #[test]
    fn shared_across_threads() {
        let model = Arc::new(ScriptedModel::from_fn("t", |req| Ok(req.role.as_str().to_string())));
        let handles: Vec<_> = Role::ALL
            .into_iter()
            .map(|role| {
                let model = Arc::clone(&model);
                std::thread::spawn(move || model.chat(&request(role, "go")).map(|r| r.text).ok())
            })
            .collect();
        let mut answers: Vec<String> = handles.into_iter().filter_map(|h| h.join().ok().flatten()).collect();
        answers.sort();
        assert_eq!(answers.len(), 5);
        assert_eq!(model.request_count(), 5);
        // Arc<ScriptedModel> is itself a ChatModel.
        let dynamic: Box<dyn ChatModel> = Box::new(Arc::clone(&model));
        assert_eq!(dynamic.name(), "t");
    }
}
