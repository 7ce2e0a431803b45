//! Prefill and decode speed of a GGUF model: `cargo run --release -p colmin-local --example speed -- MODEL.gguf`
use colmin_local::{LocalConfig, LocalModel, Pass};
use std::time::Instant;

/// Times `f`, a prefill of `n` tokens, and prints its rate under `label`.
fn prefill_rate(label: &str, n: usize, f: impl FnOnce()) {
    let t = Instant::now();
    f();
    let dt = t.elapsed().as_secs_f64();
    println!("prefill {n} tokens, {label}: {dt:.2} s, {:.0} tok/s", n as f64 / dt);
}

fn main() {
    let path = std::env::args().nth(1).expect("usage: speed MODEL.gguf");
    let t = Instant::now();
    let model = LocalModel::load(&LocalConfig::new(&path)).expect("load");
    println!("load {:.2} s", t.elapsed().as_secs_f64());
    let tr = model.transformer();
    let text = "The vehicles approach the junction from the south and the east. ".repeat(40);
    let tokens = model.vocab().encode(&text).expect("encode");
    let tokens = &tokens[..tokens.len().min(512)];
    for chunk in [512usize, 128, 32] {
        let mut s = tr.session();
        prefill_rate(&format!("in chunks of {chunk}"), tokens.len(), || {
            for c in tokens.chunks(chunk) {
                tr.forward(&mut s, c, Pass::Prompt).expect("forward");
            }
        });
    }
    // The two baselines the README compares with: Q8_0 weights only (no dense copy), and the
    // file as shipped (Q4_1) in candle-transformers' own llama model.
    let quantized = LocalModel::load(&LocalConfig { dense_prefill_mb: 0, ..LocalConfig::new(&path) }).expect("load");
    let qt = quantized.transformer();
    let mut qs = qt.session();
    prefill_rate("quantized weights only", tokens.len(), || {
        qt.forward(&mut qs, tokens, Pass::Prompt).expect("forward");
    });
    if tr.config.arch == colmin_local::Arch::Llama {
        let mut file = std::fs::File::open(&path).expect("open");
        let ct = candle_core::quantized::gguf_file::Content::read(&mut file).expect("read");
        let mut m = candle_transformers::models::quantized_llama::ModelWeights::from_gguf(
            ct,
            &mut file,
            &candle_core::Device::Cpu,
        )
        .expect("candle-transformers llama");
        let input =
            candle_core::Tensor::new(tokens, &candle_core::Device::Cpu).and_then(|x| x.unsqueeze(0)).expect("input");
        prefill_rate("candle-transformers llama on the file as shipped", tokens.len(), || {
            m.forward(&input, 0).expect("forward");
        });
    }
    let mut s = tr.session();
    tr.forward(&mut s, tokens, Pass::Prompt).expect("forward");
    let t = Instant::now();
    for i in 0..50u32 {
        tr.forward(&mut s, &[100 + i], Pass::Answer).expect("step");
    }
    let dt = t.elapsed().as_secs_f64();
    println!("decode 50 tokens after {}: {:.2} s, {:.1} tok/s", tokens.len(), dt, 50.0 / dt);
    for m in [1usize, 2, 3, 4, 6, 8, 12] {
        let base = s.tokens.len();
        let t = Instant::now();
        for _ in 0..5 {
            let step: Vec<u32> = (0..m as u32).map(|i| 200 + i).collect();
            tr.forward(&mut s, &step, Pass::Answer).expect("pass");
            s.truncate(base).expect("truncate");
        }
        println!("pass of {m} tokens: {:.1} ms", t.elapsed().as_secs_f64() * 1e3 / 5.0);
    }
}
