//! `shearfarm-worker --write-meds DIR`: every committed job's region lands as a MEDS file named
//! like the paper's shear sets, holding exactly the objects the job measured.

use super::harness::*;
use shearfarm::meds::{CutoutKind, MedsFile, ReadOptions};
use std::time::Duration;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_writes_each_committed_region_as_meds() {
    let dir = temp_dir();
    let shape = Shape::new(2, 3);
    let co = InProc::start(serve_config(&shape, dir.path())).await;
    let meds_dir = dir.path().join("meds");
    let mut wc = worker_config(&co.url, 1);
    wc.write_meds = Some(meds_dir.clone());
    let stats = within(Duration::from_secs(120), "worker", spawn_worker(wc))
        .await
        .unwrap()
        .expect("worker");
    assert_eq!(stats.jobs_committed, 8, "{stats:?}");
    co.wait_finished(Duration::from_secs(30)).await;
    let campaign = co.coord.shared.campaign.clone();
    co.stop().await;
    let variant = &campaign.variants[0];
    for key in campaign.job_keys() {
        let spec = campaign.job_spec(key);
        let path = shearfarm::meds::region::region_path(&meds_dir, &spec, 0);
        let set = ["g1002", "g1n002", "g2002", "g2n002"][key.realisation as usize];
        assert!(path.to_string_lossy().contains(set), "{}", path.display());
        let f = MedsFile::open(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert_eq!(f.n_objects(), 3);
        for i in 0..3 {
            let (obs, _) = shearfarm::job::render_object(
                &variant.sim,
                spec.campaign_seed,
                key.region,
                key.realisation,
                i as u32,
            )
            .unwrap();
            let im = f.read_cutout(i, 1, CutoutKind::Image).unwrap();
            assert_eq!(im.data(), obs.image.data(), "{} object {i}", path.display());
            // Every cutout, the coadd slot included, has a valid PSF (non-empty, finite,
            // positive sum) and weight: ngmix's NGMixMEDS.get_obslist reads them all.
            let with_coadd = ReadOptions {
                use_coadd: true,
                ..ReadOptions::default()
            };
            let o = f.read_object(i, &with_coadd).unwrap();
            assert_eq!(o.flags, 0, "{} object {i}: {:?}", path.display(), o.cutouts);
            assert_eq!(o.obs.len(), f.ncutout(i), "every cutout is usable");
            for (k, c) in o.obs.iter().enumerate() {
                let p = &c.psf.image;
                assert!(p.nrow() > 0 && p.ncol() > 0, "cutout {k}: empty PSF");
                assert!(p.all_finite() && p.sum() > 0.0, "cutout {k}: bad PSF");
                assert!(c.weight.sum() > 0.0, "cutout {k}: zero weight");
            }
            // One epoch: the coadd slot is a copy of it.
            assert_eq!(o.obs[0].image, o.obs[1].image);
            assert_eq!(o.obs[0].psf.image, o.obs[1].psf.image);
        }
    }
}
