use super::*;
use crate::digest::digest_rows;
use crate::testing::sample_row;

const KEY: JobKey = JobKey {
    region: 1234,
    realisation: 2,
};

fn write(dir: &Path, n: u32) -> (RowFileHeader, PathBuf, Vec<ShapeRow>) {
    let rows: Vec<ShapeRow> = (0..n).map(|i| sample_row(1234, 2, i, 0)).collect();
    let mut w = RowFileWriter::create(dir, KEY, 3, 7, 99).unwrap();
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
            key: KEY,
            attempt: 3,
            epoch: 7,
            count: 25,
            digest: digest_rows(&rows),
            campaign_seed: 99,
            version: 2,
            spec_schema: SPEC_SCHEMA,
            build: BuildId::new(BUILD),
        }
    );
    assert_eq!(h.build.as_str(), BUILD);
    assert_eq!(
        std::fs::metadata(&p).unwrap().len(),
        (64 + BUILD.len() + 4 + 25 * 634) as u64
    );
    let (h2, back) = read_all(&p).unwrap();
    assert_eq!(h2, h);
    assert_eq!(back, rows);
    assert_eq!(read_header(&p).unwrap(), h);
    assert_eq!(list(d.path()).unwrap(), vec![p]);
    // No temporaries left behind.
    assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 1);
}

#[test]
fn explicit_provenance_and_long_builds() {
    let d = tempfile::tempdir().unwrap();
    let long = "é".repeat(200); // 400 bytes: cut at a character boundary to ≤ 255
    let w = RowFileWriter::create_with(
        d.path(),
        KEY,
        Provenance {
            attempt: 0,
            epoch: 0,
            campaign_seed: 5,
            build: &long,
            spec_schema: 77,
        },
    )
    .unwrap();
    let (h, p) = w.finish().unwrap();
    let back = verify(&p).unwrap();
    assert_eq!(back, h);
    assert_eq!(back.spec_schema, 77);
    assert_eq!(back.build.as_str(), "é".repeat(127));
    assert_eq!((back.attempt, back.epoch, back.count), (0, 0, 0));
}

#[test]
fn version_1_files_are_still_read() {
    let d = tempfile::tempdir().unwrap();
    let rows: Vec<ShapeRow> = (0..4).map(|i| sample_row(1234, 2, i, 0)).collect();
    let h = RowFileHeader {
        key: KEY,
        attempt: 1,
        epoch: 2,
        count: 4,
        digest: digest_rows(&rows),
        campaign_seed: 9,
        version: 1,
        spec_schema: 0,
        build: BuildId::new(""),
    };
    let mut bytes = h.encode();
    assert_eq!(bytes.len(), 64);
    for r in &rows {
        let mut b = [0u8; ROW_BYTES];
        encode_row(r, &mut b);
        bytes.extend_from_slice(&b);
    }
    let p = path_for(d.path(), KEY);
    std::fs::write(&p, &bytes).unwrap();
    let (back, got) = read_all(&p).unwrap();
    assert_eq!(back, h);
    assert!(back.build.is_empty());
    assert_eq!(got, rows);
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
    let key = JobKey {
        region: 1,
        realisation: 0,
    };
    let mut w = RowFileWriter::create(d.path(), key, 1, 1, 1).unwrap();
    w.push(&sample_row(1, 0, 0, 0)).unwrap();
    drop(w);
    assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 0);
}

#[test]
fn temporaries_of_one_job() {
    let d = tempfile::tempdir().unwrap();
    let other = JobKey {
        region: 1,
        realisation: 0,
    };
    // Writers "killed" mid-write: the temporaries stay (forget skips Drop's cleanup).
    for k in [KEY, other] {
        let mut w = RowFileWriter::create(d.path(), k, 0, 0, 1).unwrap();
        w.push(&sample_row(k.region, k.realisation, 0, 0)).unwrap();
        std::mem::forget(w);
    }
    assert!(list(d.path()).unwrap().is_empty());
    assert_eq!(list_temporaries(d.path()).len(), 2);
    assert_eq!(remove_temporaries_of(d.path(), KEY), 1);
    assert_eq!(list_temporaries(d.path()).len(), 1);
    assert_eq!(remove_temporaries(d.path()), 1);
}

#[test]
fn names_parse_back_to_keys() {
    assert_eq!(key_of_name("job-0001234-2.rows"), Some(KEY));
    assert_eq!(key_of_name(&file_name(KEY)), Some(KEY));
    assert_eq!(key_of_name("job-1234-2.rows"), None);
    assert_eq!(key_of_name("job-0001234-x.rows"), None);
    assert_eq!(key_of_name(".tmp-job-0001234-2.rows-e0"), None);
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
    let (h, p, _) = write(d.path(), 5);
    let hl = h.encoded_len();
    let good = std::fs::read(&p).unwrap();
    // A flipped bit in a record: digest mismatch.
    let mut b = good.clone();
    b[hl + 2 * 634 + 100] ^= 0x10;
    std::fs::write(&p, &b).unwrap();
    assert!(corrupt_err(&p).contains("digest"));
    // A flipped bit in the fixed header, or in the build string: CRC mismatch.
    for at in [20, 65] {
        let mut b = good.clone();
        b[at] ^= 1;
        std::fs::write(&p, &b).unwrap();
        assert!(corrupt_err(&p).contains("CRC"), "byte {at}");
    }
    // Truncated: length mismatch.
    std::fs::write(&p, &good[..good.len() - 1]).unwrap();
    assert!(corrupt_err(&p).contains("bytes"));
    // Cut inside the header.
    std::fs::write(&p, &good[..66]).unwrap();
    assert!(corrupt_err(&p).contains("shorter"));
    // Not a row file.
    std::fs::write(&p, vec![0u8; 100]).unwrap();
    assert!(corrupt_err(&p).contains("magic"));
    std::fs::write(&p, b"x").unwrap();
    assert!(corrupt_err(&p).contains("shorter"));
}
