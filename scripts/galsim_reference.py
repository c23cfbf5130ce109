#!/usr/bin/env python3
"""Write GalSim reference data for shearfarm's known-answer tests.

Usage (from the repository root):

    python3 scripts/galsim_reference.py            # write every case + time the metacal baseline
    python3 scripts/galsim_reference.py --no-timing

Output: one JSON file per case in shared/tests/data/galsim/ (read by
shared/tests/galsim_reference.rs), plus timing.json with the Python/GalSim metacal timing.
The README.md in that folder documents every case and the conventions.

Conventions (same as shearfarm and ngmix/MEDS):
  * images are stored row-major, zero-offset: image[row * ncol + col]; row = GalSim y, col = GalSim x;
  * the Jacobian fields are row0, col0 (zero-offset pixel position of the profile centre),
    dvdrow, dvdcol, dudrow, dudcol (arcsec/pixel), with u = GalSim x and v = GalSim y, i.e.
    galsim.JacobianWCS(dudx=dudcol, dudy=dudrow, dvdx=dvdcol, dvdy=dvdrow);
  * GalSim centres a profile on the true centre ((n-1)/2) of the stamp plus `offset` (pixels,
    given as (dx, dy) = (dcol, drow)); so row0 = (nrow-1)/2 + dy and col0 = (ncol-1)/2 + dx.

Everything is deterministic: the only random numbers are the knot positions, drawn from a
galsim.BaseDeviate with a fixed seed and stored in the JSON.
"""

import argparse
import json
import math
import os
import platform
import sys
import time

import galsim
import numpy as np

OUTDIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "shared", "tests", "data", "galsim")

# Local WCSs used by the cases, as galsim (dudx, dudy, dvdx, dvdy) in arcsec/pixel.
WCS_0P11 = (0.11, 0.0, 0.0, 0.11)
WCS_0P263 = (0.263, 0.0, 0.0, 0.263)
# Sheared and rotated (non-symmetric) local Jacobians of about the same area.
WCS_JAC_0P11 = (0.1080, 0.0125, -0.0210, 0.1135)
WCS_JAC_0P263 = (0.2580, 0.0300, -0.0450, 0.2700)

METACAL_STEP = 0.01
METACAL_TYPES = [("noshear", 0.0, 0.0), ("1p", METACAL_STEP, 0.0), ("1m", -METACAL_STEP, 0.0),
                 ("2p", 0.0, METACAL_STEP), ("2m", 0.0, -METACAL_STEP)]

# 'gauss' target constants (GalSim tests/test_metacal.py via ngmix metacal.py)
GAUSS_SMALL_KVAL = 1.0e-2
GAUSS_SMALLER_KVAL = 3.0e-3
# 'azgauss' target constants (ngmix metacal/azgauss_target_psf.py)
AZGAUSS_SMALL_KVAL = 3.0e-2
AZGAUSS_SMALLER_KVAL = 9.0e-3


def fnum(x):
    """A float with 10 significant digits (far below the 1e-4 test tolerance)."""
    x = float(x)
    if x == 0.0 or not math.isfinite(x):
        return x
    return float(f"{x:.9e}")


def flist(arr):
    return [fnum(v) for v in np.asarray(arr, dtype=np.float64).ravel()]


def make_wcs(w):
    dudx, dudy, dvdx, dvdy = w
    return galsim.JacobianWCS(dudx, dudy, dvdx, dvdy)


def jacobian_dict(w, nrow, ncol, offset=(0.0, 0.0)):
    """shearfarm/ngmix Jacobian of the profile centre for a GalSim draw with this offset."""
    dudx, dudy, dvdx, dvdy = w
    dx, dy = offset
    return {
        "row0": (nrow - 1) / 2.0 + dy,
        "col0": (ncol - 1) / 2.0 + dx,
        "dvdrow": dvdy,
        "dvdcol": dvdx,
        "dudrow": dudy,
        "dudcol": dudx,
    }


def wcs_dict(w):
    dudx, dudy, dvdx, dvdy = w
    return {"dudx": dudx, "dudy": dudy, "dvdx": dvdx, "dvdy": dvdy}


def image_fields(arr):
    arr = np.asarray(arr, dtype=np.float64)
    return {
        "nrow": int(arr.shape[0]),
        "ncol": int(arr.shape[1]),
        "peak": fnum(arr.max()),
        "sum": fnum(arr.sum()),
        "image": flist(arr),
    }


def write_case(name, payload):
    out = {"case": name}
    out.update(payload)
    out["galsim_version"] = galsim.__version__
    path = os.path.join(OUTDIR, name + ".json")
    with open(path, "w") as f:
        json.dump(out, f, separators=(",", ":"))
        f.write("\n")
    print(f"wrote {path} ({os.path.getsize(path)} bytes)")


# ------------------------------------------------------------------------------------------------
# 1. Rendered profiles
# ------------------------------------------------------------------------------------------------

def render_case(name, description, obj, params, n, w, offset, method="auto"):
    wcs = make_wcs(w)
    im = obj.drawImage(nx=n, ny=n, wcs=wcs, offset=offset, method=method, dtype=np.float64)
    payload = {
        "description": description,
        "kind": "render",
        "method": method,
        "params": params,
        "wcs": wcs_dict(w),
        "offset_xy": list(offset),
        "jacobian": jacobian_dict(w, n, n, offset),
        "flux": fnum(obj.flux),
        "galsim_stepk": fnum(obj.stepk),
        "galsim_maxk": fnum(obj.maxk),
    }
    payload.update(image_fields(im.array))
    write_case(name, payload)


def knots_points_and_check(npoints, hlr, flux, seed):
    """RandomKnots and its point positions (arcsec, (u, v) = GalSim (x, y)), checked against
    its k-values: a sum of deltas of flux/npoints each."""
    knots = galsim.RandomKnots(npoints, half_light_radius=hlr, flux=flux, rng=galsim.BaseDeviate(seed))
    pts = np.array(knots.points, dtype=np.float64)
    assert pts.shape == (npoints, 2)
    for kx, ky in [(0.0, 0.0), (1.3, -0.4), (-2.2, 3.1)]:
        want = np.sum(flux / npoints * np.exp(-1j * (kx * pts[:, 0] + ky * pts[:, 1])))
        got = knots.kValue(kx, ky)
        assert abs(got - want) < 1e-9 * flux, (got, want)
    return knots, pts


def rendered_cases():
    psf_paper = {"type": "gaussian", "hlr": 0.089, "flux": 1.0}

    # 1a/1b: sheared Gaussian alone (pixel included) on the square grid and on a general Jacobian
    g = galsim.Gaussian(half_light_radius=1.0, flux=100.0).shear(g1=0.2, g2=-0.1)
    render_case(
        "render_gauss_sheared_0p11",
        "Gaussian hlr 1.0 arcsec, flux 100, sheared g=(0.2,-0.1), drawn with the pixel "
        "(method='auto') on a 0.11 arcsec square grid, 64x64, offset (0.3,-0.2) px.",
        g, {"gal": {"type": "gaussian", "hlr": 1.0, "flux": 100.0, "g1": 0.2, "g2": -0.1}},
        64, WCS_0P11, (0.3, -0.2))
    gs = g.shift(0.05, -0.03)
    render_case(
        "render_gauss_sheared_jac",
        "Gaussian hlr 1.0 arcsec, flux 100, sheared g=(0.2,-0.1), then shifted by "
        "(du,dv)=(0.05,-0.03) arcsec, drawn with the pixel on a sheared/rotated JacobianWCS "
        "of about 0.11 arcsec, 64x64, offset (-0.15,0.35) px. The jacobian row0/col0 is the "
        "stamp position of the *unshifted* origin; the shift is part of the profile.",
        gs, {"gal": {"type": "gaussian", "hlr": 1.0, "flux": 100.0, "g1": 0.2, "g2": -0.1,
                     "shift_u": 0.05, "shift_v": -0.03}},
        64, WCS_JAC_0P11, (-0.15, 0.35))

    # 1c/1d: the paper's basic simulation
    gal = galsim.Gaussian(half_light_radius=1.0, flux=100.0)
    psf = galsim.Gaussian(half_light_radius=0.089, flux=1.0)
    render_case(
        "render_basic_0p11",
        "The paper's basic sim: Gaussian galaxy hlr 1.0, flux 100 (round) convolved with a "
        "Gaussian PSF hlr 0.089, drawn with the pixel on 0.11 arcsec pixels, 64x64, offset (0.25,0.4) px.",
        galsim.Convolve(gal, psf),
        {"gal": {"type": "gaussian", "hlr": 1.0, "flux": 100.0}, "psf": psf_paper},
        64, WCS_0P11, (0.25, 0.4))
    gal_e = galsim.Gaussian(half_light_radius=1.0, flux=100.0).shear(g1=0.1, g2=0.05)
    render_case(
        "render_basic_jac",
        "Basic sim with intrinsic g=(0.1,0.05): Gaussian hlr 1.0 flux 100 sheared, convolved "
        "with Gaussian PSF hlr 0.089, drawn with the pixel on a sheared/rotated JacobianWCS "
        "(~0.11 arcsec), 64x64, offset (-0.35,0.1) px.",
        galsim.Convolve(gal_e, psf),
        {"gal": {"type": "gaussian", "hlr": 1.0, "flux": 100.0, "g1": 0.1, "g2": 0.05}, "psf": psf_paper},
        64, WCS_JAC_0P11, (-0.35, 0.1))

    # 1e/1f: Exponential x Moffat at 0.263
    moff = galsim.Moffat(beta=2.5, fwhm=0.9, flux=1.0)
    expo = galsim.Exponential(half_light_radius=0.5, flux=100.0)
    moff_p = {"type": "moffat", "beta": 2.5, "fwhm": 0.9, "flux": 1.0}
    render_case(
        "render_exp_moffat_0p263",
        "Exponential hlr 0.5 flux 100 convolved with Moffat beta 2.5 FWHM 0.9 (untruncated), "
        "drawn with the pixel on 0.263 arcsec pixels, 48x48, offset (0.2,-0.45) px.",
        galsim.Convolve(expo, moff),
        {"gal": {"type": "exponential", "hlr": 0.5, "flux": 100.0}, "psf": moff_p},
        48, WCS_0P263, (0.2, -0.45))
    render_case(
        "render_exp_moffat_jac",
        "Exponential hlr 0.5 flux 100 sheared g=(-0.15,0.1), convolved with Moffat beta 2.5 "
        "FWHM 0.9, drawn with the pixel on a sheared/rotated JacobianWCS (~0.263 arcsec), 48x48, "
        "offset (-0.3,0.15) px.",
        galsim.Convolve(expo.shear(g1=-0.15, g2=0.1), moff),
        {"gal": {"type": "exponential", "hlr": 0.5, "flux": 100.0, "g1": -0.15, "g2": 0.1}, "psf": moff_p},
        48, WCS_JAC_0P263, (-0.3, 0.15))

    # 1g: de Vaucouleurs x Gaussian PSF
    dev = galsim.DeVaucouleurs(half_light_radius=0.6, flux=100.0)
    render_case(
        "render_dev_gauss_0p11",
        "DeVaucouleurs (Sersic n=4, untruncated) hlr 0.6 flux 100 sheared g=(0.05,0.12), "
        "convolved with the paper's Gaussian PSF hlr 0.089, drawn with the pixel on 0.11 arcsec "
        "pixels, 64x64, offset (0.1,0.2) px.",
        galsim.Convolve(dev.shear(g1=0.05, g2=0.12), psf),
        {"gal": {"type": "devaucouleurs", "hlr": 0.6, "flux": 100.0, "g1": 0.05, "g2": 0.12}, "psf": psf_paper},
        64, WCS_0P11, (0.1, 0.2))

    # 1h: bulge + disk + knots
    ftot = 100.0
    fb, fd, fk = 0.3 * ftot, 0.6 * ftot, 0.1 * ftot
    hlr = 0.6
    nknots, seed = 25, 31415
    knots, pts = knots_points_and_check(nknots, hlr, fk, seed)
    bulge = galsim.DeVaucouleurs(half_light_radius=hlr, flux=fb).shear(g1=0.05, g2=0.02)
    disk = galsim.Exponential(half_light_radius=hlr, flux=fd)
    theta = 0.4  # radians, counter-clockwise in (u, v)
    disk_knots = galsim.Add(disk, knots).shear(g1=0.2, g2=-0.1).rotate(theta * galsim.radians)
    gal_bdk = galsim.Add(bulge, disk_knots)
    psf_bdk = galsim.Gaussian(fwhm=0.3, flux=1.0)
    params = {
        "bulge": {"type": "devaucouleurs", "hlr": hlr, "flux": fb, "g1": 0.05, "g2": 0.02},
        "disk": {"type": "exponential", "hlr": hlr, "flux": fd},
        "knots": {"type": "random_knots", "npoints": nknots, "hlr": hlr, "flux": fk, "seed": seed,
                  "flux_per_point": fk / nknots,
                  "points_uv": [[fnum(p[0]), fnum(p[1])] for p in pts]},
        "disk_knots_transform": {"shear_g1": 0.2, "shear_g2": -0.1, "rotate_rad": theta},
        "psf": {"type": "gaussian", "fwhm": 0.3, "flux": 1.0},
        "construction": "Add(bulge.shear(0.05,0.02), Add(disk, knots).shear(0.2,-0.1).rotate(0.4 rad)) "
                        "convolved with psf",
    }
    render_case(
        "render_bulge_disk_knots_0p11",
        "Bulge (DeV hlr 0.6, 30% flux, sheared (0.05,0.02)) + [disk (Exp hlr 0.6, 60%) + "
        "RandomKnots(25, hlr 0.6, 10%, seed 31415)] sheared (0.2,-0.1) then rotated 0.4 rad; "
        "total flux 100; convolved with Gaussian PSF FWHM 0.3; drawn with the pixel on 0.11 "
        "arcsec pixels, 64x64, offset (-0.2,-0.1) px. Knot positions (arcsec, before the "
        "disk transform) are in params.knots.points_uv; each knot is a delta of flux_per_point.",
        galsim.Convolve(gal_bdk, psf_bdk), params, 64, WCS_0P11, (-0.2, -0.1))

    # 1i: Moffat PSF alone
    render_case(
        "render_moffat_psf_0p263",
        "Moffat beta 2.5 FWHM 0.9 flux 1 sheared g=(0.02,-0.01), alone, drawn with the pixel "
        "on 0.263 arcsec pixels, 38x38, offset (0.15,0.05) px.",
        galsim.Moffat(beta=2.5, fwhm=0.9, flux=1.0).shear(g1=0.02, g2=-0.01),
        {"psf": {"type": "moffat", "beta": 2.5, "fwhm": 0.9, "flux": 1.0, "g1": 0.02, "g2": -0.01}},
        38, WCS_0P263, (0.15, 0.05))

    # 1j: no_pixel Gaussian on a general Jacobian
    render_case(
        "render_gauss_nopixel_jac",
        "Gaussian hlr 0.5 flux 10 sheared g=(0.1,0.2), drawn with method='no_pixel' (surface "
        "brightness at pixel centres times pixel area) on a sheared/rotated JacobianWCS "
        "(~0.263 arcsec), 32x32, offset (0.4,-0.3) px.",
        galsim.Gaussian(half_light_radius=0.5, flux=10.0).shear(g1=0.1, g2=0.2),
        {"gal": {"type": "gaussian", "hlr": 0.5, "flux": 10.0, "g1": 0.1, "g2": 0.2}},
        32, WCS_JAC_0P263, (0.4, -0.3), method="no_pixel")


# ------------------------------------------------------------------------------------------------
# 2. Metacal with GalSim only (ngmix recipe, metacal-ngmix.md section 1)
# ------------------------------------------------------------------------------------------------

def k_grid(psf_int):
    """The ngmix k image of the PSF interpolant: real part, |k|^2 and |k| on the (-dk/2-offset)
    grid ngmix builds with arange(-nk/2, nk/2) on an odd-sized k image."""
    dk = psf_int.stepk / 4.0
    kim = psf_int.drawKImage(scale=dk)
    kr = kim.real.array
    nk = kr.shape[0]
    idx = np.arange(-nk / 2.0, nk / 2.0)
    kx, ky = np.meshgrid(idx, idx)
    ksq = (kx ** 2 + ky ** 2) * dk ** 2
    return dk, kr, ksq, nk


def gauss_target_sigma(psf_int):
    """ngmix 'gauss': the smallest k^2 where Re K < 1e-2 flux; sigma^2 = -2 ln(3e-3) / k^2."""
    dk, kr, ksq, nk = k_grid(psf_int)
    below = kr < GAUSS_SMALL_KVAL * psf_int.flux
    ksq_max = float(np.min(ksq[below]))
    sigma = math.sqrt(-2.0 * math.log(GAUSS_SMALLER_KVAL) / ksq_max)
    return sigma, {"dk": dk, "nk": int(nk), "ksq_max": ksq_max}


def azgauss_target_sigma(psf_int):
    """ngmix 'azgauss': annular means of Re K in bins of width dk (bin = rint(|k|/dk)), the first
    bin below 3e-2 flux, crossing interpolated (in log when both values are positive) from the
    previous bin; sigma^2 = -2 ln(9e-3) / k_cross^2."""
    dk, kr, ksq, nk = k_grid(psf_int)
    kmag = np.sqrt(ksq)
    ibin = np.rint(kmag / dk).astype(np.int64).ravel()
    nbin = int(ibin.max()) + 1
    counts = np.bincount(ibin, minlength=nbin)
    sums = np.bincount(ibin, weights=kr.ravel(), minlength=nbin)
    prof = np.full(nbin, np.inf)
    nz = counts > 0
    prof[nz] = sums[nz] / counts[nz]
    thresh = AZGAUSS_SMALL_KVAL * psf_int.flux
    i = int(np.nonzero(prof < thresh)[0][0])
    assert i > 0
    p0, p1 = prof[i - 1], prof[i]
    if p0 > 0 and p1 > 0:
        frac = (math.log(thresh) - math.log(p0)) / (math.log(p1) - math.log(p0))
    else:
        frac = (thresh - p0) / (p1 - p0)
    k_cross = (i - 1 + frac) * dk
    sigma = math.sqrt(-2.0 * math.log(AZGAUSS_SMALLER_KVAL) / k_cross ** 2)
    return sigma, {"dk": dk, "nk": int(nk), "k_cross": k_cross, "bin": i}


def metacal_images(im_arr, psf_arr, w, psf_w, target_kind="gauss", gal_maxk_threshold=None):
    """The five metacal images and the target PSF image, GalSim only, exactly as ngmix's
    MetacalGaussPSF / MetacalAzGaussPSF do it (no noise, fixnoise off). gal_maxk_threshold: the
    galaxy InterpolatedImage's GSParams maxk_threshold (None: GalSim's default, 1e-3)."""
    wcs = make_wcs(w)
    psf_wcs = make_wcs(psf_w)
    im = galsim.Image(np.array(im_arr, dtype=np.float64), wcs=wcs)
    psf_im = galsim.Image(np.array(psf_arr, dtype=np.float64), wcs=psf_wcs)
    psf_int = galsim.InterpolatedImage(psf_im, x_interpolant="lanczos15")
    gsp = None if gal_maxk_threshold is None else galsim.GSParams(maxk_threshold=gal_maxk_threshold)
    gal_int = galsim.InterpolatedImage(im, x_interpolant="lanczos15", gsparams=gsp)
    nopsf = galsim.Convolve(gal_int, galsim.Deconvolve(psf_int))
    if target_kind == "gauss":
        sigma0, info = gauss_target_sigma(psf_int)
    else:
        sigma0, info = azgauss_target_sigma(psf_int)
    dilation = 1.0 + 2.0 * METACAL_STEP
    psf_flux = float(psf_arr.sum())
    target = galsim.Gaussian(sigma=sigma0, flux=psf_flux).dilate(dilation)
    ny, nx = im_arr.shape
    out = {}
    for name, s1, s2 in METACAL_TYPES:
        obj = galsim.Convolve(nopsf.shear(g1=s1, g2=s2), target)
        out[name] = obj.drawImage(nx=nx, ny=ny, wcs=wcs, method="no_pixel", dtype=np.float64).array
    pny, pnx = psf_arr.shape
    tpsf = target.drawImage(nx=pnx, ny=pny, wcs=psf_wcs, method="no_pixel", dtype=np.float64).array
    kpts = [(0.0, 0.0), (0.5, 0.0), (0.0, 1.3), (2.1, -1.7), (-3.0, 4.0), (0.3 * psf_int.maxk, 0.1 * psf_int.maxk)]
    extra = {
        "psf_int_kvalues": [[fnum(ku), fnum(kv), fnum(psf_int.kValue(ku, kv).real), fnum(psf_int.kValue(ku, kv).imag)]
                            for ku, kv in kpts],
        "gal_int_kvalues": [[fnum(ku), fnum(kv), fnum(gal_int.kValue(ku, kv).real), fnum(gal_int.kValue(ku, kv).imag)]
                            for ku, kv in kpts],
        "psf_int_stepk": psf_int.stepk,
        "psf_int_maxk": psf_int.maxk,
        "gal_int_stepk": gal_int.stepk,
        "gal_int_maxk": gal_int.maxk,
        "psf_flux": psf_flux,
        "dilation": dilation,
    }
    extra.update(info)
    return out, tpsf, sigma0, sigma0 * dilation, extra


def metacal_case(name, description, gal, psf, params, n, npsf, w, offset, psf_offset=(0.0, 0.0),
                 psf_w=None, gal_maxk_threshold=None):
    """psf_w: the PSF stamp's own (finer) pixel grid: the PSF is then drawn as PSF x the image's
    pixel, sampled at the fine pixel centres (no_pixel), as an oversampled PSF image is made.
    gal_maxk_threshold: see metacal_images."""
    wcs = make_wcs(w)
    im = galsim.Convolve(gal, psf).drawImage(nx=n, ny=n, wcs=wcs, offset=offset, dtype=np.float64).array
    if psf_w is None:
        psf_w = w
        psf_im = psf.drawImage(nx=npsf, ny=npsf, wcs=wcs, offset=psf_offset, dtype=np.float64).array
    else:
        native = galsim.Convolve(psf, galsim.Pixel(scale=w[0]))
        psf_im = native.drawImage(nx=npsf, ny=npsf, wcs=make_wcs(psf_w), offset=psf_offset,
                                  method="no_pixel", dtype=np.float64).array
    payload = {
        "description": description,
        "kind": "metacal",
        "params": params,
        "wcs": wcs_dict(w),
        "offset_xy": list(offset),
        "jacobian": jacobian_dict(w, n, n, offset),
        "psf_jacobian": jacobian_dict(psf_w, npsf, npsf),
        "psf_offset_xy": list(psf_offset),
        "step": METACAL_STEP,
        "types": [t[0] for t in METACAL_TYPES],
    }
    if gal_maxk_threshold is not None:
        payload["gal_maxk_threshold"] = gal_maxk_threshold
    payload.update(image_fields(im))
    pf = image_fields(psf_im)
    payload["psf_nrow"], payload["psf_ncol"] = pf["nrow"], pf["ncol"]
    payload["psf_peak"], payload["psf_sum"], payload["psf_image"] = pf["peak"], pf["sum"], pf["image"]
    for kind in ("gauss", "azgauss"):
        out, tpsf, s0, s1, extra = metacal_images(im, psf_im, w, psf_w, kind, gal_maxk_threshold)
        block = {
            "target_sigma": fnum(s0),
            "target_sigma_dilated": fnum(s1),
            "diagnostics": {k: (fnum(v) if isinstance(v, float) else v) for k, v in extra.items()},
            "target_psf_peak": fnum(tpsf.max()),
            "target_psf_image": flist(tpsf),
            "images": {},
        }
        for t, arr in out.items():
            block["images"][t] = {"peak": fnum(arr.max()), "sum": fnum(arr.sum()), "image": flist(arr)}
        payload[kind] = block
    write_case(name, payload)


def metacal_cases():
    # (a) doc section 7 oracle setup
    gal = galsim.Gaussian(fwhm=0.7, flux=1000.0).shear(g1=0.02, g2=0.0)
    psf = galsim.Gaussian(fwhm=0.9, flux=1.0)
    metacal_case(
        "metacal_gauss_oracle_0p263",
        "metacal-ngmix.md section 7 oracle setup: Gaussian galaxy FWHM 0.7, flux 1000, sheared "
        "gamma=(0.02,0), convolved with a round Gaussian PSF FWHM 0.9, 0.263 arcsec pixels, 48x48 "
        "image (centred) and 48x48 PSF stamp, both drawn with the pixel; noiseless.",
        gal, psf,
        {"gal": {"type": "gaussian", "fwhm": 0.7, "flux": 1000.0, "g1": 0.02, "g2": 0.0},
         "psf": {"type": "gaussian", "fwhm": 0.9, "flux": 1.0}},
        48, 48, WCS_0P263, (0.0, 0.0))
    # (b) the paper's basic sim
    gal = galsim.Gaussian(half_light_radius=1.0, flux=1000.0).shear(g1=0.1, g2=0.05)
    psf = galsim.Gaussian(half_light_radius=0.089, flux=1.0)
    metacal_case(
        "metacal_basic_0p11",
        "The paper's basic sim: Gaussian galaxy hlr 1.0, flux 1000, intrinsic g=(0.1,0.05), "
        "convolved with Gaussian PSF hlr 0.089, 0.11 arcsec pixels, 64x64 image drawn with the "
        "pixel at offset (0.3,-0.2) px (metacal shears about the stamp centre, not about the "
        "object), 64x64 PSF stamp (centred, with the pixel); noiseless.",
        gal, psf,
        {"gal": {"type": "gaussian", "hlr": 1.0, "flux": 1000.0, "g1": 0.1, "g2": 0.05},
         "psf": {"type": "gaussian", "hlr": 0.089, "flux": 1.0}},
        64, 64, WCS_0P11, (0.3, -0.2))
    # (c) Exponential x Moffat with an elliptical PSF
    gal = galsim.Exponential(half_light_radius=0.5, flux=1000.0)
    psf = galsim.Moffat(beta=2.5, fwhm=0.9, flux=1.0).shear(g1=0.02, g2=-0.01)
    p = {"gal": {"type": "exponential", "hlr": 0.5, "flux": 1000.0},
         "psf": {"type": "moffat", "beta": 2.5, "fwhm": 0.9, "flux": 1.0, "g1": 0.02, "g2": -0.01}}
    metacal_case(
        "metacal_exp_moffat_0p263",
        "Exponential hlr 0.5 flux 1000 convolved with Moffat beta 2.5 FWHM 0.9 g=(0.02,-0.01), "
        "0.263 arcsec pixels, 48x48 image (centred) and 38x38 PSF stamp, both with the pixel; "
        "noiseless (the metacal-ngmix.md section 1.4 target-size example).",
        gal, psf, p, 48, 38, WCS_0P263, (0.0, 0.0))
    # (d) the same on a sheared/rotated Jacobian
    metacal_case(
        "metacal_exp_moffat_jac",
        "As metacal_exp_moffat_0p263 but on a sheared/rotated JacobianWCS (~0.263 arcsec) for "
        "both image and PSF, image offset (0.25,-0.15) px; noiseless.",
        gal, psf, p, 48, 38, WCS_JAC_0P263, (0.25, -0.15))


def undersampled_cases():
    """Issue 14: metacal with an undersampled PSF (Gaussian, FWHM 1.6 pixels of 0.11 arcsec) and
    a galaxy of about the PSF's size, on odd (33) and even (32) PSF stamps, with the PSF drawn
    centred on the stamp's true centre or offset from it. GalSim's InterpolatedImage (and so
    ngmix's metacal) centres the PSF interpolant on the stamp's true centre whatever the
    Jacobian says, so an offset PSF is deconvolved as drawn (a shifted PSF); the psf_jacobian
    recorded is the stamp centre, as ngmix's output PSF Jacobian."""
    gal = galsim.Gaussian(half_light_radius=0.15, flux=1000.0).shear(g1=0.1, g2=0.05)
    psf = galsim.Gaussian(fwhm=0.176, flux=1.0)
    # GalSim's default, then with the galaxy interpolant's maxk_threshold at 1e-4 ("_fullk"):
    # GalSim then keeps the sheared object's frequencies out to the PSF's maxk, as shearfarm does.
    for suffix, thresh in (("", None), ("_fullk", 1e-4)):
        for npsf in (33, 32):
            parity = "odd" if npsf % 2 else "even"
            for tag, poff in (("centred", (0.0, 0.0)), ("offset", (0.3, -0.2))):
                note = ("" if thresh is None else
                        f" The galaxy InterpolatedImage has GSParams(maxk_threshold={thresh}).")
                metacal_case(
                    f"metacal_undersampled_{parity}_{tag}{suffix}",
                    f"Undersampled PSF: Gaussian galaxy hlr 0.15, flux 1000, intrinsic g=(0.1,0.05), "
                    f"convolved with a round Gaussian PSF of FWHM 0.176 arcsec (1.6 pixels), 0.11 "
                    f"arcsec pixels, 48x48 image drawn with the pixel at offset (0.3,-0.2) px; "
                    f"{npsf}x{npsf} PSF stamp ({parity}) drawn with the pixel at offset {poff} px "
                    f"from its true centre; noiseless.{note}",
                    gal, psf,
                    {"gal": {"type": "gaussian", "hlr": 0.15, "flux": 1000.0, "g1": 0.1, "g2": 0.05},
                     "psf": {"type": "gaussian", "fwhm": 0.176, "flux": 1.0}},
                    48, npsf, WCS_0P11, (0.3, -0.2), psf_offset=poff, gal_maxk_threshold=thresh)


def oversampled_cases():
    """Issue 14's remedy: the same undersampled PSF given as an oversampled image (3x finer
    pixels, the PSF convolved with the native 0.11 arcsec pixel and sampled at the fine pixel
    centres, with its own Jacobian), on odd (75) and even (76) fine stamps."""
    gal = galsim.Gaussian(half_light_radius=0.15, flux=1000.0).shear(g1=0.1, g2=0.05)
    psf = galsim.Gaussian(fwhm=0.176, flux=1.0)
    fine = (0.11 / 3, 0.0, 0.0, 0.11 / 3)
    for npsf in (75, 76):
        parity = "odd" if npsf % 2 else "even"
        metacal_case(
            f"metacal_oversampled3_{parity}",
            f"As metacal_undersampled_* (Gaussian galaxy hlr 0.15, PSF Gaussian FWHM 0.176 on 0.11 "
            f"arcsec pixels, 48x48 image at offset (0.3,-0.2) px), but the PSF stamp is {npsf}x{npsf} "
            f"({parity}) pixels of 0.11/3 arcsec: the PSF convolved with the native 0.11 arcsec "
            f"pixel, sampled at the fine pixel centres (method no_pixel), centred; its Jacobian "
            f"has the fine scale; noiseless.",
            gal, psf,
            {"gal": {"type": "gaussian", "hlr": 0.15, "flux": 1000.0, "g1": 0.1, "g2": 0.05},
             "psf": {"type": "gaussian", "fwhm": 0.176, "flux": 1.0}, "psf_oversample": 3},
            48, npsf, WCS_0P11, (0.3, -0.2), psf_w=fine)


# ------------------------------------------------------------------------------------------------
# 3. Roman-independent facts
# ------------------------------------------------------------------------------------------------

def lanczos_dc_exact(n, us):
    """Closed-form FT of the conserve_dc Lanczos kernel (roman-galsim.md section 7.2), at u in
    cycles/pixel, with the sine integral from mpmath; None if mpmath is missing. This is an
    independent check of GalSim's tabulated kval, and the values a Rust implementation of the
    exact formula should reproduce."""
    try:
        import mpmath
    except ImportError:
        return None, None

    def si(x):
        return float(mpmath.si(mpmath.pi * x))

    def raw(u):
        vm, vp = n * (2 * u - 1), n * (2 * u + 1)
        return ((vm - 1) * si(vm - 1) - (vm + 1) * si(vm + 1)
                - (vp - 1) * si(vp - 1) + (vp + 1) * si(vp + 1)) / (2 * math.pi)

    k1, k2, k3, k4, k5 = [raw(j) for j in range(1, 6)]
    c = [1 + 2 * (k1 * (1 + 3 * k1 + k2 + k3) + k2 + k3 + k4 + k5),
         -k1 * (1 + 4 * k1 + k2 + 2 * k3),
         k1 * (k1 - 2 * k2 + k3) - k2,
         k1 * (k1 - 2 * k3) - k3,
         k1 * k3 - k4,
         -k5]

    def dc(u):
        return c[0] * raw(u) + sum(c[j] * (raw(u + j) + raw(u - j)) for j in range(1, 6))

    return [fnum(dc(u)) for u in us], [fnum(k) for k in (k1, k2, k3, k4, k5)]


def facts_case():
    lz = galsim.Lanczos(15, conserve_dc=True)
    qu = galsim.Quintic()
    xs = [0.0, 0.1, 0.25, 0.5, 0.75, 1.0, 1.3, 2.5, 3.7, 7.2, 14.5]
    ks = [0.0, 0.5, 1.0, 2.0, 3.0, 3.14159, 4.0, 5.5]
    qxs = [0.0, 0.2, 0.5, 0.9, 1.0, 1.4, 2.0, 2.6, 3.0]
    qks = [0.0, 0.5, 1.0, 2.0, 3.0, 4.0, 6.0, 9.0]
    kk = [0.0, 0.1, 0.3, 1.0, 2.0, 5.0, 10.0, 30.0]
    dev = galsim.DeVaucouleurs(half_light_radius=1.0, flux=1.0)
    ser = galsim.Sersic(n=4, half_light_radius=1.0, flux=1.0)
    expo = galsim.Exponential(half_light_radius=1.0, flux=1.0)
    moff = galsim.Moffat(beta=2.5, fwhm=0.9, flux=1.0)
    gau = galsim.Gaussian(half_light_radius=1.0, flux=1.0)

    exact, kdc = lanczos_dc_exact(15, [k / (2 * math.pi) for k in ks])

    def kv(obj, k):
        return fnum(obj.kValue(k, 0.0).real)

    payload = {
        "description": "Scalar facts: Lanczos(15, conserve_dc=True) and Quintic xval (x in pixels) and "
                       "kval (k in rad/pixel; kval(k) = uval(k/2pi)); kValue along ku (kv=0; real part; "
                       "profiles are centred so the imaginary part is 0) of Sersic n=4 / "
                       "DeVaucouleurs hlr 1, Exponential hlr 1, Gaussian hlr 1, all flux 1, and "
                       "Moffat beta 2.5 FWHM 0.9 flux 1, k in rad/arcsec; with their stepk/maxk.",
        "kind": "facts",
        "params": {},
        "lanczos15_dc": {"x": xs, "xval": [fnum(lz.xval(x)) for x in xs],
                         "k": ks, "kval": [fnum(lz.kval(k)) for k in ks]},
        "quintic": {"x": qxs, "xval": [fnum(qu.xval(x)) for x in qxs],
                    "k": qks, "kval": [fnum(qu.kval(k)) for k in qks]},
        "k": kk,
        "sersic4_hlr1": {"kvalue": [kv(ser, k) for k in kk], "stepk": fnum(ser.stepk), "maxk": fnum(ser.maxk)},
        "devaucouleurs_hlr1": {"kvalue": [kv(dev, k) for k in kk], "stepk": fnum(dev.stepk), "maxk": fnum(dev.maxk)},
        "exponential_hlr1": {"kvalue": [kv(expo, k) for k in kk], "stepk": fnum(expo.stepk),
                             "maxk": fnum(expo.maxk), "scale_radius": fnum(expo.scale_radius)},
        "gaussian_hlr1": {"kvalue": [kv(gau, k) for k in kk], "stepk": fnum(gau.stepk), "maxk": fnum(gau.maxk)},
        "moffat_b2p5_fwhm0p9": {"kvalue": [kv(moff, k) for k in kk], "stepk": fnum(moff.stepk),
                                "maxk": fnum(moff.maxk), "scale_radius": fnum(moff.scale_radius),
                                "half_light_radius": fnum(moff.half_light_radius)},
    }
    if exact is not None:
        gs = payload["lanczos15_dc"]["kval"]
        assert max(abs(a - b) for a, b in zip(exact, gs)) < 1e-8, (exact, gs)
        payload["lanczos15_dc"]["kval_exact"] = exact
        payload["lanczos15_dc"]["dc_K1_to_K5"] = kdc
    write_case("facts_kvalues", payload)


# ------------------------------------------------------------------------------------------------
# Timing baseline: one GalSim metacal (5 types) per stamp size
# ------------------------------------------------------------------------------------------------

def time_metacal(n, repeats=20):
    w = WCS_0P11
    wcs = make_wcs(w)
    gal = galsim.Gaussian(half_light_radius=1.0, flux=1000.0).shear(g1=0.1, g2=0.05)
    psf = galsim.Gaussian(half_light_radius=0.089, flux=1.0)
    im = galsim.Convolve(gal, psf).drawImage(nx=n, ny=n, wcs=wcs, offset=(0.3, -0.2)).array
    psf_im = psf.drawImage(nx=n, ny=n, wcs=wcs).array
    metacal_images(im, psf_im, w, w, "gauss")  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        metacal_images(im, psf_im, w, w, "gauss")
        times.append(time.perf_counter() - t0)
    times = np.array(times) * 1e3
    return {"stamp": n, "psf_stamp": n, "repeats": repeats, "median_ms": round(float(np.median(times)), 2),
            "mean_ms": round(float(times.mean()), 2), "min_ms": round(float(times.min()), 2)}


def timing():
    res = {
        "case": "timing",
        "description": "Wall time of one GalSim-only metacal (psf='gauss', 5 types, no noise, fixnoise "
                       "off: build both InterpolatedImages, Deconvolve, derive the gauss target once, "
                       "draw 5 images and the target PSF image), basic-sim object on 0.11 arcsec pixels, "
                       "single process; ngmix with fixnoise does this twice (image + noise) and "
                       "re-derives the target per type.",
        "command": "python3 scripts/galsim_reference.py",
        "galsim_version": galsim.__version__,
        "numpy_version": np.__version__,
        "python": sys.version.split()[0],
        "machine": platform.machine(),
        "nproc": os.cpu_count(),
        "results": [time_metacal(64), time_metacal(128)],
    }
    path = os.path.join(OUTDIR, "timing.json")
    with open(path, "w") as f:
        json.dump(res, f, indent=1)
        f.write("\n")
    print(json.dumps(res["results"]))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--no-timing", action="store_true", help="skip the metacal timing baseline")
    ap.add_argument("--only-undersampled", action="store_true",
                    help="write only the undersampled-PSF metacal cases (issue 14)")
    args = ap.parse_args()
    if args.only_undersampled:
        undersampled_cases()
        oversampled_cases()
        return
    os.makedirs(OUTDIR, exist_ok=True)
    rendered_cases()
    metacal_cases()
    undersampled_cases()
    oversampled_cases()
    facts_case()
    if not args.no_timing:
        timing()


if __name__ == "__main__":
    main()
