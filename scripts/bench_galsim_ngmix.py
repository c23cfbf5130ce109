#!/usr/bin/env python3
"""Time one basic-0.02 object-realisation in GalSim + ngmix, single thread.

This is the baseline that issue 2 asks shearfarm to beat: render a Gaussian galaxy with
GalSim, then ngmix's metacal bootstrap (psf='gauss', types noshear/1p/1m/2p/2m,
fixnoise=True), with an adaptive-moments PSF fit (AdmomFitter, GMixPSFGuesser ngauss=1,
ntry 2) and an LM 'gauss' galaxy fit (Fitter('gauss') with the priors of
shared/src/fit/prior.rs, TPSFFluxGuesser, ntry 2) on every type.

ngmix is NOT on PyPI and is not installed by this repository: install it separately into the
Python that runs this script (the lead did: clone github.com/esheldon/ngmix, then
`python3 -m venv --system-site-packages /work/ngmix-env && /work/ngmix-env/bin/pip install
numba scipy /path/to/ngmix`; it needs numba and scipy besides galsim and numpy). The script
only imports it; it exits with status 2 and a message if it cannot.

Objects: with --objects FILE.json (written by our bench,
`cargo bench -p shearfarm --bench object -- --stamp 64 --dump-objects FILE.json`) it renders
exactly those objects (hlr, intrinsic g, applied shear, flux, sub-pixel offset, stamp, sky
noise, PSF); without it, it draws objects from the basic-0.02 distributions (see
`draw_objects`). Noise fields are numpy/GalSim draws (seeded), not ours.

Timing: warm-up objects first (numba JIT, GalSim FFT set-up; not timed), then N timed
object-realisations (default 100, cycling through the objects), each split into
  render   GalSim galaxy (x) PSF (x) pixel on the stamp, noise, PSF image; ngmix Observation
  metacal  ngmix.metacal.get_all_metacal (five types, fixnoise=True)
  fits     ngmix.bootstrap.bootstrap per type: PSF admom + galaxy LM (what
           MetacalBootstrapper.go does after get_all_metacal)
as wall ms (time.perf_counter) and thread-CPU ms (time.thread_time). --whole instead times
MetacalBootstrapper.go in one piece (a check that the split adds up).

--check prints a sanity comparison: a noiseless round object sheared by (0.02, 0) must give
g1/R11 = 0.02, and the noiseless objects of the dump give R11, R22 that can be set against our
measurement of the same objects (the dump's `ours_noiseless`).
"""

import os

for _v in (
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "NUMBA_NUM_THREADS",
    "NUMEXPR_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

try:
    import galsim  # noqa: E402
except ImportError as e:  # pragma: no cover
    sys.stderr.write(f"bench_galsim_ngmix: cannot import galsim ({e})\n")
    sys.exit(2)
try:
    import ngmix  # noqa: E402
    from ngmix.admom import AdmomFitter  # noqa: E402
    from ngmix.bootstrap import bootstrap  # noqa: E402
    from ngmix.fitting import Fitter  # noqa: E402
    from ngmix.guessers import GMixPSFGuesser, TPSFFluxGuesser  # noqa: E402
    from ngmix.metacal import MetacalBootstrapper, get_all_metacal  # noqa: E402
    from ngmix.runners import PSFRunner, Runner  # noqa: E402
except ImportError as e:
    sys.stderr.write(
        f"bench_galsim_ngmix: cannot import ngmix ({e}).\n"
        "ngmix is not on PyPI: clone github.com/esheldon/ngmix and `pip install numba scipy "
        "<clone>` into a venv, then run this script with that venv's python "
        "(scripts/bench_ratio.sh reads it from $NGMIX_PYTHON).\n"
    )
    sys.exit(2)

TYPES = ["noshear", "1p", "1m", "2p", "2m"]
STEP = 0.01
PIXEL_SCALE = 0.11  # arcsec
PSF_HLR = 0.089  # arcsec
SKY_LEVEL = 5714.36  # e-/arcsec^2 (basic presets)
H158_ZP_1E_PER_S = 26.511  # AB mag giving 1 e-/s (shared/src/render/photometry.rs)
EXPTIME = 139.8  # s
HLR_TO_SIGMA = 1.0 / math.sqrt(2.0 * math.log(2.0))


def draw_objects(n, stamp, seed):
    """basic-0.02 objects drawn like shared/src/sim/object.rs (own RNG, same distributions):
    Gaussian hlr 1.0", mag power law dN/dm ~ 10^(0.3 m) on [20, 23.5), offset U(-0.5, 0.5) px
    per axis, intrinsic g per component N(0, 0.27) truncated at |g| < 0.9, shear (0.02, 0)."""
    rng = np.random.RandomState(seed)
    sky_sigma = math.sqrt(SKY_LEVEL * PIXEL_SCALE**2)
    out = []
    for i in range(n):
        u = rng.uniform()
        mag = 20.0 + math.log10(1.0 + u * (10 ** (0.3 * 3.5) - 1.0)) / 0.3
        off = rng.uniform(-0.5, 0.5, size=2)
        while True:
            g = 0.27 * rng.normal(size=2)
            if g @ g < 0.81:
                break
        out.append(
            {
                "index": i,
                "flux": EXPTIME * 10 ** (-0.4 * (mag - H158_ZP_1E_PER_S)),
                "hlr": 1.0,
                "sigma": HLR_TO_SIGMA,
                "g_int": [float(g[0]), float(g[1])],
                "shear": [0.02, 0.0],
                "offset_row": float(off[0]),
                "offset_col": float(off[1]),
                "stamp": stamp,
                "psf_stamp": 33,
            }
        )
    return {
        "pixel_scale": PIXEL_SCALE,
        "psf_hlr": PSF_HLR,
        "sky_sigma": sky_sigma,
        "noiseless_weight_factor": 1e-6,
        "objects": out,
    }


def psf_image_of(meta):
    """The dump's PSF image (PSF (x) pixel as our sim draws it, e.g. romanpsf-0.02's Roman PSF
    2x oversampled) as (array, its pixel scale, its centre (row, col)), read once from the file the dump names
    (beside the JSON); None for the Gaussian PSF of the basic presets."""
    p = meta.get("psf_image")
    if not p:
        return None
    if "_psf_array" not in meta:
        path = os.path.join(os.path.dirname(meta["_path"]), p["file"])
        arr = np.fromfile(path, dtype="<f8").reshape(p["nrow"], p["ncol"])
        meta["_psf_array"] = (arr, p["scale"], (p["row0"], p["col0"]))
    return meta["_psf_array"]


def render(o, meta, rng, noise=True):
    """GalSim render of one object as our sim does: Gaussian(hlr, flux), intrinsic shear then
    applied shear, convolved with the Gaussian PSF and the pixel (drawImage 'auto' = FFT here),
    centred at the stamp's true centre plus (offset_col, offset_row) pixels; sky noise N(0, σ)
    per pixel; PSF image on an odd stamp centred on a pixel. With a dumped PSF image (any other
    PSF), the galaxy is convolved with that image's Lanczos-15 interpolant and drawn without a
    further pixel, and ngmix gets the image itself with its own pixel scale. Returns an ngmix
    Observation."""
    scale = meta["pixel_scale"]
    n = o["stamp"]
    sigma = meta["sky_sigma"]
    gal = galsim.Gaussian(half_light_radius=o["hlr"], flux=o["flux"])
    gal = gal.shear(g1=o["g_int"][0], g2=o["g_int"][1])
    gal = gal.shear(g1=o["shear"][0], g2=o["shear"][1])
    dumped = psf_image_of(meta)
    offset = (o["offset_col"], o["offset_row"])
    if dumped is None:
        psf = galsim.Gaussian(half_light_radius=meta["psf_hlr"])
        im = galsim.Convolve(gal, psf).drawImage(nx=n, ny=n, scale=scale, offset=offset).array
    else:
        arr, pscale, _ = dumped
        psf = galsim.InterpolatedImage(
            galsim.Image(arr, scale=pscale), x_interpolant="lanczos15"
        )
        im = galsim.Convolve(gal, psf).drawImage(
            nx=n, ny=n, scale=scale, offset=offset, method="no_pixel"
        ).array
    if noise:
        im = im + rng.normal(scale=sigma, size=im.shape)
        wt = np.full(im.shape, 1.0 / sigma**2)
    else:
        wt = np.full(im.shape, 1.0 / (sigma**2 * meta["noiseless_weight_factor"]))
    if dumped is None:
        npsf = o.get("psf_stamp", 33)
        psf_im, pscale = psf.drawImage(nx=npsf, ny=npsf, scale=scale).array, scale
        prow = pcol = (npsf - 1) / 2.0
    else:
        psf_im, pscale, (prow, pcol) = dumped
    c = (n - 1) / 2.0
    jac = ngmix.DiagonalJacobian(
        row=c + o["offset_row"], col=c + o["offset_col"], scale=scale
    )
    pjac = ngmix.DiagonalJacobian(row=prow, col=pcol, scale=pscale)
    psf_obs = ngmix.Observation(psf_im, jacobian=pjac)
    return ngmix.Observation(im, weight=wt, jacobian=jac, psf=psf_obs)


# LM ftol = xtol of the galaxy fit (None: ngmix's defaults, 1e-5); set by --ngmix-tol.
NGMIX_TOL = None


def make_runners(rng, t_guess):
    """Admom PSF runner and LM gauss galaxy runner with the priors of shared/src/fit/prior.rs
    (paper Table 4 as the code ran it): centroid Gaussian σ 0.11", BA g prior σ 0.3, flat T in
    (1e-5, 1e4) arcsec², flat flux in (0, 1e6) e-; ngmix's default LM settings, or
    ftol = xtol = NGMIX_TOL (converged fits, as our default converges them)."""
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
        fitter=Fitter(
            model="gauss",
            prior=prior,
            fit_pars=None if NGMIX_TOL is None
            else {"maxfev": 4000, "ftol": NGMIX_TOL, "xtol": NGMIX_TOL},
        ),
        guesser=TPSFFluxGuesser(rng=rng, T=t_guess, prior=prior),
        ntry=2,
    )
    return psf_runner, runner


def t_guess_of(o):
    """T guess of the galaxy fit: the sim's pre-PSF T = 2σ² of the round galaxy (a-priori
    knowledge our code does not use; it only helps ngmix)."""
    return 2.0 * o["sigma"] ** 2


def measure(obs, rng, psf_runner, runner, fixnoise=True):
    """get_all_metacal + bootstrap per type; returns (resdict, t_metacal, t_fits, obsdict) with
    times as (wall s, cpu s)."""
    w0, c0 = time.perf_counter(), time.thread_time()
    obsdict = get_all_metacal(
        obs, psf="gauss", step=STEP, fixnoise=fixnoise, rng=rng, types=TYPES
    )
    w1, c1 = time.perf_counter(), time.thread_time()
    res = {}
    for k in TYPES:
        try:
            res[k] = bootstrap(obs=obsdict[k], runner=runner, psf_runner=psf_runner)
        except ngmix.gexceptions.BootPSFFailure:
            res[k] = {"flags": -1}
    w2, c2 = time.perf_counter(), time.thread_time()
    return res, (w1 - w0, c1 - c0), (w2 - w1, c2 - c1), obsdict


def summary(ws, cs):
    ms = [1e3 * x for x in ws]
    return {
        "median_ms": statistics.median(ms),
        "mean_ms": statistics.fmean(ms),
        "cpu_ms": 1e3 * statistics.fmean(cs),
    }


def response(res):
    ok = all(res[k].get("flags", 1) == 0 for k in TYPES)
    if not ok:
        return None
    g = {k: res[k]["g"] for k in TYPES}
    return (
        g["noshear"],
        (g["1p"][0] - g["1m"][0]) / (2 * STEP),
        (g["2p"][1] - g["2m"][1]) / (2 * STEP),
    )


def check(meta, rng, ncheck):
    print("sanity check (noiseless, fixnoise off):")
    rd = meta.get("round_noiseless")
    o = (
        rd["object"]
        if rd
        else dict(meta["objects"][0], g_int=[0.0, 0.0], shear=[0.02, 0.0])
    )
    psf_runner, runner = make_runners(rng, t_guess_of(o))
    obs = render(o, meta, rng, noise=False)
    res, _, _, od = measure(obs, rng, psf_runner, runner, fixnoise=False)
    r = response(res)
    p = od["noshear"].psf
    # unweighted moments of the target image made without the small PSF noise (rng=None)
    clean = get_all_metacal(obs, psf="gauss", step=STEP, fixnoise=False, rng=None,
                            types=["noshear"])["noshear"].psf
    rr, cc = np.mgrid[0 : clean.image.shape[0], 0 : clean.image.shape[1]]
    v, u = clean.jacobian.get_vu(rr, cc)
    t_img = ((u**2 + v**2) * clean.image).sum() / clean.image.sum()
    msg = (
        f"  metacal target PSF T (arcsec^2): image moments {t_img:.6f}, ngmix admom fit "
        f"{p.meta['result']['T']:.6f}"
    )
    if rd and "psf_t" in rd["ours"]:
        msg += f", ours {rd['ours']['psf_t'][0]:.6f}"
    print(msg)
    if r is None:
        print("  round object: a fit failed")
    else:
        g, r11, r22 = r
        line = (
            f"  round object, shear {o['shear']}: ngmix g1/R11 = {g[0] / r11:.6f} "
            f"g2/R22 = {g[1] / r22:.2e}  R11 = {r11:.5f} R22 = {r22:.5f}"
        )
        if rd:
            og = rd["ours"]["g"][0]
            line += (
                f"\n  ours:                              g1/R11 = "
                f"{og[0] / rd['ours']['R11']:.6f} g2/R22 = {og[1] / rd['ours']['R22']:.2e}"
                f"  R11 = {rd['ours']['R11']:.5f} R22 = {rd['ours']['R22']:.5f}"
            )
        print(line)
    rows = []
    for o in meta["objects"][:ncheck]:
        psf_runner, runner = make_runners(rng, t_guess_of(o))
        obs = render(o, meta, rng, noise=False)
        r = response(measure(obs, rng, psf_runner, runner, fixnoise=False)[0])
        ours = o.get("ours_noiseless")
        if r is None:
            print(f"  object {o['index']}: an ngmix fit failed")
            continue
        g, r11, r22 = r
        row = {
            "index": o["index"],
            "ngmix": {"g": [float(g[0]), float(g[1])], "R11": r11, "R22": r22},
        }
        msg = f"  obj {o['index']:3d} ngmix g=({g[0]:+.5f},{g[1]:+.5f}) R11={r11:.4f} R22={r22:.4f}"
        if ours:
            og = ours["g"][0]
            msg += (
                f" | ours g=({og[0]:+.5f},{og[1]:+.5f}) R11={ours['R11']:.4f} "
                f"R22={ours['R22']:.4f} | dR11 {100 * (r11 / ours['R11'] - 1):+.2f}% "
                f"dR22 {100 * (r22 / ours['R22'] - 1):+.2f}%"
            )
            row["ours"] = {"g": og, "R11": ours["R11"], "R22": ours["R22"]}
        print(msg)
        rows.append(row)
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--objects", help="JSON from our bench --dump-objects")
    ap.add_argument("--stamp", type=int, default=64,
                    help="stamp side (pixels), default 64; 0 = each dumped object's own stamp "
                         "(with --objects from `--stamp mix`: the preset's stamp rule)")
    ap.add_argument("-n", "--iters", type=int, default=100, help="timed objects")
    ap.add_argument("--ngmix-tol", type=float, default=None, metavar="T",
                    help="LM ftol = xtol of ngmix's galaxy fit (default: ngmix's 1e-5; "
                         "1e-9 = converged, as issue 13 defines it)")
    ap.add_argument("--warmup", type=int, default=3, help="untimed warm-up objects")
    ap.add_argument("--seed", type=int, default=31415)
    ap.add_argument("--whole", action="store_true", help="time MetacalBootstrapper.go whole")
    ap.add_argument("--check", type=int, default=0, metavar="K",
                    help="sanity check on K noiseless objects (and a round one)")
    ap.add_argument("--json", help="write the figures to this file ('-' = stdout)")
    a = ap.parse_args()
    global NGMIX_TOL
    NGMIX_TOL = a.ngmix_tol

    if a.objects:
        with open(a.objects) as f:
            meta = json.load(f)
        meta["_path"] = a.objects
        # "ours" in the dump was measured on the dump's stamp: compare only on the same one
        meta["dump_stamp"] = meta["objects"][0]["stamp"]
        if a.stamp == 0:
            pass  # every object keeps its own stamp
        elif meta["dump_stamp"] != a.stamp:
            sys.stderr.write(
                f"note: {a.objects} was written for {meta['dump_stamp']}x{meta['dump_stamp']} "
                f"stamps; rendering on {a.stamp}x{a.stamp} (--check will not compare with ours)\n"
            )
            for o in meta["objects"]:
                o.pop("ours_noiseless", None)
            meta.pop("round_noiseless", None)
        if a.stamp != 0:
            for o in meta["objects"]:
                o["stamp"] = a.stamp
    else:
        if a.stamp == 0:
            ap.error("--stamp 0 (each object's own stamp) needs --objects")
        meta = draw_objects(max(a.iters, 1), a.stamp, a.seed)
    objs = meta["objects"]
    rng = np.random.RandomState(a.seed)

    # warm-up: numba JIT of the fitters, GalSim set-up (not timed)
    for i in range(a.warmup):
        o = objs[i % len(objs)]
        psf_runner, runner = make_runners(rng, t_guess_of(o))
        measure(render(o, meta, rng), rng, psf_runner, runner)

    wr, cr, wm, cm, wf, cf, nflag = [], [], [], [], [], [], 0
    p0, t0 = time.process_time(), time.thread_time()
    for i in range(a.iters):
        o = objs[i % len(objs)]
        psf_runner, runner = make_runners(rng, t_guess_of(o))
        w0, c0 = time.perf_counter(), time.thread_time()
        obs = render(o, meta, rng)
        w1, c1 = time.perf_counter(), time.thread_time()
        wr.append(w1 - w0)
        cr.append(c1 - c0)
        if a.whole:
            boot = MetacalBootstrapper(
                runner=runner, psf_runner=psf_runner, rng=rng,
                psf="gauss", step=STEP, fixnoise=True, types=TYPES,
            )
            res, _ = boot.go(obs)
            w2, c2 = time.perf_counter(), time.thread_time()
            wm.append(w2 - w1)
            cm.append(c2 - c1)
        else:
            res, (mw, mc), (fw, fc), _ = measure(obs, rng, psf_runner, runner)
            wm.append(mw)
            cm.append(mc)
            wf.append(fw)
            cf.append(fc)
        nflag += any(res[k].get("flags", 1) != 0 for k in TYPES)

    # all threads of the process against this thread, over the timed loop (runner set-up
    # included in both): equal when nothing runs on another thread
    proc_ms = 1e3 * (time.process_time() - p0) / a.iters
    thread_ms = 1e3 * (time.thread_time() - t0) / a.iters
    parts = {"render": summary(wr, cr)}
    if a.whole:
        parts["bootstrap"] = summary(wm, cm)
        tot_w = [x + y for x, y in zip(wr, wm)]
        tot_c = [x + y for x, y in zip(cr, cm)]
    else:
        parts["metacal"] = summary(wm, cm)
        parts["fits"] = summary(wf, cf)
        tot_w = [x + y + z for x, y, z in zip(wr, wm, wf)]
        tot_c = [x + y + z for x, y, z in zip(cr, cm, cf)]
    parts["total"] = summary(tot_w, tot_c)

    print(
        f"GalSim {galsim.__version__} + ngmix {ngmix.__version__}: {meta.get('preset', 'basic-0.02')} "
        f"object-realisation, {f'{a.stamp}x{a.stamp} stamp' if a.stamp else 'stamp mix'}, "
        f"5 types, fixnoise, one thread, "
        f"{a.iters} objects ({a.warmup} warm-up), {nflag} with a failed fit"
    )
    print(f"{'part':<10} {'median ms':>10} {'mean ms':>10} {'cpu ms':>10}")
    for k, v in parts.items():
        print(f"{k:<10} {v['median_ms']:>10.3f} {v['mean_ms']:>10.3f} {v['cpu_ms']:>10.3f}")
    print(f"process CPU {proc_ms:.3f} ms/object against this thread's {thread_ms:.3f} ms/object")

    checks = check(meta, rng, a.check) if a.check else None
    if a.json:
        doc = {
            "galsim": galsim.__version__,
            "ngmix": ngmix.__version__,
            "ngmix_tol": a.ngmix_tol,
            "numba": __import__("numba").__version__,
            "numpy": np.__version__,
            "stamp": a.stamp,
            "iters": a.iters,
            "warmup": a.warmup,
            "objects_file": a.objects,
            "failed": nflag,
            "parts": parts,
            "process_cpu_ms": proc_ms,
            "thread_cpu_ms": thread_ms,
            "load_average": os.getloadavg(),
            "check": checks,
        }
        s = json.dumps(doc, indent=1)
        if a.json == "-":
            print(s)
        else:
            with open(a.json, "w") as f:
                f.write(s + "\n")


if __name__ == "__main__":
    main()
