use candle_core::quantized::{GgmlDType, QMatMul, QTensor};
use candle_core::{Device, Module, Tensor};
use std::time::Instant;
fn main() {
    let (m, k, n) = (256usize, 576usize, 1536usize);
    let w = Tensor::randn(0f32, 1.0, (n, k), &Device::Cpu).unwrap();
    let x = Tensor::randn(0f32, 1.0, (1, m, k), &Device::Cpu).unwrap();
    let q = QMatMul::from_qtensor(QTensor::quantize(&w, GgmlDType::Q8_0).unwrap()).unwrap();
    let q4 = QMatMul::from_qtensor(QTensor::quantize(&w, GgmlDType::Q4_0).unwrap()).unwrap();
    let wt = w.t().unwrap();
    for (name, f) in [
        ("q8_0", Box::new(|| q.forward(&x).unwrap()) as Box<dyn Fn() -> Tensor>),
        ("q4_0", Box::new(|| q4.forward(&x).unwrap())),
        ("f32", Box::new(|| x.broadcast_matmul(&wt).unwrap())),
    ] {
        f();
        let t = Instant::now();
        for _ in 0..10 {
            f();
        }
        let dt = t.elapsed().as_secs_f64() / 10.0;
        println!("{name}: {:.2} ms, {:.1} GFLOP/s", dt * 1e3, 2.0 * (m * k * n) as f64 / dt / 1e9);
    }
}
