//! Export from row files: merged and per-job FITS, CSV, variant filter, corrupt input.

use super::*;
use crate::rowfile::RowFileWriter;
use shearfarm_proto::JobKey;
use shearfarm_proto::testing::sample_row;

/// Writes `DIR/rows/` with `jobs` (region, realisation) × `n` objects × 2 variants, and a
/// campaign file; returns the rows in file (name) order.
pub(crate) fn fixture(dir: &Path, n: u32) -> Vec<ShapeRow> {
    let rows_dir = dir.join("rows");
    let mut all = Vec::new();
    for (region, r) in [(11u64, 0u8), (11, 1), (12, 0)] {
        let mut w = RowFileWriter::create(
            &rows_dir,
            JobKey {
                region,
                realisation: r,
            },
            1,
            1,
            5,
        )
        .unwrap();
        for o in 0..n {
            for v in 0..2 {
                let row = sample_row(region, r, o, v);
                w.push(&row).unwrap();
                all.push(row);
            }
        }
        w.finish().unwrap();
    }
    std::fs::write(
        dir.join("campaign.toml"),
        "name = \"exp\"\nseed = 5\n[[variants]]\nname = \"a\"\npreset = \"basic-0.02\"\n\
         [[variants]]\nname = \"b\"\npreset = \"basic-0.05\"\n",
    )
    .unwrap();
    all
}

fn args(dir: &Path) -> ExportArgs {
    ExportArgs {
        out: dir.to_owned(),
        format: Format::Fits,
        dest: None,
        per_job: None,
        variant: None,
        campaign: Some(dir.join("campaign.toml")),
    }
}

#[test]
fn merged_and_per_job_fits_round_trip() {
    let d = tempfile::tempdir().unwrap();
    let rows = fixture(d.path(), 7);
    let mut a = args(d.path());
    a.per_job = Some(d.path().join("per-job"));
    let r = export(&a).unwrap();
    assert_eq!((r.rows, r.jobs), (rows.len() as u64, 3));
    assert_eq!(r.dest, d.path().join("catalog.fits"));
    let back = shearfarm::catalog::read_catalog(&r.dest).unwrap();
    assert_eq!(back, rows);
    let one =
        shearfarm::catalog::read_catalog(&d.path().join("per-job/job-0000011-1.fits")).unwrap();
    assert_eq!(one.len(), 14);
    assert!(one.iter().all(|x| (x.region, x.realisation) == (11, 1)));
}

#[test]
fn variant_filter_and_unknown_variant() {
    let d = tempfile::tempdir().unwrap();
    let rows = fixture(d.path(), 4);
    let mut a = args(d.path());
    a.variant = Some("b".into());
    a.dest = Some(d.path().join("b.fits"));
    let r = export(&a).unwrap();
    let back = shearfarm::catalog::read_catalog(&r.dest).unwrap();
    let want: Vec<ShapeRow> = rows.into_iter().filter(|r| r.variant == 1).collect();
    assert_eq!(back, want);
    a.variant = Some("zzz".into());
    let e = export(&a).unwrap_err().to_string();
    assert!(e.contains("zzz") && e.contains("a, b"), "{e}");
}

#[test]
fn csv_has_the_same_values() {
    let d = tempfile::tempdir().unwrap();
    let rows = fixture(d.path(), 3);
    let mut a = args(d.path());
    a.format = Format::Csv;
    let r = export(&a).unwrap();
    let text = std::fs::read_to_string(&r.dest).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(header[0], "region");
    let gi = header.iter().position(|h| *h == "mcal_g_1m_1").unwrap();
    let oi = header.iter().position(|h| *h == "object").unwrap();
    let body: Vec<&str> = lines.collect();
    assert_eq!(body.len(), rows.len());
    for (l, row) in body.iter().zip(&rows) {
        let f: Vec<&str> = l.split(',').collect();
        assert_eq!(f.len(), header.len());
        assert_eq!(f[gi].parse::<f64>().unwrap(), row.mcal[2].g[1]);
        assert_eq!(f[oi].parse::<u32>().unwrap(), row.object);
    }
}

#[test]
fn corrupt_row_file_is_named_and_nothing_is_written() {
    let d = tempfile::tempdir().unwrap();
    fixture(d.path(), 3);
    let bad = d.path().join("rows/job-0000011-1.rows");
    let mut bytes = std::fs::read(&bad).unwrap();
    let n = bytes.len();
    bytes[n - 3] ^= 0xff;
    std::fs::write(&bad, bytes).unwrap();
    let e = format!("{:#}", export(&args(d.path())).unwrap_err());
    assert!(e.contains("job-0000011-1.rows"), "{e}");
    let left: Vec<_> = std::fs::read_dir(d.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        left.iter().all(|n| n == "rows" || n == "campaign.toml"),
        "{left:?}"
    );
}

#[test]
fn metadata_from_summary_json() {
    let d = tempfile::tempdir().unwrap();
    fixture(d.path(), 1);
    let s = crate::outputs::Summary {
        campaign: "from-summary".into(),
        seed: 5,
        variants: vec![
            crate::outputs::VariantReport {
                name: "a".into(),
                shear: 0.02,
                ..Default::default()
            },
            crate::outputs::VariantReport {
                name: "b".into(),
                shear: 0.05,
                ..Default::default()
            },
        ],
        ..Default::default()
    };
    std::fs::write(
        d.path().join("summary.json"),
        serde_json::to_string(&s).unwrap(),
    )
    .unwrap();
    let mut a = args(d.path());
    a.campaign = None;
    a.variant = Some("b".into());
    assert_eq!(export(&a).unwrap().rows, 3);
}

/// Defect 8 (issue 17): a row file in `rows/` that the commit log does not list (an orphan
/// left by a coordinator that died between the rename and its index transaction, or the file
/// of a job that ended Failed) is not exported; without a log every file is (old outputs).
#[test]
fn export_reads_only_the_files_the_commit_log_lists() {
    let d = tempfile::tempdir().unwrap();
    let rows = fixture(d.path(), 4);
    let rows_dir = d.path().join("rows");
    let all = export(&args(d.path())).unwrap();
    assert_eq!((all.rows, all.jobs), (rows.len() as u64, 3));
    // Only two of the three jobs are in the result index; the third file is an orphan.
    crate::rowfile::write_commit_log(
        &rows_dir,
        &[
            crate::rowfile::file_name(JobKey {
                region: 11,
                realisation: 0,
            }),
            crate::rowfile::file_name(JobKey {
                region: 12,
                realisation: 0,
            }),
        ],
    )
    .unwrap();
    let r = export(&args(d.path())).unwrap();
    assert_eq!(r.jobs, 2);
    let back = shearfarm::catalog::read_catalog(&r.dest).unwrap();
    assert_eq!(back.len(), 16);
    assert!(back.iter().all(|x| (x.region, x.realisation) != (11, 1)));
}
