#!/usr/bin/env python3
"""Galaxy size and S/N grid (issue 14, deliverable 2): GalSim MEDS cells measured by converged ngmix.

For every cell of the grid this renders objects with GalSim into a small MEDS file and measures
each with converged ngmix metacal, writing DIR/<cell>.fits and DIR/<cell>.json in the formats of
scripts/ngmix_reference.py (whose MEDS writer, MEDS reader and ngmix measurement are reused
here). The Rust test shared/tests/size_grid.rs measures the same files with shearfarm and
prints m1, m2 of both codes and their paired difference per cell.

Grid (pixel scale 0.11", no WCS rotation):
* PSFs: `gauss`, a round Gaussian of FWHM 0.176" (1.6 pixels) drawn by GalSim (with the pixel)
  on an odd 25-pixel stamp; `roman`, galsim.roman.getPSF(1, 'H158', wavelength=<H158
  bandpass>) at the SCA centre (achromatic at the effective wavelength, pupil_bin 4, as
  scripts/roman_psf_reference.py calls it; SCA 1 as in shearfarm's romanpsf-0.02 preset),
  drawn on an odd 65-pixel stamp. The galaxy is convolved with the same PSF object and drawn
  with the pixel (GalSim method 'auto'). `--roman-sca N` picks another SCA: with SCA 7 the
  65-pixel native image's k-image never falls below 1e-2 of its flux inside its maxk (its
  minimum Re K is 0.0122 of the flux; SCA 1's 0.0094), so metacal's 'gauss' target cannot be made
  and ngmix raises (ValueError in _get_gauss_target_psf) on every object.
* galaxies: galsim.Gaussian, galsim.Exponential, galsim.DeVaucouleurs(trunc = 4 hlr; the hlr
  is that of the truncated profile), flux 1000, half-light radius hlr of the cell.
* stamps: the smallest multiple of 16, at least 48, holding 2 (k hlr/0.11" + 8) pixels, k = 2.5
  (Gaussian), 6 (exponential), 4 (de Vaucouleurs): 48 to 128 pixels (`--list` prints them).
* objects: 8 (noiseless) or 128 (noisy) base objects per cell (`--nbase-noiseless`,
  `--nbase-noisy`), each with an intrinsic shape |g| = 0.2 (reduced shear)
  at a random angle and a random sub-pixel offset U(-0.5, 0.5)^2 pixels; each base object also
  rotated by 90 degrees (ring pair, same offset), and each of the two drawn in the four shear
  realisations of shearfarm's estimator, (+g, 0), (-g, 0), (0, +g), (0, -g) (same offset), so
  m1 and m2 both come from every object. MEDS id = 8 base + 4 ring + realisation. The base
  objects' shapes and offsets are the same in every cell (seeded by SEED).
* noiseless cells (`nl-<psf>-<profile>-hlr<hlr>-g<g>`): 6 hlr x 3 profiles x 2 PSFs x
  g in {0.02, 0.1}; no noise, a zero noise image, weight 1/sigma^2 with sigma = 1e-4 of the
  peak of the cell's round galaxy (priors negligible); ngmix metacal with fixnoise=False.
* noisy cells (`sn<snr>-<psf>-exp-hlr<hlr>-g0.02`): exponential galaxies at hlr 0.15" and 0.3",
  both PSFs, S/N 10, 20, 50, 100, g = 0.02. S/N is the optimal (matched-filter) S/N of the
  cell's round, unsheared, centred noiseless galaxy image, sqrt(sum I^2)/sigma, which sets the
  cell's Gaussian noise sigma. The noise realisation depends on the object (base, ring) only:
  the four shear realisations of an object share it, so pixel noise cancels to first order in
  m. An independent noise field of the same sigma (also shared by the four realisations) goes
  into the MEDS noise HDU; ngmix runs fixnoise=True, use_noise_image=True as in
  scripts/ngmix_reference.py.
* ngmix (as ngmix_reference.py): get_all_metacal(psf='gauss', step 0.01, rng=None), then per
  type bootstrap with a one-Gaussian LM PSF fit and the LM 'gauss' galaxy fit with shearfarm's
  default priors, ftol = xtol = 1e-12, maxfev 50000. A galaxy fit that fails after its four
  tries (seen at S/N 10 and 20) is written with its ngmix flags and zeros for g, T and flux;
  the Rust test leaves objects flagged by either code out.

Requirements (none installed by this script): GalSim, fitsio, numpy, numba, scipy from PyPI
(pip install galsim fitsio numpy numba scipy; made with galsim 2.8.5); ngmix from a checkout
of github.com/esheldon/ngmix (2.4.2) on PYTHONPATH or pip-installed from the checkout into a
private virtual environment. Command (DIR outside the repository: the data are not committed):

    nice -n 10 python3 scripts/ngmix_grid.py --out DIR > DIR/log.txt 2>&1

then `SIZE_GRID_DIR=DIR cargo test --release -p shearfarm --test size_grid -- --ignored
--nocapture`. `--list` prints the cells; `--cells A,B` or `--only REGEX` re-run a subset;
`--skip-existing` leaves cells whose JSON exists; `--roman-psf-box 63` draws the Roman PSF on
63 pixels (the control run of campaigns/results/size-snr-grid.md); `--psf-oversample K` draws
the PSF images K times oversampled with their own Jacobian (psf_dudrow... columns, which the
reader here gives ngmix's PSF observation; 1240 s CPU for the noiseless cells at K = 3/2), and
`--galaxy-full-k` builds ngmix's galaxy interpolant without GalSim's maxk cut. Runtime on one core
(galsim 2.8.5, ngmix 2.4.2, nice 10 beside other work): 44 minutes for the whole grid, 492 s
CPU for the 72 noiseless cells (2.4-20.6 s each) and 2170 s for the 16 noisy ones (73-212
s each); the per-cell CPU seconds are in each JSON's `settings.cpu_seconds` and in the log.
Every random draw is seeded (SEED, the cell name), so a rerun renders the same pixels.
"""
import argparse
import json
import math
import os
import re
import sys
import time
import zlib

import fitsio
import galsim
import galsim.roman
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import ngmix_reference as ref  # noqa: E402
from make_meds import jacobian_wcs  # noqa: E402

SCALE = ref.SCALE  # 0.11 arcsec per pixel
SEED = 20261414
FLUX = 1000.0
E_INT = 0.2  # intrinsic |g|
DEV_TRUNC = 4.0  # DeVaucouleurs truncation radius in units of hlr
NBASE_NOISELESS = 8
NBASE_NOISY = 128
HLRS = [0.1, 0.15, 0.2, 0.3, 0.5, 1.0]
PROFILES = ["gauss", "exp", "dev"]
PSFS = {"gauss": 25, "roman": 65}  # PSF stamp sides (odd: centred on a pixel)
GAUSS_PSF_FWHM = 0.176
ROMAN_SCA = 1
# PSF image sampling (--psf-oversample K): K = 1 draws the PSF with the pixel on the image's
# 0.11" pixels (stamp sides PSFS); K > 1 draws PSF x 0.11" pixel point-sampled on K-times finer
# pixels, as shearfarm's sim.psf_oversample does: side (K * native) | 1, native = 25 for the
# Gaussian PSF and 129 for the Roman one (shearfarm's extent of an oversampled Roman image).
PSF_OVERSAMPLE = 1
OVERSAMPLED_NATIVE = {"gauss": 25, "roman": 129}
GALAXY_FULL_K = False  # --galaxy-full-k
TARGET_FULL_K = False  # --target-full-k


def cells(nbase_noiseless, nbase_noisy):
    """Every cell of the grid: name, psf, profile, hlr, g, snr (None: noiseless), nbase."""
    out = []
    for psf in PSFS:
        for prof in PROFILES:
            for hlr in HLRS:
                for g in (0.02, 0.1):
                    out.append(dict(name=f"nl-{psf}-{prof}-hlr{hlr}-g{g}", psf=psf, profile=prof,
                                    hlr=hlr, g=g, snr=None, nbase=nbase_noiseless))
    for psf in PSFS:
        for hlr in (0.15, 0.3):
            for snr in (10, 20, 50, 100):
                out.append(dict(name=f"sn{snr}-{psf}-exp-hlr{hlr}-g0.02", psf=psf, profile="exp",
                                hlr=hlr, g=0.02, snr=snr, nbase=nbase_noisy))
    return out


def make_psf(kind, sca):
    if kind == "gauss":
        return galsim.Gaussian(fwhm=GAUSS_PSF_FWHM), f"Gaussian(fwhm={GAUSS_PSF_FWHM})"
    bp = galsim.roman.getBandpasses()["H158"]
    psf = galsim.roman.getPSF(sca, "H158", wavelength=bp)
    return psf, (f"galsim.roman.getPSF({sca}, 'H158', wavelength=H158 bandpass "
                 f"({bp.effective_wavelength:.2f} nm)), SCA centre, pupil_bin 4")


def profile(kind, hlr):
    if kind == "gauss":
        return galsim.Gaussian(half_light_radius=hlr, flux=FLUX)
    if kind == "exp":
        return galsim.Exponential(half_light_radius=hlr, flux=FLUX)
    return galsim.DeVaucouleurs(half_light_radius=hlr, trunc=DEV_TRUNC * hlr, flux=FLUX)


def stamp_side(kind, hlr):
    """Even stamp side (multiple of 16, at least 48) holding the profile's extent + 8 pixels."""
    extent = {"gauss": 2.5, "exp": 6.0, "dev": DEV_TRUNC}[kind] * hlr / SCALE + 8.0
    return max(48, 16 * math.ceil(2.0 * extent / 16.0))


def cutout(image, weight, noise, pim, wcs, center, iobj):
    """One MEDS cutout (the keys ngmix_reference.write_meds lays out)."""
    jac = wcs.jacobian()
    k = PSF_OVERSAMPLE
    box = image.shape[0]
    d = dict(image=image, weight=weight, noise=noise, psf=pim,
             seg=np.zeros((box, box), dtype="i4"), bmask=np.zeros((box, box), dtype="i4"),
             cutout_row=center[0], cutout_col=center[1],
             psf_cutout_row=(pim.shape[0] - 1) / 2.0, psf_cutout_col=(pim.shape[1] - 1) / 2.0,
             orig_start_row=10 * iobj, orig_start_col=20 * iobj)
    # GalSim dudx = dudcol, dudy = dudrow, dvdx = dvdcol, dvdy = dvdrow
    d.update(dudcol=jac.dudx, dudrow=jac.dudy, dvdcol=jac.dvdx, dvdrow=jac.dvdy)
    if k > 1:  # the oversampled PSF image's own Jacobian (shearfarm's psf_dudrow... columns)
        d.update(psf_dudcol=jac.dudx / k, psf_dudrow=jac.dudy / k, psf_dvdcol=jac.dvdx / k,
                 psf_dvdrow=jac.dvdy / k)
    return d


def render(cell, psf, pim):
    """The cell's MEDS objects (coadd slot + one epoch on the same pixels) and the noise sigma."""
    wcs = jacobian_wcs(SCALE, 0.0, 0.0, 0.0)
    box = stamp_side(cell["profile"], cell["hlr"])
    g = cell["g"]
    shears = [(g, 0.0), (-g, 0.0), (0.0, g), (0.0, -g)]
    rng = np.random.default_rng(SEED)  # the same shapes and offsets in every cell
    round_im = galsim.Convolve(profile(cell["profile"], cell["hlr"]), psf).drawImage(
        galsim.ImageF(box, box, wcs=wcs)).array
    if cell["snr"] is None:
        sigma = 1e-4 * float(round_im.max())
    else:
        sigma = float(np.sqrt(np.sum(round_im.astype("f8") ** 2))) / cell["snr"]
    weight = np.full((box, box), 1.0 / sigma**2, dtype="f4")
    cell_seed = zlib.crc32(cell["name"].encode())
    objs = []
    for k in range(cell["nbase"]):
        beta = rng.uniform(0.0, np.pi)
        offset = galsim.PositionD(*rng.uniform(-0.5, 0.5, 2))
        for ring in (0, 1):
            b = beta + 0.5 * np.pi * ring
            gal0 = profile(cell["profile"], cell["hlr"]).shear(g=E_INT, beta=b * galsim.radians)
            if cell["snr"] is None:
                noise = pix_noise = np.zeros((box, box), dtype="f4")
            else:
                nrng = np.random.default_rng([SEED, cell_seed, k, ring])
                pix_noise = nrng.normal(0.0, sigma, (box, box))  # added to all four realisations
                noise = nrng.normal(0.0, sigma, (box, box)).astype("f4")  # the noise HDU
            for s, (g1, g2) in enumerate(shears):
                iobj = 8 * k + 4 * ring + s
                im = galsim.ImageF(box, box, wcs=wcs)
                galsim.Convolve(gal0.shear(g1=g1, g2=g2), psf).drawImage(im, offset=offset)
                tc = im.true_center  # zero-offset centre: GalSim's 1-offset true centre - 1 + offset
                cut = cutout((im.array + pix_noise).astype("f4"), weight, noise, pim, wcs,
                             (tc.y - 1 + offset.y, tc.x - 1 + offset.x), iobj)
                objs.append(dict(
                    id=iobj, ra=10.0 + 0.001 * iobj, dec=-5.0, box=box,
                    cuts=[dict(cut, file_id=0), dict(cut, file_id=1)],
                    truth=dict(base=k, ring=ring, realisation=s, shear=[g1, g2],
                               g_int=[E_INT * np.cos(2 * b), E_INT * np.sin(2 * b)],
                               offset=[offset.y, offset.x]),
                ))
    return objs, sigma, box


def no_fixnoise(orig):
    """get_all_metacal without noise symmetrisation (noiseless cells)."""
    def wrapped(obs, **kw):
        kw.update(fixnoise=False, use_noise_image=False)
        return orig(obs, **kw)
    return wrapped


def keep_failures(orig):
    """bootstrap whose failed galaxy fits (no g: LM failure after ntry tries, seen at S/N 10)
    still carry the keys ngmix_reference.measure writes: zeros, with the nonzero flags."""
    def wrapped(*args, **kw):
        res = orig(*args, **kw)
        if "g" not in res:
            assert res["flags"] != 0, "fit without g but no flags"
            for key, val in (("g", [0.0, 0.0]), ("T", 0.0), ("flux", 0.0), ("s2n", 0.0), ("nfev", 0)):
                res.setdefault(key, val)
        return res
    return wrapped


def galaxy_full_k(ngmix):
    """Makes ngmix's metacal build the galaxy's InterpolatedImage with calculate_maxk=False
    (maxk = the Lanczos interpolant's whole range, 4x the Nyquist frequency); the PSF's keeps
    GalSim's computed maxk (it sets metacal's deconvolution cut in both codes). The grid's galaxy
    stamps are even-sided and its PSF stamps odd, which tells the two calls apart. (A smaller
    maxk_threshold does not do this: the computed maxk is capped at the Nyquist frequency.)"""
    mc = ngmix.metacal.metacal
    orig = mc._galsim_stuff

    def patched(img, wcs, xinterp):
        if np.shape(img)[0] % 2 == 1:
            return orig(img, wcs, xinterp)
        image = galsim.Image(img, wcs=wcs)
        return image, galsim.InterpolatedImage(image, x_interpolant=xinterp,
                                               calculate_maxk=False)

    mc._galsim_stuff = patched


def target_full_k(ngmix):
    """Makes ngmix's metacal dilate its target Gaussian with GSParams(maxk_threshold=1e-12), so
    that GalSim's drawing of the reconvolved galaxy is not cut at the target's own maxk."""
    mc = ngmix.metacal.metacal
    orig = mc._do_dilate
    gsp = galsim.GSParams(maxk_threshold=1e-12)

    def patched(obj, shear):
        return orig(obj, shear).withGSParams(gsp)

    mc._do_dilate = patched


def run_cell(cell, psfs, out_dir, ngmix, versions):
    t0, c0 = time.time(), time.process_time()
    psf, psf_desc, pim = psfs[cell["psf"]]
    objs, sigma, box = render(cell, psf, pim)
    fits = os.path.join(out_dir, cell["name"] + ".fits")
    ref.FITS = fits  # write_meds writes ngmix_reference.FITS
    ref.write_meds(objs)
    t_render = time.process_time() - c0
    orig, orig_boot = ngmix.metacal.get_all_metacal, ngmix.bootstrap.bootstrap
    if cell["snr"] is None:
        ngmix.metacal.get_all_metacal = no_fixnoise(orig)
    ngmix.bootstrap.bootstrap = keep_failures(orig_boot)
    try:
        rows = ref.measure(ref.read_obs(fits, ngmix), ngmix)
    finally:
        ngmix.metacal.get_all_metacal, ngmix.bootstrap.bootstrap = orig, orig_boot
    for r, o in zip(rows, objs):
        r["truth"] = o["truth"]
    cpu = time.process_time() - c0
    noiseless = cell["snr"] is None
    out = dict(
        description="ngmix metacal (psf='gauss', step 0.01, "
                    + ("no noise symmetrisation" if noiseless else "fixnoise with the noise image")
                    + ", no PSF noise) + converged LM: 1-gauss PSF fit, 'gauss' galaxy fit with "
                    "shearfarm's default priors, per object and type; written by scripts/ngmix_grid.py",
        file=os.path.basename(fits),
        versions=versions,
        settings=dict(cell=cell["name"], psf_kind=cell["psf"], profile=cell["profile"],
                      hlr=cell["hlr"], shear=cell["g"], snr=cell["snr"], noiseless=noiseless,
                      nbase=cell["nbase"], nobj=len(objs), box=box, psf_box=int(pim.shape[0]),
                      psf_oversample=PSF_OVERSAMPLE,
                      galaxy_full_k=GALAXY_FULL_K, target_full_k=TARGET_FULL_K,
                      scale=SCALE, rot_deg=0.0, psf=psf_desc, galaxy_flux=FLUX, e_int=E_INT,
                      dev_trunc_hlr=DEV_TRUNC, noise_sigma=sigma, seed=SEED, step=ref.STEP,
                      fixnoise=not noiseless, lm=ref.LM_PARS,
                      priors=dict(cen_sigma=0.11, g_sigma=0.3, T=[1e-5, 1e4], flux=[0.0, 1e6]),
                      ids="8 base + 4 ring + realisation; realisations (+g,0), (-g,0), (0,+g), (0,-g)",
                      cpu_seconds=round(cpu, 1), render_cpu_seconds=round(t_render, 1),
                      wall_seconds=round(time.time() - t0, 1)),
        objects=rows,
    )
    with open(os.path.join(out_dir, cell["name"] + ".json"), "w") as f:
        json.dump(out, f, indent=1, allow_nan=False)
    nflag = sum(any(r[t]["flags"] for t in ref.TYPES) for r in rows)
    print(f"CELL {cell['name']}: {len(rows)} objects on {box}x{box}, sigma {sigma:.4g}, flagged "
          f"{nflag}, cpu {cpu:.1f} s (render {t_render:.1f} s)", file=sys.stderr, flush=True)
    return cpu


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", help="output directory (outside the repository)")
    ap.add_argument("--cells", help="comma-separated cell names to run")
    ap.add_argument("--only", help="run the cells whose name matches this regular expression")
    ap.add_argument("--skip-existing", action="store_true", help="skip cells whose JSON exists")
    ap.add_argument("--list", action="store_true", help="print the cells and exit")
    ap.add_argument("--nbase-noiseless", type=int, default=NBASE_NOISELESS,
                    help="base objects per noiseless cell (x2 ring x4 realisations stamps)")
    ap.add_argument("--nbase-noisy", type=int, default=NBASE_NOISY,
                    help="base objects per noisy cell (x2 ring x4 realisations stamps)")
    ap.add_argument("--roman-sca", type=int, default=ROMAN_SCA, help="SCA of the Roman PSF")
    ap.add_argument("--roman-psf-box", type=int, default=PSFS["roman"],
                    help="side of the Roman PSF stamp (odd)")
    ap.add_argument("--psf-oversample", type=int, default=1,
                    help="draw the PSF images K times oversampled with their own Jacobian "
                         "(shearfarm's sim.psf_oversample; 3 = realsize-0.02, 2 = romanpsf-0.02)")
    ap.add_argument("--galaxy-full-k", action="store_true",
                    help="build ngmix's galaxy InterpolatedImage with calculate_maxk=False: "
                         "GalSim otherwise cuts the sheared galaxy at that image's maxk, at most "
                         "the pixel's Nyquist frequency; shearfarm keeps the Lanczos "
                         "interpolant's transform out to the PSF's maxk")
    ap.add_argument("--target-full-k", action="store_true",
                    help="give ngmix's dilated target Gaussian GSParams(maxk_threshold=1e-12): "
                         "GalSim otherwise draws the reconvolved image only out to the target's "
                         "maxk (where it falls to 1e-3); shearfarm keeps every frequency inside "
                         "the PSF's maxk")
    args = ap.parse_args()
    global PSF_OVERSAMPLE, GALAXY_FULL_K, TARGET_FULL_K
    PSF_OVERSAMPLE = max(1, args.psf_oversample)
    GALAXY_FULL_K = args.galaxy_full_k
    TARGET_FULL_K = args.target_full_k
    todo = cells(args.nbase_noiseless, args.nbase_noisy)
    if args.cells:
        names = set(args.cells.split(","))
        unknown = names - {c["name"] for c in todo}
        if unknown:
            sys.exit(f"unknown cells: {sorted(unknown)} (see --list)")
        todo = [c for c in todo if c["name"] in names]
    if args.only:
        todo = [c for c in todo if re.search(args.only, c["name"])]
    if args.list:
        for c in todo:
            print(c["name"], stamp_side(c["profile"], c["hlr"]), 8 * c["nbase"])
        return
    if not args.out:
        sys.exit("--out DIR is required")
    if args.skip_existing:
        todo = [c for c in todo if not os.path.exists(os.path.join(args.out, c["name"] + ".json"))]
    os.makedirs(args.out, exist_ok=True)

    import numba
    import scipy
    import ngmix
    import ngmix.bootstrap
    import ngmix.metacal

    if args.galaxy_full_k:
        galaxy_full_k(ngmix)
    if args.target_full_k:
        target_full_k(ngmix)
    versions = dict(galsim=galsim.__version__, ngmix=ngmix.__version__, numpy=np.__version__,
                    numba=numba.__version__, scipy=scipy.__version__, fitsio=fitsio.__version__)
    PSFS["roman"] = args.roman_psf_box
    psfs = {}
    wcs = jacobian_wcs(SCALE, 0.0, 0.0, 0.0)
    k = PSF_OVERSAMPLE
    for kind in sorted({c["psf"] for c in todo}):
        psf, desc = make_psf(kind, args.roman_sca)
        if k == 1:
            pim = galsim.ImageF(PSFS[kind], PSFS[kind], wcs=wcs)
            psf.drawImage(pim)
        else:
            n = (k * OVERSAMPLED_NATIVE[kind]) | 1
            pim = galsim.ImageF(n, n, wcs=jacobian_wcs(SCALE / k, 0.0, 0.0, 0.0))
            galsim.Convolve(psf, galsim.Pixel(SCALE)).drawImage(pim, method="no_pixel")
            desc += f", image {k}x oversampled ({n}^2 pixels of {SCALE / k:.5g}\")"
        psfs[kind] = (psf, desc, pim.array.astype("f4"))
    total = 0.0
    for c in todo:
        total += run_cell(c, psfs, args.out, ngmix, versions)
    print(f"DONE {len(todo)} cells, cpu {total:.1f} s", file=sys.stderr, flush=True)


if __name__ == "__main__":
    main()
