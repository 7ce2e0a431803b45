//! What colmin-local makes of a prompt, as JSON on stdout, for comparison with llama.cpp
//! (`scripts/compare-llamacpp.py`): the token ids of some plain texts, and for a chat prompt
//! (the model's template over a system and a user message) its ids, the top-10 next-token
//! logits, and a greedy continuation.
//!
//! `cargo run --release --example logits -- MODEL.gguf [--dense] [STEPS] [--ids=2,105,2364]`
//!
//! With `--ids=...` it also prints, for every prefix of those token ids, the top-10 logits
//! after it (`prefixes`): for finding where a model's logits part from llama.cpp's, one token
//! at a time (one token alone has no attention over others and no rotation).
use colmin_llm::Message;
use colmin_local::{LocalConfig, LocalModel, Pass};
use serde_json::json;

/// Texts whose tokenisation is compared: spaces, runs of spaces and newlines, digits, accents,
/// an emoji, JSON.
const TEXTS: [&str; 5] = [
    "Hello world",
    "  two  spaces,\n\nnew lines\n\n\n and\ttabs",
    "cav1 yields at 12.5 m/s; cav2 goes (priority 3).",
    "Kreuzung über Straße, naïve café 😀 ½",
    "{\"cav1\": \"STOP\", \"cav2\": \"KEEP\"}",
];

fn top(logits: &[f32], n: usize) -> Vec<(usize, f32)> {
    let mut idx: Vec<usize> = (0..logits.len()).collect();
    idx.sort_by(|&a, &b| logits[b].total_cmp(&logits[a]));
    idx.into_iter().take(n).map(|i| (i, logits[i])).collect()
}

fn main() {
    let mut args = std::env::args().skip(1);
    let path = args.next().expect("usage: logits MODEL.gguf [--dense] [STEPS]");
    let rest: Vec<String> = args.collect();
    let dense = rest.iter().any(|a| a == "--dense");
    let steps: usize = rest.iter().find_map(|a| a.parse().ok()).unwrap_or(20);
    let ids: Vec<u32> = rest
        .iter()
        .find_map(|a| a.strip_prefix("--ids="))
        .map(|l| l.split(',').map(|x| x.trim().parse().expect("--ids: comma-separated token ids")).collect())
        .unwrap_or_default();
    let config = LocalConfig { dense_prefill_mb: if dense { 2048 } else { 0 }, ..LocalConfig::new(&path) };
    let model = LocalModel::load(&config).expect("load");
    let vocab = model.vocab();
    let texts: Vec<_> = TEXTS.iter().map(|t| json!({"text": t, "ids": vocab.encode(t).expect("encode")})).collect();
    let messages = [
        Message::system("You negotiate right of way at a junction. Answer in JSON."),
        Message::user("cav1 comes from the south, cav2 from the east. Who goes first?"),
    ];
    let prompt = model.prompt_tokens(&messages).expect("prompt");
    let t = model.transformer();
    let mut s = t.session();
    let mut logits = t.forward(&mut s, &prompt, Pass::Prompt).expect("forward");
    let first = top(&logits, 10);
    let mut greedy = Vec::new();
    for _ in 0..steps {
        let next = colmin_local::transformer::argmax(&logits) as u32;
        greedy.push(next);
        logits = t.forward(&mut s, &[next], Pass::Answer).expect("step");
    }
    let prefixes: Vec<_> = (1..=ids.len())
        .map(|n| {
            let mut s = t.session();
            let logits = t.forward(&mut s, &ids[..n], Pass::Prompt).expect("forward");
            json!({"ids": &ids[..n], "top": top(&logits, 10)})
        })
        .collect();
    let out = json!({
        "prefixes": prefixes,
        "model": path,
        "template": model.template().as_str(),
        "texts": texts,
        "prompt_text": vocab.decode(&prompt),
        "prompt_ids": prompt,
        "top": first,
        "greedy": greedy,
        "greedy_text": vocab.decode(&greedy),
    });
    println!("{}", serde_json::to_string_pretty(&out).expect("json"));
}
