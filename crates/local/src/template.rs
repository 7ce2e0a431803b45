//! Chat templates: how a model family lays out a conversation in tokens.
//!
//! The families are recognised from the Jinja template a GGUF carries (or named in the
//! configuration); the layouts are written out here rather than interpreted from Jinja, so that
//! a prompt's tokens are the same whatever the file's template does with tools or dates.

use colmin_llm::{Message, Speaker};

use crate::vocab::Vocab;

/// A chat template family.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Template {
    /// `<|im_start|>role\n...<|im_end|>\n`: Qwen2/2.5/3, SmolLM2 and many others.
    ChatMl,
    /// `<|start_header_id|>role<|end_header_id|>\n\n...<|eot_id|>`: Llama 3.
    Llama3,
    /// `<start_of_turn>user\n...<end_of_turn>\n`, the system text joined to the first user turn:
    /// Gemma 2 and 3.
    Gemma,
}

impl Template {
    /// The names accepted in the configuration.
    pub const NAMES: [&'static str; 3] = ["chatml", "llama3", "gemma"];

    /// The template named `name`.
    pub fn from_name(name: &str) -> Option<Template> {
        match name {
            "chatml" => Some(Template::ChatMl),
            "llama3" => Some(Template::Llama3),
            "gemma" => Some(Template::Gemma),
            _ => None,
        }
    }

    /// The configuration name.
    pub fn as_str(self) -> &'static str {
        match self {
            Template::ChatMl => "chatml",
            Template::Llama3 => "llama3",
            Template::Gemma => "gemma",
        }
    }

    /// The family of a vocabulary: from its Jinja template, else from its special tokens.
    pub fn detect(vocab: &Vocab) -> Option<Template> {
        let t = vocab.chat_template.as_deref().unwrap_or("");
        let by_text = [
            ("<|im_start|>", Template::ChatMl),
            ("<|start_header_id|>", Template::Llama3),
            ("<start_of_turn>", Template::Gemma),
        ];
        by_text
            .iter()
            .find(|(marker, _)| t.contains(marker))
            .or_else(|| by_text.iter().find(|(marker, _)| vocab.special(marker).is_some()))
            .map(|&(_, template)| template)
    }

    /// The special tokens this template needs.
    fn needs(self) -> &'static [&'static str] {
        match self {
            Template::ChatMl => &["<|im_start|>", "<|im_end|>"],
            Template::Llama3 => &["<|start_header_id|>", "<|end_header_id|>", "<|eot_id|>"],
            Template::Gemma => &["<start_of_turn>", "<end_of_turn>"],
        }
    }

    /// Checks that `vocab` has the special tokens of this template.
    pub fn check(self, vocab: &Vocab) -> Result<(), String> {
        match self.needs().iter().find(|s| vocab.special(s).is_none()) {
            Some(missing) => Err(format!("chat template {} needs the special token {missing}", self.as_str())),
            None => Ok(()),
        }
    }

    /// The tokens of `messages` followed by the opening of the assistant's turn. Each message
    /// is tokenised on its own (its text never merges with the template's tokens), so a prompt
    /// that repeats an earlier prompt's messages repeats its tokens too.
    pub fn render(self, vocab: &Vocab, messages: &[Message]) -> Result<Vec<u32>, String> {
        let sp = |name: &str| vocab.special(name).ok_or_else(|| format!("no special token {name}"));
        let mut out = Vec::new();
        match self {
            Template::ChatMl => {
                let (start, end) = (sp("<|im_start|>")?, sp("<|im_end|>")?);
                for m in messages {
                    out.push(start);
                    out.extend(vocab.encode(&format!("{}\n{}", m.role.as_str(), m.content))?);
                    out.push(end);
                    out.extend(vocab.encode("\n")?);
                }
                out.push(start);
                out.extend(vocab.encode("assistant\n")?);
            }
            Template::Llama3 => {
                let (head, head_end, eot) = (sp("<|start_header_id|>")?, sp("<|end_header_id|>")?, sp("<|eot_id|>")?);
                if let Some(bos) = vocab.special("<|begin_of_text|>") {
                    out.push(bos);
                }
                for m in messages {
                    out.push(head);
                    out.extend(vocab.encode(m.role.as_str())?);
                    out.push(head_end);
                    out.extend(vocab.encode(&format!("\n\n{}", m.content.trim()))?);
                    out.push(eot);
                }
                out.push(head);
                out.extend(vocab.encode("assistant")?);
                out.push(head_end);
                out.extend(vocab.encode("\n\n")?);
            }
            Template::Gemma => {
                let (start, end) = (sp("<start_of_turn>")?, sp("<end_of_turn>")?);
                if let Some(bos) = vocab.special("<bos>") {
                    out.push(bos);
                }
                let mut system = String::new();
                for m in messages {
                    match m.role {
                        Speaker::System => {
                            system.push_str(m.content.trim());
                            system.push_str("\n\n");
                        }
                        Speaker::User | Speaker::Assistant => {
                            let role = if m.role == Speaker::User { "user" } else { "model" };
                            out.push(start);
                            let text = format!("{role}\n{}{}", std::mem::take(&mut system), m.content.trim());
                            out.extend(vocab.encode(&text)?);
                            out.push(end);
                            out.extend(vocab.encode("\n")?);
                        }
                    }
                }
                out.push(start);
                out.extend(vocab.encode("model\n")?);
            }
        }
        Ok(out)
    }
}
