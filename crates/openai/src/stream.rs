//! Reading a streamed chat completion (`stream: true`): server-sent events, one `data: {...}`
//! chunk per line group, ended by `data: [DONE]` or the end of the body. The chunks' deltas are
//! joined into one ordinary chat completion, so that the rest of the client reads a streamed
//! answer as it reads a plain one, and the time of the first content is kept (the time to first
//! token the doctor measures).

use std::io::{self, BufRead, BufReader, Read};
use std::time::{Duration, Instant};

use serde_json::{json, Value};

/// Reads the events of a streamed answer from `body`: the completion they make, as JSON text,
/// and when its first content arrived (from `started`). A chunk that is not JSON, or one that
/// carries an `error`, ends the reading and is returned as the body, for the caller to report.
pub fn read_events(body: impl Read, started: Instant) -> io::Result<(String, Option<Duration>)> {
    let mut reader = BufReader::new(body);
    let (mut text, mut first, mut model, mut usage, mut finish) = (String::new(), None, None, None, None);
    let mut line = String::new();
    loop {
        line.clear();
        if reader.read_line(&mut line)? == 0 {
            break;
        }
        let Some(data) = line.trim_end_matches(['\r', '\n']).strip_prefix("data:") else { continue };
        let data = data.trim();
        if data == "[DONE]" {
            break;
        }
        let Ok(chunk) = serde_json::from_str::<Value>(data) else { return Ok((data.to_string(), first)) };
        if chunk.get("error").is_some() {
            return Ok((data.to_string(), first));
        }
        if let Some(m) = chunk.get("model").and_then(Value::as_str) {
            model = Some(m.to_string());
        }
        if let Some(u) = chunk.get("usage").filter(|u| u.is_object()) {
            usage = Some(u.clone());
        }
        let choice = chunk.get("choices").and_then(|c| c.get(0));
        if let Some(f) = choice.and_then(|c| c.get("finish_reason")).and_then(Value::as_str) {
            finish = Some(f.to_string());
        }
        let delta = choice.and_then(|c| c.get("delta")).and_then(|d| d.get("content")).and_then(Value::as_str);
        if let Some(delta) = delta.filter(|d| !d.is_empty()) {
            first.get_or_insert_with(|| started.elapsed());
            text.push_str(delta);
        }
    }
    let mut completion = json!({
        "object": "chat.completion",
        "choices": [{"index": 0, "message": {"role": "assistant", "content": text}, "finish_reason": finish}],
    });
    if let Some(m) = model {
        completion["model"] = json!(m);
    }
    if let Some(u) = usage {
        completion["usage"] = u;
    }
    Ok((completion.to_string(), first))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deltas_are_joined_and_usage_kept() {
        let events = "data: {\"model\":\"m\",\"choices\":[{\"delta\":{\"role\":\"assistant\"}}]}\n\n\
            data: {\"choices\":[{\"delta\":{\"content\":\"{\\\"ok\\\"\"}}]}\n\n\
            : a comment\n\
            data: {\"choices\":[{\"delta\":{\"content\":\": true}\"},\"finish_reason\":\"stop\"}]}\n\n\
            data: {\"choices\":[],\"usage\":{\"prompt_tokens\":9,\"completion_tokens\":4}}\n\n\
            data: [DONE]\n\n";
        let (body, first) = read_events(events.as_bytes(), Instant::now()).unwrap();
        let v: Value = serde_json::from_str(&body).unwrap();
        assert_eq!(v["choices"][0]["message"]["content"], json!("{\"ok\": true}"));
        assert_eq!(v["choices"][0]["finish_reason"], json!("stop"));
        assert_eq!(v["usage"]["completion_tokens"], json!(4));
        assert_eq!(v["model"], json!("m"));
        assert!(first.is_some());
        let (body, first) = read_events("data: oops\n\n".as_bytes(), Instant::now()).unwrap();
        assert_eq!((body.as_str(), first), ("oops", None));
    }
}
