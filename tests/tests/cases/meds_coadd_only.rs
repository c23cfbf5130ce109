//! Issue 20, item 1: a `[source] kind = "meds"` campaign over coadd-only MEDS files (every
//! object has one cutout, the coadd at index 0) without `use_coadd`: every job's objects are
//! flagged `BAD_INPUT | NO_EPOCH_CUTOUTS`, and `jobs` and `status` say so with the fix.

use super::harness::*;
use shearfarm::job::render_object;
use shearfarm::meds::{CutoutIn, MedsObjectIn, WriteOptions, write_meds};
use shearfarm_coordinator::ServeConfig;
use shearfarm_coordinator::campaign::Campaign;
use shearfarm_proto::pb;
use std::time::Duration;

const SETS: [&str; 4] = ["g1002", "g1n002", "g2002", "g2n002"];
const REGION: u64 = 6100;
const OBJECTS: u32 = 3;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn coadd_only_meds_jobs_say_why_in_jobs_and_status() {
    let dir = temp_dir();
    let root = dir.path().join("meds");
    let mut sim = shearfarm::sim::preset("basic-0.02").unwrap();
    sim.stamp_override = Some(32);
    for (r, set) in SETS.iter().enumerate() {
        std::fs::create_dir_all(root.join(set)).unwrap();
        let objs: Vec<MedsObjectIn> = (0..OBJECTS)
            .map(|i| {
                let (obs, _) = render_object(&sim, 3, REGION, r as u8, i).unwrap();
                MedsObjectIn {
                    id: i as i64,
                    ra: 0.0,
                    dec: 0.0,
                    cutouts: vec![CutoutIn::from_obs(&obs, 0)],
                }
            })
            .collect();
        let path = root.join(set).join(format!("coadd_{REGION}.fits"));
        write_meds(&path, &objs, &WriteOptions::default()).unwrap();
    }
    let out = dir.path().join("out");
    let text = format!(
        r#"name = "coadd-only"
seed = 3
[[variants]]
name = "meds"
[source]
kind = "meds"
root = {root:?}
pattern = "coadd_{{region}}.fits"
shear = 0.02
[lease]
ttl_s = 2.0
heartbeat_s = 0.4
restart_grace_s = 2.0
[output]
dir = {out:?}
bootstrap_replicates = 10
live_replicates = 4
"#,
        root = root.display().to_string(),
        out = out.display().to_string(),
    );
    let c = Campaign::from_toml(&text).expect("campaign parses");
    let mut cfg = ServeConfig::new(c, text, dir.path().join("state"));
    cfg.linger = Duration::from_millis(200);
    cfg.shutdown_grace = Duration::from_secs(2);
    let co = InProc::start(cfg).await;
    let w = spawn_worker(worker_config(&co.url, 1));
    co.wait_finished(Duration::from_secs(60)).await;
    within(Duration::from_secs(20), "worker exit", w)
        .await
        .unwrap()
        .expect("worker");

    let mut client = campaign_client(&co.url, None).await;
    let done = jobs_in(&mut client, pb::JobState::Done).await;
    assert_eq!(done.len(), 4);
    for j in &done {
        assert!(
            j.note
                .contains("all 3 objects flagged BAD_INPUT|NO_EPOCH_CUTOUTS")
                && j.note.contains("use_coadd = true"),
            "{j:?}"
        );
    }
    let table = shearfarm_coordinator::client::format_jobs(&done);
    assert!(table.contains("note: all 3 objects flagged"), "{table}");
    let p = client
        .get_progress(pb::GetProgressRequest {})
        .await
        .unwrap()
        .into_inner();
    assert_eq!((p.jobs_with_notes, p.job_notes.len()), (4, 4));
    let status = shearfarm_coordinator::client::format_progress(&p);
    assert!(
        status.contains("4 jobs have every object flagged")
            && status.contains(&format!("{REGION}/0: all 3 objects flagged")),
        "{status}"
    );
    // Every object flagged: the region is complete but no object is in the estimate.
    assert_eq!(p.regions_complete, 1);
    assert!(!p.variants[0].has_estimate, "{:?}", p.variants[0]);
    co.stop().await;
}
