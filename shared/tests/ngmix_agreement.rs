//! Per-object agreement of the default measurement with converged ngmix (issue 13).
//!
//! Reference data: `shared/tests/data/meds/ngmix_cmp.fits` and `ngmix_cmp.json`, written by
//! `scripts/ngmix_reference.py` (GalSim-rendered exponential galaxies, a well-sampled Moffat
//! PSF of 3.3 pixels FWHM, a 30°-rotated WCS, a noise image per cutout; ngmix 2.4.2 metacal
//! `psf='gauss'`, step 0.01, fixnoise with the noise image, one-Gaussian PSF fit and `gauss`
//! galaxy fit with shearfarm's default priors, LM at ftol = xtol = 1e-12). Here the same file is
//! read through the MEDS job reader (the noise cutouts become `obs.noise`, which the default
//! `metacal.use_noise_image = true` uses) and measured with `MeasureConfig::default()`.
//!
//! Checked: median over objects and the five types of |Δg| (both components) ≤ 1e-5, and the
//! mean over objects of ΔR11/R11 and ΔR22/R22 within 1e-4, R from each object's own 1p/1m and
//! 2p/2m fits. Run `cargo test -p shearfarm --test ngmix_agreement -- --nocapture` for the
//! `NGMIX-CMP` figures.

use serde_json::Value;
use shearfarm::job_meds::{MedsJob, MedsJobReader, MedsPsf};
use shearfarm::measure::MeasureConfig;
use std::path::{Path, PathBuf};

const TYPES: [&str; 5] = ["noshear", "1p", "1m", "2p", "2m"];
const STEP: f64 = 0.01;

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/meds")
        .join(name)
}

fn f(v: &Value) -> f64 {
    v.as_f64().expect("number in ngmix_cmp.json")
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// One object's five (g1, g2, T, flux) from either side.
type Meas = [[f64; 4]; 5];

fn responses(m: &Meas) -> (f64, f64) {
    (
        (m[1][0] - m[2][0]) / (2.0 * STEP),
        (m[3][1] - m[4][1]) / (2.0 * STEP),
    )
}

#[test]
fn default_measurement_agrees_with_converged_ngmix_per_object() {
    let reference: Value =
        serde_json::from_str(&std::fs::read_to_string(data("ngmix_cmp.json")).unwrap()).unwrap();
    let job = MedsJob {
        files: vec![data("ngmix_cmp.fits")],
        psf: MedsPsf::FromFile,
        use_coadd: false,
    };
    let reader = MedsJobReader::open(&job).expect("open ngmix_cmp.fits");
    let objs = reference["objects"].as_array().unwrap();
    assert_eq!(reader.n_rows(), objs.len(), "objects in file and JSON");
    let cfg = MeasureConfig::default();

    let (mut dg, mut dr11, mut dr22) = (Vec::new(), Vec::new(), Vec::new());
    let (mut worst_t, mut worst_flux, mut worst_psf_t) = (0.0f64, 0.0f64, 0.0f64);
    let mut per_type = [0.0f64; 5];
    for (row, o) in objs.iter().enumerate() {
        let id = o["id"].as_u64().unwrap() as u32;
        assert_eq!(reader.id_of_row(row), id as i64);
        let r = reader.measure_row(row, &cfg, 1, 0, 0, 0);
        assert_eq!(
            r.flags(),
            0,
            "object {id}: shearfarm flags {:#x}",
            r.flags()
        );
        // the noise cutouts must have been read: the reader attaches them as obs.noise
        let (mb, _) = reader.read_id(id).expect("read");
        assert!(
            mb.iter().all(|ob| ob.noise.is_some()),
            "object {id}: no noise image"
        );
        let mut ours: Meas = [[0.0; 4]; 5];
        let mut theirs: Meas = [[0.0; 4]; 5];
        for (t, name) in TYPES.iter().enumerate() {
            let n = &o[*name];
            assert_eq!(
                n["flags"].as_u64(),
                Some(0),
                "object {id} {name}: ngmix flags"
            );
            let m = &r.mcal[t];
            ours[t] = [m.g[0], m.g[1], m.t, m.flux];
            theirs[t] = [f(&n["g"][0]), f(&n["g"][1]), f(&n["T"]), f(&n["flux"])];
            for k in 0..2 {
                let d = (ours[t][k] - theirs[t][k]).abs();
                dg.push(d);
                per_type[t] = per_type[t].max(d);
            }
            worst_t = worst_t.max((ours[t][2] / theirs[t][2] - 1.0).abs());
            worst_flux = worst_flux.max((ours[t][3] / theirs[t][3] - 1.0).abs());
            worst_psf_t = worst_psf_t.max((m.psf_t / f(&n["psf_T"]) - 1.0).abs());
        }
        let (a11, a22) = responses(&ours);
        let (b11, b22) = responses(&theirs);
        dr11.push(a11 / b11 - 1.0);
        dr22.push(a22 / b22 - 1.0);
    }
    let n = objs.len() as f64;
    let mean = |v: &[f64]| v.iter().sum::<f64>() / n;
    let worst = |v: &[f64]| v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let (m11, m22) = (mean(&dr11), mean(&dr22));
    let (w11, w22) = (worst(&dr11), worst(&dr22));
    let max_dg = worst(&dg);
    let med_dg = median(&mut dg);
    eprintln!(
        "NGMIX-CMP objects {} ngmix {}",
        objs.len(),
        reference["versions"]["ngmix"]
    );
    eprintln!("NGMIX-CMP median|dg| {med_dg:.3e} max|dg| {max_dg:.3e}");
    eprintln!(
        "NGMIX-CMP max|dg| per type noshear {:.3e} 1p {:.3e} 1m {:.3e} 2p {:.3e} 2m {:.3e}",
        per_type[0], per_type[1], per_type[2], per_type[3], per_type[4]
    );
    eprintln!(
        "NGMIX-CMP mean dR11/R11 {m11:+.3e} dR22/R22 {m22:+.3e} (worst object {w11:.3e} {w22:.3e})"
    );
    eprintln!(
        "NGMIX-CMP worst rel dT {worst_t:.3e} dflux {worst_flux:.3e} dT_psf {worst_psf_t:.3e}"
    );
    assert!(med_dg <= 1e-5, "median |Δg| = {med_dg:e} > 1e-5");
    assert!(m11.abs() <= 1e-4, "mean ΔR11/R11 = {m11:e}");
    assert!(m22.abs() <= 1e-4, "mean ΔR22/R22 = {m22:e}");
}
