//! Row files: one immutable binary file per committed job, in `<out>/rows/`, written by the
//! coordinator from an upload (coordinator mode) or by `shearfarm-worker run-job` (batch mode).
//! Both write and read the same format through this module.
//!
//! # Format (little-endian)
//! A header, then `count` fixed-size records of [`ROW_BYTES`] bytes each, the canonical row
//! encoding of [`crate::digest`], in write order.
//!
//! Version 2 (written now) has a variable-size header of `68 + L` bytes:
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 8 | magic `SHFMROWS` |
//! | 8 | 2 | format version (2) |
//! | 10 | 2 | record size (634) |
//! | 12 | 1 | realisation |
//! | 13 | 3 | reserved (0) |
//! | 16 | 8 | region |
//! | 24 | 4 | attempt (0 in batch mode: no lease) |
//! | 28 | 4 | row digest (CRC-32 of the records) |
//! | 32 | 8 | lease epoch (0 in batch mode) |
//! | 40 | 8 | count |
//! | 48 | 8 | campaign seed |
//! | 56 | 4 | job-spec schema ([`crate::build_info::SPEC_SCHEMA`] of the build that made the rows) |
//! | 60 | 2 | L: length of the build string, ≤ [`MAX_BUILD_BYTES`] |
//! | 62 | 2 | reserved (0) |
//! | 64 | L | build ([`crate::build_info::BUILD`] of the process that computed the rows), UTF-8 |
//! | 64 + L | 4 | CRC-32 of bytes 0..64 + L |
//!
//! Version 1 (still read) has a 64-byte header: bytes 0..56 as above, 56..60 reserved, and the
//! CRC-32 of bytes 0..60 at 60..64; it carries no build and no schema
//! ([`RowFileHeader::build`] is empty, [`RowFileHeader::spec_schema`] 0).
//!
//! A file is written under a temporary name (`.tmp-…`, never listed by [`list`]), fsynced,
//! renamed to `job-<region>-<r>.rows`, and the directory fsynced; a reader checks the magic,
//! version, header CRC, length and digest, so a torn or altered file is reported, never
//! half-read.

use crate::JobKey;
use crate::build_info::{BUILD, SPEC_SCHEMA};
use crate::digest::{ROW_BYTES, RowDigest, decode_row, encode_row};
use shearfarm::row::ShapeRow;
use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Errors of reading or writing row files.
#[derive(Debug, thiserror::Error)]
pub enum RowFileError {
    /// I/O failure.
    #[error("row file {path}: {source}")]
    Io {
        /// Path.
        path: PathBuf,
        /// Cause.
        #[source]
        source: std::io::Error,
    },
    /// The file is not a valid row file.
    #[error("row file {path} is corrupt: {reason}")]
    Corrupt {
        /// Path.
        path: PathBuf,
        /// What failed.
        reason: String,
    },
}

/// Magic bytes at the start of every row file.
pub const MAGIC: &[u8; 8] = b"SHFMROWS";
/// Format version written.
pub const VERSION: u16 = 2;
/// Size of the fixed part of the header (all of it in version 1), bytes.
pub const HEADER_BYTES: usize = 64;
/// Longest build string a header holds, bytes (a longer one is cut at a character boundary).
pub const MAX_BUILD_BYTES: usize = 255;

/// The build that computed a file's rows: a short UTF-8 string kept inline so that
/// [`RowFileHeader`] stays `Copy`. Empty for version-1 files.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct BuildId {
    len: u8,
    bytes: [u8; MAX_BUILD_BYTES],
}

impl BuildId {
    /// `s`, cut to at most [`MAX_BUILD_BYTES`] bytes at a character boundary.
    pub fn new(s: &str) -> Self {
        let mut end = s.len().min(MAX_BUILD_BYTES);
        while !s.is_char_boundary(end) {
            end -= 1;
        }
        let mut bytes = [0u8; MAX_BUILD_BYTES];
        bytes[..end].copy_from_slice(&s.as_bytes()[..end]);
        BuildId {
            len: end as u8,
            bytes,
        }
    }

    /// The build of this process ([`BUILD`]).
    pub fn this_process() -> Self {
        BuildId::new(BUILD)
    }

    /// The build string ("" when unknown, i.e. a version-1 file).
    pub fn as_str(&self) -> &str {
        // Constructed from a &str cut at a char boundary, or checked as UTF-8 when decoded.
        std::str::from_utf8(&self.bytes[..self.len as usize]).unwrap_or("")
    }

    /// Whether the build is unknown (a version-1 file).
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl std::fmt::Debug for BuildId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

impl std::fmt::Display for BuildId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The header of a row file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RowFileHeader {
    /// The job.
    pub key: JobKey,
    /// Attempt that produced the rows (0: batch mode, no lease).
    pub attempt: u32,
    /// Lease epoch of the upload (0: batch mode).
    pub epoch: u64,
    /// Rows in the file.
    pub count: u64,
    /// Row digest.
    pub digest: u32,
    /// Campaign seed.
    pub campaign_seed: u64,
    /// Format version the file was written in (1 or 2).
    pub version: u16,
    /// Job-spec schema of the build that made the rows (0: unknown, version 1).
    pub spec_schema: u32,
    /// Build that made the rows (empty: unknown, version 1).
    pub build: BuildId,
}

impl RowFileHeader {
    /// Encoded size of this header, bytes.
    pub fn encoded_len(&self) -> usize {
        if self.version == 1 {
            HEADER_BYTES
        } else {
            HEADER_BYTES + self.build.len as usize + 4
        }
    }

    fn encode(&self) -> Vec<u8> {
        let mut h = vec![0u8; HEADER_BYTES];
        h[0..8].copy_from_slice(MAGIC);
        h[8..10].copy_from_slice(&self.version.to_le_bytes());
        h[10..12].copy_from_slice(&(ROW_BYTES as u16).to_le_bytes());
        h[12] = self.key.realisation;
        h[16..24].copy_from_slice(&self.key.region.to_le_bytes());
        h[24..28].copy_from_slice(&self.attempt.to_le_bytes());
        h[28..32].copy_from_slice(&self.digest.to_le_bytes());
        h[32..40].copy_from_slice(&self.epoch.to_le_bytes());
        h[40..48].copy_from_slice(&self.count.to_le_bytes());
        h[48..56].copy_from_slice(&self.campaign_seed.to_le_bytes());
        if self.version == 1 {
            let crc = crc32fast::hash(&h[0..60]);
            h[60..64].copy_from_slice(&crc.to_le_bytes());
            return h;
        }
        h[56..60].copy_from_slice(&self.spec_schema.to_le_bytes());
        h[60..62].copy_from_slice(&(self.build.len as u16).to_le_bytes());
        h.extend_from_slice(self.build.as_str().as_bytes());
        let crc = crc32fast::hash(&h);
        h.extend_from_slice(&crc.to_le_bytes());
        h
    }

    /// Decodes a header from `r`, positioned at the start of the file.
    fn decode(r: &mut impl Read) -> Result<Self, HeaderProblem> {
        let mut h = [0u8; HEADER_BYTES];
        r.read_exact(&mut h).map_err(HeaderProblem::Io)?;
        let bad = |s: String| Err(HeaderProblem::Corrupt(s));
        if &h[0..8] != MAGIC {
            return bad("bad magic (not a shearfarm row file)".into());
        }
        let version = u16::from_le_bytes([h[8], h[9]]);
        let u64_at = |o: usize| u64::from_le_bytes(h[o..o + 8].try_into().expect("8 bytes"));
        let u32_at = |o: usize| u32::from_le_bytes(h[o..o + 4].try_into().expect("4 bytes"));
        let (spec_schema, build) = match version {
            1 => {
                if crc32fast::hash(&h[0..60]) != u32_at(60) {
                    return bad("header CRC mismatch".into());
                }
                (0, BuildId::new(""))
            }
            2 => {
                let len = u16::from_le_bytes([h[60], h[61]]) as usize;
                if len > MAX_BUILD_BYTES {
                    return bad(format!(
                        "build string of {len} bytes in the header (at most {MAX_BUILD_BYTES})"
                    ));
                }
                let mut rest = vec![0u8; len + 4];
                r.read_exact(&mut rest).map_err(HeaderProblem::Io)?;
                let mut crc = crc32fast::Hasher::new();
                crc.update(&h);
                crc.update(&rest[..len]);
                let stored = u32::from_le_bytes(rest[len..].try_into().expect("4 bytes"));
                if crc.finalize() != stored {
                    return bad("header CRC mismatch".into());
                }
                let Ok(s) = std::str::from_utf8(&rest[..len]) else {
                    return bad("build string is not UTF-8".into());
                };
                (u32_at(56), BuildId::new(s))
            }
            v => return bad(format!("unsupported format version {v}")),
        };
        let rb = u16::from_le_bytes([h[10], h[11]]) as usize;
        if rb != ROW_BYTES {
            return bad(format!("record size {rb}, expected {ROW_BYTES}"));
        }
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
            version,
            spec_schema,
            build,
        })
    }
}

enum HeaderProblem {
    Io(std::io::Error),
    Corrupt(String),
}

/// The final file name of a job's rows.
pub fn file_name(key: JobKey) -> String {
    format!("job-{:07}-{}.rows", key.region, key.realisation)
}

/// The final path of a job's rows.
pub fn path_for(rows_dir: &Path, key: JobKey) -> PathBuf {
    rows_dir.join(file_name(key))
}

/// The job a final file name belongs to (`job-<region>-<r>.rows`), if it is one.
pub fn key_of_name(name: &str) -> Option<JobKey> {
    let stem = name.strip_prefix("job-")?.strip_suffix(".rows")?;
    let (region, r) = stem.rsplit_once('-')?;
    let key = JobKey {
        region: region.parse().ok()?,
        realisation: r.parse().ok()?,
    };
    (file_name(key) == name).then_some(key)
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> RowFileError + '_ {
    move |source| RowFileError::Io {
        path: path.to_owned(),
        source,
    }
}

static TMP_SEQ: AtomicU64 = AtomicU64::new(0);

/// Prefix of the temporary files of a job's rows.
fn tmp_prefix(key: JobKey) -> String {
    format!(".tmp-{}-", file_name(key))
}

/// Where a file's rows come from, for its header.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Provenance<'a> {
    /// Attempt (0 in batch mode).
    pub attempt: u32,
    /// Lease epoch (0 in batch mode).
    pub epoch: u64,
    /// Campaign seed.
    pub campaign_seed: u64,
    /// Build that computed the rows.
    pub build: &'a str,
    /// Job-spec schema of that build.
    pub spec_schema: u32,
}

/// Streams rows into a temporary file; [`finish`](Self::finish) makes it durable and visible.
/// Dropped unfinished, the temporary file is removed (a killed process leaves it behind, under
/// a `.tmp-` name that readers never list).
pub struct RowFileWriter {
    tmp: PathBuf,
    dest: PathBuf,
    dir: PathBuf,
    out: Option<BufWriter<File>>,
    header: RowFileHeader,
    digest: RowDigest,
}

impl RowFileWriter {
    /// Creates `<rows_dir>/.tmp-…` for the job (the directory is created if missing); the
    /// header names this process's build and schema ([`BUILD`], [`SPEC_SCHEMA`]).
    pub fn create(
        rows_dir: &Path,
        key: JobKey,
        attempt: u32,
        epoch: u64,
        campaign_seed: u64,
    ) -> Result<Self, RowFileError> {
        Self::create_with(
            rows_dir,
            key,
            Provenance {
                attempt,
                epoch,
                campaign_seed,
                build: BUILD,
                spec_schema: SPEC_SCHEMA,
            },
        )
    }

    /// [`create`](Self::create) with an explicit provenance (the build of the worker that
    /// computed the rows).
    pub fn create_with(
        rows_dir: &Path,
        key: JobKey,
        p: Provenance<'_>,
    ) -> Result<Self, RowFileError> {
        std::fs::create_dir_all(rows_dir).map_err(io(rows_dir))?;
        let seq = TMP_SEQ.fetch_add(1, Ordering::Relaxed);
        let tmp = rows_dir.join(format!(
            "{}e{}-{}-{seq}",
            tmp_prefix(key),
            p.epoch,
            std::process::id()
        ));
        let f = File::create(&tmp).map_err(io(&tmp))?;
        let mut out = BufWriter::with_capacity(1 << 20, f);
        let header = RowFileHeader {
            key,
            attempt: p.attempt,
            epoch: p.epoch,
            count: 0,
            digest: 0,
            campaign_seed: p.campaign_seed,
            version: VERSION,
            spec_schema: p.spec_schema,
            build: BuildId::new(p.build),
        };
        out.write_all(&vec![0u8; header.encoded_len()])
            .map_err(io(&tmp))?;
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

    /// The temporary file being written.
    pub fn tmp_path(&self) -> &Path {
        &self.tmp
    }

    /// Writes the header, fsyncs, renames to the final name (replacing a file left by an
    /// earlier commit, e.g. one that did not reach the state database) and fsyncs the
    /// directory.
    pub fn finish(self) -> Result<(RowFileHeader, PathBuf), RowFileError> {
        let dir = self.dir.clone();
        let out = self.finish_unsynced_dir()?;
        sync_dir(&dir)?;
        Ok(out)
    }

    /// [`finish`](Self::finish) without the directory fsync: the rename is durable only once
    /// the caller has called [`sync_dir`] on the directory, which a group commit does once for
    /// several files.
    pub fn finish_unsynced_dir(mut self) -> Result<(RowFileHeader, PathBuf), RowFileError> {
        self.header.count = self.digest.count();
        self.header.digest = self.digest.finish();
        let out = self.out.take().expect("open");
        let tmp = self.tmp.clone();
        let mut f = out.into_inner().map_err(|e| RowFileError::Io {
            path: tmp.clone(),
            source: e.into_error(),
        })?;
        let res = (|| {
            f.seek(SeekFrom::Start(0))?;
            f.write_all(&self.header.encode())?;
            f.sync_all()
        })();
        drop(f);
        if let Err(e) = res {
            let _ = std::fs::remove_file(&tmp);
            return Err(io(&tmp)(e));
        }
        if let Err(e) = std::fs::rename(&tmp, &self.dest) {
            let _ = std::fs::remove_file(&tmp);
            return Err(io(&self.dest)(e));
        }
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
    let f = File::open(path).map_err(io(path))?;
    let len = f.metadata().map_err(io(path))?.len();
    check_header(
        path,
        &mut BufReader::with_capacity(HEADER_BYTES + 512, f),
        len,
    )
}

fn check_header(path: &Path, f: &mut impl Read, len: u64) -> Result<RowFileHeader, RowFileError> {
    let corrupt = |reason: String| RowFileError::Corrupt {
        path: path.to_owned(),
        reason,
    };
    if len < HEADER_BYTES as u64 {
        return Err(corrupt(format!("{len} bytes, shorter than the header")));
    }
    let header = match RowFileHeader::decode(f) {
        Ok(h) => h,
        Err(HeaderProblem::Corrupt(s)) => return Err(corrupt(s)),
        Err(HeaderProblem::Io(e)) if e.kind() == std::io::ErrorKind::UnexpectedEof => {
            return Err(corrupt(format!("{len} bytes, shorter than the header")));
        }
        Err(HeaderProblem::Io(e)) => return Err(io(path)(e)),
    };
    let expect =
        (header.encoded_len() as u64).saturating_add(header.count.saturating_mul(ROW_BYTES as u64));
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

fn remove_matching(rows_dir: &Path, prefix: &str) -> usize {
    let Ok(rd) = std::fs::read_dir(rows_dir) else {
        return 0;
    };
    let mut n = 0;
    for ent in rd.flatten() {
        if ent.file_name().to_string_lossy().starts_with(prefix)
            && std::fs::remove_file(ent.path()).is_ok()
        {
            n += 1;
        }
    }
    n
}

/// Removes leftover temporary files (from uploads interrupted by a crash).
pub fn remove_temporaries(rows_dir: &Path) -> usize {
    remove_matching(rows_dir, ".tmp-")
}

/// Removes leftover temporary files of one job only (a killed earlier run of the same job).
pub fn remove_temporaries_of(rows_dir: &Path, key: JobKey) -> usize {
    remove_matching(rows_dir, &tmp_prefix(key))
}

/// Temporary files in a directory (sorted), e.g. to report them.
pub fn list_temporaries(rows_dir: &Path) -> Vec<PathBuf> {
    let Ok(rd) = std::fs::read_dir(rows_dir) else {
        return Vec::new();
    };
    let mut v: Vec<PathBuf> = rd
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(".tmp-"))
        .map(|e| e.path())
        .collect();
    v.sort();
    v
}

#[cfg(test)]
mod tests;
