//! A [`JobStore`](super::JobStore) wrapper that fails its writes on demand, the way a full
//! disk fails them (`ENOSPC`, raw OS error 28, as a sled I/O error): fault-injection for the
//! storage-fault tests of issue 17 (defect 5). Reads always pass through.
//!
//! Enabled with [`ServeConfig::store_faults`](crate::ServeConfig::store_faults); the
//! [`FaultSwitch`] is shared with the test, which turns the fault on and off.

use super::{JobStore, ResultEntry, StoredCampaign};
use crate::book::JobRecord;
use crate::error::StoreError;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// Turns the write failures of a [`FaultyStore`] on and off (cheap to clone, shared).
#[derive(Clone, Debug, Default)]
pub struct FaultSwitch {
    on: Arc<AtomicBool>,
    failed: Arc<AtomicU64>,
}

impl FaultSwitch {
    /// A switch, off.
    pub fn new() -> Self {
        Self::default()
    }

    /// Every write fails with `ENOSPC` from now on (`true`), or succeeds again (`false`).
    pub fn set(&self, on: bool) {
        self.on.store(on, Ordering::SeqCst);
    }

    /// Whether writes fail.
    pub fn is_on(&self) -> bool {
        self.on.load(Ordering::SeqCst)
    }

    /// Writes refused so far.
    pub fn failed_writes(&self) -> u64 {
        self.failed.load(Ordering::SeqCst)
    }

    fn check(&self) -> Result<(), StoreError> {
        if self.is_on() {
            self.failed.fetch_add(1, Ordering::SeqCst);
            return Err(StoreError::Sled(sled::Error::Io(
                std::io::Error::from_raw_os_error(28),
            )));
        }
        Ok(())
    }
}

/// A store whose writes fail while its [`FaultSwitch`] is on.
pub struct FaultyStore {
    inner: Arc<dyn JobStore>,
    switch: FaultSwitch,
}

impl FaultyStore {
    /// Wraps `inner`.
    pub fn new(inner: Arc<dyn JobStore>, switch: FaultSwitch) -> Self {
        FaultyStore { inner, switch }
    }
}

impl JobStore for FaultyStore {
    fn campaign(&self) -> Result<Option<StoredCampaign>, StoreError> {
        self.inner.campaign()
    }
    fn init(&self, campaign: &StoredCampaign, jobs: &[JobRecord]) -> Result<(), StoreError> {
        self.switch.check()?;
        self.inner.init(campaign, jobs)
    }
    fn jobs(&self) -> Result<Vec<JobRecord>, StoreError> {
        self.inner.jobs()
    }
    fn put_jobs(&self, records: &[JobRecord]) -> Result<(), StoreError> {
        self.switch.check()?;
        self.inner.put_jobs(records)
    }
    fn commit(&self, record: &JobRecord, result: &ResultEntry) -> Result<(), StoreError> {
        self.switch.check()?;
        self.inner.commit(record, result)
    }
    fn commit_unflushed(&self, record: &JobRecord, result: &ResultEntry) -> Result<(), StoreError> {
        self.switch.check()?;
        self.inner.commit_unflushed(record, result)
    }
    fn uncommit(&self, record: &JobRecord) -> Result<(), StoreError> {
        self.switch.check()?;
        self.inner.uncommit(record)
    }
    fn results(&self) -> Result<Vec<ResultEntry>, StoreError> {
        self.inner.results()
    }
    fn flush(&self) -> Result<(), StoreError> {
        self.switch.check()?;
        self.inner.flush()
    }
    fn probe(&self) -> Result<(), StoreError> {
        self.switch.check()?;
        self.inner.probe()
    }
    fn clear(&self) -> Result<(), StoreError> {
        self.switch.check()?;
        self.inner.clear()
    }
}
