use super::*;
use crate::aggregate::final_estimates;
use crate::book::{JobRecord, JobState};
use crate::campaign::Campaign;
use crate::rowfile::{Provenance, RowFileWriter};
use crate::store::{JobStore, MemoryStore};
use shearfarm::job::measure_object;

fn campaign(seed: u64) -> ResolvedCampaign {
    let mut c = Campaign::from_toml(&format!(
        "name = \"b\"\nseed = {seed}\npreset = \"basic-0.02\"\nobjects_per_region = 4\n[regions]\ncount = 2\n[output]\nbootstrap_replicates = 10\nlive_replicates = 5\n"
    ))
    .unwrap();
    let mut sim = shearfarm::sim::preset("basic-0.02").unwrap();
    sim.stamp_override = Some(32);
    c.sim = Some((&sim).into());
    c.resolve().unwrap()
}

/// Writes job `key` of `rc` as `run-job` would (row-index order, attempt and epoch 0).
fn write_job(rc: &ResolvedCampaign, rows_dir: &Path, key: JobKey, build: &str) -> PathBuf {
    let spec = rc.job_spec(key);
    let mut w = RowFileWriter::create_with(
        rows_dir,
        key,
        Provenance {
            attempt: 0,
            epoch: 0,
            campaign_seed: rc.campaign.seed,
            build,
            spec_schema: SPEC_SCHEMA,
        },
    )
    .unwrap();
    for o in 0..spec.n_objects {
        for v in 0..spec.variants.len() {
            w.push(&measure_object(&spec, v, o)).unwrap();
        }
    }
    w.finish().unwrap().1
}

fn write_all(rc: &ResolvedCampaign, rows_dir: &Path) {
    for k in rc.job_keys() {
        write_job(rc, rows_dir, k, BUILD);
    }
}

#[test]
fn complete_directory_finalizes_with_the_coordinator_fold() {
    let rc = campaign(3);
    let d = tempfile::tempdir().unwrap();
    write_all(&rc, &d.path().join("rows"));
    let o = finalize(&rc, d.path(), &BuildPolicy::this_build()).unwrap();
    assert!(o.is_complete());
    assert_eq!(o.scan.counts(), (8, 0, 0));
    // The summary is the fold of every file by the coordinator's final estimator.
    let want = final_estimates(
        &rc.variants,
        &d.path().join("rows"),
        &rc.job_keys(),
        final_settings(&rc),
    );
    assert_eq!(
        o.summary,
        final_summary(&rc, &want, (8, 8, 0), true),
        "summary"
    );
    assert!(o.summary.variants[0].m1.is_finite());
    assert!(o.summary.variants[0].n_objects > 0);
    for f in ["summary.json", "summary.md", "campaign.json"] {
        assert!(d.path().join(f).exists(), "{f}");
    }
}

#[test]
fn corrupt_foreign_and_missing_files_are_named_and_never_folded() {
    let rc = campaign(3);
    let d = tempfile::tempdir().unwrap();
    let rows = d.path().join("rows");
    write_all(&rc, &rows);
    let keys = rc.job_keys();
    // Region 0 loses one realisation in four different ways, one at a time.
    let victim = keys[1];
    let path = rowfile::path_for(&rows, victim);
    let good = std::fs::read(&path).unwrap();
    let other_seed = campaign(4);
    let other_dir = tempfile::tempdir().unwrap();
    let foreign_seed =
        std::fs::read(write_job(&other_seed, other_dir.path(), victim, BUILD)).unwrap();
    let foreign_build =
        std::fs::read(write_job(&rc, other_dir.path(), victim, "9.9.9+gdeadbeef")).unwrap();
    let wrong_key = std::fs::read(rowfile::path_for(&rows, keys[2])).unwrap();
    let mut corrupt = good.clone();
    let n = corrupt.len();
    corrupt[n - 100] ^= 0x01;
    // The estimate without the victim: region 0 has no object in all four realisations.
    let good_keys: Vec<JobKey> = keys.iter().copied().filter(|k| *k != victim).collect();
    let without = final_estimates(&rc.variants, &rows, &good_keys, final_settings(&rc));
    let cases: [(&[u8], &str); 4] = [
        (&corrupt, "corrupt: digest"),
        (&foreign_seed, "foreign: campaign seed 4"),
        (&foreign_build, "foreign: made by build 9.9.9+gdeadbeef"),
        (&wrong_key, "foreign: header says job"),
    ];
    for (bytes, reason) in cases {
        std::fs::write(&path, bytes).unwrap();
        let o = finalize(&rc, d.path(), &BuildPolicy::this_build()).unwrap();
        assert!(!o.is_complete(), "{reason}");
        assert_eq!(o.scan.counts(), (7, 0, 1), "{reason}");
        let bad = o.scan.bad().next().unwrap();
        assert_eq!((bad.key, &bad.path), (victim, &path));
        match &bad.state {
            FileState::Bad(r) => assert!(r.starts_with(reason), "{r} vs {reason}"),
            s => panic!("{s:?}"),
        }
        assert_eq!(
            o.summary,
            final_summary(&rc, &without, (8, 7, 0), false),
            "{reason}"
        );
        let text = problems_text(&o.scan, Path::new("c.toml"), d.path());
        assert!(text.contains(&path.display().to_string()), "{text}");
        assert!(text.contains(reason), "{text}");
        assert!(
            text.contains(&format!(
                "rerun: shearfarm-worker run-job --campaign c.toml --out {} --key {}:1",
                d.path().display(),
                victim.region
            )),
            "{text}"
        );
        assert!(text.contains("sbatch --array=1 "), "{text}");
    }
    // Another build's file is accepted on request.
    std::fs::write(&path, &foreign_build).unwrap();
    let o = finalize(&rc, d.path(), &BuildPolicy::Any).unwrap();
    assert!(o.is_complete());
    let o = finalize(
        &rc,
        d.path(),
        &BuildPolicy::Exactly("9.9.9+gdeadbeef".into()),
    )
    .unwrap();
    assert_eq!(o.scan.counts(), (1, 0, 7));
    // Missing.
    std::fs::remove_file(&path).unwrap();
    let o = finalize(&rc, d.path(), &BuildPolicy::this_build()).unwrap();
    assert_eq!(o.scan.counts(), (7, 1, 0));
    assert_eq!(o.summary, final_summary(&rc, &without, (8, 7, 0), false));
    // A file of a job outside the campaign is a stray, never folded.
    let stray = rowfile::path_for(
        &rows,
        JobKey {
            region: 1,
            realisation: 0,
        },
    );
    std::fs::write(&stray, &good).unwrap();
    let s = scan(&rc, &rows, &BuildPolicy::this_build());
    assert_eq!(s.strays.len(), 1);
    assert_eq!(s.strays[0].0, stray);
}

#[test]
fn status_counts_files_and_estimates_complete_regions_only() {
    let rc = campaign(3);
    let d = tempfile::tempdir().unwrap();
    let rows = d.path().join("rows");
    let keys = rc.job_keys();
    // Region 0 complete, region 1 half done.
    for k in &keys[..6] {
        write_job(&rc, &rows, *k, BUILD);
    }
    let st = status(&rc, d.path(), &BuildPolicy::this_build());
    assert_eq!(st.scan.counts(), (6, 2, 0));
    assert_eq!(st.regions_complete, (1, 2));
    let e = st.live[0].1.as_ref().unwrap();
    assert!(e.n_objects > 0 && e.n_objects <= 4, "{}", e.n_objects);
    assert!(e.m1.is_finite());
    let empty = tempfile::tempdir().unwrap();
    let st = status(&rc, empty.path(), &BuildPolicy::this_build());
    assert_eq!(st.scan.counts(), (0, 8, 0));
    assert!(st.live[0].1.is_none());
}

#[test]
fn adopt_marks_verified_files_done_and_indexes_them() {
    let rc = campaign(3);
    let d = tempfile::tempdir().unwrap();
    let keys = rc.job_keys();
    for k in &keys[..3] {
        write_job(&rc, d.path(), *k, "another-build");
    }
    let p = rowfile::path_for(d.path(), keys[2]);
    let mut b = std::fs::read(&p).unwrap();
    let n = b.len();
    b[n - 1] ^= 1;
    std::fs::write(&p, b).unwrap();
    let store = MemoryStore::new();
    let mut recs: Vec<JobRecord> = keys.iter().map(|k| JobRecord::new(*k)).collect();
    assert_eq!(adopt(&store, &rc, d.path(), &mut recs).unwrap(), 2);
    let done: Vec<JobKey> = recs
        .iter()
        .filter(|r| r.state == JobState::Done)
        .map(|r| r.key())
        .collect();
    assert_eq!(done, keys[..2].to_vec());
    assert_eq!(recs[0].rows, rc.rows_per_job());
    let results = store.results().unwrap();
    assert_eq!(results.len(), 2);
    assert_eq!(results[0].file, rowfile::file_name(keys[0]));
}

#[test]
fn array_ranges_are_compact() {
    assert_eq!(array_ranges(&[0, 1, 2, 3, 7, 9, 10]), "0-3,7,9-10");
    assert_eq!(array_ranges(&[5]), "5");
    assert_eq!(array_ranges(&[3, 1, 2, 2]), "1-3");
    assert_eq!(array_ranges(&[]), "");
    assert_eq!(shell_quote(Path::new("/a b/c")), "'/a b/c'");
    assert_eq!(shell_quote(Path::new("/ab/c.toml")), "/ab/c.toml");
}
