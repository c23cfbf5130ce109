//! The coadd slot (cutout 0) that the MEDS writer fills (issue 20: ngmix's
//! `NGMixMEDS.get_obslist` reads every cutout, the coadd included).

use shearfarm::Image;
use shearfarm::meds::{MedsFile, MedsObjectIn, ReadOptions, WriteOptions, write_meds};
use std::path::PathBuf;

fn scratch_dir(test: &str) -> PathBuf {
    // No brackets or parentheses: cfitsio reads them as extended-filename syntax.
    let d = std::env::temp_dir().join(format!(
        "shearfarm-meds-coadd-{}-{test}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The coadd slot of [`MedsObjectIn::from_epochs`] (issue 20): one epoch is copied; two
/// epochs on one grid are averaged with inverse-variance weights (PSF: the weighted mean of
/// the unit-sum PSFs); two epochs on different grids give a copy of the heavier one. Every
/// cutout of the written file, the coadd included, reads back with a valid PSF.
#[test]
fn from_epochs_fills_the_coadd_slot() {
    let spec = shearfarm::sim::SimSpec::default();
    let (a, _) = shearfarm::job::render_object(&spec, 3, 10, 0, 0).unwrap();
    let one = MedsObjectIn::from_epochs(0, 0.0, 0.0, std::slice::from_ref(&a));
    assert_eq!(one.cutouts.len(), 2);
    assert_eq!(one.cutouts[0].image, a.image);
    assert_eq!(one.cutouts[0].weight, a.weight);
    assert_eq!(one.cutouts[0].psf.as_ref().unwrap().image, a.psf.image);
    assert_eq!(one.cutouts[0].file_id, 0);

    // Same grid, the second epoch with three times the weight and a different image and PSF.
    let mut b = a.clone();
    b.weight = Image::from_vec(
        a.weight.nrow(),
        a.weight.ncol(),
        a.weight.data().iter().map(|w| 3.0 * w).collect(),
    )
    .unwrap();
    b.image = Image::from_vec(
        a.image.nrow(),
        a.image.ncol(),
        a.image.data().iter().map(|x| x + 1.0).collect(),
    )
    .unwrap();
    let psf_b: Vec<f64> = a.psf.image.data().iter().map(|x| 2.0 * x * x).collect();
    b.psf.image = Image::from_vec(a.psf.image.nrow(), a.psf.image.ncol(), psf_b).unwrap();
    let two = MedsObjectIn::from_epochs(1, 0.0, 0.0, &[a.clone(), b.clone()]);
    assert_eq!(two.cutouts.len(), 3);
    let c = &two.cutouts[0];
    for k in [0, 7, a.image.data().len() / 2] {
        let (wa, wb) = (a.weight.data()[k], b.weight.data()[k]);
        let want = (wa * a.image.data()[k] + wb * b.image.data()[k]) / (wa + wb);
        assert!((c.image.data()[k] - want).abs() < 1e-12, "pixel {k}");
        assert!((c.weight.data()[k] - (wa + wb)).abs() < 1e-12);
    }
    let p = &c.psf.as_ref().unwrap().image;
    let (sa, sb) = (a.psf.image.sum(), b.psf.image.sum());
    let k = p.data().len() / 2;
    let want = sa * (a.psf.image.data()[k] / sa + 3.0 * b.psf.image.data()[k] / sb) / 4.0;
    assert!((p.data()[k] - want).abs() < 1e-12 * want.abs().max(1.0));
    assert!((p.sum() - sa).abs() < 1e-9 * sa);

    // Different grids: a copy of the heavier epoch.
    let mut shifted = b.clone();
    shifted.jacobian.row0 += 0.5;
    shifted.psf.jacobian.row0 += 0.5;
    let mixed = MedsObjectIn::from_epochs(2, 0.0, 0.0, &[a.clone(), shifted.clone()]);
    assert_eq!(mixed.cutouts[0].image, shifted.image);

    let dir = scratch_dir("coadd-slot");
    let path = dir.join("coadd.fits");
    write_meds(&path, &[one, two, mixed], &WriteOptions::default()).unwrap();
    let m = MedsFile::open(&path).unwrap();
    let with_coadd = ReadOptions {
        use_coadd: true,
        ..ReadOptions::default()
    };
    for i in 0..3 {
        let o = m.read_object(i, &with_coadd).unwrap();
        assert_eq!(o.flags, 0, "object {i}: {:?}", o.cutouts);
        assert_eq!(o.obs.len(), m.ncutout(i));
        for ob in &o.obs {
            let p = &ob.psf.image;
            assert!(p.nrow() > 0 && p.all_finite() && p.sum() > 0.0);
        }
    }
    std::fs::remove_dir_all(dir).unwrap();
}
