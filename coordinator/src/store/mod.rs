//! Persistent coordinator state behind a small synchronous trait: the campaign, the job table
//! and the result index. [`SledStore`] is the real one, [`MemoryStore`] serves tests and
//! throwaway runs; both pass the same contract tests.
//!
//! Only small state lives here (one record per job); rows live in row files. Values are
//! versioned and CRC-protected ([`encode_value`]); keys are big-endian so lexical order is
//! numeric order.

pub mod faulty;
mod memory;
mod sled;

pub use self::faulty::{FaultSwitch, FaultyStore};
pub use self::memory::MemoryStore;
pub use self::sled::SledStore;

use crate::book::JobRecord;
use crate::error::StoreError;
use serde::{Deserialize, Serialize};
use shearfarm_proto::JobKey;

/// The campaign a state directory belongs to.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StoredCampaign {
    /// Campaign name.
    pub name: String,
    /// The campaign file as first loaded.
    pub toml: String,
    /// Fingerprint of the job-defining parts (seed, regions, realisations, objects, variants):
    /// a restart with a file that changes them is refused.
    pub fingerprint: u32,
    /// Creation time, Unix ms.
    pub created_ms: i64,
}

/// The result index entry of a committed job.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ResultEntry {
    /// Region.
    pub region: u64,
    /// Realisation.
    pub realisation: u8,
    /// Attempt that produced the rows.
    pub attempt: u32,
    /// Lease epoch of the upload.
    pub epoch: u64,
    /// Rows.
    pub rows: u64,
    /// Row digest.
    pub digest: u32,
    /// Row file name, relative to the rows directory.
    pub file: String,
    /// Commit time, Unix ms.
    pub committed_ms: i64,
}

impl ResultEntry {
    /// The job's key.
    pub fn key(&self) -> JobKey {
        JobKey {
            region: self.region,
            realisation: self.realisation,
        }
    }
}

/// Persistent state.
///
/// # Durability
/// [`init`](Self::init) and [`commit`](Self::commit) are atomic and durable when they return.
/// [`put_jobs`](Self::put_jobs) is atomic per record but may be lost in a crash until the next
/// [`flush`](Self::flush) (a lost lease update only causes a harmless re-run).
pub trait JobStore: Send + Sync + 'static {
    /// The stored campaign, if the state has been initialised.
    fn campaign(&self) -> Result<Option<StoredCampaign>, StoreError>;
    /// Initialises an empty state with the campaign and its job table (atomic, durable).
    fn init(&self, campaign: &StoredCampaign, jobs: &[JobRecord]) -> Result<(), StoreError>;
    /// All job records in key order.
    fn jobs(&self) -> Result<Vec<JobRecord>, StoreError>;
    /// Inserts or replaces job records.
    fn put_jobs(&self, records: &[JobRecord]) -> Result<(), StoreError>;
    /// Atomically marks a job done and indexes its result (durable on return).
    fn commit(&self, record: &JobRecord, result: &ResultEntry) -> Result<(), StoreError>;
    /// As [`commit`](Self::commit), atomic, but durable only after the next
    /// [`flush`](Self::flush): a group commit makes several and flushes once. The default is
    /// `commit` itself (durable at once).
    fn commit_unflushed(&self, record: &JobRecord, result: &ResultEntry) -> Result<(), StoreError> {
        self.commit(record, result)
    }
    /// Atomically replaces a committed job's record and removes its result entry (its row
    /// file was found missing or corrupt and the job runs again); durable on return.
    fn uncommit(&self, record: &JobRecord) -> Result<(), StoreError>;
    /// The result index in key order.
    fn results(&self) -> Result<Vec<ResultEntry>, StoreError>;
    /// Makes every earlier write durable.
    fn flush(&self) -> Result<(), StoreError>;
    /// A small durable write that changes no job (the storage-fault probe: does a write
    /// succeed again?). The default flushes.
    fn probe(&self) -> Result<(), StoreError> {
        self.flush()
    }
    /// Removes everything (before a rebuild).
    fn clear(&self) -> Result<(), StoreError>;
}

/// Current value encoding version.
pub const VALUE_VERSION: u8 = 1;

/// Encodes a value: `[version u8][JSON][CRC-32 of version+JSON, LE]`.
pub fn encode_value<T: Serialize>(v: &T) -> Vec<u8> {
    let mut out = vec![VALUE_VERSION];
    serde_json::to_writer(&mut out, v).expect("plain data serialises");
    let crc = crc32fast::hash(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

/// Decodes a value written by [`encode_value`], checking its CRC and version.
pub fn decode_value<T: for<'de> Deserialize<'de>>(
    keyspace: &'static str,
    key: &[u8],
    bytes: &[u8],
) -> Result<T, StoreError> {
    let corrupt = |reason: String| StoreError::Corrupt {
        keyspace,
        key: hex(key),
        reason,
    };
    if bytes.len() < 5 {
        return Err(corrupt(format!("{} bytes", bytes.len())));
    }
    let (body, crc) = bytes.split_at(bytes.len() - 4);
    let crc = u32::from_le_bytes(crc.try_into().expect("4 bytes"));
    if crc32fast::hash(body) != crc {
        return Err(corrupt("CRC mismatch".into()));
    }
    if body[0] != VALUE_VERSION {
        return Err(corrupt(format!("value version {}", body[0])));
    }
    serde_json::from_slice(&body[1..]).map_err(|e| corrupt(e.to_string()))
}

/// The big-endian key of a job: region (8 bytes) then realisation.
pub fn job_key_bytes(k: JobKey) -> [u8; 9] {
    let mut b = [0u8; 9];
    b[..8].copy_from_slice(&k.region.to_be_bytes());
    b[8] = k.realisation;
    b
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

#[cfg(test)]
pub(crate) mod contract {
    //! The contract every [`JobStore`] satisfies.
    use super::*;
    use crate::book::JobState;

    fn rec(r: u64, s: u8) -> JobRecord {
        JobRecord::new(JobKey {
            region: r,
            realisation: s,
        })
    }

    fn campaign() -> StoredCampaign {
        StoredCampaign {
            name: "c".into(),
            toml: "name = \"c\"".into(),
            fingerprint: 7,
            created_ms: 5,
        }
    }

    /// Runs the contract on a fresh, empty store.
    pub fn run(store: &dyn JobStore) {
        assert_eq!(store.campaign().unwrap(), None);
        assert!(store.jobs().unwrap().is_empty());
        // Keys sort numerically (big-endian), not by insertion.
        let jobs = vec![rec(300, 1), rec(2, 0), rec(300, 0), rec(1 << 40, 3)];
        store.init(&campaign(), &jobs).unwrap();
        assert_eq!(store.campaign().unwrap(), Some(campaign()));
        let got = store.jobs().unwrap();
        let keys: Vec<_> = got.iter().map(|r| (r.region, r.realisation)).collect();
        assert_eq!(keys, vec![(2, 0), (300, 0), (300, 1), (1 << 40, 3)]);

        let mut leased = rec(300, 0);
        leased.state = JobState::Leased;
        leased.epoch = 3;
        leased.worker = Some("w".into());
        leased.deadline_ms = 1_000;
        store.put_jobs(&[leased.clone()]).unwrap();
        store.flush().unwrap();
        assert_eq!(store.jobs().unwrap()[1], leased);

        let mut done = leased.clone();
        done.state = JobState::Done;
        done.rows = 30;
        let res = ResultEntry {
            region: 300,
            realisation: 0,
            attempt: 1,
            epoch: 3,
            rows: 30,
            digest: 0xdead_beef,
            file: "job-0000300-0.rows".into(),
            committed_ms: 9,
        };
        store.commit(&done, &res).unwrap();
        assert_eq!(store.jobs().unwrap()[1], done);
        assert_eq!(store.results().unwrap(), vec![res.clone()]);
        // Re-committing the same entry is idempotent.
        store.commit(&done, &res).unwrap();
        assert_eq!(store.results().unwrap().len(), 1);
        assert_eq!(store.jobs().unwrap().len(), 4);
        // Uncommitting removes the result entry and replaces the record.
        let mut again = done.clone();
        again.state = JobState::Pending;
        again.rows = 0;
        store.uncommit(&again).unwrap();
        assert!(store.results().unwrap().is_empty());
        assert_eq!(store.jobs().unwrap()[1], again);
        store.commit(&done, &res).unwrap();
        assert_eq!(store.results().unwrap(), vec![res.clone()]);

        store.clear().unwrap();
        assert_eq!(store.campaign().unwrap(), None);
        assert!(store.jobs().unwrap().is_empty());
        assert!(store.results().unwrap().is_empty());
    }

    #[test]
    fn value_encoding_detects_corruption() {
        let r = rec(1, 2);
        let mut b = encode_value(&r);
        let back: JobRecord = decode_value("jobs", b"k", &b).unwrap();
        assert_eq!(back, r);
        b[3] ^= 0x01;
        assert!(matches!(
            decode_value::<JobRecord>("jobs", b"k", &b),
            Err(StoreError::Corrupt { .. })
        ));
        assert!(decode_value::<JobRecord>("jobs", b"k", &[1, 2]).is_err());
        let mut v2 = encode_value(&r);
        v2[0] = 2;
        let n = v2.len();
        let crc = crc32fast::hash(&v2[..n - 4]);
        v2[n - 4..].copy_from_slice(&crc.to_le_bytes());
        let e = decode_value::<JobRecord>("jobs", b"k", &v2).unwrap_err();
        assert!(e.to_string().contains("version"), "{e}");
    }

    #[test]
    fn memory_store_contract() {
        run(&MemoryStore::new());
    }
}
