//! End-to-end tests of the farm: a coordinator and workers on loopback, with faults injected.
//! One test binary; the cases live in `cases/` (see `cases/mod.rs`).

mod cases;
