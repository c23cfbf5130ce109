#!/usr/bin/env python3
"""Per-object reference for shearfarm's default measurement: converged ngmix metacal on a MEDS file.

Writes shared/tests/data/meds/ngmix_cmp.fits (a small MEDS file of GalSim-rendered exponential
galaxies: random ellipticity, a well-sampled slightly elliptical Moffat PSF, a 30-degree rotated
WCS, Gaussian noise and an independent noise image per cutout) and measures every object with
ngmix's metacal and LM `gauss` fits run to convergence, writing shared/tests/data/meds/ngmix_cmp.json.
The Rust test shared/tests/ngmix_agreement.rs measures the same file with shearfarm's default
measurement and compares object by object.

Requirements (none of them installed by this script or by the repository):
* GalSim, fitsio, numpy, numba, scipy from PyPI (pip install galsim fitsio numpy numba scipy);
* ngmix, which is not on PyPI: a checkout of github.com/esheldon/ngmix (this reference was made
  with commit 9f0237f, `ngmix/_version.py` 2.4.2) put on PYTHONPATH or `pip install`ed from
  the checkout into a private virtual environment.
Run from anywhere:

    PYTHONPATH=/path/to/ngmix-checkout python3 scripts/ngmix_reference.py

(about 25 s on one core; the output is deterministic: a rerun reproduces the committed files
byte for byte). `--out /tmp/x --box 32 --nobj 40` writes /tmp/x.fits and /tmp/x.json instead,
for experiments; `cargo test -p shearfarm --test ngmix_agreement other_file -- --ignored`
with NGMIX_CMP_FITS / NGMIX_CMP_JSON compares shearfarm against such a pair. The committed
undersampled pair (issue 14: a round Gaussian PSF of 1.6 pixels FWHM on an odd 25-pixel stamp,
no rotation) was written by

    python3 scripts/ngmix_reference.py --out shared/tests/data/meds/ngmix_cmp_undersampled \
        --box 48 --psf gauss --psf-fwhm 0.176 --psf-box 25 --rot-deg 0

Sizes: 30 objects on 64x64 stamps keep the file at 1.6 MB; 64 pixels is where GalSim's 4x
padded k grid of the stamp (256) equals shearfarm's (see shared/src/metacal/mod.rs), though
32 and 48 pixels agree within the same bounds (figures in shared/tests/ngmix_agreement.rs).

What ngmix runs (matching shearfarm's `MeasureConfig::default()` where they correspond):
* the file is read back with fitsio and each object's single-epoch cutout (cutout 1; cutout 0 is
  the coadd slot, which points at the same pixels) becomes an `ngmix.Observation` with the
  cutout's weight, its noise cutout as `noise`, the MEDS Jacobian about (cutout_row, cutout_col)
  and the PSF stamp with the same Jacobian re-centred on (psf_cutout_row, psf_cutout_col);
* `ngmix.metacal.get_all_metacal(obs, psf='gauss', step=0.01, fixnoise=True,
  use_noise_image=True, rng=None)`: the five minimal types, noise symmetrisation with the file's
  noise image, no noise added to the metacal PSF images (rng=None; shearfarm's
  `metacal.psf_noise = false`);
* per type `ngmix.bootstrap.bootstrap`: a one-Gaussian LM PSF fit (`SimplePSFGuesser`, ntry 4),
  which recovers the point-sampled Gaussian target that shearfarm's `psf_model = "target"` takes
  directly, then the LM `gauss` galaxy fit with shearfarm's default priors
  (`CenPrior(0, 0, 0.11, 0.11)`, `GPriorBA(0.3)`, flat T in [1e-5, 1e4], flat flux in
  [0, 1e6]) from a `TFluxGuesser` (ntry 4);
* both LM fits converged: ftol = xtol = 1e-12, maxfev = 50000 (ngmix's defaults are 1e-5 and
  4000, which stop short at the 1e-4 level in R; see issue 13).
"""
import json
import os
import sys

import fitsio
import galsim
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from make_meds import image_info, jacobian_wcs, layout, metadata, write_file  # noqa: E402

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "shared", "tests", "data", "meds")
FITS = os.path.join(OUT, "ngmix_cmp.fits")
JSON = os.path.join(OUT, "ngmix_cmp.json")

NOBJ = 30
BOX = 64  # 64-pixel stamps: GalSim's 4x-padded k grid is 256, the same as shearfarm's (metacal/mod.rs)
PSF_BOX = 25
SCALE = 0.11  # arcsec per pixel
ROT_DEG = 30.0
PSF_FWHM = 0.36  # arcsec: 3.3 pixels
PSF_KIND = "moffat"  # or "gauss" (round), with --psf gauss
NOISE = 1.0
SEED = 20261220
STEP = 0.01
TYPES = ["noshear", "1p", "1m", "2p", "2m"]
LM_PARS = {"maxfev": 50000, "ftol": 1e-12, "xtol": 1e-12}


def render():
    """GalSim stamps of NOBJ objects (coadd slot + one epoch sharing the pixels)."""
    rng = np.random.default_rng(SEED)
    wcs = jacobian_wcs(SCALE, ROT_DEG, 0.0, 0.0)
    jac = wcs.jacobian()
    if PSF_KIND == "gauss":
        psf = galsim.Gaussian(fwhm=PSF_FWHM)
    else:
        psf = galsim.Moffat(beta=3.5, fwhm=PSF_FWHM).shear(g1=0.02, g2=-0.01)
    pim = galsim.ImageF(PSF_BOX, PSF_BOX, wcs=wcs)
    psf.drawImage(pim)
    objs = []
    for iobj in range(NOBJ):
        hlr = rng.uniform(0.15, 0.35)
        flux = rng.uniform(600.0, 1500.0)
        g = np.clip(rng.normal(0.0, 0.2), -0.6, 0.6)
        beta = rng.uniform(0.0, np.pi)
        gal = galsim.Exponential(half_light_radius=hlr, flux=flux).shear(
            g1=g * np.cos(2 * beta), g2=g * np.sin(2 * beta)
        )
        offset = galsim.PositionD(rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5))
        im = galsim.ImageF(BOX, BOX, wcs=wcs)
        galsim.Convolve(gal, psf).drawImage(im, offset=offset)
        dev = galsim.BaseDeviate(SEED + 1 + iobj)
        im.addNoise(galsim.GaussianNoise(dev, sigma=NOISE))
        noise = galsim.ImageF(BOX, BOX)
        noise.addNoise(galsim.GaussianNoise(dev, sigma=NOISE))
        tc = im.true_center
        cut = dict(
            image=im.array.astype("f4"),
            weight=np.full((BOX, BOX), 1.0 / NOISE**2, dtype="f4"),
            seg=np.zeros((BOX, BOX), dtype="i4"),
            bmask=np.zeros((BOX, BOX), dtype="i4"),
            noise=noise.array.astype("f4"),
            psf=pim.array.astype("f4"),
            # zero-offset object centre: GalSim's 1-offset true centre - 1 + offset
            cutout_row=tc.y - 1 + offset.y,
            cutout_col=tc.x - 1 + offset.x,
            dudcol=jac.dudx,
            dudrow=jac.dudy,
            dvdcol=jac.dvdx,
            dvdrow=jac.dvdy,
            psf_cutout_row=(PSF_BOX - 1) / 2.0,
            psf_cutout_col=(PSF_BOX - 1) / 2.0,
            orig_start_row=10 * iobj,
            orig_start_col=20 * iobj,
        )
        coadd = dict(cut, file_id=0)
        objs.append(dict(
            id=iobj, ra=10.0 + 0.001 * iobj, dec=-5.0, box=BOX, cuts=[coadd, dict(cut, file_id=1)],
            truth=dict(hlr=hlr, flux=flux, g=[g * np.cos(2 * beta), g * np.sin(2 * beta)]),
        ))
    return objs


PSF_DERIVS = ("psf_dudrow", "psf_dudcol", "psf_dvdrow", "psf_dvdcol")


def write_meds(objs):
    # A PSF image with its own Jacobian (an oversampled one, scripts/ngmix_grid.py
    # --psf-oversample) is described by shearfarm's psf_dudrow... columns.
    own = PSF_DERIVS[0] in objs[0]["cuts"][0]
    extra = [(k, "f8", 2) for k in PSF_DERIVS] if own else []
    od, flat = layout([dict(o, cuts=o["cuts"][1:]) for o in objs], 2, "rowcol", extra)
    if own:
        for i, o in enumerate(objs):
            for k in PSF_DERIVS:
                od[k][i, 0] = o["cuts"][1][k]
    # Cutout 0 (the coadd of a single epoch) points at the epoch's own pixels and PSF: one
    # stored copy keeps the file small. layout() laid out only the epoch; shift it to slot 1.
    for name in od.dtype.names:
        if od.dtype[name].shape and name != "file_id":
            od[name][:, 1] = od[name][:, 0]
    od["file_id"][:, 0] = 0
    od["file_id"][:, 1] = 1
    od["ncutout"] = 2
    write_file(FITS, od, image_info(2), metadata(), flat, ["image", "weight", "noise", "psf"])


def read_obs(path, ngmix):
    """ngmix Observations of cutout 1 of every object, read back from the MEDS file."""
    with fitsio.FITS(path) as f:
        od = f["object_data"].read()
        hdus = {k: f[f"{k}_cutouts"].read() for k in ("image", "weight", "noise")}
        psf_flat = f["psf"].read()
    out = []
    for i in range(len(od)):
        j = 1
        b = int(od["box_size"][i])
        s = int(od["start_row"][i, j])
        cut = {k: v[s : s + b * b].reshape(b, b).astype("f8") for k, v in hdus.items()}
        pr, pc = int(od["psf_row_size"][i, j]), int(od["psf_col_size"][i, j])
        ps = int(od["psf_start_row"][i, j])
        pim = psf_flat[ps : ps + pr * pc].reshape(pr, pc).astype("f8")
        kw = dict(dvdrow=od["dvdrow"][i, j], dvdcol=od["dvdcol"][i, j],
                  dudrow=od["dudrow"][i, j], dudcol=od["dudcol"][i, j])
        jac = ngmix.Jacobian(row=od["cutout_row"][i, j], col=od["cutout_col"][i, j], **kw)
        if PSF_DERIVS[0] in od.dtype.names:  # the PSF image's own Jacobian
            kw = {k[4:]: od[k][i, j] for k in PSF_DERIVS}
        pjac = ngmix.Jacobian(row=od["psf_cutout_row"][i, j], col=od["psf_cutout_col"][i, j], **kw)
        # ngmix's MEDS reader weights the PSF by (1000/max)^2; metacal replaces it anyway
        psf_obs = ngmix.Observation(pim, weight=np.full_like(pim, (1000.0 / pim.max()) ** 2), jacobian=pjac)
        out.append((int(od["id"][i]), ngmix.Observation(
            cut["image"], weight=cut["weight"], noise=cut["noise"], jacobian=jac, psf=psf_obs)))
    return out


def measure(obs_list, ngmix):
    from ngmix.bootstrap import bootstrap
    from ngmix.fitting import Fitter
    from ngmix.guessers import SimplePSFGuesser, TFluxGuesser
    from ngmix.joint_prior import PriorSimpleSep
    from ngmix.metacal import get_all_metacal
    from ngmix.priors import CenPrior, FlatPrior, GPriorBA
    from ngmix.runners import PSFRunner, Runner

    rng = np.random.RandomState(SEED)
    prior = PriorSimpleSep(
        cen_prior=CenPrior(0.0, 0.0, 0.11, 0.11, rng=rng),
        g_prior=GPriorBA(0.3, rng=rng),
        T_prior=FlatPrior(1e-5, 1e4, rng=rng),
        F_prior=FlatPrior(0.0, 1e6, rng=rng),
    )
    psf_runner = PSFRunner(Fitter("gauss", fit_pars=LM_PARS), guesser=SimplePSFGuesser(rng), ntry=4)
    rows = []
    for oid, obs in obs_list:
        mcal = get_all_metacal(obs, psf="gauss", step=STEP, fixnoise=True, use_noise_image=True,
                               rng=None, types=list(TYPES))
        row = dict(id=oid)
        for t in TYPES:
            o = mcal[t]
            guesser = TFluxGuesser(rng, T=0.05, flux=float(o.image.sum()), prior=prior)
            runner = Runner(Fitter("gauss", prior=prior, fit_pars=LM_PARS), guesser=guesser, ntry=4)
            res = bootstrap(o, runner, psf_runner=psf_runner)
            pres = o.psf.meta["result"]
            row[t] = dict(
                flags=int(res["flags"]),
                g=[float(res["g"][0]), float(res["g"][1])],
                T=float(res["T"]),
                flux=float(res["flux"]),
                s2n=float(res["s2n"]),
                nfev=int(res["nfev"]),
                psf_flags=int(pres["flags"]),
                psf_T=float(pres["T"]),
                psf_g=[float(pres["g"][0]), float(pres["g"][1])],
            )
        rows.append(row)
        ns = row["noshear"]
        print(f"object {oid}: flags {[row[t]['flags'] for t in TYPES]} g {ns['g'][0]:+.5f} "
              f"{ns['g'][1]:+.5f} T {ns['T']:.4f} s2n {ns['s2n']:.1f} psf_T {ns['psf_T']:.6f}",
              flush=True)
    return rows


def main():
    global FITS, JSON, NOBJ, BOX, PSF_KIND, PSF_FWHM, PSF_BOX, ROT_DEG
    import argparse

    import numba
    import scipy
    import ngmix

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", help="write OUT.fits and OUT.json instead of the committed files "
                    "(for experiments; the Rust test's other_file reads them)")
    ap.add_argument("--nobj", type=int, default=NOBJ)
    ap.add_argument("--box", type=int, default=BOX)
    ap.add_argument("--psf", choices=["moffat", "gauss"], default=PSF_KIND,
                    help="PSF profile: the committed file's elliptical Moffat, or a round Gaussian "
                    "(with --psf-fwhm 0.176, 1.6 pixels: the undersampled case of issue 14)")
    ap.add_argument("--psf-fwhm", type=float, default=PSF_FWHM, help="PSF FWHM, arcsec")
    ap.add_argument("--psf-box", type=int, default=PSF_BOX, help="PSF stamp side (odd: centred on a pixel)")
    ap.add_argument("--rot-deg", type=float, default=ROT_DEG, help="WCS rotation, degrees")
    args = ap.parse_args()
    NOBJ, BOX = args.nobj, args.box
    PSF_KIND, PSF_FWHM, PSF_BOX, ROT_DEG = args.psf, args.psf_fwhm, args.psf_box, args.rot_deg
    if args.out:
        FITS, JSON = args.out + ".fits", args.out + ".json"

    os.makedirs(OUT, exist_ok=True)
    objs = render()
    write_meds(objs)
    rows = measure(read_obs(FITS, ngmix), ngmix)
    for r, o in zip(rows, objs):
        r["truth"] = o["truth"]
    out = dict(
        description="ngmix metacal (psf='gauss', step 0.01, fixnoise with the noise image, no PSF "
                    "noise) + converged LM: 1-gauss PSF fit, 'gauss' galaxy fit with shearfarm's "
                    "default priors, per object and type; written by scripts/ngmix_reference.py",
        file=os.path.basename(FITS),
        versions=dict(galsim=galsim.__version__, ngmix=ngmix.__version__, ngmix_commit="9f0237f",
                      numpy=np.__version__, numba=numba.__version__, scipy=scipy.__version__,
                      fitsio=fitsio.__version__),
        settings=dict(nobj=NOBJ, box=BOX, psf_box=PSF_BOX, scale=SCALE, rot_deg=ROT_DEG,
                      psf=("Gaussian(fwhm=%g)" % PSF_FWHM if PSF_KIND == "gauss"
                           else "Moffat(beta=3.5, fwhm=%g).shear(g1=0.02, g2=-0.01)" % PSF_FWHM),
                      galaxy="Exponential, hlr U(0.15, 0.35), flux U(600, 1500), |g| ~ N(0, 0.2)",
                      noise_sigma=NOISE, seed=SEED, step=STEP, lm=LM_PARS,
                      priors=dict(cen_sigma=0.11, g_sigma=0.3, T=[1e-5, 1e4], flux=[0.0, 1e6])),
        objects=rows,
    )
    with open(JSON, "w") as f:
        json.dump(out, f, indent=1, allow_nan=False)
    print(f"wrote {FITS} ({os.path.getsize(FITS) / 1024:.0f} KiB) and {JSON}")


if __name__ == "__main__":
    main()
