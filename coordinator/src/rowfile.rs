//! Row files: one immutable binary file per committed job, in `<out>/rows/`.
//!
//! # Format (version 1, little-endian)
//! A 64-byte header, then `count` fixed-size records of [`ROW_BYTES`] bytes each, the
//! canonical row encoding of [`shearfarm_proto::digest`], in upload order.
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 8 | magic `SHFMROWS` |
//! | 8 | 2 | format version (1) |
//! | 10 | 2 | record size (634) |
//! | 12 | 1 | realisation |
//! | 13 | 3 | reserved (0) |
//! | 16 | 8 | region |
//! | 24 | 4 | attempt |
//! | 28 | 4 | row digest (CRC-32 of the records) |
//! | 32 | 8 | lease epoch |
//! | 40 | 8 | count |
//! | 48 | 8 | campaign seed |
//! | 56 | 4 | reserved (0) |
//! | 60 | 4 | CRC-32 of bytes 0..60 |
//!
//! A file is written under a temporary name, fsynced, renamed to `job-<region>-<r>.rows`, and
//! the directory fsynced; a reader checks the magic, version, header CRC, length and digest, so
//! a torn or altered file is reported, never half-read.

use crate::error::RowFileError;
use shearfarm::row::ShapeRow;
use shearfarm_proto::JobKey;
use shearfarm_proto::digest::{ROW_BYTES, RowDigest, decode_row, encode_row};
use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Magic bytes at the start of every row file.
pub const MAGIC: &[u8; 8] = b"SHFMROWS";
/// Current format version.
pub const VERSION: u16 = 1;
/// Header size, bytes.
pub const HEADER_BYTES: usize = 64;

/// The header of a row file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RowFileHeader {
    /// The job.
    pub key: JobKey,
    /// Attempt that produced the rows.
    pub attempt: u32,
    /// Lease epoch of the upload.
    pub epoch: u64,
    /// Rows in the file.
    pub count: u64,
    /// Row digest.
    pub digest: u32,
    /// Campaign seed.
    pub campaign_seed: u64,
}

impl RowFileHeader {
    fn encode(&self) -> [u8; HEADER_BYTES] {
        let mut h = [0u8; HEADER_BYTES];
        h[0..8].copy_from_slice(MAGIC);
        h[8..10].copy_from_slice(&VERSION.to_le_bytes());
        h[10..12].copy_from_slice(&(ROW_BYTES as u16).to_le_bytes());
        h[12] = self.key.realisation;
        h[16..24].copy_from_slice(&self.key.region.to_le_bytes());
        h[24..28].copy_from_slice(&self.attempt.to_le_bytes());
        h[28..32].copy_from_slice(&self.digest.to_le_bytes());
        h[32..40].copy_from_slice(&self.epoch.to_le_bytes());
        h[40..48].copy_from_slice(&self.count.to_le_bytes());
        h[48..56].copy_from_slice(&self.campaign_seed.to_le_bytes());
        let crc = crc32fast::hash(&h[0..60]);
        h[60..64].copy_from_slice(&crc.to_le_bytes());
        h
    }

    fn decode(h: &[u8; HEADER_BYTES]) -> Result<Self, String> {
        if &h[0..8] != MAGIC {
            return Err("bad magic (not a shearfarm row file)".into());
        }
        let crc = u32::from_le_bytes(h[60..64].try_into().expect("4 bytes"));
        if crc32fast::hash(&h[0..60]) != crc {
            return Err("header CRC mismatch".into());
        }
        let version = u16::from_le_bytes([h[8], h[9]]);
        if version != VERSION {
            return Err(format!("unsupported format version {version}"));
        }
        let rb = u16::from_le_bytes([h[10], h[11]]) as usize;
        if rb != ROW_BYTES {
            return Err(format!("record size {rb}, expected {ROW_BYTES}"));
        }
        let u64_at = |o: usize| u64::from_le_bytes(h[o..o + 8].try_into().expect("8 bytes"));
        let u32_at = |o: usize| u32::from_le_bytes(h[o..o + 4].try_into().expect("4 bytes"));
        Ok(RowFileHeader {
            key: JobKey {
                region: u64_at(16),
                realisation: h[12],
            },
            attempt: u32_at(24),
            digest: u32_at(28),
            epoch: u64_at(32),
            count: u64_at(40),
            campaign_seed: u64_at(48),
        })
    }
}

/// The final file name of a job's rows.
pub fn file_name(key: JobKey) -> String {
    format!("job-{:07}-{}.rows", key.region, key.realisation)
}

/// The final path of a job's rows.
pub fn path_for(rows_dir: &Path, key: JobKey) -> PathBuf {
    rows_dir.join(file_name(key))
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> RowFileError + '_ {
    move |source| RowFileError::Io {
        path: path.to_owned(),
        source,
    }
}

static TMP_SEQ: AtomicU64 = AtomicU64::new(0);

/// Streams rows into a temporary file; [`finish`](Self::finish) makes it durable and visible.
/// Dropped unfinished, the temporary file is removed.
pub struct RowFileWriter {
    tmp: PathBuf,
    dest: PathBuf,
    dir: PathBuf,
    out: Option<BufWriter<File>>,
    header: RowFileHeader,
    digest: RowDigest,
}

impl RowFileWriter {
    /// Creates `<rows_dir>/.tmp-…` for the job (the directory is created if missing).
    pub fn create(
        rows_dir: &Path,
        key: JobKey,
        attempt: u32,
        epoch: u64,
        campaign_seed: u64,
    ) -> Result<Self, RowFileError> {
        std::fs::create_dir_all(rows_dir).map_err(io(rows_dir))?;
        let seq = TMP_SEQ.fetch_add(1, Ordering::Relaxed);
        let tmp = rows_dir.join(format!(
            ".tmp-{}-e{epoch}-{}-{seq}",
            file_name(key),
            std::process::id()
        ));
        let f = File::create(&tmp).map_err(io(&tmp))?;
        let mut out = BufWriter::with_capacity(1 << 20, f);
        let header = RowFileHeader {
            key,
            attempt,
            epoch,
            count: 0,
            digest: 0,
            campaign_seed,
        };
        out.write_all(&[0u8; HEADER_BYTES]).map_err(io(&tmp))?;
        Ok(RowFileWriter {
            tmp,
            dest: path_for(rows_dir, key),
            dir: rows_dir.to_owned(),
            out: Some(out),
            header,
            digest: RowDigest::new(),
        })
    }

    /// Appends one row.
    pub fn push(&mut self, row: &ShapeRow) -> Result<(), RowFileError> {
        let mut buf = [0u8; ROW_BYTES];
        encode_row(row, &mut buf);
        self.digest.update_encoded(&buf);
        let out = self.out.as_mut().expect("writer open until finish");
        out.write_all(&buf).map_err(io(&self.tmp))
    }

    /// Rows written so far.
    pub fn count(&self) -> u64 {
        self.digest.count()
    }

    /// Digest of the rows written so far.
    pub fn digest(&self) -> u32 {
        self.digest.finish()
    }

    /// Writes the header, fsyncs, renames to the final name (replacing a file left by an
    /// earlier commit that did not reach the state database) and fsyncs the directory.
    pub fn finish(mut self) -> Result<(RowFileHeader, PathBuf), RowFileError> {
        self.header.count = self.digest.count();
        self.header.digest = self.digest.finish();
        let out = self.out.take().expect("open");
        let tmp = self.tmp.clone();
        let mut f = out.into_inner().map_err(|e| RowFileError::Io {
            path: tmp.clone(),
            source: e.into_error(),
        })?;
        f.seek(SeekFrom::Start(0)).map_err(io(&tmp))?;
        f.write_all(&self.header.encode()).map_err(io(&tmp))?;
        f.sync_all().map_err(io(&tmp))?;
        drop(f);
        std::fs::rename(&tmp, &self.dest).map_err(io(&self.dest))?;
        sync_dir(&self.dir)?;
        Ok((self.header, self.dest.clone()))
    }
}

impl Drop for RowFileWriter {
    fn drop(&mut self) {
        if self.out.is_some() {
            self.out = None;
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// fsyncs a directory so a rename in it is durable.
pub fn sync_dir(dir: &Path) -> Result<(), RowFileError> {
    File::open(dir).and_then(|d| d.sync_all()).map_err(io(dir))
}

/// Reads and checks a header (magic, version, CRC, file length).
pub fn read_header(path: &Path) -> Result<RowFileHeader, RowFileError> {
    let mut f = File::open(path).map_err(io(path))?;
    let len = f.metadata().map_err(io(path))?.len();
    check_header(path, &mut f, len)
}

fn check_header(path: &Path, f: &mut impl Read, len: u64) -> Result<RowFileHeader, RowFileError> {
    let corrupt = |reason: String| RowFileError::Corrupt {
        path: path.to_owned(),
        reason,
    };
    if len < HEADER_BYTES as u64 {
        return Err(corrupt(format!("{len} bytes, shorter than the header")));
    }
    let mut h = [0u8; HEADER_BYTES];
    f.read_exact(&mut h).map_err(io(path))?;
    let header = RowFileHeader::decode(&h).map_err(corrupt)?;
    let expect = HEADER_BYTES as u64 + header.count * ROW_BYTES as u64;
    if len != expect {
        return Err(corrupt(format!(
            "{len} bytes, header says {} rows = {expect} bytes",
            header.count
        )));
    }
    Ok(header)
}

/// Reads a whole file, calling `f` on each row in order, and checks the digest at the end.
/// Memory use is constant (one buffered record at a time).
///
/// # Errors
/// [`RowFileError::Corrupt`] on any check failure (after `f` has seen the rows read so far:
/// callers that fold rows must verify first with [`verify`] or discard on error).
pub fn for_each_row(
    path: &Path,
    mut f: impl FnMut(ShapeRow),
) -> Result<RowFileHeader, RowFileError> {
    let file = File::open(path).map_err(io(path))?;
    let len = file.metadata().map_err(io(path))?.len();
    let mut r = BufReader::with_capacity(1 << 20, file);
    let header = check_header(path, &mut r, len)?;
    let mut d = RowDigest::new();
    let mut buf = [0u8; ROW_BYTES];
    for i in 0..header.count {
        r.read_exact(&mut buf).map_err(io(path))?;
        d.update_encoded(&buf);
        let row = decode_row(&buf).ok_or_else(|| RowFileError::Corrupt {
            path: path.to_owned(),
            reason: format!("row {i} does not decode"),
        })?;
        f(row);
    }
    if d.finish() != header.digest {
        return Err(RowFileError::Corrupt {
            path: path.to_owned(),
            reason: format!(
                "digest {:08x} of the rows, header says {:08x}",
                d.finish(),
                header.digest
            ),
        });
    }
    Ok(header)
}

/// Fully checks a file (header and digest) without keeping rows.
pub fn verify(path: &Path) -> Result<RowFileHeader, RowFileError> {
    for_each_row(path, |_| {})
}

/// Reads all rows of a (small) file into memory, checked.
pub fn read_all(path: &Path) -> Result<(RowFileHeader, Vec<ShapeRow>), RowFileError> {
    let mut rows = Vec::new();
    let h = for_each_row(path, |r| rows.push(r))?;
    Ok((h, rows))
}

/// Final row files (not temporaries) in a directory, sorted by name; empty if it does not exist.
pub fn list(rows_dir: &Path) -> Result<Vec<PathBuf>, RowFileError> {
    let rd = match std::fs::read_dir(rows_dir) {
        Ok(rd) => rd,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => {
            return Err(RowFileError::Io {
                path: rows_dir.to_owned(),
                source: e,
            });
        }
    };
    let mut out = Vec::new();
    for ent in rd {
        let ent = ent.map_err(io(rows_dir))?;
        let name = ent.file_name();
        let name = name.to_string_lossy();
        if name.starts_with("job-") && name.ends_with(".rows") {
            out.push(ent.path());
        }
    }
    out.sort();
    Ok(out)
}

/// Removes leftover temporary files (from uploads interrupted by a crash).
pub fn remove_temporaries(rows_dir: &Path) -> usize {
    let Ok(rd) = std::fs::read_dir(rows_dir) else {
        return 0;
    };
    let mut n = 0;
    for ent in rd.flatten() {
        if ent.file_name().to_string_lossy().starts_with(".tmp-")
            && std::fs::remove_file(ent.path()).is_ok()
        {
            n += 1;
        }
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;
    use shearfarm_proto::digest::digest_rows;
    use shearfarm_proto::testing::sample_row;

    fn write(dir: &Path, n: u32) -> (RowFileHeader, PathBuf, Vec<ShapeRow>) {
        let key = JobKey {
            region: 1234,
            realisation: 2,
        };
        let rows: Vec<ShapeRow> = (0..n).map(|i| sample_row(1234, 2, i, 0)).collect();
        let mut w = RowFileWriter::create(dir, key, 3, 7, 99).unwrap();
        for r in &rows {
            w.push(r).unwrap();
        }
        assert_eq!(w.count(), n as u64);
        let (h, p) = w.finish().unwrap();
        (h, p, rows)
    }

    #[test]
    fn round_trip() {
        let d = tempfile::tempdir().unwrap();
        let (h, p, rows) = write(d.path(), 25);
        assert_eq!(p, d.path().join("job-0001234-2.rows"));
        assert_eq!(
            h,
            RowFileHeader {
                key: JobKey {
                    region: 1234,
                    realisation: 2
                },
                attempt: 3,
                epoch: 7,
                count: 25,
                digest: digest_rows(&rows),
                campaign_seed: 99
            }
        );
        assert_eq!(std::fs::metadata(&p).unwrap().len(), 64 + 25 * 634);
        let (h2, back) = read_all(&p).unwrap();
        assert_eq!(h2, h);
        assert_eq!(back, rows);
        assert_eq!(read_header(&p).unwrap(), h);
        assert_eq!(list(d.path()).unwrap(), vec![p]);
        // No temporaries left behind.
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 1);
    }

    #[test]
    fn empty_file_is_valid() {
        let d = tempfile::tempdir().unwrap();
        let (h, p, _) = write(d.path(), 0);
        assert_eq!((h.count, h.digest), (0, 0));
        assert!(read_all(&p).unwrap().1.is_empty());
    }

    #[test]
    fn dropped_writer_leaves_nothing() {
        let d = tempfile::tempdir().unwrap();
        let mut w = RowFileWriter::create(
            d.path(),
            JobKey {
                region: 1,
                realisation: 0,
            },
            1,
            1,
            1,
        )
        .unwrap();
        w.push(&sample_row(1, 0, 0, 0)).unwrap();
        drop(w);
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 0);
    }

    fn corrupt_err(p: &Path) -> String {
        match verify(p) {
            Err(RowFileError::Corrupt { reason, .. }) => reason,
            other => panic!("expected corruption, got {other:?}"),
        }
    }

    #[test]
    fn corruption_is_detected() {
        let d = tempfile::tempdir().unwrap();
        let (_, p, _) = write(d.path(), 5);
        let good = std::fs::read(&p).unwrap();
        // A flipped bit in a record: digest mismatch.
        let mut b = good.clone();
        b[64 + 2 * 634 + 100] ^= 0x10;
        std::fs::write(&p, &b).unwrap();
        assert!(corrupt_err(&p).contains("digest"));
        // A flipped bit in the header: CRC mismatch.
        let mut b = good.clone();
        b[20] ^= 1;
        std::fs::write(&p, &b).unwrap();
        assert!(corrupt_err(&p).contains("CRC"));
        // Truncated: length mismatch.
        std::fs::write(&p, &good[..good.len() - 1]).unwrap();
        assert!(corrupt_err(&p).contains("bytes"));
        // Not a row file.
        std::fs::write(&p, vec![0u8; 100]).unwrap();
        assert!(corrupt_err(&p).contains("magic"));
        std::fs::write(&p, b"x").unwrap();
        assert!(corrupt_err(&p).contains("shorter"));
    }
}
