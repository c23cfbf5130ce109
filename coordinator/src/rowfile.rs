//! Row files: one immutable binary file per committed job, in `<out>/rows/`.
//!
//! The format lives in [`shearfarm_proto::rowfile`] so that a worker running a job on its own
//! (`shearfarm-worker run-job`, batch mode) writes exactly the file the coordinator writes from
//! an upload; this module re-exports it so `crate::rowfile::…` paths keep working.

pub use shearfarm_proto::rowfile::*;
