//! In-memory [`JobStore`](super::JobStore): tests and throwaway runs (nothing survives the
//! process).

use super::{JobStore, ResultEntry, StoredCampaign};
use crate::book::JobRecord;
use crate::error::StoreError;
use shearfarm_proto::JobKey;
use std::collections::BTreeMap;
use std::sync::Mutex;

#[derive(Default)]
struct Inner {
    campaign: Option<StoredCampaign>,
    jobs: BTreeMap<JobKey, JobRecord>,
    results: BTreeMap<JobKey, ResultEntry>,
}

/// A store that keeps everything in memory.
#[derive(Default)]
pub struct MemoryStore {
    inner: Mutex<Inner>,
}

impl MemoryStore {
    /// An empty store.
    pub fn new() -> Self {
        Self::default()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        // A panic while holding this lock cannot leave the maps half-updated (single inserts).
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }
}

impl JobStore for MemoryStore {
    fn campaign(&self) -> Result<Option<StoredCampaign>, StoreError> {
        Ok(self.lock().campaign.clone())
    }

    fn init(&self, campaign: &StoredCampaign, jobs: &[JobRecord]) -> Result<(), StoreError> {
        let mut g = self.lock();
        g.campaign = Some(campaign.clone());
        for j in jobs {
            g.jobs.insert(j.key(), j.clone());
        }
        Ok(())
    }

    fn jobs(&self) -> Result<Vec<JobRecord>, StoreError> {
        Ok(self.lock().jobs.values().cloned().collect())
    }

    fn put_jobs(&self, records: &[JobRecord]) -> Result<(), StoreError> {
        let mut g = self.lock();
        for j in records {
            g.jobs.insert(j.key(), j.clone());
        }
        Ok(())
    }

    fn commit(&self, record: &JobRecord, result: &ResultEntry) -> Result<(), StoreError> {
        let mut g = self.lock();
        g.jobs.insert(record.key(), record.clone());
        g.results.insert(result.key(), result.clone());
        Ok(())
    }

    fn uncommit(&self, record: &JobRecord) -> Result<(), StoreError> {
        let mut g = self.lock();
        g.jobs.insert(record.key(), record.clone());
        g.results.remove(&record.key());
        Ok(())
    }

    fn results(&self) -> Result<Vec<ResultEntry>, StoreError> {
        Ok(self.lock().results.values().cloned().collect())
    }

    fn flush(&self) -> Result<(), StoreError> {
        Ok(())
    }

    fn clear(&self) -> Result<(), StoreError> {
        *self.lock() = Inner::default();
        Ok(())
    }
}
