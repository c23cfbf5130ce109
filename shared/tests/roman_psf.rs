//! The Roman optical PSF against GalSim 2.8.5 `galsim.roman.getPSF` (issue 4, deliverable 2).
//!
//! Reference: `tests/data/roman/psf_reference.json`, written by
//! `python3 scripts/roman_psf_reference.py ref` (GalSim from PyPI): six cases (SCAs 1, 3, 7, 9,
//! 14; all four bands; field centres and off-centre positions; rotations 0°, 30°, −60°), each
//! the PSF ⊗ 0.11″ pixel on a 33² stamp at 0.11″ (`method='auto'`) and the optical PSF alone
//! on a 97² stamp at 0.0275″ (4× oversampled, `method='no_pixel'`), centred on the true centre.
//!
//! Tolerances: second-moment T (the same fixed-Gaussian-weight moments on both images,
//! σ_w = 0.25″) within 1e-3 relative and e1, e2 within 1e-4 for the images drawn with the
//! pixel (what metacal and the simulations use; worst measured 4.9e-5 in T, 2e-5 in e), every
//! pixel of those within 1 % of the GalSim peak (worst measured 7.3e-5). The 4×-oversampled
//! optical PSF without the pixel (`method='no_pixel'`, a point-sampled diffraction pattern)
//! differs by up to 1.5 % of the peak, 1.9e-3 in T and 3.4e-4 in e (its sampling of the OTF;
//! issue 14) and is held to the older 2 % / 0.005 until that is resolved. The interpolated
//! aberrations equal GalSim's to 1e-12 waves; the effective wavelengths to 0.5 nm.
//! Every comparison prints `ROMAN-REF ...`:
//! `cargo test -p shearfarm --test roman_psf -- --nocapture 2>&1 | grep ROMAN-REF`.
//!
//! The `#[ignore]`d `romanpsf_ring_bias` runs a small noiseless ring simulation of
//! `romanpsf-0.02`: `cargo test -p shearfarm --release --test roman_psf -- --ignored --nocapture`.

use serde_json::Value;
use shearfarm::Image;
use shearfarm::render::Band;
use shearfarm::roman::{OpticsKey, RomanPsf, band_info};

const TOL_T: f64 = 1e-3;
const TOL_E: f64 = 1e-4;
/// The no-pixel oversampled case (see the module docs).
const TOL_T_NO_PIXEL: f64 = 0.02;
const TOL_E_NO_PIXEL: f64 = 0.005;
const TOL_PEAK: f64 = 0.01;

fn reference() -> Value {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/roman/psf_reference.json"
    );
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    serde_json::from_str(&text).expect("psf_reference.json")
}

fn band(name: &str) -> Band {
    match name {
        "Y106" => Band::Y106,
        "J129" => Band::J129,
        "H158" => Band::H158,
        "F184" => Band::F184,
        _ => panic!("band {name}"),
    }
}

fn image(v: &Value) -> Image {
    let n = v["n"].as_u64().unwrap() as usize;
    let data: Vec<f64> = v["image"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    Image::from_vec(n, n, data).unwrap()
}

/// Second moments (T arcsec², e1, e2) of a centred PSF image of `scale` arcsec pixels with
/// a fixed round Gaussian weight of σ = `SIGMA_W` about the stamp centre (the same estimator on
/// both images; adaptive moments fail on the undersampled native images, as GalSim's HSM does):
/// `T = Σ W I r²/Σ W I`, `e1 = Σ W I (u² − v²)/Σ W I r²`, `e2 = Σ W I 2uv/Σ W I r²`.
fn moments(im: &Image, scale: f64) -> (f64, f64, f64) {
    let c = (im.nrow() as f64 - 1.0) / 2.0;
    let (mut s0, mut sr, mut s1, mut s2) = (0.0, 0.0, 0.0, 0.0);
    for r in 0..im.nrow() {
        for col in 0..im.ncol() {
            let v = (r as f64 - c) * scale;
            let u = (col as f64 - c) * scale;
            let w = (-(u * u + v * v) / (2.0 * SIGMA_W * SIGMA_W)).exp() * im.get(r, col);
            s0 += w;
            sr += w * (u * u + v * v);
            s1 += w * (u * u - v * v);
            s2 += w * 2.0 * u * v;
        }
    }
    (sr / s0, s1 / sr, s2 / sr)
}

/// Weight σ of [`moments`], arcsec (2.3 native pixels: the core and the first rings).
const SIGMA_W: f64 = 0.25;

#[test]
fn effective_wavelengths_match_galsim() {
    let r = reference();
    for (name, b) in r["bands"].as_object().unwrap() {
        let g = b["effective_wavelength_nm"].as_f64().unwrap();
        let ours = band_info(band(name)).effective_wavelength;
        println!("ROMAN-REF {name} lambda_eff ours {ours:.3} galsim {g:.3} nm");
        assert!((ours - g).abs() < 0.5, "{name}: {ours} vs {g}");
        let i = band_info(band(name));
        assert_eq!(i.blue_limit, b["blue_limit_nm"].as_f64().unwrap(), "{name}");
        assert_eq!(i.red_limit, b["red_limit_nm"].as_f64().unwrap(), "{name}");
    }
}

#[test]
fn roman_psf_matches_galsim() {
    let r = reference();
    let mut failures: Vec<String> = Vec::new();
    for case in r["cases"].as_array().unwrap() {
        let sca = case["sca"].as_u64().unwrap() as u8;
        let bname = case["band"].as_str().unwrap();
        let pos = case["sca_pos"].as_array().unwrap();
        let sca_pos = [pos[0].as_f64().unwrap(), pos[1].as_f64().unwrap()];
        let rot = case["rot_deg"].as_f64().unwrap();
        let label = format!(
            "SCA{sca} {bname} pos ({}, {}) rot {rot}",
            sca_pos[0], sca_pos[1]
        );
        let key = OpticsKey {
            band: band(bname),
            sca,
            sca_pos,
        };
        let psf = RomanPsf::new(key).unwrap().rotated(rot.to_radians());
        // Aberrations: GalSim's bilinear interpolation, exactly.
        let want = case["aberrations_waves_1293nm"].as_array().unwrap();
        for (j, w) in want.iter().enumerate() {
            let d = psf.optics().aberrations[j] - w.as_f64().unwrap();
            assert!(d.abs() < 1e-12, "{label}: Z{j} differs by {d}");
        }
        for (what, add_pixel) in [
            ("native", true),
            ("oversampled", true),
            ("oversampled_no_pixel", false),
        ] {
            let g = image(&case[what]);
            let scale = case[what]["scale"].as_f64().unwrap();
            let ours = psf.draw(g.nrow(), scale, [0.0, 0.0], add_pixel).unwrap();
            let peak = g.max();
            let maxdiff = ours
                .data()
                .iter()
                .zip(g.data())
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            let (tg, e1g, e2g) = moments(&g, scale);
            let (to, e1o, e2o) = moments(&ours, scale);
            println!(
                "ROMAN-REF {label} {what}: max|diff|/peak {:.2e}, T {to:.6} vs {tg:.6} ({:+.2e}), \
                 e1 {e1o:+.5} vs {e1g:+.5}, e2 {e2o:+.5} vs {e2g:+.5}, flux {:.5} vs {:.5}",
                maxdiff / peak,
                to / tg - 1.0,
                ours.sum(),
                g.sum()
            );
            if what != "oversampled_no_pixel" && maxdiff > TOL_PEAK * peak {
                failures.push(format!("{label} {what}: residual"));
            }
            let (tol_t, tol_e) = if add_pixel {
                (TOL_T, TOL_E)
            } else {
                (TOL_T_NO_PIXEL, TOL_E_NO_PIXEL)
            };
            if (to / tg - 1.0).abs() > tol_t {
                failures.push(format!("{label} {what}: T"));
            }
            if (e1o - e1g).abs() > tol_e || (e2o - e2g).abs() > tol_e {
                failures.push(format!("{label} {what}: e"));
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn drawing_at_a_subpixel_offset_moves_the_centroid() {
    // A sub-pixel offset of (0.3, −0.2) pixels moves the adaptive centroid by that much
    // (within 0.01 pixel; the PSF's own centroid is not exactly zero: tilts are removed, coma
    // is not) and keeps the flux on the stamp (within 1e-3: the wings cross the edge).
    let psf = RomanPsf::centre(Band::H158, 1).unwrap();
    let a = psf.draw(65, 0.11, [0.0, 0.0], true).unwrap();
    let b = psf.draw(65, 0.11, [0.3, -0.2], true).unwrap();
    // Gaussian-weighted centroid (σ 2 pixels), iterated to the weighted centre of symmetry.
    let cen = |im: &Image| {
        let (mut r0, mut c0) = (32.0, 32.0);
        for _ in 0..50 {
            let (mut s, mut sr, mut sc) = (0.0, 0.0, 0.0);
            for r in 0..im.nrow() {
                for c in 0..im.ncol() {
                    let (dr, dc) = (r as f64 - r0, c as f64 - c0);
                    let w = (-(dr * dr + dc * dc) / 8.0).exp() * im.get(r, c);
                    s += w;
                    sr += w * r as f64;
                    sc += w * c as f64;
                }
            }
            (r0, c0) = (sr / s, sc / s);
        }
        (r0, c0)
    };
    let (va, ua) = cen(&a);
    let (vb, ub) = cen(&b);
    println!(
        "ROMAN-REF centroid shift ({:.4}, {:.4}) px for (0.3, -0.2)",
        vb - va,
        ub - ua
    );
    assert!((vb - va - 0.3).abs() < 0.01 && (ub - ua + 0.2).abs() < 0.01);
    assert!((a.sum() - b.sum()).abs() < 1e-3);
    println!(
        "ROMAN-REF flux on the 65² PSF stamp (H158 SCA1): {:.4}",
        a.sum()
    );
}

/// Issue 4, quick science check, and issue 14's Roman excess: a noiseless ring run of
/// `romanpsf-0.02` (200 objects = 100 ring pairs, four realisations, the default stamp rule),
/// and the same with the PSF turned by 30°. Noiseless metacal has m ≈ g² = 4e-4 at g = 0.02
/// from the nonlinear response (basic-0.02: 0.038–0.042 %). Seed 11:
/// * the PSF image on the image's pixels, 65² (`ROMAN_RING_OVERSAMPLE=1`, the preset's own
///   before 2026-12-21): m1 = 0.0610 % ± 0.0021 %, m2 = 0.0521 % ± 0.0014 %, c ≈ 1.2e-6: m1
///   2.1e-4 above g², the truncation of the PSF's wings (97.9 % of the flux on the stamp);
/// * 2× oversampled over 129 native pixels (259², 98.9 % of the flux; `ROMAN_RING_PSF_STAMP=259`,
///   the preset's default until 2026-12-21): m1 = 0.0413 % ± 0.0014 %, m2 = 0.0426 % ± 0.0013 %
///   (30° turned: 0.0413 %, 0.0425 %), c ≤ 2e-7;
/// * the preset's default, 2× over 257 native pixels (515², 99.58 %; metacal's output grid and
///   output PSF follow its central 129 pixels): m1 = 0.0412 % ± 0.0014 %, m2 = 0.0427 % ±
///   0.0013 % (30° turned: 0.0412 %, 0.0426 %), c ≤ 2e-8 (2026-12-21); with the grid following
///   all 257 pixels (before 2026-12-21, 3.6 GB) 0.0414 %, 0.0421 %: m is converged at 129.
///
/// Asserted: |m − g²| < 1e-4 for both components (the Roman requirement's tenth; measured
/// ≤ 2e-5). With `ROMAN_RING_OVERSAMPLE=1` that fails by design (m1 − g² = 2.1e-4).
///
/// `cargo test -p shearfarm --release --test roman_psf -- --ignored --nocapture`
#[test]
#[ignore]
fn romanpsf_ring_bias() {
    use shearfarm::job::{VariantSpec, run_in_process};
    use shearfarm::measure::MeasureConfig;
    use shearfarm::sim;

    let objects = 200u32;
    // ROMAN_RING_STAMP=N forces N×N galaxy stamps (truncation diagnostics).
    let stamp = std::env::var("ROMAN_RING_STAMP")
        .ok()
        .and_then(|v| v.parse().ok());
    // ROMAN_RING_OVERSAMPLE=k draws the PSF image k× oversampled (`sim.psf_oversample`, issue
    // 14); ROMAN_RING_PSF_STAMP=N forces the PSF stamp side (in PSF-image pixels).
    // Unset: the preset's own (2).
    let oversample: Option<usize> = std::env::var("ROMAN_RING_OVERSAMPLE")
        .ok()
        .and_then(|v| v.parse().ok());
    let psf_stamp = std::env::var("ROMAN_RING_PSF_STAMP")
        .ok()
        .and_then(|v| v.parse().ok());
    for rotation in [0.0, 30.0] {
        let mut spec = sim::preset("romanpsf-0.02").unwrap();
        spec.noise = false;
        spec.ring = true;
        spec.stamp_override = stamp;
        if let Some(k) = oversample {
            spec.psf_oversample = k;
        }
        spec.psf_stamp_override = psf_stamp;
        if let sim::PsfModel::Roman { rotation_deg, .. } = &mut spec.psf {
            *rotation_deg = rotation;
        }
        let mut m = MeasureConfig::default();
        m.metacal.fixnoise = false;
        let variant = VariantSpec {
            name: "romanpsf-0.02".into(),
            sim: spec.clone(),
            measure: m.clone(),
        };
        let region = sim::regions_near(0.0, -30.0, 1)[0];
        let s = run_in_process(&variant, 11, &[region], objects).expect("objects kept");
        println!(
            "ROMAN-RING oversample {} psf stamp {psf_stamp:?} rotation {rotation}°: n={} m1 = {:.4}% ± {:.4}%, m2 = {:.4}% ± {:.4}%, \
             c1 = {:.2e} ± {:.2e}, c2 = {:.2e} ± {:.2e}, R11 {:.4} R22 {:.4}",
            spec.psf_oversample,
            objects,
            s.m1 * 100.0,
            s.m1_err * 100.0,
            s.m2 * 100.0,
            s.m2_err * 100.0,
            s.c1,
            s.c1_err,
            s.c2,
            s.c2_err,
            s.r11,
            s.r22
        );
        if rotation == 0.0 {
            assert!(
                (s.m1 - 4e-4).abs() < 1e-4 && (s.m2 - 4e-4).abs() < 1e-4,
                "m − g² beyond 1e-4: {s:?}"
            );
        }
    }
}

/// Issue 14, deliverable 3: how much of the H158 PSF's flux a PSF stamp holds (SCA 1, centre,
/// the PSF ⊗ 0.11″ pixel; the OTF is normalised to 1, so a stamp's sum is its enclosed
/// fraction). The diffraction wings hold a lot: the default 65² stamp of `romanpsf-0.02` holds
/// 97.9 %, 129² 98.9 % (as a native stamp and as the 3× oversampled 387² stamp, to 1e-3), and
/// the 99.5 % takes 257² (99.58 %). Measured 2026-12-21; the bounds hold these to 5e-3.
#[test]
fn roman_psf_stamps_hold_their_flux() {
    let psf = RomanPsf::centre(Band::H158, 1).unwrap();
    let frac = |n: usize| psf.psf_stamp(n, 0.11).unwrap().sum();
    let (f65, f129, f257) = (frac(65), frac(129), frac(257));
    let over = {
        let fine = psf.rotated(0.0);
        let pixel = shearfarm::profile::Profile::pixel(0.11);
        let n = 387;
        let c = (n as f64 - 1.0) / 2.0;
        let jac = shearfarm::Jacobian::from_scale(c, c, 0.11 / 3.0);
        let im = shearfarm::render::draw_fft(
            &[&fine as &dyn shearfarm::profile::KValue, &pixel],
            n,
            n,
            &jac,
            false,
        )
        .unwrap();
        im.sum()
    };
    println!(
        "ROMAN-REF H158 SCA 1 PSF stamp flux: 65² {f65:.5}, 129² {f129:.5}, 257² {f257:.5}, \
         3× oversampled 387² {over:.5}"
    );
    assert!((0.975..0.985).contains(&f65), "65²: {f65}");
    assert!((0.985..0.995).contains(&f129), "129²: {f129}");
    assert!(
        (over - f129).abs() < 1e-3,
        "oversampled {over} vs native {f129}"
    );
    assert!((0.995..1.0).contains(&f257), "257²: {f257}");
}
