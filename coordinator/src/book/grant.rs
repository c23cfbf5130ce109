//! Granting leases: the next pending job, persisted before the book changes (issue 17,
//! defect 5: a failed write must leave no lease that nobody holds).

use super::{Grant, JobBook, JobRecord, JobState};

impl JobBook {
    /// Grants the next pending job to `worker`, if any.
    pub fn lease(&mut self, worker: &str, now_ms: i64) -> Option<(Grant, JobRecord)> {
        match self.lease_with(worker, now_ms, |_| Ok::<(), std::convert::Infallible>(())) {
            Ok(g) => g,
            Err(never) => match never {},
        }
    }

    /// Grants the next pending job to `worker` once `persist` has stored the granted record:
    /// the book changes only when `persist` succeeds. A failed write (a full disk) leaves no
    /// lease that nobody holds — the job stays Pending, first in the queue, under its old
    /// epoch — and the error is returned.
    pub fn lease_with<E>(
        &mut self,
        worker: &str,
        now_ms: i64,
        persist: impl FnOnce(&JobRecord) -> Result<(), E>,
    ) -> Result<Option<(Grant, JobRecord)>, E> {
        while let Some(&k) = self.queue.front() {
            let e = self.jobs.get(&k).expect("queued job exists");
            if e.rec.state != JobState::Pending {
                self.queue.pop_front();
                self.jobs.get_mut(&k).expect("exists").queued = false;
                continue;
            }
            let mut rec = e.rec.clone();
            rec.epoch += 1;
            rec.worker = Some(worker.to_owned());
            rec.deadline_ms = now_ms.saturating_add(self.policy.ttl_ms);
            rec.state = JobState::Leased;
            persist(&rec)?;
            self.queue.pop_front();
            let e = self.jobs.get_mut(&k).expect("exists");
            e.queued = false;
            e.rec.epoch = rec.epoch;
            e.rec.worker = rec.worker.clone();
            e.rec.deadline_ms = rec.deadline_ms;
            e.uploading = None;
            e.progress = (0, now_ms);
            e.granted_ms = now_ms;
            let grant = Grant {
                key: k,
                attempt: rec.attempt(),
                epoch: rec.epoch,
                deadline_ms: rec.deadline_ms,
            };
            self.set_state(k, JobState::Leased);
            debug_assert_eq!(self.jobs[&k].rec, rec);
            return Ok(Some((grant, rec)));
        }
        Ok(None)
    }
}
