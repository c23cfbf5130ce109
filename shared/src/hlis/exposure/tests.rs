//! Tests of the exposures: the WCS against `galsim.roman` (known answers written by
//! `scripts/galsim_roman_wcs_reference.py ref`), pixel areas, rotation with the position angle,
//! coverage statistics, determinism and bad input.

use super::wcs::{ScaWcs, active_area_deg2, nominal};
use super::*;
use crate::image::Image;
use crate::sim::regions::{pixel_of, position_in_pixel};
use serde_json::Value;
use std::f64::consts::FRAC_PI_2;

const REFERENCE: &str = include_str!("../../../data/roman/wcs/galsim_wcs_reference.json");

fn reference() -> Value {
    serde_json::from_str(REFERENCE).expect("reference JSON parses")
}

fn f(v: &Value, k: &str) -> f64 {
    v[k].as_f64().unwrap_or_else(|| panic!("field {k}"))
}

fn visit_of(p: &Value, band: Band) -> Visit {
    Visit {
        id: 0,
        band,
        ra: f(p, "pointing_ra"),
        dec: f(p, "pointing_dec"),
        pa: f(p, "pa_deg").to_radians(),
    }
}

/// Angular distance in arcsec between two (ra, dec) radian positions.
fn dist_arcsec(a: (f64, f64), b: (f64, f64)) -> f64 {
    crate::sim::regions::angular_distance_deg(
        (a.0.to_degrees(), a.1.to_degrees()),
        (b.0.to_degrees(), b.1.to_degrees()),
    ) * 3600.0
}

/// GalSim's `getWCS(..., PA_is_FPA=True)[sca]` at 105 (pointing, PA, SCA, pixel) points: the
/// pixel's sky position within 1e-8″ and the local Jacobian within 1e-9″ per pixel (relative
/// 1e-8) of GalSim's `wcs.local` (measured: 1.4e-10″ and 4.4e-11″/pixel), so the pixel area
/// |det| to 1e-8 relative; the inverse map returns the pixel within 1e-7 pixel.
#[test]
fn jacobian_matches_galsim_reference() {
    let r = reference();
    let points = r["points"].as_array().unwrap();
    assert!(points.len() > 50);
    let (mut worst_pos, mut worst_jac, mut worst_inv) = (0.0f64, 0.0f64, 0.0f64);
    let mut worst_det = 0.0f64;
    for p in points {
        let v = visit_of(p, Band::H158);
        let sca = p["sca"].as_u64().unwrap() as u8;
        let (x, y) = (f(p, "x"), f(p, "y"));
        let w = v.sca_wcs(sca).unwrap();
        let world = w.to_world(x, y);
        let want = (f(p, "ra").to_radians(), f(p, "dec").to_radians());
        worst_pos = worst_pos.max(dist_arcsec(world, want));
        let j = w.local(x, y);
        for (got, key) in [
            (j.dudcol, "dudx"),
            (j.dudrow, "dudy"),
            (j.dvdcol, "dvdx"),
            (j.dvdrow, "dvdy"),
        ] {
            worst_jac = worst_jac.max((got - f(p, key)).abs());
        }
        let gdet = f(p, "dudx") * f(p, "dvdy") - f(p, "dudy") * f(p, "dvdx");
        worst_det = worst_det.max((j.det() / gdet - 1.0).abs());
        let (xi, yi) = w.to_image(want.0, want.1).unwrap();
        worst_inv = worst_inv.max((xi - x).abs().max((yi - y).abs()));
    }
    eprintln!(
        "WCS vs GalSim over {} points: position {worst_pos:.2e}″, Jacobian {worst_jac:.2e}″/pix, det {worst_det:.2e} relative, inverse {worst_inv:.2e} pix",
        points.len()
    );
    assert!(worst_pos < 1e-8, "position differs by {worst_pos}″");
    assert!(worst_jac < 1e-9, "Jacobian differs by {worst_jac}″/pixel");
    assert!(worst_inv < 1e-7, "inverse differs by {worst_inv} pixel");
    assert!(
        worst_det < 1e-8,
        "pixel area differs by {worst_det} relative"
    );
}

/// `galsim.roman.findSCA` at 360 random positions within 0.55° of the pointings: the same SCA
/// (or none: chip gaps and outside the FPA) and the same pixel position, through
/// `object_epochs` with one visit.
#[test]
fn sca_assignment_matches_galsim_find_sca() {
    let r = reference();
    let finds = r["finds"].as_array().unwrap();
    let spec = ExposureSpec::default();
    let (mut on, mut off) = (0, 0);
    for p in finds {
        let v = visit_of(p, Band::J129);
        let e = object_epochs(&spec, &[v], f(p, "ra"), f(p, "dec")).unwrap();
        match p["sca"].as_u64() {
            None => {
                assert!(e.is_empty(), "GalSim: no SCA, got {:?}", e[0].sca);
                off += 1;
            }
            Some(s) => {
                assert_eq!(e.len(), 1, "GalSim: SCA {s}, got none");
                assert_eq!(e[0].sca as u64, s);
                assert!((e[0].sca_pos[0] - f(p, "x")).abs() < 1e-6);
                assert!((e[0].sca_pos[1] - f(p, "y")).abs() < 1e-6);
                on += 1;
            }
        }
    }
    assert!(on > 50 && off > 50, "on {on}, off {off}");
}

/// |det J| is the local pixel area with the distortion: at every SCA's centre and corners it is
/// 0.0111–0.0120 arcsec² (the nominal 0.11″² = 0.0121 less 2–8 %: the per-SCA linear terms),
/// equals GalSim's at the reference points (via `jacobian_matches_galsim_reference`) and the
/// area spanned by the sky positions of the pixel's corners; it varies by < 1e-4 across an SCA.
/// The undistorted Jacobian is 0.11″ times an orthogonal matrix with the same parity.
#[test]
fn det_is_the_local_pixel_area() {
    let pointing = (1.2f64, -0.5f64);
    let pa = 0.3;
    let (mut lo, mut hi) = (f64::MAX, 0.0f64);
    for sca in 1..=N_SCA {
        let w = ScaWcs::new(sca, pointing, pa).unwrap();
        let centre = w.local(2044.0, 2044.0).area();
        for (x, y) in [
            (2044.0, 2044.0),
            (1.0, 1.0),
            (4088.0, 1.0),
            (1.0, 4088.0),
            (4088.0, 4088.0),
        ] {
            let j = w.local(x, y);
            let area = j.area();
            lo = lo.min(area);
            hi = hi.max(area);
            assert!((area / centre - 1.0).abs() < 1e-4, "SCA {sca} ({x}, {y})");
            // sky area of the parallelogram spanned by ±0.5-pixel steps, in the local tangent plane
            let c = w.to_world(x, y);
            let uv = |px: f64, py: f64| {
                let s = w.to_world(px, py);
                let (u, v) = project(c, s.0, s.1).unwrap();
                (u * 206_264.806_247, v * 206_264.806_247)
            };
            let (ax, bx) = (uv(x + 0.5, y), uv(x - 0.5, y));
            let (ay, by) = (uv(x, y + 0.5), uv(x, y - 0.5));
            let sky = ((ax.0 - bx.0) * (ay.1 - by.1) - (ax.1 - bx.1) * (ay.0 - by.0)).abs();
            assert!(
                (sky / area - 1.0).abs() < 1e-9,
                "SCA {sca}: {sky} vs {area}"
            );
            assert!(j.det() < 0.0, "GalSim's Roman WCS has det < 0 (u West)");
            let n = nominal(&j, PIXEL_SCALE);
            assert!((n.det() + PIXEL_SCALE * PIXEL_SCALE).abs() < 1e-15);
            let m = n.uv_matrix();
            let dot = m[0][0] * m[0][1] + m[1][0] * m[1][1];
            assert!(dot.abs() < 1e-15, "columns orthogonal");
            // the nominal map keeps the orientation: close to J/scale
            let jm = j.uv_matrix();
            let s = area.sqrt();
            for a in 0..2 {
                for b in 0..2 {
                    assert!((jm[a][b] / s - m[a][b] / PIXEL_SCALE).abs() < 0.03);
                }
            }
        }
    }
    eprintln!("pixel area over the 18 SCAs: {lo:.5} – {hi:.5} arcsec² (nominal 0.0121)");
    assert!(lo > 0.0121 * 0.90 && hi < 0.0121 * 1.0, "{lo} – {hi}");
}

/// Rotation matrix (u, v) counter-clockwise by `t` (position angle east of north).
fn rot(t: f64) -> [[f64; 2]; 2] {
    let (s, c) = t.sin_cos();
    [[c, -s], [s, c]]
}

fn matmul(a: [[f64; 2]; 2], b: [[f64; 2]; 2]) -> [[f64; 2]; 2] {
    [
        [
            a[0][0] * b[0][0] + a[0][1] * b[1][0],
            a[0][0] * b[0][1] + a[0][1] * b[1][1],
        ],
        [
            a[1][0] * b[0][0] + a[1][1] * b[1][0],
            a[1][0] * b[0][1] + a[1][1] * b[1][1],
        ],
    ]
}

/// The epoch of the object sitting on pixel (x, y) of `sca` in a visit with FPA position angle
/// `pa` pointing at (ra, dec) degrees.
fn epoch_at(spec: &ExposureSpec, sca: u8, x: f64, y: f64, ra: f64, dec: f64, pa: f64) -> Epoch {
    let v = Visit {
        id: 3,
        band: Band::H158,
        ra,
        dec,
        pa,
    };
    let (ora, odec) = v.sca_wcs(sca).unwrap().to_world(x, y);
    let e = object_epochs(spec, &[v], ora.to_degrees(), odec.to_degrees()).unwrap();
    assert_eq!(e.len(), 1);
    assert_eq!(e[0].sca, sca);
    assert!((e[0].sca_pos[0] - x).abs() < 1e-6 && (e[0].sca_pos[1] - y).abs() < 1e-6);
    e[0].clone()
}

/// Turning the position angle by θ turns the local Jacobian by θ on the sky: J(pa + θ) =
/// R(θ)·J(pa) for the object on the same pixel, within 2e-5 relative at the equator (the
/// residual, ~1e-5, is the change of local north across the 0.5° field, second order in the
/// field offset); at Dec −60° the rotation differs from θ by the turn of local north between the
/// object's two sky positions, bounded by 2·r·tan 60° for an object r degrees from the pointing
/// (GalSim's `pa_sca` term; its exact value is checked against GalSim in
/// `jacobian_matches_galsim_reference`).
#[test]
fn rotating_the_pa_rotates_the_jacobian() {
    for distortion in [true, false] {
        let spec = ExposureSpec {
            distortion,
            ..ExposureSpec::default()
        };
        for (sca, x, y) in [
            (5u8, 1000.0, 3000.0),
            (12, 2044.0, 2044.0),
            (16, 3500.5, 10.25),
        ] {
            let base = epoch_at(&spec, sca, x, y, 30.0, 0.0, 0.35);
            for theta in [30f64.to_radians(), FRAC_PI_2, 200f64.to_radians()] {
                let e = epoch_at(&spec, sca, x, y, 30.0, 0.0, 0.35 + theta);
                let want = matmul(rot(theta), base.jacobian.uv_matrix());
                let got = e.jacobian.uv_matrix();
                for a in 0..2 {
                    for b in 0..2 {
                        assert!(
                            (got[a][b] - want[a][b]).abs() < 2e-5 * PIXEL_SCALE,
                            "SCA {sca} θ {theta}: {got:?} vs {want:?}"
                        );
                    }
                }
                // and it is not the unrotated one
                let j0 = base.jacobian.uv_matrix();
                assert!((got[0][0] - j0[0][0]).abs() + (got[0][1] - j0[0][1]).abs() > 0.01);
            }
            // far south: the rotation angle differs from θ by the change of local north only
            let b = epoch_at(&spec, sca, x, y, 30.0, -60.0, 0.35)
                .jacobian
                .uv_matrix();
            let e = epoch_at(&spec, sca, x, y, 30.0, -60.0, 0.35 + FRAC_PI_2)
                .jacobian
                .uv_matrix();
            let ang = |m: [[f64; 2]; 2]| m[1][0].atan2(m[0][0]);
            let d = (ang(e) - ang(b) - FRAC_PI_2 + std::f64::consts::PI).rem_euclid(TAU)
                - std::f64::consts::PI;
            // bound: the object sits r ≤ |crval| + 0.09° from the pointing, where local north is
            // turned by at most r·tan|δ| (meridians converge); two PAs differ by twice that
            let t = super::wcs::tables().unwrap();
            let r = t.crval_u_deg[sca as usize].hypot(t.crval_v_deg[sca as usize]) + 0.09;
            let bound = (2.0 * r * 60f64.to_radians().tan()).to_radians();
            assert!(d.abs() < bound, "SCA {sca}: {d} rad, bound {bound}");
            assert!(
                d.abs() > 1e-4,
                "SCA {sca}: north turns across the field at Dec −60°"
            );
        }
    }
}

/// Gaussian-weighted (σ = 0.25″, round) second moments (Muu, Muv, Mvv) of a sky-aligned image
/// with u along columns, arcsec².
fn moments(im: &Image, scale: f64) -> [f64; 3] {
    let (n, m) = (im.nrow(), im.ncol());
    let (cr, cc) = ((n as f64 - 1.0) / 2.0, (m as f64 - 1.0) / 2.0);
    let (mut s, mut uu, mut uv, mut vv) = (0.0, 0.0, 0.0, 0.0);
    for r in 0..n {
        for c in 0..m {
            let (v, u) = ((r as f64 - cr) * scale, (c as f64 - cc) * scale);
            let w = (-(u * u + v * v) / (2.0 * 0.25 * 0.25)).exp() * im.get(r, c);
            s += w;
            uu += w * u * u;
            uv += w * u * v;
            vv += w * v * v;
        }
    }
    [uu / s, uv / s, vv / s]
}

/// The epoch PSF turns with the position angle (the paper's Fig. 2): drawn on a sky-aligned
/// grid at PA and PA + 90°, its second-moment tensor is the rotated one to 1e-4 relative, and the
/// image is the 90°-rotated image pixel by pixel to 1e-4 of the peak; the tensor is anisotropic
/// enough (|Muu − Mvv| or |Muv| ≥ 20× the tolerance) that an unrotated PSF would fail.
#[test]
fn psf_rotates_with_the_position_angle() {
    let spec = ExposureSpec::default();
    let (sca, x, y) = (7u8, 2044.0, 2044.0);
    let a = epoch_at(&spec, sca, x, y, 30.0, 0.0, 0.2);
    let b = epoch_at(&spec, sca, x, y, 30.0, 0.0, 0.2 + FRAC_PI_2);
    assert_eq!(a.psf_key, b.psf_key);
    let (n, scale) = (41, 0.055);
    let ia = epoch_psf(&a)
        .unwrap()
        .draw(n, scale, [0.0, 0.0], true)
        .unwrap();
    let ib = epoch_psf(&b)
        .unwrap()
        .draw(n, scale, [0.0, 0.0], true)
        .unwrap();
    let [auu, auv, avv] = moments(&ia, scale);
    let [buu, buv, bvv] = moments(&ib, scale);
    // R(90°): u → v, v → −u, so Muu' = Mvv, Mvv' = Muu, Muv' = −Muv
    let t = auu + avv;
    let tol = 1e-4 * t;
    eprintln!(
        "PSF moments at PA: ({auu:.5}, {auv:.5}, {avv:.5}); at PA+90°: ({buu:.5}, {buv:.5}, {bvv:.5})"
    );
    assert!((buu - avv).abs() < tol && (bvv - auu).abs() < tol && (buv + auv).abs() < tol);
    assert!(
        (auu - avv).abs().max(2.0 * auv.abs()) > 20.0 * tol,
        "PSF too round for the test to mean anything"
    );
    // pixel by pixel: B(r, c) = A rotated by 90° counter-clockwise in (u, v)
    let peak = ia.data().iter().cloned().fold(0.0, f64::max);
    let mut worst = 0.0f64;
    for r in 0..n {
        for c in 0..n {
            // a sky point (u, v) in B came from R(−90°)(u, v) = (v, −u) in A
            let (ar, ac) = (n - 1 - c, r);
            worst = worst.max((ib.get(r, c) - ia.get(ar, ac)).abs());
        }
    }
    assert!(worst < 1e-4 * peak, "worst {worst} of peak {peak}");
}

/// Objects spread over a region's area (seeded).
fn region_objects(region: u64, n: usize) -> Vec<(f64, f64)> {
    let mut rng = SfRng::for_key(5, Purpose::Other, &[region]);
    (0..n)
        .map(|_| position_in_pixel(&mut rng, region))
        .collect()
}

fn mean_epochs(
    spec: &ExposureSpec,
    band: Band,
    seed: u64,
    region: u64,
    n: usize,
) -> (f64, Vec<usize>) {
    let visits = region_visits(spec, band, seed, region).unwrap();
    let counts: Vec<usize> = region_objects(region, n)
        .into_iter()
        .map(|(ra, dec)| object_epochs(spec, &visits, ra, dec).unwrap().len())
        .collect();
    (counts.iter().sum::<usize>() as f64 / n as f64, counts)
}

/// Default (centred) layout, 8 visits: over 8 regions × 3 bands × 300 objects the mean is
/// about 6 epochs per band (asserted in [5.6, 6.4]); the region centre is seen in every visit;
/// objects near chip gaps and region edges get fewer (at least 30 % miss a visit), none more
/// than 8.
#[test]
fn centred_layout_mean_epochs() {
    let spec = ExposureSpec::default();
    let regions = [
        pixel_of(9.5, -44.0),
        pixel_of(53.0, -28.1),
        pixel_of(150.0, 2.2),
        1_234_567,
        2_285_117,
        17,
        3_000_000,
        800_000,
    ];
    let (mut sum, mut n, mut fewer) = (0.0, 0, 0);
    let mut hist = [0usize; 9];
    for &reg in &regions {
        for band in [Band::J129, Band::H158, Band::F184] {
            let (m, counts) = mean_epochs(&spec, band, 11, reg, 300);
            sum += m * counts.len() as f64;
            n += counts.len();
            fewer += counts.iter().filter(|&&c| c < 8).count();
            for &c in &counts {
                hist[c.min(8)] += 1;
            }
            assert!(counts.iter().all(|&c| c <= 8));
            let visits = region_visits(&spec, band, 11, reg).unwrap();
            let (lon, lat) = pixel_center(reg);
            assert_eq!(object_epochs(&spec, &visits, lon, lat).unwrap().len(), 8);
        }
    }
    let mean = sum / n as f64;
    eprintln!(
        "centred layout: mean epochs {mean:.3} per band ({n} objects), {fewer} objects with fewer than 8; objects with 0..=8 epochs: {hist:?}"
    );
    assert!((5.6..=6.4).contains(&mean), "mean {mean}");
    assert!(fewer as f64 > 0.3 * n as f64, "{fewer} of {n}");
}

/// Random layout, 25 visits in a 0.6° disk: the expected mean is 25·A/(π·0.36) = 5.89 (A =
/// 0.267 deg², the active area from the SIP tables); over 60
/// regions × 100 objects the measured mean is within 0.8 of it (3σ of the region-to-region
/// scatter, σ ≤ √(25·p(1−p)/60) = 0.27); some objects get zero epochs.
#[test]
fn random_layout_mean_epochs() {
    let spec = ExposureSpec {
        layout: Layout::Random,
        visits: 25,
        ..ExposureSpec::default()
    };
    let want = spec.expected_mean_epochs().unwrap().unwrap();
    assert!((want - 5.89).abs() < 0.05, "expected {want}");
    let (mut sum, mut n, mut zero) = (0.0, 0, 0);
    for k in 0..60u64 {
        let reg = 1_000_003 + 30_011 * k;
        let (m, counts) = mean_epochs(&spec, Band::H158, 2, reg, 100);
        sum += m * counts.len() as f64;
        n += counts.len();
        zero += counts.iter().filter(|&&c| c == 0).count();
    }
    let mean = sum / n as f64;
    eprintln!("random layout: mean epochs {mean:.3} (expected {want:.3}), {zero} of {n} with none");
    assert!((mean - want).abs() < 0.8, "mean {mean} vs {want}");
    assert!(zero > 0);
}

/// An object far from every pointing, at the antipode, or in the gap at the FPA centre has zero
/// epochs (not an error).
#[test]
fn objects_off_every_sca_get_zero_epochs() {
    let spec = ExposureSpec::default();
    let visits = region_visits(&spec, Band::H158, 1, 2_285_117).unwrap();
    let (lon, lat) = pixel_center(2_285_117);
    assert!(
        object_epochs(&spec, &visits, lon + 10.0, lat)
            .unwrap()
            .is_empty()
    );
    assert!(
        object_epochs(&spec, &visits, lon + 180.0, -lat)
            .unwrap()
            .is_empty()
    );
    let v = Visit {
        id: 0,
        band: Band::H158,
        ra: 40.0,
        dec: -20.0,
        pa: 0.0,
    };
    assert!(object_epochs(&spec, &[v], 40.0, -20.0).unwrap().is_empty());
    assert!(object_epochs(&spec, &[], 40.0, -20.0).unwrap().is_empty());
}

/// The visits depend on (seed, region, band) only; epochs have offsets in [-0.5, 0.5) matching
/// their positions and the PSF key of the quantised position.
#[test]
fn deterministic_in_seed_and_region() {
    let spec = ExposureSpec::default();
    let a = region_visits(&spec, Band::J129, 9, 2_285_117).unwrap();
    assert_eq!(a, region_visits(&spec, Band::J129, 9, 2_285_117).unwrap());
    assert_ne!(a, region_visits(&spec, Band::J129, 10, 2_285_117).unwrap());
    assert_ne!(a, region_visits(&spec, Band::J129, 9, 2_285_118).unwrap());
    assert_ne!(a, region_visits(&spec, Band::H158, 9, 2_285_117).unwrap());
    assert_eq!(a.len(), 8);
    assert!(
        a.iter()
            .enumerate()
            .all(|(i, v)| v.id == i as u32 && v.band == Band::J129)
    );
    let (lon, lat) = pixel_center(2_285_117);
    let e = object_epochs(&spec, &a, lon + 0.01, lat - 0.02).unwrap();
    assert_eq!(e, object_epochs(&spec, &a, lon + 0.01, lat - 0.02).unwrap());
    for ep in &e {
        for (o, p) in ep.offset.iter().zip([ep.sca_pos[1], ep.sca_pos[0]]) {
            assert!((-0.5..0.5).contains(o));
            assert!(((p - o) - (p - o).round()).abs() < 1e-9);
        }
        assert_eq!(ep.psf_key.sca_pos, [SCA_CENTER, SCA_CENTER]);
        assert_eq!(ep.psf_key.sca, ep.sca);
    }
    // a fixed PA is used as given
    let fixed = ExposureSpec {
        pa_deg: Some(30.0),
        ..ExposureSpec::default()
    };
    let f = region_visits(&fixed, Band::J129, 9, 2_285_117).unwrap();
    assert!(f.iter().all(|v| (v.pa - 30f64.to_radians()).abs() < 1e-15));
}

/// The PSF grid: n×n cell centres, so at most 18·n² PSF builds per band.
#[test]
fn psf_positions_are_quantised() {
    assert_eq!(quantised_psf_pos(1.0, 4088.0, 1), [2044.0, 2044.0]);
    assert_eq!(quantised_psf_pos(1.0, 4088.0, 2), [1022.5, 3066.5]);
    assert_eq!(quantised_psf_pos(2044.4, 2044.6, 2), [1022.5, 3066.5]);
    let mut seen = std::collections::HashSet::new();
    for i in 0..200 {
        let p = quantised_psf_pos(1.0 + i as f64 * 20.5, 4088.0 - i as f64 * 20.4, 4);
        seen.insert((p[0].to_bits(), p[1].to_bits()));
    }
    assert!(seen.len() <= 16);
}

/// Bad specs, positions and visits are errors naming the field, never panics; unknown spec
/// fields are rejected.
#[test]
fn invalid_input_is_an_error() {
    let bad = [
        ExposureSpec {
            visits: 0,
            ..Default::default()
        },
        ExposureSpec {
            visits: 5000,
            ..Default::default()
        },
        ExposureSpec {
            pointing_radius_deg: f64::NAN,
            ..Default::default()
        },
        ExposureSpec {
            pointing_radius_deg: 0.0,
            ..Default::default()
        },
        ExposureSpec {
            pa_deg: Some(f64::INFINITY),
            ..Default::default()
        },
        ExposureSpec {
            exptime: -1.0,
            ..Default::default()
        },
        ExposureSpec {
            psf_grid: 0,
            ..Default::default()
        },
    ];
    for s in &bad {
        match s.validate() {
            Err(Error::Config { field, .. }) => assert!(field.starts_with("exposure.")),
            other => panic!("{s:?}: {other:?}"),
        }
        assert!(region_visits(s, Band::H158, 1, 5).is_err());
        assert!(object_epochs(s, &[], 1.0, 2.0).is_err());
    }
    let spec = ExposureSpec::default();
    assert!(region_visits(&spec, Band::H158, 1, u64::MAX).is_err());
    assert!(object_epochs(&spec, &[], f64::NAN, 0.0).is_err());
    assert!(object_epochs(&spec, &[], 0.0, 91.0).is_err());
    let v = Visit {
        id: 0,
        band: Band::H158,
        ra: 0.0,
        dec: f64::NAN,
        pa: 0.0,
    };
    assert!(object_epochs(&spec, std::slice::from_ref(&v), 0.0, 0.0).is_err());
    assert!(v.sca_wcs(1).is_err());
    let ok = Visit { dec: 0.0, ..v };
    assert!(ok.sca_wcs(0).is_err() && ok.sca_wcs(19).is_err());
    let parsed: ExposureSpec =
        toml::from_str("visits = 6\npa_deg = 12.5\ndistortion = false").unwrap();
    assert_eq!(parsed.visits, 6);
    assert_eq!(parsed.pa_deg, Some(12.5));
    assert!(!parsed.distortion && parsed.exptime == EXPTIME);
    assert!(toml::from_str::<ExposureSpec>("visit = 6").is_err());
    assert!(toml::from_str::<ExposureSpec>("layout = \"grid\"").is_err());
    assert!(active_area_deg2().unwrap() > 0.25 && active_area_deg2().unwrap() < 0.29);
}

/// PSF change across an SCA, the error of `psf_grid = 1`: optical adaptive-moment T and
/// ellipticity at the SCA centre and at the four 2×2 cell centres (±1022 pixels), H158 and
/// F184, SCAs 1, 9, 18. 30 optics builds (~10 s):
/// `cargo test -p shearfarm --lib hlis::exposure::tests::psf_field_variation -- --ignored --nocapture`.
#[test]
#[ignore]
fn psf_field_variation() {
    let (mut dt, mut de) = (0.0f64, 0.0f64);
    for band in [Band::H158, Band::F184] {
        for sca in [1u8, 9, 18] {
            let c = RomanPsf::new(OpticsKey::centre(band, sca)).unwrap();
            let (t0, e0) = (c.optics().admom_t, c.optics().admom_e);
            for p in [
                [1022.5, 1022.5],
                [3066.5, 1022.5],
                [1022.5, 3066.5],
                [3066.5, 3066.5],
            ] {
                let o = RomanPsf::new(OpticsKey {
                    band,
                    sca,
                    sca_pos: p,
                })
                .unwrap();
                let (t, e) = (o.optics().admom_t, o.optics().admom_e);
                eprintln!(
                    "{band:?} SCA {sca} {p:?}: T {t:.5} (centre {t0:.5}), e ({:.4}, {:.4}) (centre ({:.4}, {:.4}))",
                    e[0], e[1], e0[0], e0[1]
                );
                dt = dt.max((t / t0 - 1.0).abs());
                de = de.max((e[0] - e0[0]).abs().max((e[1] - e0[1]).abs()));
            }
        }
    }
    eprintln!("largest relative T change {dt:.4}, largest e change {de:.4}");
    assert!(dt < 0.01 && de < 0.01);
}

/// Sky-frame (u, v) second moments and flux of an image drawn through `jac` (pixel centres
/// mapped to the sky by the Jacobian).
fn sky_moments(im: &Image, jac: &Jacobian) -> (f64, [f64; 3]) {
    let (mut s, mut su, mut sv) = (0.0, 0.0, 0.0);
    let mut pts = Vec::new();
    for r in 0..im.nrow() {
        for c in 0..im.ncol() {
            let (v, u) = jac.vu(r as f64, c as f64);
            let w = im.get(r, c);
            s += w;
            su += w * u;
            sv += w * v;
            pts.push((u, v, w));
        }
    }
    let (mu, mv) = (su / s, sv / s);
    let (mut uu, mut uv, mut vv) = (0.0, 0.0, 0.0);
    for (u, v, w) in pts {
        uu += w * (u - mu) * (u - mu);
        uv += w * (u - mu) * (v - mv);
        vv += w * (v - mv) * (v - mv);
    }
    (s, [uu / s, uv / s, vv / s])
}

/// The epoch Jacobians are mirrored (det < 0, as GalSim's): a sheared galaxy drawn through one
/// by the FFT renderer has the right flux and the same sky-frame ellipticity as through a plain
/// 0.11″ grid (within 2e-3; the pixel's own covariance differs slightly), at two position angles.
#[test]
fn mirrored_epoch_jacobians_render_the_sky_profile() {
    use crate::profile::Profile;
    use crate::render::draw_fft_profiles;
    let spec = ExposureSpec::default();
    let gal = Profile::gaussian_sigma(0.3, 1.0).shear(0.2, -0.1);
    let n = 48;
    let c = (n as f64 - 1.0) / 2.0;
    let e_of = |m: [f64; 3]| [(m[0] - m[2]) / (m[0] + m[2]), 2.0 * m[1] / (m[0] + m[2])];
    let plain = Jacobian::from_scale(c, c, PIXEL_SCALE);
    let (f0, m0) = sky_moments(
        &draw_fft_profiles(&[&gal], n, n, &plain, true).unwrap(),
        &plain,
    );
    let e0 = e_of(m0);
    assert!(
        (f0 - 1.0).abs() < 1e-3 && e0[0] > 0.1 && e0[1] < -0.05,
        "{f0} {e0:?}"
    );
    for pa in [0.4, 2.1] {
        let ep = epoch_at(&spec, 14, 700.3, 2900.8, 30.0, -20.0, pa);
        assert!(ep.jacobian.det() < 0.0);
        let jac = ep.jacobian.with_center(c + ep.offset[0], c + ep.offset[1]);
        let (f, m) = sky_moments(&draw_fft_profiles(&[&gal], n, n, &jac, true).unwrap(), &jac);
        let e = e_of(m);
        assert!((f - 1.0).abs() < 1e-3, "flux {f}");
        assert!(
            (e[0] - e0[0]).abs() < 2e-3 && (e[1] - e0[1]).abs() < 2e-3,
            "{e:?} vs {e0:?}"
        );
    }
}
/// The PSF keys a region needs: with the default spec, 3 bands and 400 objects, 30–45 distinct
/// (band, SCA) keys, more than `roman::optics_cached` keeps (24) but within
/// [`EPOCH_PSF_CACHE`], so an object-by-object loop over bands builds each optics once; the
/// same key gives the same optics table.
#[test]
fn a_region_needs_a_bounded_number_of_psf_builds() {
    let spec = ExposureSpec::default();
    for reg in [2_285_117u64, 1_234_567, 17] {
        let mut keys = std::collections::HashSet::new();
        for band in [Band::J129, Band::H158, Band::F184] {
            let visits = region_visits(&spec, band, 3, reg).unwrap();
            for (ra, dec) in region_objects(reg, 400) {
                for e in object_epochs(&spec, &visits, ra, dec).unwrap() {
                    let k = e.psf_key;
                    keys.insert((
                        k.band as u8,
                        k.sca,
                        k.sca_pos[0].to_bits(),
                        k.sca_pos[1].to_bits(),
                    ));
                }
            }
        }
        eprintln!(
            "region {reg}: {} distinct PSF keys over 3 bands",
            keys.len()
        );
        assert!(keys.len() > 10 && keys.len() <= 54 && keys.len() <= EPOCH_PSF_CACHE);
    }
    let a = epoch_at(&ExposureSpec::default(), 3, 100.0, 200.0, 10.0, 5.0, 0.1);
    let b = epoch_at(&ExposureSpec::default(), 3, 3000.0, 3900.0, 10.0, 5.0, 1.1);
    let (pa, pb) = (epoch_psf(&a).unwrap(), epoch_psf(&b).unwrap());
    assert!(std::ptr::eq(pa.optics(), pb.optics()));
}

/// Regions at the pole and across RA = 0: the region centre is seen in every visit and the
/// objects get epochs as elsewhere (no wrap-around or pole singularity).
#[test]
fn poles_and_the_ra_wrap() {
    let spec = ExposureSpec::default();
    for reg in [
        pixel_of(10.0, 89.97),
        pixel_of(200.0, -89.97),
        pixel_of(359.99, 0.01),
        pixel_of(0.01, -30.0),
    ] {
        let visits = region_visits(&spec, Band::H158, 4, reg).unwrap();
        assert!(
            visits
                .iter()
                .all(|v| (0.0..360.0).contains(&v.ra) && v.dec.abs() <= 90.0)
        );
        let (lon, lat) = pixel_center(reg);
        assert_eq!(
            object_epochs(&spec, &visits, lon, lat).unwrap().len(),
            8,
            "region {reg}"
        );
        let (m, _) = mean_epochs(&spec, Band::H158, 4, reg, 200);
        assert!((4.5..=7.5).contains(&m), "region {reg}: mean {m}");
        for (ra, dec) in region_objects(reg, 20) {
            for e in object_epochs(&spec, &visits, ra, dec).unwrap() {
                assert!((e.jacobian.area() - 0.0115).abs() < 0.0006, "{e:?}");
            }
        }
    }
}
