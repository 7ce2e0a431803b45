//! The prompt templates, one per role, kept as text files in `prompts/` at the repository root
//! and embedded into the binary. `{{name}}` placeholders are filled from the round's data; every
//! template asks for a fixed JSON format, which [`crate::parse`] reads.

use colmin_llm::Role;

/// The template of a role.
pub fn template(role: Role) -> &'static str {
    match role {
        Role::Negotiator => include_str!("../../../prompts/negotiator.txt"),
        Role::Candidates => include_str!("../../../prompts/candidates.txt"),
        Role::Consensus => include_str!("../../../prompts/consensus.txt"),
        Role::ShallowReflection => include_str!("../../../prompts/shallow_reflection.txt"),
        Role::DeepReflection => include_str!("../../../prompts/deep_reflection.txt"),
    }
}

/// The line of a template between the role's instructions (the system message: the same in
/// every request of the role, so that a model server's or the GGUF backend's prefix cache
/// reads them once) and the state of the negotiation (the user message).
pub const STATE_MARKER: &str = "\n[state]\n";

/// A rendered prompt's instructions and state (all state when it has no marker).
pub fn split(prompt: &str) -> (&str, &str) {
    prompt.split_once(STATE_MARKER).unwrap_or(("", prompt))
}

/// Fills `{{key}}` placeholders; a placeholder without a value is left visible (a template bug
/// shows in the prompt rather than silently disappearing).
pub fn render(template: &str, vars: &[(&str, String)]) -> String {
    let mut out = String::with_capacity(template.len() + 256);
    let mut rest = template;
    while let Some(start) = rest.find("{{") {
        out.push_str(&rest[..start]);
        let after = &rest[start + 2..];
        match after.find("}}") {
            Some(end) => {
                let key = &after[..end];
                match vars.iter().find(|(k, _)| *k == key) {
                    Some((_, v)) => out.push_str(v),
                    None => {
                        out.push_str("{{");
                        out.push_str(key);
                        out.push_str("}}");
                    }
                }
                rest = &after[end + 2..];
            }
            None => {
                out.push_str(&rest[start..]);
                rest = "";
            }
        }
    }
    out.push_str(rest);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_template_asks_for_json_and_renders_its_placeholders() {
        for role in Role::ALL {
            let t = template(role);
            assert!(t.contains("Answer with JSON only"), "{role:?}");
            assert!(t.contains("{{ids}}"), "{role:?} names the vehicles");
            // The instructions are the same for every group and round: only the state varies.
            let (instructions, state) = split(t);
            assert!(!instructions.is_empty() && !state.is_empty(), "{role:?}");
            let fixed = render(instructions, &[("k", "4".into())]);
            assert!(!fixed.contains("{{"), "{role:?} instructions depend on the round: {fixed}");
            assert!(instructions.contains("Answer with JSON only"), "{role:?}");
        }
        assert_eq!(render("a {{x}} b {{y}} {{z", &[("x", "1".into()), ("y", "2".into())]), "a 1 b 2 {{z");
        assert_eq!(render("{{missing}}", &[]), "{{missing}}");
    }
}
