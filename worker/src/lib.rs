//! # shearfarm-worker: the stateless worker
//!
//! A worker registers with the coordinator, long-polls for a job, measures the job's
//! `(variant, object)` pairs in parallel on a rayon pool while the rows stream back to the
//! coordinator in columnar batches, heartbeats the lease meanwhile, and starts over. It keeps
//! no state: a job that is lost with the worker is simply leased again elsewhere, and since
//! every row is deterministic the retry reproduces it bit for bit.
//!
//! ## Layout
//! * [`run_loop`]: register → lease → compute + upload + heartbeat → repeat; backoff; drain.
//! * [`compute`]: the only module calling the science core (`shearfarm::job::measure_object`).
//! * [`upload`]: rows → columnar batches → client-streaming `Upload` with header and trailer.
//! * [`run_job`]: `run-job`, one job with no coordinator (batch mode), committed as a row file.
//! * [`signals`]: SIGTERM/SIGINT → drain, second signal → exit.
//! * [`conn`]: channel, bearer token, message limits; [`backoff`]: jittered exponential delays.
//!
//! ## Memory
//! Rows in memory are bounded by the compute threads, the row channel (one batch) and two
//! batches in flight on the upload stream: independent of the region size.
//!
//! ## In-process use
//! ```no_run
//! # async fn f() -> Result<(), shearfarm_worker::WorkerError> {
//! let (trigger, shutdown) = shearfarm_worker::signals::channel();
//! let mut cfg = shearfarm_worker::WorkerConfig::new("http://127.0.0.1:50051");
//! cfg.exit_when_idle = true;
//! let stats = shearfarm_worker::run(cfg, shutdown).await?;
//! # drop(trigger); Ok(()) }
//! ```
#![warn(missing_docs)]

pub mod backoff;
pub mod compute;
pub mod conn;
pub mod cpus;
pub mod deadline;
pub mod discovery;
pub mod meds_cmd;
pub mod run_job;
pub mod run_loop;
pub mod signals;
pub mod upload;

pub use run_loop::{WorkerConfig, WorkerError, WorkerStats, available_threads, run};
