//! Benchmark plots (being written).
