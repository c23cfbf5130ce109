#!/usr/bin/env python3
"""Read shearfarm's MEDS files with the two standard Python readers and measure one object.

Usage: python3 scripts/check_meds_readers.py FILE.fits [FILE.fits ...] [--object I]

For each file:
1. esheldon/meds (`meds.MEDS`): opens it, and for every object and every cutout (the coadd
   slot, cutout 0, included) reads the image, weight and PSF and checks that they are
   non-empty, finite, with a positive PSF sum and a weight that is not all zero.
2. ngmix's reader (`ngmix.medsreaders.NGMixMEDS.get_obslist`, which iterates over every cutout
   including 0): builds the ObsList of every object.
3. Measures object `--object` (default 0) with ngmix: metacalibration (`psf='gauss'`, step
   0.01, the five types) with an adaptive-moments PSF fit and an LM 'gauss' galaxy fit on its
   single-epoch cutouts, and prints g and R11, R22 of that one object.
4. Oversampled PSF images: shearfarm writes a PSF stamp that is finer than the image (e.g.
   `sim.psf_oversample = 3`, or the HLIS default 2) with its own Jacobian in the extra
   `psf_dudrow`, `psf_dudcol`, `psf_dvdrow`, `psf_dvdcol` columns. Neither reader knows them:
   both give the PSF the image's Jacobian, which makes a 3x oversampled PSF three times too
   large. When the file has the columns, this script replaces every PSF observation's Jacobian
   by the one they give (`psf_jacobian`, the function to copy into a pipeline) and says so.
5. With `--shearfarm-catalog CAT.fits` (written by `shearfarm-worker measure-meds FILE --out
   CAT.fits`), compares the measured object's ngmix PSF T (the noshear metacal PSF, the
   reconvolution target, arcsec^2) with shearfarm's to 2 % (different PSF fitters; a PSF read
   with the image's pixel scale instead of its own is off by a factor of several). R11, R22
   are printed beside shearfarm's but not compared: each code draws its own noise field.
Prints one line per check; exits 1 on the first failure.

Where the readers come from: neither is installed by this project, and the PyPI package named
`meds` is a different project. Both come from their public GitHub repositories,
esheldon/meds and esheldon/ngmix, into a private virtual environment, e.g.

    python3 -m venv /tmp/medsvenv
    /tmp/medsvenv/bin/pip install numpy scipy fitsio numba esutil galsim wheel setuptools
    # with checkouts of github.com/esheldon/meds and github.com/esheldon/ngmix in ./meds, ./ngmix:
    /tmp/medsvenv/bin/pip install --no-deps --no-build-isolation ./meds ./ngmix
    /tmp/medsvenv/bin/python scripts/check_meds_readers.py run/meds/.../1234.fits
    # an oversampled PSF, checked against shearfarm's own measurement of the same file:
    shearfarm-worker measure-meds run/meds/.../1234.fits --out cat.fits
    /tmp/medsvenv/bin/python scripts/check_meds_readers.py run/meds/.../1234.fits \
        --shearfarm-catalog cat.fits

(ngmix's metacal module imports galsim at import time.) Files to check are written by
`shearfarm-worker --write-meds DIR` (one per committed region) or by the test
`a_worker_writes_each_committed_region_as_meds`.
"""

import argparse
import sys

import numpy as np

try:
    import meds
except ImportError as e:
    sys.exit(f"check_meds_readers: cannot import meds ({e}); see the header of this script")
try:
    import ngmix
    from ngmix.admom import AdmomFitter
    from ngmix.fitting import Fitter
    from ngmix.guessers import GMixPSFGuesser, TPSFFluxGuesser
    from ngmix.medsreaders import NGMixMEDS
    from ngmix.metacal import MetacalBootstrapper
    from ngmix.runners import PSFRunner, Runner
except ImportError as e:
    sys.exit(f"check_meds_readers: cannot import ngmix ({e}); see the header of this script")

STEP = 0.01


def fail(msg):
    print(f"FAIL {msg}")
    sys.exit(1)


def check_meds(path):
    m = meds.MEDS(path)
    n = m.size
    ncut = m["ncutout"]
    total = 0
    for i in range(n):
        for icut in range(ncut[i]):
            im = m.get_cutout(i, icut)
            wt = m.get_cutout(i, icut, type="weight")
            psf = m.get_psf(i, icut)
            where = f"{path} object {i} cutout {icut}"
            if im.size == 0 or not np.all(np.isfinite(im)):
                fail(f"{where}: image empty or not finite")
            if not (np.all(np.isfinite(wt)) and wt.sum() > 0):
                fail(f"{where}: weight not finite or all zero")
            if psf.size == 0 or not np.all(np.isfinite(psf)) or psf.sum() <= 0:
                fail(f"{where}: PSF {psf.shape} empty, not finite or sum <= 0")
            total += 1
    print(
        f"ok   meds.MEDS: {path}: {n} objects, {total} cutouts (ncutout {ncut.min()}..{ncut.max()}),"
        " every image, weight and PSF valid (coadd slot included)"
    )
    m.close()


PSF_JACOBIAN_COLUMNS = ("psf_dudrow", "psf_dudcol", "psf_dvdrow", "psf_dvdcol")


def psf_jacobian(m, iobj, icut):
    """The PSF stamp's own ngmix.Jacobian from shearfarm's psf_d* columns, about the PSF
    cutout centre; None when the file has no such columns (the PSF shares the image's)."""
    cat = m.get_cat()
    if not all(c in cat.dtype.names for c in PSF_JACOBIAN_COLUMNS):
        return None
    d = {c[4:]: float(cat[c][iobj, icut]) for c in PSF_JACOBIAN_COLUMNS}
    if not all(np.isfinite(list(d.values()))) or d["dudcol"] * d["dvdrow"] - d["dudrow"] * d["dvdcol"] == 0:
        fail(f"object {iobj} cutout {icut}: psf_d* columns {d} are not a valid Jacobian")
    return ngmix.Jacobian(
        row=float(cat["psf_cutout_row"][iobj, icut]), col=float(cat["psf_cutout_col"][iobj, icut]), **d
    )


def get_obs(m, iobj, icut):
    """NGMixMEDS.get_obs with the PSF's own Jacobian when the file carries one."""
    obs = m.get_obs(iobj, icut)
    pj = psf_jacobian(m, iobj, icut)
    if pj is not None:
        obs.psf.jacobian = pj
    return obs


def check_ngmix(path):
    m = NGMixMEDS(path)
    lens = []
    for i in range(m.size):
        obslist = m.get_obslist(i)
        if len(obslist) != m["ncutout"][i]:
            fail(f"{path} object {i}: get_obslist gave {len(obslist)} of {m['ncutout'][i]} cutouts")
        lens.append(len(obslist))
    print(f"ok   ngmix NGMixMEDS.get_obslist: {path}: {m.size} objects, {sum(lens)} observations")
    if psf_jacobian(m, 0, 0) is not None:
        ratios = []
        for i in range(m.size):
            for icut in range(m["ncutout"][i]):
                obs = get_obs(m, i, icut)
                ratios.append(obs.psf.jacobian.scale / obs.jacobian.scale)
        print(
            f"ok   {path}: the PSF stamps carry their own Jacobian (psf_d* columns; ignored by "
            f"meds and ngmix): PSF pixel / image pixel {min(ratios):.4f}..{max(ratios):.4f}, "
            f"set on all {len(ratios)} PSF observations"
        )
    return m


def measure_one(m, path, iobj):
    """Metacal + admom PSF + LM gauss on the single-epoch cutouts (1..) of one object."""
    rng = np.random.RandomState(31415)
    obslist = ngmix.ObsList()
    for icut in range(1, m["ncutout"][iobj]):
        obslist.append(get_obs(m, iobj, icut))
    if len(obslist) == 0:
        fail(f"{path} object {iobj}: no single-epoch cutout to measure")
    prior = ngmix.joint_prior.PriorSimpleSep(
        cen_prior=ngmix.priors.CenPrior(0.0, 0.0, 0.11, 0.11, rng=rng),
        g_prior=ngmix.priors.GPriorBA(0.3, rng=rng),
        T_prior=ngmix.priors.FlatPrior(1e-5, 1e4, rng=rng),
        F_prior=ngmix.priors.FlatPrior(0.0, 1e6, rng=rng),
    )
    psf_runner = PSFRunner(
        fitter=AdmomFitter(rng=rng),
        guesser=GMixPSFGuesser(rng=rng, ngauss=1),
        ntry=2,
    )
    runner = Runner(
        fitter=Fitter(model="gauss", prior=prior),
        guesser=TPSFFluxGuesser(rng=rng, T=0.25, prior=prior),
        ntry=2,
    )
    boot = MetacalBootstrapper(
        runner=runner,
        psf_runner=psf_runner,
        rng=rng,
        psf="gauss",
        step=STEP,
        types=["noshear", "1p", "1m", "2p", "2m"],
    )
    res, mcal_obs = boot.go(obslist)
    flags = {k: int(r["flags"]) for k, r in res.items()}
    if any(flags.values()):
        fail(f"{path} object {iobj}: ngmix metacal flags {flags}")
    g = res["noshear"]["g"]
    r11 = (res["1p"]["g"][0] - res["1m"]["g"][0]) / (2 * STEP)
    r22 = (res["2p"]["g"][1] - res["2m"]["g"][1]) / (2 * STEP)
    print(
        f"ok   ngmix metacal of {path} object {iobj} ({len(obslist)} epoch(s)): "
        f"g = ({g[0]:+.4f}, {g[1]:+.4f}), R11 = {r11:.3f}, R22 = {r22:.3f}, "
        f"s2n = {res['noshear']['s2n']:.1f}"
    )
    # the PSF fit of the noshear metacal PSF (the reconvolution target), first epoch
    psf_T = float(mcal_obs["noshear"][0].psf.meta["result"]["T"])
    return dict(psf_T=psf_T, r11=r11, r22=r22)


def compare_shearfarm(path, catalog, iobj, ours):
    """ngmix's PSF T, R11, R22 of object iobj against shearfarm's catalog of the same file."""
    import fitsio

    cat = fitsio.read(catalog)
    rows = np.flatnonzero(cat["object"] == iobj)
    if len(rows) != 1:
        fail(f"{catalog}: {len(rows)} rows for object {iobj} (column 'object'), expected 1")
    r = cat[rows[0]]
    if r["flags"] != 0:
        fail(f"{catalog} row {rows[0]}: shearfarm flagged object {iobj} (flags {r['flags']})")
    theirs = dict(
        psf_T=float(r["mcal_psf_T_noshear"]),
        r11=(r["mcal_g_1p"][0] - r["mcal_g_1m"][0]) / (2 * STEP),
        r22=(r["mcal_g_2p"][1] - r["mcal_g_2m"][1]) / (2 * STEP),
    )
    rel = ours["psf_T"] / theirs["psf_T"] - 1.0
    if not abs(rel) <= 0.02:
        fail(f"{path} object {iobj}: metacal PSF T ngmix {ours['psf_T']:.5f} shearfarm "
             f"{theirs['psf_T']:.5f} arcsec^2 ({rel:+.2%})")
    print(
        f"ok   {path} object {iobj} against shearfarm ({catalog}): metacal PSF T "
        f"{ours['psf_T']:.5f} / {theirs['psf_T']:.5f} arcsec^2 ({rel:+.2%}, within 2 %); "
        f"R11 {ours['r11']:.3f} / {theirs['r11']:.3f}, R22 {ours['r22']:.3f} / {theirs['r22']:.3f} "
        "(not compared: each code draws its own noise-symmetrisation field)"
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("files", nargs="+")
    ap.add_argument("--object", type=int, default=0, help="object to measure with ngmix")
    ap.add_argument("--shearfarm-catalog", help="shearfarm-worker measure-meds catalog of the (one) file")
    a = ap.parse_args()
    if a.shearfarm_catalog and len(a.files) != 1:
        ap.error("--shearfarm-catalog compares one file")
    for path in a.files:
        check_meds(path)
        m = check_ngmix(path)
        ours = measure_one(m, path, a.object)
        if a.shearfarm_catalog:
            compare_shearfarm(path, a.shearfarm_catalog, a.object, ours)
    print(f"all checks passed ({len(a.files)} file(s))")


if __name__ == "__main__":
    main()
