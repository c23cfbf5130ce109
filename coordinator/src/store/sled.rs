//! [`JobStore`](super::JobStore) on sled 0.34: one `Tree` per keyspace (`meta`, `jobs`,
//! `results`), versioned CRC-protected values, an explicit cache size, atomic commits through a
//! two-tree transaction followed by a flush.

use super::{JobStore, ResultEntry, StoredCampaign, decode_value, encode_value, job_key_bytes};
use crate::book::JobRecord;
use crate::error::StoreError;
use sled::Transactional;
use sled::transaction::ConflictableTransactionError;
use std::path::Path;

const CAMPAIGN_KEY: &[u8] = b"campaign";
/// Written by the storage-fault probe (never read).
const PROBE_KEY: &[u8] = b"probe";

/// Default page-cache size, bytes (sled's own default is 1 GiB).
pub const DEFAULT_CACHE_BYTES: u64 = 64 * 1024 * 1024;

impl SledStore {
    /// Default page-cache size, bytes.
    pub const DEFAULT_CACHE: u64 = DEFAULT_CACHE_BYTES;
}

/// The sled-backed store.
pub struct SledStore {
    db: sled::Db,
    meta: sled::Tree,
    jobs: sled::Tree,
    results: sled::Tree,
}

impl SledStore {
    /// Opens (or creates) the database in `dir` with a page cache of `cache_bytes`.
    ///
    /// # Errors
    /// sled's own errors, including `Corruption` for a damaged log or snapshot.
    pub fn open(dir: &Path, cache_bytes: u64) -> Result<Self, StoreError> {
        let db = sled::Config::new()
            .path(dir)
            .cache_capacity(cache_bytes)
            .mode(sled::Mode::LowSpace)
            .open()?;
        Self::from_db(db)
    }

    /// A temporary database, deleted on drop (tests).
    pub fn temporary() -> Result<Self, StoreError> {
        Self::from_db(
            sled::Config::new()
                .temporary(true)
                .cache_capacity(8 << 20)
                .open()?,
        )
    }

    fn from_db(db: sled::Db) -> Result<Self, StoreError> {
        Ok(SledStore {
            meta: db.open_tree("meta")?,
            jobs: db.open_tree("jobs")?,
            results: db.open_tree("results")?,
            db,
        })
    }

    /// Whether sled recovered an existing database on open.
    pub fn was_recovered(&self) -> bool {
        self.db.was_recovered()
    }

    /// Writes raw bytes under a job key (tests of corruption detection).
    #[doc(hidden)]
    pub fn put_raw_job(
        &self,
        key: shearfarm_proto::JobKey,
        bytes: &[u8],
    ) -> Result<(), StoreError> {
        self.jobs.insert(job_key_bytes(key), bytes)?;
        Ok(())
    }
}

fn scan<T: for<'de> serde::Deserialize<'de>>(
    tree: &sled::Tree,
    keyspace: &'static str,
) -> Result<Vec<T>, StoreError> {
    let mut out = Vec::with_capacity(tree.len());
    for kv in tree.iter() {
        let (k, v) = kv?;
        out.push(decode_value(keyspace, &k, &v)?);
    }
    Ok(out)
}

impl JobStore for SledStore {
    fn campaign(&self) -> Result<Option<StoredCampaign>, StoreError> {
        match self.meta.get(CAMPAIGN_KEY)? {
            Some(v) => Ok(Some(decode_value("meta", CAMPAIGN_KEY, &v)?)),
            None => Ok(None),
        }
    }

    fn init(&self, campaign: &StoredCampaign, jobs: &[JobRecord]) -> Result<(), StoreError> {
        // Jobs first, campaign last: the campaign entry marks a complete initialisation, so a
        // crash in between leaves an uninitialised state that is simply initialised again.
        let mut batch = sled::Batch::default();
        for j in jobs {
            batch.insert(&job_key_bytes(j.key())[..], encode_value(j));
        }
        self.jobs.apply_batch(batch)?;
        self.db.flush()?;
        self.meta.insert(CAMPAIGN_KEY, encode_value(campaign))?;
        self.db.flush()?;
        Ok(())
    }

    fn jobs(&self) -> Result<Vec<JobRecord>, StoreError> {
        scan(&self.jobs, "jobs")
    }

    fn put_jobs(&self, records: &[JobRecord]) -> Result<(), StoreError> {
        if records.len() == 1 {
            self.jobs
                .insert(job_key_bytes(records[0].key()), encode_value(&records[0]))?;
            return Ok(());
        }
        let mut batch = sled::Batch::default();
        for j in records {
            batch.insert(&job_key_bytes(j.key())[..], encode_value(j));
        }
        self.jobs.apply_batch(batch)?;
        Ok(())
    }

    fn commit(&self, record: &JobRecord, result: &ResultEntry) -> Result<(), StoreError> {
        self.commit_unflushed(record, result)?;
        self.db.flush()?;
        Ok(())
    }

    fn commit_unflushed(&self, record: &JobRecord, result: &ResultEntry) -> Result<(), StoreError> {
        let k = job_key_bytes(record.key());
        let jv = encode_value(record);
        let rv = encode_value(result);
        (&self.jobs, &self.results)
            .transaction(|(j, r)| {
                j.insert(&k[..], jv.as_slice())?;
                r.insert(&k[..], rv.as_slice())?;
                Ok::<(), ConflictableTransactionError<()>>(())
            })
            .map_err(|e| StoreError::Transaction(format!("{e:?}")))?;
        Ok(())
    }

    fn uncommit(&self, record: &JobRecord) -> Result<(), StoreError> {
        let k = job_key_bytes(record.key());
        let jv = encode_value(record);
        (&self.jobs, &self.results)
            .transaction(|(j, r)| {
                j.insert(&k[..], jv.as_slice())?;
                r.remove(&k[..])?;
                Ok::<(), ConflictableTransactionError<()>>(())
            })
            .map_err(|e| StoreError::Transaction(format!("{e:?}")))?;
        self.db.flush()?;
        Ok(())
    }

    fn results(&self) -> Result<Vec<ResultEntry>, StoreError> {
        scan(&self.results, "results")
    }

    fn flush(&self) -> Result<(), StoreError> {
        self.db.flush()?;
        Ok(())
    }

    fn probe(&self) -> Result<(), StoreError> {
        // sled 0.34 keeps the first I/O error of its log ("global error") and returns it from
        // every later write until the process restarts: after such an error this fails until
        // then, whatever the disk does.
        self.meta
            .insert(PROBE_KEY, &crate::grpc::now_ms().to_le_bytes()[..])?;
        self.db.flush()?;
        Ok(())
    }

    fn clear(&self) -> Result<(), StoreError> {
        self.meta.clear()?;
        self.jobs.clear()?;
        self.results.clear()?;
        self.db.flush()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::book::JobRecord;
    use shearfarm_proto::JobKey;

    #[test]
    fn sled_store_contract() {
        super::super::contract::run(&SledStore::temporary().unwrap());
    }

    #[test]
    fn survives_reopen_and_detects_corrupt_values() {
        let d = tempfile::tempdir().unwrap();
        let k = JobKey {
            region: 5,
            realisation: 1,
        };
        {
            let s = SledStore::open(d.path(), 4 << 20).unwrap();
            let c = StoredCampaign {
                name: "x".into(),
                toml: String::new(),
                fingerprint: 1,
                created_ms: 0,
            };
            s.init(&c, &[JobRecord::new(k)]).unwrap();
        }
        let s = SledStore::open(d.path(), 4 << 20).unwrap();
        assert!(s.was_recovered());
        assert_eq!(s.jobs().unwrap(), vec![JobRecord::new(k)]);
        assert_eq!(s.campaign().unwrap().unwrap().name, "x");
        let mut bad = encode_value(&JobRecord::new(k));
        bad[4] ^= 0x20;
        s.put_raw_job(k, &bad).unwrap();
        match s.jobs() {
            Err(StoreError::Corrupt {
                keyspace: "jobs",
                key,
                ..
            }) => assert_eq!(key, "000000000000000501"),
            other => panic!("expected corruption, got {other:?}"),
        }
    }
}
