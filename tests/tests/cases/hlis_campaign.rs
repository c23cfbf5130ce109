//! Issue 15: a `roman-hlis` campaign (the realistic simulation, made small: one region, one
//! band, three visits) runs end to end through a two-worker farm — multi-epoch metacal of
//! dithered, rotated exposures with every detector effect — and its summary has finite m, c
//! and errors; every row is there exactly once.

use super::harness::*;
use shearfarm_coordinator::{ServeConfig, Summary};
use std::time::Duration;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_roman_hlis_campaign_runs_through_two_workers() {
    let dir = temp_dir();
    let shape = Shape::new(1, 8);
    let out = dir.path().join("out");
    let (mut c, _) = campaign(&shape, &out);
    let mut sim = shearfarm::sim::preset("roman-hlis").expect("the roman-hlis preset");
    let h = sim.hlis.as_mut().expect("an HLIS spec");
    h.bands = vec![shearfarm::render::Band::H158];
    h.exposures.visits = 3;
    for v in &mut c.variants {
        v.name = "roman-hlis".into();
        v.sim = Some((&sim).into());
    }
    c.validate().expect("a valid roman-hlis campaign");
    let text = toml::to_string(&c).expect("campaign serialises");
    let mut cfg = ServeConfig::new(c, text, dir.path().join("state"));
    cfg.linger = Duration::from_millis(200);
    cfg.shutdown_grace = Duration::from_secs(2);
    let co = InProc::start(cfg).await;
    let ws: Vec<_> = (0..2)
        .map(|_| spawn_worker(worker_config(&co.url, 1)))
        .collect();
    co.wait_finished(Duration::from_secs(600)).await;
    for w in ws {
        within(Duration::from_secs(60), "worker exit", w)
            .await
            .unwrap()
            .expect("worker");
    }
    let campaign = co.coord.shared.campaign.clone();
    co.stop().await;
    let rows = read_rows(&out);
    assert_rows_exactly_once(
        &rows,
        &campaign.regions,
        shape.realisations,
        shape.objects,
        1,
    );
    // Realistic objects: several epochs, even stamps of at least 32 pixels, truth filled in.
    assert!(
        rows.iter()
            .all(|r| r.stamp == 0 || (r.stamp >= 32 && r.stamp % 2 == 0))
    );
    assert!(
        rows.iter()
            .any(|r| r.mcal[0].flags == 0 && r.truth.mag > 18.0)
    );
    let s: Summary =
        serde_json::from_slice(&std::fs::read(summary_json(&out)).expect("summary.json"))
            .expect("summary parses");
    assert_summary_finite(&s);
    assert_eq!(s.variants[0].name, "roman-hlis");
}
