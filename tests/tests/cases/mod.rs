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
//! * [`meds_coadd_only`]: coadd-only MEDS files: `jobs` and `status` say why objects are flagged.
//! * [`run_campaign`]: `run --campaign FILE` (a two-variant file; flags override it).
//! * [`batch`]: batch-native mode (`run-job`, `finalize`, `serve --adopt`) against the coordinator.
//! * [`chaos`]: seeded kills, stops, coordinator restarts and flipped bytes (issue 17).
//! * [`disk_full`]: a real ENOSPC on the rows directory (tmpfs in a user namespace).
//! * [`port_fallback`]: `serve --port-fallback` on a busy port (Slurm, issue 17 defect 10).
//! * [`slurm_requeue`]: the Slurm worker script waits for a requeued coordinator (defect 10).
//! * [`safety`]: mixed builds refused at Register, `serve` refusing an open address.
//! * [`hlis_campaign`]: a small `roman-hlis` campaign (issue 15) through two workers.

mod harness;

mod batch;
mod chaos;
mod coordinator_restart;
mod disk_full;
mod hlis_campaign;
mod local_run;
mod meds_coadd_only;
mod meds_source;
mod port_fallback;
mod rejections;
mod run_campaign;
mod safety;
mod slurm_requeue;
mod tls;
mod two_workers;
mod worker_behaviour;
mod worker_killed;
mod worker_ops;
mod write_meds;
