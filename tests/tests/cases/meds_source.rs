//! Issue 5, MEDS job source: a campaign of MEDS files (four shear sets g1002 / g1n002 / g2002 /
//! g2n002, a few regions, written with the MEDS writer from in-process renders) runs through a
//! two-worker farm, and its summary equals the in-process simulation of the same objects (same
//! pixels, same metacal noise streams). Then the rows are exported as a FITS catalog.

use super::harness::*;
use shearfarm::job::{JobSpec, VariantSpec, render_object};
use shearfarm::measure::MeasureConfig;
use shearfarm::meds::{MedsObjectIn, WriteOptions, write_meds};
use shearfarm_coordinator::campaign::Campaign;
use shearfarm_coordinator::{ServeConfig, Summary};
use std::path::Path;
use std::time::Duration;

const SETS: [&str; 4] = ["g1002", "g1n002", "g2002", "g2n002"];
const REGIONS: [u64; 3] = [5000, 5001, 5007];
const OBJECTS: u32 = 12;
const SEED: u64 = 4242;

fn sim() -> shearfarm::sim::SimSpec {
    let mut s = shearfarm::sim::preset("basic-0.02").expect("preset");
    s.stamp_override = Some(32);
    s.ring = false;
    s
}

/// Renders every object of every region and realisation and writes one MEDS file per region
/// in each shear-set directory (float64 pixels: the round trip is exact).
fn write_sets(root: &Path) {
    let sim = sim();
    for (r, set) in SETS.iter().enumerate() {
        let dir = root.join(set);
        std::fs::create_dir_all(&dir).unwrap();
        for &region in &REGIONS {
            let objs: Vec<MedsObjectIn> = (0..OBJECTS)
                .map(|i| {
                    let (obs, _) = render_object(&sim, SEED, region, r as u8, i).expect("render");
                    MedsObjectIn::from_epochs(i as i64, 0.0, 0.0, &[obs])
                })
                .collect();
            write_meds(
                &dir.join(format!("sim_{region}.fits")),
                &objs,
                &WriteOptions::default(),
            )
            .expect("write MEDS");
        }
    }
}

fn campaign_text(root: &Path, out: &Path) -> String {
    format!(
        r#"name = "meds-e2e"
seed = {SEED}
[[variants]]
name = "meds"
[source]
kind = "meds"
root = {root:?}
pattern = "sim_{{region}}.fits"
shear = 0.02
[lease]
ttl_s = 2.0
heartbeat_s = 0.4
restart_grace_s = 2.0
[output]
dir = {out:?}
bootstrap_replicates = 50
live_replicates = 0
"#,
        root = root.display().to_string(),
        out = out.display().to_string(),
    )
}

/// The summary of the same objects simulated in-process (no files, no farm).
fn in_process_summary() -> shearfarm::stats::BiasSummary {
    let variant = VariantSpec {
        name: "meds".into(),
        sim: sim(),
        measure: MeasureConfig::default(),
    };
    let mut acc =
        shearfarm::stats::BiasAccumulator::with_step(variant.sim.shear, variant.measure.step());
    for &region in &REGIONS {
        for r in 0..4u8 {
            let spec = JobSpec {
                campaign_seed: SEED,
                region,
                realisation: r,
                n_objects: OBJECTS,
                variants: vec![variant.clone()],
                meds: None,
            };
            let rows: Vec<_> = (0..OBJECTS)
                .map(|i| shearfarm::job::measure_object(&spec, 0, i))
                .collect();
            rows.iter().for_each(|row| acc.add(row));
        }
    }
    // The coordinator's final estimate: the exact paired bootstrap (50 replicates, seed SEED).
    acc.bootstrap(50, SEED).expect("an estimate")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn meds_campaign_through_the_farm_equals_the_in_process_simulation() {
    let dir = temp_dir();
    let root = dir.path().join("meds");
    write_sets(&root);
    let out = dir.path().join("out");
    let text = campaign_text(&root, &out);
    let c = Campaign::from_toml(&text).expect("campaign parses");
    let rc = c.resolve().expect("campaign resolves");
    assert_eq!(rc.regions, REGIONS.to_vec());
    assert_eq!(rc.campaign.objects_per_region, OBJECTS);
    assert_eq!(rc.variants[0].sim.shear, 0.02);
    let spec = rc.job_spec(shearfarm_proto::JobKey {
        region: 5001,
        realisation: 3,
    });
    let m = spec.meds.as_ref().expect("a MEDS job");
    assert_eq!(m.files, vec![root.join("g2n002/sim_5001.fits")]);

    let mut cfg = ServeConfig::new(c, text, dir.path().join("state"));
    cfg.linger = Duration::from_millis(200);
    cfg.shutdown_grace = Duration::from_secs(2);
    let co = InProc::start(cfg).await;
    let wc = worker_config(&co.url, 1);
    let w1 = spawn_worker(wc.clone());
    let w2 = spawn_worker(wc);
    co.wait_finished(Duration::from_secs(120)).await;
    for w in [w1, w2] {
        within(Duration::from_secs(20), "worker exit", w)
            .await
            .unwrap()
            .expect("worker");
    }
    co.stop().await;

    let s: Summary =
        serde_json::from_str(&std::fs::read_to_string(summary_json(&out)).unwrap()).unwrap();
    assert_summary_finite(&s);
    let v = &s.variants[0];
    let e = in_process_summary();
    assert_eq!(v.n_objects, e.n_objects);
    assert_eq!(v.n_objects, REGIONS.len() as u64 * OBJECTS as u64);
    // Same pixels (float64 MEDS), same noise streams, same estimator: equal up to the order
    // of floating-point sums (the summary goes through JSON).
    for (what, a, b) in [
        ("R11", v.r11, e.r11),
        ("R22", v.r22, e.r22),
        ("m1", v.m1, e.m1),
        ("m2", v.m2, e.m2),
        ("c1", v.c1, e.c1),
        ("c2", v.c2, e.c2),
        ("m1_err", v.m1_err, e.m1_err),
        ("m2_err", v.m2_err, e.m2_err),
        ("c1_err", v.c1_err, e.c1_err),
        ("c2_err", v.c2_err, e.c2_err),
    ] {
        assert!(
            (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1e-12),
            "{what}: farm over MEDS {a} vs in-process simulation {b}"
        );
    }

    // The rows: the MEDS id is the row's object; truth is unknown (NaN).
    let rows = read_rows(&out);
    assert_eq!(rows.len(), REGIONS.len() * 4 * OBJECTS as usize);
    assert!(
        rows.iter()
            .all(|r| r.object < OBJECTS && r.truth.mag.is_nan())
    );

    // Export the merged catalog and read it back.
    let a = shearfarm_coordinator::export::ExportArgs {
        out: out.clone(),
        format: shearfarm_coordinator::export::Format::Fits,
        dest: None,
        per_job: None,
        variant: None,
        campaign: None,
    };
    let r = shearfarm_coordinator::export::export(&a).expect("export");
    assert_eq!(r.rows, rows.len() as u64);
    let back = shearfarm::catalog::read_catalog(&r.dest).unwrap();
    assert_eq!(back.len(), rows.len());
}
