#!/usr/bin/env python3
"""Reference values for the MINPACK-equivalent Levenberg-Marquardt mode (`measure.convergence =
"minpack"`, shared/src/fit/minpack.rs): scipy.optimize.leastsq (MINPACK lmder with an analytic
Jacobian, the routine ngmix's LM fitter calls) on a few classic least-squares test problems
(More, Garbow & Hillstrom 1981) and a noisy 2D Gaussian blob, at ngmix's tolerances and tighter.

Writes shared/tests/data/minpack/leastsq_reference.txt: one line per case,
    problem ftol xtol maxfev ier nfev x...
read by shared/src/fit/minpack.rs's tests. Settings are scipy's and ngmix's: gtol = 0, factor = 100,
diag = None (MINPACK mode 1, scaling by the Jacobian's column norms).

Usage: python3 -m venv /tmp/env && /tmp/env/bin/pip install numpy scipy &&
       /tmp/env/bin/python scripts/minpack_reference.py
"""
import os
import numpy as np
import scipy
from scipy.optimize import leastsq


def rosenbrock():
    f = lambda x: np.array([10 * (x[1] - x[0] ** 2), 1 - x[0]])
    j = lambda x: np.array([[-20 * x[0], 10.0], [-1.0, 0.0]])
    return f, j, [-1.2, 1.0]


def freudenstein_roth():
    f = lambda x: np.array([-13 + x[0] + ((5 - x[1]) * x[1] - 2) * x[1],
                            -29 + x[0] + ((x[1] + 1) * x[1] - 14) * x[1]])
    j = lambda x: np.array([[1.0, 10 * x[1] - 3 * x[1] ** 2 - 2],
                            [1.0, 3 * x[1] ** 2 + 2 * x[1] - 14]])
    return f, j, [0.5, -2.0]


BARD_Y = np.array([0.14, 0.18, 0.22, 0.25, 0.29, 0.32, 0.35, 0.39, 0.37, 0.58, 0.73, 0.96,
                   1.34, 2.10, 4.39])


def bard():
    i = np.arange(1, 16, dtype=float)
    u, v = i, 16 - i
    w = np.minimum(u, v)

    def f(x):
        return BARD_Y - (x[0] + u / (v * x[1] + w * x[2]))

    def j(x):
        d = (v * x[1] + w * x[2]) ** 2
        return np.stack([-np.ones_like(u), u * v / d, u * w / d], axis=1)

    return f, j, [1.0, 1.0, 1.0]


def box3d():
    t = 0.1 * np.arange(1, 11, dtype=float)

    def f(x):
        return np.exp(-t * x[0]) - np.exp(-t * x[1]) - x[2] * (np.exp(-t) - np.exp(-10 * t))

    def j(x):
        return np.stack([-t * np.exp(-t * x[0]), t * np.exp(-t * x[1]),
                         -(np.exp(-t) - np.exp(-10 * t))], axis=1)

    return f, j, [0.0, 10.0, 20.0]


def blob():
    """Circular Gaussian (x0, y0, s, a) on 15x15 pixels with deterministic 'noise'
    0.02 sin(1.7 r + 0.3 c + 0.11 r c), true (7.3, 6.8, 2.1, 1.0)."""
    r, c = np.mgrid[0:15, 0:15].astype(float)
    r, c = r.ravel(), c.ravel()
    noise = 0.02 * np.sin(1.7 * r + 0.3 * c + 0.11 * r * c)
    model = lambda x: x[3] * np.exp(-((r - x[0]) ** 2 + (c - x[1]) ** 2) / (2 * x[2] ** 2))
    data = model([7.3, 6.8, 2.1, 1.0]) + noise

    def f(x):
        return model(x) - data

    def j(x):
        e = np.exp(-((r - x[0]) ** 2 + (c - x[1]) ** 2) / (2 * x[2] ** 2))
        d2 = (r - x[0]) ** 2 + (c - x[1]) ** 2
        return np.stack([x[3] * e * (r - x[0]) / x[2] ** 2, x[3] * e * (c - x[1]) / x[2] ** 2,
                         x[3] * e * d2 / x[2] ** 3, e], axis=1)

    return f, j, [7.0, 7.0, 1.5, 0.8]


PROBLEMS = {"rosenbrock": rosenbrock, "freudenstein_roth": freudenstein_roth, "bard": bard,
            "box3d": box3d, "blob": blob}
CASES = [(1e-5, 1e-5, 4000), (5e-5, 5e-5, 4000), (1e-10, 1e-10, 4000), (0.0, 1e-8, 4000),
         (1e-8, 0.0, 4000), (1e-10, 1e-10, 6)]


def main():
    out = os.path.join(os.path.dirname(__file__), "..", "shared", "tests", "data", "minpack",
                       "leastsq_reference.txt")
    lines = [f"# scipy {scipy.__version__}, numpy {np.__version__}: scipy.optimize.leastsq "
             "(MINPACK lmder), gtol=0, factor=100, diag=None; made by scripts/minpack_reference.py",
             "# problem ftol xtol maxfev ier nfev x..."]
    for name, make in PROBLEMS.items():
        f, j, x0 = make()
        for ftol, xtol, maxfev in CASES:
            x, _cov, info, _msg, ier = leastsq(f, np.array(x0, float), Dfun=j, full_output=True,
                                               ftol=ftol, xtol=xtol, gtol=0.0, maxfev=maxfev)
            xs = " ".join(repr(float(v)) for v in np.atleast_1d(x))
            lines.append(f"{name} {ftol!r} {xtol!r} {maxfev} {ier} {info['nfev']} {xs}")
    with open(out, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
