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
Prints one line per check; exits 1 on the first failure.

Where the readers come from: neither is installed by this project, and the PyPI package named
`meds` is a different project. Both come from their public GitHub repositories,
esheldon/meds and esheldon/ngmix, into a private virtual environment, e.g.

    python3 -m venv /tmp/medsvenv
    /tmp/medsvenv/bin/pip install numpy scipy fitsio numba esutil galsim wheel setuptools
    # with checkouts of github.com/esheldon/meds and github.com/esheldon/ngmix in ./meds, ./ngmix:
    /tmp/medsvenv/bin/pip install --no-deps --no-build-isolation ./meds ./ngmix
    /tmp/medsvenv/bin/python scripts/check_meds_readers.py run/meds/.../1234.fits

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


def check_ngmix(path):
    m = NGMixMEDS(path)
    lens = []
    for i in range(m.size):
        obslist = m.get_obslist(i)
        if len(obslist) != m["ncutout"][i]:
            fail(f"{path} object {i}: get_obslist gave {len(obslist)} of {m['ncutout'][i]} cutouts")
        lens.append(len(obslist))
    print(f"ok   ngmix NGMixMEDS.get_obslist: {path}: {m.size} objects, {sum(lens)} observations")
    return m


def measure_one(m, path, iobj):
    """Metacal + admom PSF + LM gauss on the single-epoch cutouts (1..) of one object."""
    rng = np.random.RandomState(31415)
    obslist = ngmix.ObsList()
    for icut in range(1, m["ncutout"][iobj]):
        obslist.append(m.get_obs(iobj, icut))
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
    res, _ = boot.go(obslist)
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


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("files", nargs="+")
    ap.add_argument("--object", type=int, default=0, help="object to measure with ngmix")
    a = ap.parse_args()
    for path in a.files:
        check_meds(path)
        m = check_ngmix(path)
        measure_one(m, path, a.object)
    print(f"all checks passed ({len(a.files)} file(s))")


if __name__ == "__main__":
    main()
