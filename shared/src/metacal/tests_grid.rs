//! Output-grid size (wrap-around) check and an `#[ignore]`d timing test.
//!
//! Timing: `cargo test -p shearfarm --release --lib metacal::tests_grid::timing -- --ignored --nocapture`.

use super::*;
use crate::jacobian::Jacobian;

/// Pixel-integrated round Gaussian (exact, via erf differences of a separable profile).
fn pixel_gauss(n: usize, scale: f64, sigma: f64, flux: f64, r0: f64, c0: f64) -> Image {
    let e = |a: f64| libm_erf(a / (std::f64::consts::SQRT_2 * sigma));
    let f1 = |x: f64| 0.5 * (e((x + 0.5) * scale) - e((x - 0.5) * scale));
    Image::from_fn(n, n, |r, c| flux * f1(r as f64 - r0) * f1(c as f64 - c0))
}

/// erf by Abramowitz–Stegun 7.1.26 is too crude; use the complementary series/continued
/// fraction to ~1e-15 (enough for test images).
fn libm_erf(x: f64) -> f64 {
    let t = x.abs();
    let v = if t < 2.5 {
        // Taylor series erf(t) = 2/√π Σ (-1)^n t^(2n+1) / (n! (2n+1))
        let mut sum = 0.0;
        let mut term = t;
        let mut n = 0.0;
        loop {
            let c = term / (2.0 * n + 1.0);
            sum += c;
            if c.abs() < 1e-17 {
                break;
            }
            n += 1.0;
            term *= -t * t / n;
        }
        sum * 2.0 / std::f64::consts::PI.sqrt()
    } else {
        // Continued fraction for erfc.
        let mut f = 0.0;
        for k in (1..60).rev() {
            f = (k as f64 / 2.0) / (t + f);
        }
        1.0 - (-t * t).exp() / std::f64::consts::PI.sqrt() / (t + f)
    };
    if x < 0.0 { -v } else { v }
}

/// A `basic-0.02`-like stamp: Gaussian galaxy hlr 1.0″ ⊗ Gaussian PSF hlr 0.089″ with the pixel
/// (0.11″ pixels, 64×64, strongly undersampled PSF), optionally with noise.
pub(crate) fn basic_obs(noise_sigma: f64, seed: u64) -> Observation {
    let n = 64;
    let scale = 0.11;
    let c = 31.5;
    let sg: f64 = 1.0 / 1.177_410_022_515_474_7;
    let sp: f64 = 0.089 / 1.177_410_022_515_474_7;
    let jac = Jacobian::from_scale(c, c, scale);
    // Galaxy ⊗ PSF is a Gaussian of σ² = sg² + sp², then pixel-integrated.
    let mut image = pixel_gauss(n, scale, (sg * sg + sp * sp).sqrt(), 1e4, c, c);
    let mut rng = SfRng::from_seed(seed);
    for v in image.data_mut() {
        *v += noise_sigma * rng.normal();
    }
    let psf = PsfObs::new(pixel_gauss(n, scale, sp, 1.0, c, c), 1e6, jac);
    let w = if noise_sigma > 0.0 {
        1.0 / (noise_sigma * noise_sigma)
    } else {
        1.0
    };
    Observation::simple(image, w, jac, psf)
}

fn maxdiff(a: &Image, b: &Image) -> f64 {
    a.data()
        .iter()
        .zip(b.data())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

fn rmsdiff(a: &Image, b: &Image) -> f64 {
    (a.data()
        .iter()
        .zip(b.data())
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        / a.data().len() as f64)
        .sqrt()
}

fn with_unit_noise(o: &Observation, seed: u64) -> Observation {
    let mut o = o.clone();
    let mut rng = SfRng::from_seed(seed);
    for v in o.image.data_mut() {
        *v = rng.normal();
    }
    o
}

/// Output-grid choice. The default grid (`n_out = 2·max(stamp, 64)`: 128 for 64² stamps, the
/// size GalSim uses) against a doubled one (256), every type:
/// * noiseless `basic-0.02` galaxy (undersampled PSF): agree to 1e-5 of the peak (measured
///   8e-8 for noshear, ~2e-6 for the sheared types, whose k-interpolation grid also changes),
///   i.e. no wrap-around of the signal at the 1e-4 target;
/// * unit white noise: GalSim's recipe cuts the deconvolution sharply at the PSF's maxk, where
///   G/P is still 0.03–0.1, so the operator has long real-space tails and a noise field's
///   pixels depend on the k-sampling at the 1e-3–1e-2 σ level (bounds below: rms 1e-2 σ
///   for a well-sampled PSF and for the undersampled PSF on an odd, pixel-centred stamp).
///   GalSim uses the same 128 grid, so we keep it;
/// * **even-sized PSF stamps centred between pixels** (run with `SHEARFARM_EVEN_PSF=1` to see
///   it): the PSF interpolant's FT vanishes exactly on the Nyquist lines, so for an
///   undersampled PSF the deconvolution hits the 1e5 cap at sheared frequencies near (π, 0),
///   where the target is still ~2e-3: the noise output then depends on which k-points are
///   sampled at the 0.1 σ rms level (measured: 2p, 128 vs 256 grid). This is intrinsic to the
///   recipe; use odd PSF stamps for undersampled PSFs;
/// * a 64-point grid (no padding) is off by ~0.3 σ: real wrap-around (the test can fail).
#[test]
fn output_grid_has_no_wraparound() {
    let cfg = MetacalConfig {
        fixnoise: false,
        ..Default::default()
    };
    let k1 = Knobs {
        out_factor: 1.0,
        offset_grid: true,
    };
    let k2 = Knobs {
        out_factor: 2.0,
        offset_grid: true,
    };
    let k4 = Knobs {
        out_factor: 4.0,
        offset_grid: true,
    };
    let run =
        |o: &Observation, k: Knobs| metacal_with(o, &cfg, &mut SfRng::from_seed(1), k).unwrap();
    let gal = basic_obs(0.0, 1);
    let (a, b) = (run(&gal, k2), run(&gal, k4));
    let peak = b.obs[0].image.max();
    assert!(
        (b.obs[0].image.sum() / 1e4 - 1.0).abs() < 1e-3,
        "flux {}",
        b.obs[0].image.sum()
    );

    let s = super::tests::setup(64, 0.2, 0.5, 0.4, (0.0, 0.0), (0.0, 0.0));
    let well = with_unit_noise(&s.obs, 5);
    let (wa, wb, wc) = (run(&well, k2), run(&well, k4), run(&well, k1));
    let mut under = with_unit_noise(&gal, 6);
    if std::env::var("SHEARFARM_EVEN_PSF").is_err() {
        // Odd PSF stamp centred on a pixel: its interpolant does not vanish on the Nyquist lines.
        let sp: f64 = 0.089 / 1.177_410_022_515_474_7;
        under.psf = PsfObs::new(
            pixel_gauss(65, 0.11, sp, 1.0, 32.0, 32.0),
            1e6,
            Jacobian::from_scale(32.0, 32.0, 0.11),
        );
    }
    let (ua, ub) = (run(&under, k2), run(&under, k4));
    let mut worst_small = 0.0f64;
    for t in 0..5 {
        let d = maxdiff(&a.obs[t].image, &b.obs[t].image) / peak;
        let dw = maxdiff(&wa.obs[t].image, &wb.obs[t].image);
        let rw = rmsdiff(&wa.obs[t].image, &wb.obs[t].image);
        let du = maxdiff(&ua.obs[t].image, &ub.obs[t].image);
        let ru = rmsdiff(&ua.obs[t].image, &ub.obs[t].image);
        let ds = maxdiff(&wc.obs[t].image, &wb.obs[t].image);
        eprintln!(
            "type {t}: galaxy {d:.2e} of peak; noise, well-sampled PSF: max {dw:.2e} rms {rw:.2e} σ; \
             undersampled: max {du:.2e} rms {ru:.2e} σ; 64-grid {ds:.2e} σ"
        );
        assert!(d < 1e-5, "type {t}: galaxy {d:.3e}");
        assert!(
            dw < 2e-2 && rw < 1e-2,
            "type {t}: noise {dw:.3e} / {rw:.3e}"
        );
        assert!(
            du < 2e-2 && ru < 1e-2,
            "type {t}: undersampled noise {du:.3e} / {ru:.3e}"
        );
        worst_small = worst_small.max(ds);
    }
    assert!(
        worst_small > 0.1,
        "the unpadded grid should show wrap-around ({worst_small:.2e})"
    );
}

/// CPU time of this thread in seconds (`/proc/thread-self/schedstat`, Linux), so timings are
/// not inflated by other processes on a loaded machine; falls back to 0.
fn cpu_s() -> f64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| {
            s.split_whitespace()
                .next()
                .and_then(|v| v.parse::<f64>().ok())
        })
        .map_or(0.0, |ns| ns * 1e-9)
}

/// The reconvolver of `obs`'s stamp and PSF stamp geometry for stamp Jacobian `jac` and PSF
/// pixels `psf` (step 0.01, 'gauss' target, the default grids).
pub(crate) fn basic_reconvolver(
    obs: &Observation,
    jac: &Jacobian,
    psf: &[f64],
) -> std::rc::Rc<super::operator::Reconvolver> {
    let (nr, nc) = obs.image.shape();
    let (pr, pc) = obs.psf.image.shape();
    super::operator::reconvolver(
        nr,
        nc,
        jac,
        psf,
        pr,
        pc,
        &obs.psf.jacobian,
        0.01,
        TargetPsf::Gauss,
        2.0,
        true,
        true,
        1.0,
    )
    .unwrap()
}

/// Per-object cost of the full operator (5 types, fixnoise) on a 64×64 `basic-0.02` stamp.
/// Run in release: see the module docs.
#[test]
#[ignore]
fn timing() {
    let obs = basic_obs(1.0, 2);
    let cfg = MetacalConfig::default();
    let mut rng = SfRng::from_seed(3);
    for _ in 0..20 {
        metacal(&obs, &cfg, &mut rng).unwrap();
    }
    let n = 300;
    let (t0, c0) = (std::time::Instant::now(), cpu_s());
    for _ in 0..n {
        std::hint::black_box(metacal(&obs, &cfg, &mut rng).unwrap());
    }
    let (dt, dc) = (
        t0.elapsed().as_secs_f64() / n as f64,
        (cpu_s() - c0) / n as f64,
    );
    eprintln!(
        "metacal 64x64, 5 types, fixnoise (PSF cached): wall {:.3} ms, cpu {:.3} ms per object",
        dt * 1e3,
        dc * 1e3
    );
    let cfg2 = MetacalConfig {
        target: TargetPsf::AzGauss,
        ..cfg.clone()
    };
    let (t0, c0) = (std::time::Instant::now(), cpu_s());
    for _ in 0..n {
        std::hint::black_box(metacal(&obs, &cfg2, &mut rng).unwrap());
    }
    let (dt, dc) = (
        t0.elapsed().as_secs_f64() / n as f64,
        (cpu_s() - c0) / n as f64,
    );
    eprintln!(
        "azgauss: wall {:.3} ms, cpu {:.3} ms per object",
        dt * 1e3,
        dc * 1e3
    );
    // A new PSF for every object (no cache hit): perturb one PSF pixel.
    let mut o2 = obs.clone();
    let m = 30;
    let (t0, c0) = (std::time::Instant::now(), cpu_s());
    for i in 0..m {
        o2.psf.image.set(0, 0, 1e-12 * (i + 1) as f64);
        std::hint::black_box(metacal(&o2, &cfg, &mut rng).unwrap());
    }
    let (dt, dc) = (
        t0.elapsed().as_secs_f64() / m as f64,
        (cpu_s() - c0) / m as f64,
    );
    eprintln!(
        "uncached PSF: wall {:.3} ms, cpu {:.3} ms per object",
        dt * 1e3,
        dc * 1e3
    );
}

/// Stage timings (diagnostic): `cargo test -p shearfarm --lib metacal::tests_grid::stages -- --ignored --nocapture`.
#[test]
#[ignore]
fn stages() {
    use super::operator::build_psf;
    use num_complex::Complex64 as C64;
    let obs = basic_obs(1.0, 2);
    let (nr, nc) = obs.image.shape();
    let z: Vec<C64> = obs
        .image
        .data()
        .iter()
        .map(|&v| C64::new(v, 0.5 * v))
        .collect();
    let n = 50;
    let t0 = cpu_s();
    for _ in 0..n {
        std::hint::black_box(
            build_psf(
                obs.psf.image.data(),
                nr,
                nc,
                &obs.psf.jacobian,
                TargetPsf::Gauss,
                true,
            )
            .unwrap(),
        );
    }
    let t1 = (cpu_s() - t0) / n as f64;
    let rec = |psf: &[f64]| basic_reconvolver(&obs, &obs.jacobian, psf);
    let mut psf = obs.psf.image.data().to_vec();
    let t0 = cpu_s();
    for i in 0..n {
        // a different PSF each time defeats the cache
        psf[0] = 1e-15 * (i + 1) as f64;
        std::hint::black_box(rec(&psf));
    }
    let t2 = (cpu_s() - t0) / n as f64;
    let r = rec(obs.psf.image.data());
    let t0 = cpu_s();
    for _ in 0..n {
        std::hint::black_box(r.apply(&z, true));
    }
    let t3 = (cpu_s() - t0) / n as f64;
    // Reference workload to judge how loaded the machine is: 1000 complex FFTs of length 256.
    let mut buf = vec![C64::new(1.0, 0.5); 256 * 1000];
    let t0 = cpu_s();
    let (w0, reps) = (std::time::Instant::now(), 100);
    for _ in 0..reps {
        super::kgrid::with_fft(256, rustfft::FftDirection::Forward, |f| f.process(&mut buf));
    }
    let per = 1e6 / (1000.0 * reps as f64);
    eprintln!(
        "reference 256-point complex FFT: cpu {:.3} µs, wall {:.3} µs",
        (cpu_s() - t0) * per,
        w0.elapsed().as_secs_f64() * per
    );
    eprintln!(
        "cpu: psf model+target {:.3} ms, full reconvolver (uncached) {:.3} ms, apply 5 types {:.3} ms",
        t1 * 1e3,
        t2 * 1e3,
        t3 * 1e3
    );
}

/// Statistical check of noise symmetrisation (heavy; run with
/// `cargo test -p shearfarm --release --lib metacal::tests_grid::fixnoise_cancels -- --ignored --nocapture`):
/// metacal makes white noise anisotropically correlated by the applied shear (for 1p the
/// deconvolution-boosted high-k noise is pushed to higher k along u = columns, so the lag-1
/// correlation along columns drops below that along rows; measured −1.5e-2 ± 8e-4 of the
/// variance). With fixnoise the
/// 90°-rotated noise term cancels that anisotropy. Over 400 independent noise-only stamps we
/// require the no-fixnoise anisotropy to be > 5σ and the fixnoise one within 3σ of zero (σ from
/// the scatter between stamps). Measured with fixnoise: −1.0e-3 ± 7.8e-4.
#[test]
#[ignore]
fn fixnoise_cancels_noise_anisotropy() {
    let s = super::tests::setup(64, 0.2, 0.5, 0.4, (0.0, 0.0), (0.0, 0.0));
    let n = 64;
    let aniso = |im: &Image| {
        let d = im.data();
        let (mut cc, mut cr, mut v) = (0.0, 0.0, 0.0);
        for r in 8..n - 9 {
            for c in 8..n - 9 {
                let x = d[r * n + c];
                v += x * x;
                cc += x * d[r * n + c + 1];
                cr += x * d[(r + 1) * n + c];
            }
        }
        (cc - cr) / v
    };
    let stats = |xs: &[f64]| {
        let m = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (xs.len() - 1) as f64;
        (m, (var / xs.len() as f64).sqrt())
    };
    let (mut a_no, mut a_fix) = (Vec::new(), Vec::new());
    for i in 0..400u64 {
        let mut o = s.obs.clone();
        let mut rng = SfRng::for_key(11, crate::rng::Purpose::Other, &[i]);
        for v in o.image.data_mut() {
            *v = rng.normal();
        }
        o.weight = Image::filled(n, n, 1.0);
        let no = metacal(
            &o,
            &MetacalConfig {
                fixnoise: false,
                ..Default::default()
            },
            &mut rng,
        )
        .unwrap();
        let fx = metacal(&o, &MetacalConfig::default(), &mut rng).unwrap();
        a_no.push(aniso(&no.obs[1].image));
        a_fix.push(aniso(&fx.obs[1].image));
    }
    let (mn, sn) = stats(&a_no);
    let (mf, sf) = stats(&a_fix);
    eprintln!("1p lag-1 anisotropy: no fixnoise {mn:.2e} ± {sn:.1e}, fixnoise {mf:.2e} ± {sf:.1e}");
    assert!(mn.abs() > 5.0 * sn, "no-fixnoise anisotropy not detected");
    assert!(mf.abs() < 3.0 * sf, "fixnoise anisotropy {mf} ± {sf}");
}

/// With a diagonal Jacobian the 2m type is evaluated as the mirror of 2p's plan (one set of
/// weights for both); with a rotated one every sheared type has its own plan. Both give the
/// analytic-equivalent images checked elsewhere; here the dispatch itself is checked.
#[test]
fn two_m_mirrors_two_p_only_for_a_diagonal_jacobian() {
    let obs = basic_obs(1.0, 3);
    let rec = |jac: &Jacobian| basic_reconvolver(&obs, jac, obs.psf.image.data());
    assert_eq!(
        rec(&obs.jacobian).mirror_of,
        [None, None, None, None, Some(3)]
    );
    let (s, c) = (0.3f64.sin(), 0.3f64.cos());
    let rot = Jacobian::new(31.5, 31.5, 0.11 * c, -0.11 * s, 0.11 * s, 0.11 * c);
    assert_eq!(rec(&rot).mirror_of, [None; 5]);
}

/// A Gaussian of σ `sigma` (arcsec) ⊗ a `box_`-arcsec pixel, point-sampled at the centres of
/// `fine`-arcsec pixels about `(c, c)`: an oversampled PSF image, as `sim.psf_oversample` draws it.
fn boxed_gauss(n: usize, fine: f64, box_: f64, sigma: f64, c: f64) -> Image {
    let e = |a: f64| libm_erf(a / (std::f64::consts::SQRT_2 * sigma));
    let f1 = |x: f64| 0.5 * (e(x * fine + 0.5 * box_) - e(x * fine - 0.5 * box_));
    Image::from_fn(n, n, |r, c2| f1(r as f64 - c) * f1(c2 as f64 - c))
}

/// An oversampled PSF image sizes metacal's output grid by its extent in image pixels: a 3×
/// oversampled 99² PSF stamp (33 image pixels) gives a 64-pixel stamp the 128 grid a native
/// 33² stamp gives, where the grid used to follow the 99 PSF-image pixels (256). The smaller grid
/// is accurate for the signal: the five images of a small galaxy (hlr 0.2″, the undersampled PSF
/// of FWHM 1.6 pixels) agree with those on a 3× larger grid (384) to 1e-5 of the peak (measured
/// ≤ 1e-8). Unit noise moves by 1.3e-2 σ rms (bound 2e-2): with an oversampled PSF image the
/// deconvolution reaches the native pixel's sinc null at 2π/0.11″, where `1/P` hits GalSim's
/// 1e5 cap while the target is still 6e-7, and that sharp feature gives the operator long
/// real-space tails. The noise is not converged on any grid (measured rms between the 256, 384
/// and 512 grids: 3–8e-3 σ), so the larger grid buys nothing; what the noise does to m is
/// measured by the paired experiments (`docs/science.md`).
#[test]
fn oversampled_psf_sizes_the_grid_by_its_extent_in_image_pixels() {
    use super::operator::{psf_extent, sizes};
    let scale = 0.11;
    let native = Jacobian::from_scale(16.0, 16.0, scale);
    let fine = Jacobian::from_scale(49.0, 49.0, scale / 3.0);
    let ijac = Jacobian::from_scale(31.5, 31.5, scale);
    assert_eq!(psf_extent(33, 33, &native, &ijac), (33, 33));
    assert_eq!(psf_extent(99, 99, &fine, &ijac), (33, 33));
    assert_eq!(psf_extent(98, 98, &fine, &ijac), (33, 33));
    assert_eq!(psf_extent(387, 387, &fine, &ijac), (129, 129));
    let singular = Jacobian::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    assert_eq!(psf_extent(33, 33, &singular, &ijac), (33, 33));
    assert_eq!(psf_extent(33, 33, &native, &singular), (33, 33));
    assert_eq!(sizes(64, 64, psf_extent(99, 99, &fine, &ijac), 2.0).0, 128);
    // The Roman PSF's 99.5 % stamp (2× over 257 native pixels) sizes the grid as its 129-pixel
    // core does: the grid follows at most GRID_PSF_EXTENT_MAX image pixels of PSF.
    let fine2 = Jacobian::from_scale(257.0, 257.0, scale / 2.0);
    assert_eq!(psf_extent(515, 515, &fine2, &ijac), (258, 258));
    assert_eq!(
        sizes(128, 128, (258, 258), 2.0),
        sizes(128, 128, (129, 129), 2.0)
    );
    assert_eq!(sizes(128, 128, (129, 129), 2.0).0, 384);
    assert_eq!(sizes(200, 200, (258, 258), 2.0).0, 512);
    // ... and its output PSF stamp is cut to the same 129 image pixels (parity kept)
    use super::operator::output_psf_shape;
    assert_eq!(output_psf_shape(515, 515, &fine2, &ijac), (259, 259));
    assert_eq!(output_psf_shape(514, 514, &fine2, &ijac), (258, 258));
    assert_eq!(output_psf_shape(259, 259, &fine2, &ijac), (259, 259));
    assert_eq!(output_psf_shape(201, 65, &native, &ijac), (129, 65));
    assert_eq!(output_psf_shape(387, 387, &fine, &ijac), (387, 387));
    assert_eq!(
        sizes(64, 64, (99, 99), 2.0).0,
        256,
        "the old rule, for the record"
    );

    let sp: f64 = 0.176 / 2.354_820_045_030_949;
    let sg: f64 = 0.2 / 1.177_410_022_515_474_7;
    let image = pixel_gauss(64, scale, (sg * sg + sp * sp).sqrt(), 1e4, 31.5, 31.5);
    let psf = PsfObs::new(boxed_gauss(99, scale / 3.0, scale, sp, 49.0), 1e6, fine);
    let gal = Observation::simple(image, 1.0, ijac, psf);
    let cfg = MetacalConfig {
        fixnoise: false,
        ..Default::default()
    };
    let run = |o: &Observation, out_factor: f64| {
        let k = Knobs {
            out_factor,
            offset_grid: true,
        };
        metacal_with(o, &cfg, &mut SfRng::from_seed(1), k).unwrap()
    };
    let (a, b) = (run(&gal, 2.0), run(&gal, 6.0));
    let noisy = with_unit_noise(&gal, 7);
    let (na, nb) = (run(&noisy, 2.0), run(&noisy, 6.0));
    let peak = b.obs[0].image.max();
    for t in 0..5 {
        let d = maxdiff(&a.obs[t].image, &b.obs[t].image) / peak;
        let rn = rmsdiff(&na.obs[t].image, &nb.obs[t].image);
        eprintln!("type {t}: galaxy {d:.2e} of peak; unit noise rms {rn:.2e} σ");
        assert!(d < 1e-5, "type {t}: galaxy {d:.3e} of the peak");
        assert!(rn < 2e-2, "type {t}: noise rms {rn:.3e} σ");
    }
}

/// A PSF stamp wider than `GRID_PSF_EXTENT_MAX` image pixels (a 2× oversampled 515², as the
/// Roman PSF's 99.5 %-flux stamp) gives the output grid and the output PSF stamp of the 259²
/// stamp cut from its centre: the same output PSF shape and centre, and galaxy images that
/// agree to 1e-6 of the peak (the two PSF tables are different DFT grids; measured 1.7e-13).
#[test]
fn a_psf_stamp_beyond_the_grid_extent_measures_as_its_core() {
    let scale = 0.11;
    let sp: f64 = 0.176 / 2.354_820_045_030_949;
    let sg: f64 = 0.2 / 1.177_410_022_515_474_7;
    let ijac = Jacobian::from_scale(47.5, 47.5, scale);
    let image = pixel_gauss(96, scale, (sg * sg + sp * sp).sqrt(), 1e4, 47.5, 47.5);
    let obs = |n: usize| {
        let c = (n as f64 - 1.0) / 2.0;
        let fine = Jacobian::from_scale(c, c, scale / 2.0);
        let psf = PsfObs::new(boxed_gauss(n, scale / 2.0, scale, sp, c), 1e6, fine);
        Observation::simple(image.clone(), 1.0, ijac, psf)
    };
    let cfg = MetacalConfig {
        fixnoise: false,
        ..Default::default()
    };
    let run = |o: &Observation| metacal(o, &cfg, &mut SfRng::from_seed(1)).unwrap();
    let (big, core) = (run(&obs(515)), run(&obs(259)));
    let peak = core.obs[0].image.max();
    for t in 0..5 {
        let (pb, pc) = (&big.obs[t].psf, &core.obs[t].psf);
        assert_eq!(pb.image.shape(), (259, 259), "type {t}");
        assert_eq!(pb.jacobian, pc.jacobian, "type {t}");
        let dp = maxdiff(&pb.image, &pc.image) / pc.image.max();
        let d = maxdiff(&big.obs[t].image, &core.obs[t].image) / peak;
        eprintln!("type {t}: galaxy {d:.2e} of the peak, PSF {dp:.2e}");
        assert!(d < 1e-6 && dp < 1e-12, "type {t}: galaxy {d:e}, PSF {dp:e}");
    }
}

/// `metacal.grid`: `galsim` leaves the PSF stamp out of the grid (a 64-pixel stamp with a
/// native 65² PSF: 128 instead of 192, the size GalSim uses), `wide` doubles the default; the
/// default is bit-identical to the internal default knobs, and the three differ on such a stamp.
#[test]
fn output_grid_modes_size_the_grid_as_documented() {
    let mut obs = basic_obs(0.0, 3);
    let sp: f64 = 0.089 / 1.177_410_022_515_474_7;
    obs.psf = PsfObs::new(
        pixel_gauss(65, 0.11, sp, 1.0, 32.0, 32.0),
        1e6,
        Jacobian::from_scale(32.0, 32.0, 0.11),
    );
    let run = |grid: OutputGrid| {
        let cfg = MetacalConfig {
            fixnoise: false,
            grid,
            ..Default::default()
        };
        metacal(&obs, &cfg, &mut SfRng::from_seed(1)).unwrap()
    };
    let (d, g, w) = (
        run(OutputGrid::Default),
        run(OutputGrid::Galsim),
        run(OutputGrid::Wide),
    );
    let k = metacal_with(
        &obs,
        &MetacalConfig {
            fixnoise: false,
            ..Default::default()
        },
        &mut SfRng::from_seed(1),
        Knobs::default(),
    )
    .unwrap();
    assert_eq!(d, k);
    let peak = d.obs[0].image.max();
    for t in 1..5 {
        let dg = maxdiff(&d.obs[t].image, &g.obs[t].image) / peak;
        let dw = maxdiff(&d.obs[t].image, &w.obs[t].image) / peak;
        assert!(
            dg > 0.0 && dw > 0.0,
            "type {t}: the grids should differ ({dg:e}, {dw:e})"
        );
        assert!(
            dg < 1e-4 && dw < 1e-4,
            "type {t}: {dg:e}, {dw:e} of the peak"
        );
    }
    use super::operator::sizes;
    assert_eq!(sizes(64, 64, (65, 65), 2.0).0, 192);
    assert_eq!(sizes(64, 64, (0, 0), 2.0).0, 128);
    assert_eq!(sizes(64, 64, (65, 65), 4.0).0, 384);
}

/// `metacal.grid` reads from a campaign's JSON/TOML by name, and the default is not written
/// (campaign fingerprints from before the setting keep their value).
#[test]
fn output_grid_setting_reads_by_name_and_default_is_not_written() {
    let c: MetacalConfig = serde_json::from_str(r#"{"grid": "wide"}"#).unwrap();
    assert_eq!(c.grid, OutputGrid::Wide);
    let c: MetacalConfig = serde_json::from_str(r#"{"grid": "galsim"}"#).unwrap();
    assert_eq!(c.grid, OutputGrid::Galsim);
    assert!(serde_json::from_str::<MetacalConfig>(r#"{"grid": "huge"}"#).is_err());
    let v = serde_json::to_value(MetacalConfig::default()).unwrap();
    assert!(v.get("grid").is_none(), "{v}");
    let v = serde_json::to_value(MetacalConfig {
        grid: OutputGrid::Wide,
        ..Default::default()
    })
    .unwrap();
    assert_eq!(v["grid"], "wide");
}
