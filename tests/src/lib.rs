//! End-to-end tests of shearfarm live in `tests/e2e.rs` (one test binary, cases in
//! `tests/cases/`); the benchmark in `benches/farm_overhead.rs`. This library is empty.
