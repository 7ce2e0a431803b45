//! Benchmark report (being written).
