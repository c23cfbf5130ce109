//! The stamp coadd against psc's algorithm carried out with GalSim on a small case: three
//! rotated, dithered, noisy epochs of different depth, their PSFs and noise images
//! (`shared/tests/data/psc/coadd_small.json`, written by `scripts/psc_reference.py` with
//! GalSim 2.8.5).
//!
//! The coadd runs with psc's kernel (`CoaddInterpolant::Lanczos3Dc`). The only difference by
//! construction is then the DC correction: shearfarm divides each axis's taps by their sum,
//! GalSim by a 5-term series with a residual of 7.3e-6.

use serde_json::Value;
use shearfarm::coadd::{CoaddInterpolant, CoaddSpec, coadd};
use shearfarm::image::Image;
use shearfarm::jacobian::Jacobian;
use shearfarm::observation::{Observation, PsfObs};

fn load() -> Value {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/psc/coadd_small.json");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e} (run scripts/psc_reference.py)", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("parsing {}: {e}", path.display()))
}

fn image(v: &Value, n: usize) -> Image {
    let data: Vec<f64> = v
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    Image::from_vec(n, n, data).unwrap()
}

fn jac(v: &Value, row0: f64, col0: f64) -> Jacobian {
    let g = |k: &str| v[k].as_f64().unwrap();
    // GalSim (dudx, dudy, dvdx, dvdy) with x = col, y = row.
    Jacobian::new(row0, col0, g("dvdy"), g("dvdx"), g("dudy"), g("dudx"))
}

fn max_abs_diff(a: &Image, b: &Image) -> f64 {
    a.data()
        .iter()
        .zip(b.data())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[test]
fn the_coadd_agrees_with_psc_done_in_galsim() {
    let d = load();
    let n = d["n"].as_u64().unwrap() as usize;
    let np = d["npsf"].as_u64().unwrap() as usize;
    let m = d["m"].as_u64().unwrap() as usize;
    let mp = d["mpsf"].as_u64().unwrap() as usize;
    let c = (n as f64 - 1.0) / 2.0;
    let pc = (np as f64 - 1.0) / 2.0;
    let list: Vec<Observation> = d["epochs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            let (dx, dy) = (e["dx"].as_f64().unwrap(), e["dy"].as_f64().unwrap());
            let j = jac(&e["jac"], c + dy, c + dx);
            let pj = jac(&e["jac"], pc, pc);
            let mut o = Observation::simple(
                image(&e["image"], n),
                e["weight"].as_f64().unwrap(),
                j,
                PsfObs::new(image(&e["psf"], np), 1.0, pj),
            );
            o.noise = Some(image(&e["noise"], n));
            o
        })
        .collect();
    let spec = CoaddSpec {
        pixel_factor: d["pixel_factor"].as_f64().unwrap(),
        // psc's kernel: GalSim's 'lanczos3' conserves the DC.
        interpolant: CoaddInterpolant::Lanczos3Dc,
        ..CoaddSpec::default()
    };
    let got = coadd(&list, &spec).unwrap();
    let want = image(&d["coadd_image"], m);
    let want_noise = image(&d["coadd_noise"], m);
    let want_psf = image(&d["coadd_psf"], mp);
    assert_eq!(got.obs.image.shape(), want.shape());
    assert_eq!(got.obs.psf.image.shape(), want_psf.shape());
    let peak = want.max();
    let di = max_abs_diff(&got.obs.image, &want) / peak;
    let dn = max_abs_diff(got.obs.noise.as_ref().unwrap(), &want_noise) / peak;
    let dp = max_abs_diff(&got.obs.psf.image, &want_psf) / want_psf.max();
    eprintln!("coadd vs psc/GalSim, max |Δ| / peak: image {di:.2e}, noise {dn:.2e}, psf {dp:.2e}");
    // Tolerance 1e-5 of the peak (the DC-correction difference is below 7.3e-6 of a pixel value).
    assert!(di < 1e-5, "image {di:.2e}");
    assert!(dn < 1e-5, "noise {dn:.2e}");
    assert!(dp < 1e-5, "psf {dp:.2e}");
}
