//! Matrix-multiply throughput of candle's kernels for the shapes of a small model:
//! `cargo run --release -p colmin-local --example mm`
use candle_core::quantized::{GgmlDType, QMatMul, QTensor};
use candle_core::{DType, Device, Module, Tensor};
use std::time::Instant;
fn main() {
    let (k, n) = (576usize, 1536usize);
    let w = Tensor::randn(0f32, 1.0, (n, k), &Device::Cpu).unwrap();
    let q = QMatMul::from_qtensor(QTensor::quantize(&w, GgmlDType::Q8_0).unwrap()).unwrap();
    let wt = w.t().unwrap();
    let wtc = w.t().unwrap().contiguous().unwrap();
    let wth = wtc.to_dtype(DType::F16).unwrap();
    for m in [1usize, 3, 6, 256] {
        let x = Tensor::randn(0f32, 1.0, (1, m, k), &Device::Cpu).unwrap();
        let a = x.broadcast_matmul(&wt).unwrap();
        let b = x.broadcast_matmul(&wtc).unwrap();
        let diff = (a - b).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
        println!("m={m} view vs contiguous max diff {diff}");
        let xh = x.to_dtype(DType::F16).unwrap();
        for (name, f) in [
            ("q8_0", Box::new(|| q.forward(&x).unwrap()) as Box<dyn Fn() -> Tensor>),
            ("f32 transposed view", Box::new(|| x.broadcast_matmul(&wt).unwrap())),
            ("f32 contiguous", Box::new(|| x.broadcast_matmul(&wtc).unwrap())),
            ("f16 contiguous", Box::new(|| xh.broadcast_matmul(&wth).unwrap())),
        ] {
            f();
            let t = Instant::now();
            for _ in 0..20 {
                f();
            }
            let dt = t.elapsed().as_secs_f64() / 20.0;
            println!("m={m} {name}: {:.3} ms, {:.1} GFLOP/s", dt * 1e3, 2.0 * (m * k * n) as f64 / dt / 1e9);
        }
    }
}
