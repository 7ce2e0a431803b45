//! Prefill and decode speed of a GGUF model: `cargo run --release -p colmin-local --example speed -- MODEL.gguf`
use colmin_local::{LocalConfig, LocalModel, Pass};
use std::time::Instant;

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
        let t = Instant::now();
        for c in tokens.chunks(chunk) {
            tr.forward(&mut s, c, Pass::Prompt).expect("forward");
        }
        let dt = t.elapsed().as_secs_f64();
        println!(
            "prefill {} tokens in chunks of {chunk}: {:.2} s, {:.0} tok/s",
            tokens.len(),
            dt,
            tokens.len() as f64 / dt
        );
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
