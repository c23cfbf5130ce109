#!/usr/bin/env python3
"""Where the noise of the paired shear estimator comes from, per component (issue 13, item 4).

Reads a shape catalog written by `shearfarm-coordinator export` (FITS, `shearfarm::catalog`)
of a campaign with all four shear realisations, and for every object measured without flags in
all four computes

    D11 = g1_noshear(+g, 0) - g1_noshear(-g, 0),   D22 = g2_noshear(0, +g) - g2_noshear(0, -g),
    R11, R22 = the object's own metacal responses (mean of its two realisations),
    u1 = D11 - 2 g R11,                             u2 = D22 - 2 g R22.

m_i is (sum D_ii) / (2 g sum R_ii) - 1, so to first order sigma(m_i) = sd(u_i) / (2 g R_ii sqrt(N)):
the scatter of u1 against u2 is the sigma(m1) / sigma(m2) asymmetry. The script prints sd(u1),
sd(u2) and their ratio (with a bootstrap error) overall, by stamp size and by the orientation of
the object's intrinsic shape, the LM evaluations per metacal type, and the share of var(u) carried
by the largest |u|; with --png it draws the histograms of D11 - 2g<R11> and D22 - 2g<R22>
and sd(u) by stamp size.

    python3 scripts/paired_noise.py CATALOG.fits [--variant NAME] [--png out.png]

Needs numpy and fitsio (PyPI); matplotlib for --png.
"""

import argparse
import sys

import numpy as np

try:
    import fitsio
except ImportError:  # pragma: no cover
    sys.exit("paired_noise.py needs fitsio (pip install fitsio numpy)")

TYPES = ["noshear", "1p", "1m", "2p", "2m"]


def load(path, variant):
    hdr = fitsio.read_header(path, ext=0)
    step = float(hdr["MCALSTEP"])
    names = {int(k[5:]): hdr[k] for k in hdr.keys() if k.startswith("VNAME")}
    if variant is None:
        vidx = 0
    else:
        inv = {v: k for k, v in names.items()}
        if variant not in inv:
            sys.exit(f"{path}: no variant `{variant}` (have: {', '.join(names.values())})")
        vidx = inv[variant]
    shear = float(hdr[f"VSHEAR{vidx}"])
    cols = ["region", "realisation", "object", "variant", "stamp", "flags", "true_g"]
    cols += [f"mcal_g_{t}" for t in TYPES] + [f"mcal_n_iter_{t}" for t in TYPES]
    d = fitsio.read(path, ext="SHAPES", columns=cols)
    d = d[d["variant"] == vidx]
    return d, step, shear, names.get(vidx, str(vidx))


def per_object(d, step, shear):
    """Arrays over the objects kept in all four realisations."""
    key = d["region"].astype(np.int64) * (1 << 24) + d["object"].astype(np.int64)
    uniq, inv = np.unique(key, return_inverse=True)
    n = len(uniq)
    have = np.zeros((n, 4), bool)
    bad = np.zeros(n, bool)
    gns = np.full((n, 4, 2), np.nan)
    resp = np.full((n, 4, 2), np.nan)
    stamp = np.zeros(n, np.int64)
    tg = np.zeros((n, 2))
    niter = np.zeros((n, 4, 5))
    r = d["realisation"].astype(int)
    have[inv, r] = True
    np.logical_or.at(bad, inv, d["flags"] != 0)
    gns[inv, r] = d["mcal_g_noshear"]
    resp[inv, r, 0] = (d["mcal_g_1p"][:, 0] - d["mcal_g_1m"][:, 0]) / (2 * step)
    resp[inv, r, 1] = (d["mcal_g_2p"][:, 1] - d["mcal_g_2m"][:, 1]) / (2 * step)
    stamp[inv] = d["stamp"]
    tg[inv] = d["true_g"]
    for k, t in enumerate(TYPES):
        niter[inv, r, k] = d[f"mcal_n_iter_{t}"]
    keep = have.all(axis=1) & ~bad
    gns, resp, stamp, tg, niter = gns[keep], resp[keep], stamp[keep], tg[keep], niter[keep]
    d11 = gns[:, 0, 0] - gns[:, 1, 0]
    d22 = gns[:, 2, 1] - gns[:, 3, 1]
    r11 = 0.5 * (resp[:, 0, 0] + resp[:, 1, 0])
    r22 = 0.5 * (resp[:, 2, 1] + resp[:, 3, 1])
    u1 = d11 - 2 * shear * r11
    u2 = d22 - 2 * shear * r22
    angle = 0.5 * np.degrees(np.arctan2(tg[:, 1], tg[:, 0]))  # -90..90
    return dict(d11=d11, d22=d22, r11=r11, r22=r22, u1=u1, u2=u2, stamp=stamp, angle=angle, niter=niter)


def ratio_err(u1, u2, rng, nboot=200):
    """sd(u1)/sd(u2) and its bootstrap error (objects resampled, u1 and u2 together)."""
    n = len(u1)
    if n < 3:
        return float("nan"), float("nan")
    rs = []
    for _ in range(nboot):
        i = rng.integers(0, n, n)
        rs.append(np.std(u1[i]) / np.std(u2[i]))
    return np.std(u1) / np.std(u2), float(np.std(rs))


def table(title, labels, masks, o, rng):
    print(f"\n{title}")
    print(f"| {'bin':>14} | objects | sd(u1) | sd(u2) | ratio | corr(u1,u2) |")
    print("|---|---|---|---|---|---|")
    for lab, m in zip(labels, masks):
        if m.sum() < 3:
            continue
        rat, err = ratio_err(o["u1"][m], o["u2"][m], rng)
        c = np.corrcoef(o["u1"][m], o["u2"][m])[0, 1]
        print(
            f"| {lab:>14} | {m.sum():7d} | {np.std(o['u1'][m]):.3e} | {np.std(o['u2'][m]):.3e} "
            f"| {rat:.3f} ± {err:.3f} | {c:+.3f} |"
        )


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("catalog")
    ap.add_argument("--variant", default=None, help="variant name (default: the first)")
    ap.add_argument("--png", default=None, help="write the histogram figure here")
    ap.add_argument("--seed", type=int, default=13, help="bootstrap seed")
    a = ap.parse_args()
    d, step, shear, vname = load(a.catalog, a.variant)
    o = per_object(d, step, shear)
    rng = np.random.default_rng(a.seed)
    n = len(o["u1"])
    print(f"{a.catalog}: variant {vname}, shear {shear}, step {step}, {n} objects kept in all four realisations")
    r11, r22 = o["r11"].mean(), o["r22"].mean()
    s1 = np.std(o["u1"]) / (2 * shear * r11 * np.sqrt(n))
    s2 = np.std(o["u2"]) / (2 * shear * r22 * np.sqrt(n))
    print(f"<R11> = {r11:.5f}, <R22> = {r22:.5f}; first-order sigma(m1) = {s1:.2e}, sigma(m2) = {s2:.2e}")
    stamps = sorted(set(o["stamp"].tolist()))
    table("By stamp size (pixels)", [str(s) for s in stamps], [o["stamp"] == s for s in stamps], o, rng)
    edges = np.arange(-90, 91, 22.5)
    table(
        "By orientation of the intrinsic shape (degrees; 0 = along the columns axis, ±45 = diagonal)",
        [f"{lo:+.1f}..{hi:+.1f}" for lo, hi in zip(edges[:-1], edges[1:])],
        [(o["angle"] >= lo) & (o["angle"] < hi) for lo, hi in zip(edges[:-1], edges[1:])],
        o,
        rng,
    )
    table("All objects", ["all"], [np.ones(n, bool)], o, rng)
    for c in ("u1", "u2"):
        v = o[c] ** 2
        top = np.sort(v)[::-1]
        k = max(1, n // 1000)
        print(
            f"{c}: largest |{c}| = {np.sqrt(top[0]):.3e} (stamp {o['stamp'][np.argmax(v)]}); "
            f"the top 0.1 % ({k} objects) carry {top[:k].sum() / v.sum():.1%} of var({c})"
        )
    print("\nLM evaluations per galaxy fit, mean over the four realisations (noshear 1p 1m 2p 2m)")
    for s in stamps:
        m = o["stamp"] == s
        print(f"  stamp {s:4d}: " + " ".join(f"{x:6.2f}" for x in o["niter"][m].mean(axis=(0, 1))))
    if a.png:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
        lim = np.percentile(np.abs(np.concatenate([o["u1"], o["u2"]])), 99.9)
        bins = np.linspace(-lim, lim, 121)
        ax[0].hist(o["u1"], bins, histtype="step", label=f"u1 = D11 - 2g R11 (sd {np.std(o['u1']):.2e})")
        ax[0].hist(o["u2"], bins, histtype="step", label=f"u2 = D22 - 2g R22 (sd {np.std(o['u2']):.2e})")
        ax[0].set_yscale("log")
        ax[0].set_xlabel("per-object residual of the paired estimator")
        ax[0].set_ylabel("objects")
        ax[0].legend(fontsize=8)
        ax[0].set_title(f"{vname}: {n} objects")
        sd1 = [np.std(o["u1"][o["stamp"] == s]) for s in stamps]
        sd2 = [np.std(o["u2"][o["stamp"] == s]) for s in stamps]
        cnt = [int((o["stamp"] == s).sum()) for s in stamps]
        ax[1].plot(stamps, sd1, "o-", label="sd(u1)")
        ax[1].plot(stamps, sd2, "s--", label="sd(u2)")
        for s, y, c in zip(stamps, sd1, cnt):
            ax[1].annotate(str(c), (s, y), fontsize=7, textcoords="offset points", xytext=(3, 4))
        ax[1].set_xlabel("stamp side (pixels); numbers: objects")
        ax[1].set_ylabel("sd of the residual")
        ax[1].set_yscale("log")
        ax[1].legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(a.png, dpi=120)
        print(f"wrote {a.png}")


if __name__ == "__main__":
    main()
