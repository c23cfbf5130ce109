//! Book transitions for lost committed results (a row file found missing or corrupt when the
//! summary is built or at a restart) and for row files adopted at a restart.

use super::{BookError, JobBook, JobRecord, JobState};
use shearfarm_proto::JobKey;

impl JobBook {
    /// A Done job whose row file is missing or corrupt: it runs again (front of the queue).
    /// Counted as a lost result (`lost`); Failed, with the reason kept, beyond `max_lost`, so
    /// a disk that keeps corrupting files cannot make a job run forever.
    pub fn requeue_lost_result(
        &mut self,
        key: JobKey,
        reason: &str,
    ) -> Result<JobRecord, BookError> {
        let e = self.entry(key)?;
        if e.rec.state != JobState::Done {
            return Err(BookError::WrongState {
                key,
                state: e.rec.state,
            });
        }
        let max_lost = self.policy.max_lost;
        let e = self.jobs.get_mut(&key).expect("checked");
        e.rec.lost += 1;
        e.rec.rows = 0;
        e.rec.last_error = Some(format!("committed rows lost: {reason}"));
        let next = if e.rec.lost > max_lost {
            JobState::Failed
        } else {
            JobState::Pending
        };
        self.set_state(key, next);
        if next == JobState::Pending {
            self.enqueue_front(key);
        }
        Ok(self.jobs[&key].rec.clone())
    }

    /// A pending or leased job whose verified row file was found at a restart without its
    /// result entry (the store has just been updated): it is Done with `rows` rows.
    pub fn adopt_done(&mut self, key: JobKey, rows: u64) -> Result<JobRecord, BookError> {
        let e = self.entry(key)?;
        if !matches!(e.rec.state, JobState::Pending | JobState::Leased) {
            return Err(BookError::WrongState {
                key,
                state: e.rec.state,
            });
        }
        let e = self.jobs.get_mut(&key).expect("checked");
        e.rec.rows = rows;
        e.uploading = None;
        e.committing = false;
        self.set_state(key, JobState::Done);
        Ok(self.jobs[&key].rec.clone())
    }
}
