//! The acceptance cases of the farm (issue 3).
//!
//! * [`two_workers`]: a complete campaign with two in-process workers.
//! * [`worker_killed`]: a worker process SIGKILLed mid-job; the job is leased again.
//! * [`coordinator_restart`]: the coordinator process killed and restarted on its state.
//! * [`rejections`]: stale and foreign uploads store nothing; missing tokens are refused.
//! * [`worker_behaviour`]: drain on SIGTERM, job errors reported with Fail, reconnection.
//! * [`local_run`]: the one-command local campaign.
//! * [`tls`]: a campaign over TLS; plaintext and untrusting clients refused.
//! * [`worker_ops`]: address file discovery, deadlines, the upload concurrency limit.
//! * [`chaos`]: seeded kills, stops, coordinator restarts and flipped bytes (issue 17).
//! * [`safety`]: mixed builds refused at Register, `serve` refusing an open address.

mod harness;

mod chaos;
mod coordinator_restart;
mod local_run;
mod meds_source;
mod rejections;
mod safety;
mod tls;
mod two_workers;
mod worker_behaviour;
mod worker_killed;
mod worker_ops;
mod write_meds;
