#!/usr/bin/env python3
"""Write the reference for shearfarm's stamp coadd (shared/src/coadd.rs): psc's algorithm
carried out with GalSim on a small case.

Usage (from the repository root, with GalSim from PyPI):

    python3 scripts/psc_reference.py

Output: shared/tests/data/psc/coadd_small.json, read by shared/tests/psc_reference.rs.

psc (esheldon/psc, coadd.py) is the description of the algorithm, not a dependency: this
script builds the same GalSim objects psc builds (`meds-psc-roman-imsim.md` section B) and
writes both the inputs and the result, so the Rust test needs no Python:

  * each epoch's image becomes galsim.InterpolatedImage(image, wcs=its local Jacobian,
    x_interpolant='lanczos3', offset=the object's offset from the stamp's true centre), so
    the object sits at world (0, 0);
  * weights are max(weight map) per epoch, normalised to sum to one (weight_type='noise');
  * the coadd is galsim.Sum(w_i * epoch_i) drawn with method='no_pixel' on a flat
    Jacobian; here its scale is 0.8 x the first epoch's (the paper's change to psc;
    psc itself keeps the first epoch's scale), the stamp 30 pixels for 24 native ones;
  * the PSF: each epoch's PSF image normalised to unit sum, interpolated the same way with
    its own Jacobian (centred on the stamp centre), summed with the same weights and drawn
    no_pixel on the coadd's flat PSF grid (23 pixels for 17 native ones: 22, made odd);
  * the noise images are coadded like the images.

Everything is deterministic (the noise fields come from galsim.BaseDeviate(20261221)).
"""

import json
import math
import os

import galsim
import numpy as np

OUT = os.path.join("shared", "tests", "data", "psc", "coadd_small.json")
SCALE = 0.11
N = 24
NPSF = 17
FACTOR = 0.8
M = 30  # ceil(24 / 0.8), even like 24
MPSF = 23  # ceil(17 / 0.8) = 22, made odd like 17


def jac_of(theta, scale):
    """The pixel grid turned by theta on the sky: (dudx, dudy, dvdx, dvdy)."""
    c, s = math.cos(theta), math.sin(theta)
    # shearfarm's rotated(): dvdrow = S c, dvdcol = S s, dudrow = -S s, dudcol = S c.
    return dict(dudx=scale * c, dudy=-scale * s, dvdx=scale * s, dvdy=scale * c)


def main():
    rng = galsim.BaseDeviate(20261221)
    gal = galsim.Gaussian(sigma=0.22, flux=800.0).shear(g1=0.15, g2=-0.05)
    epochs = [
        # (theta rad, offset (dx, dy) pixels, sky sigma)
        (0.0, (0.21, -0.33), 1.0),
        (0.83, (-0.41, 0.12), 1.4),
        (2.2, (0.05, 0.44), 0.8),
    ]
    cases = []
    for theta, (dx, dy), sigma in epochs:
        j = jac_of(theta, SCALE)
        wcs = galsim.JacobianWCS(**j)
        psf = galsim.Gaussian(sigma=0.12).shear(g1=0.06, g2=0.0).rotate(theta * galsim.radians)
        img = galsim.Convolve(gal, psf).drawImage(nx=N, ny=N, wcs=wcs, offset=(dx, dy)).array
        noise = galsim.ImageD(N, N)
        noise.addNoise(galsim.GaussianNoise(rng, sigma=sigma))
        image_noise = galsim.ImageD(N, N)
        image_noise.addNoise(galsim.GaussianNoise(rng, sigma=sigma))
        img = img + image_noise.array
        pimg = psf.drawImage(nx=NPSF, ny=NPSF, wcs=wcs).array
        cases.append(dict(theta=theta, dx=dx, dy=dy, sigma=sigma, jac=j, image=img,
                          noise=noise.array, psf=pimg))

    w = np.array([1.0 / c["sigma"] ** 2 for c in cases])
    w /= w.sum()
    out_scale = FACTOR * SCALE
    images, psfs, noises = [], [], []
    for c, wi in zip(cases, w):
        wcs = galsim.JacobianWCS(**c["jac"])
        ii = galsim.InterpolatedImage(galsim.ImageD(c["image"], wcs=wcs), x_interpolant="lanczos3",
                                      offset=(c["dx"], c["dy"]))
        nn = galsim.InterpolatedImage(galsim.ImageD(c["noise"], wcs=wcs), x_interpolant="lanczos3",
                                      offset=(c["dx"], c["dy"]))
        p = c["psf"] / c["psf"].sum()
        pp = galsim.InterpolatedImage(galsim.ImageD(p, wcs=wcs), x_interpolant="lanczos3")
        images.append(wi * ii)
        noises.append(wi * nn)
        psfs.append(wi * pp)
    co = galsim.Sum(images).drawImage(nx=M, ny=M, scale=out_scale, method="no_pixel").array
    cn = galsim.Sum(noises).drawImage(nx=M, ny=M, scale=out_scale, method="no_pixel").array
    cp = galsim.Sum(psfs).drawImage(nx=MPSF, ny=MPSF, scale=out_scale, method="no_pixel").array

    def flat(a):
        return [float(x) for x in np.asarray(a).ravel()]

    doc = {
        "provenance": f"scripts/psc_reference.py, GalSim {galsim.__version__}, numpy {np.__version__}",
        "conventions": "row-major images; jac in GalSim's (dudx, dudy, dvdx, dvdy) with x = col, y = row; "
                       "offset (dx, dy) = (dcol, drow) from the stamp's true centre",
        "native_scale": SCALE,
        "pixel_factor": FACTOR,
        "n": N,
        "npsf": NPSF,
        "m": M,
        "mpsf": MPSF,
        "epochs": [
            {
                "jac": c["jac"],
                "dx": c["dx"],
                "dy": c["dy"],
                "weight": 1.0 / c["sigma"] ** 2,
                "image": flat(c["image"]),
                "noise": flat(c["noise"]),
                "psf": flat(c["psf"]),
            }
            for c in cases
        ],
        "coadd_image": flat(co),
        "coadd_noise": flat(cn),
        "coadd_psf": flat(cp),
    }
    os.makedirs(os.path.dirname(OUT), exist_ok=True)
    with open(OUT, "w") as f:
        json.dump(doc, f)
    print(f"wrote {OUT}: coadd peak {co.max():.4f}, psf sum {cp.sum():.6f}")


if __name__ == "__main__":
    main()
