#!/usr/bin/env python3
"""Roman WCS: data tables and GalSim known answers for shearfarm's `hlis::exposure`.

With GalSim 2.8.5 from PyPI (`pip install galsim==2.8.5`):

  python3 scripts/galsim_roman_wcs_reference.py data  # -> shared/data/roman/wcs/*.txt
  python3 scripts/galsim_roman_wcs_reference.py ref   # -> shared/data/roman/wcs/galsim_wcs_reference.json

`data` copies GalSim's share/roman tables `sca_positions_20210204.txt` (SCA centres in the focal
plane) and `sip_20210204.txt` (per-SCA linear and SIP coefficients) verbatim.

`ref` evaluates `galsim.roman.getWCS(pointing, PA=pa, PA_is_FPA=True, SCAs=[sca])` (the position
angle is the focal plane's, as roman_imsim passes it) at a few (pointing, PA, SCA, pixel) points
and writes, per point, the world position of the pixel (degrees) and GalSim's local Jacobian
`wcs.local(image_pos)` (dudx, dudy, dvdx, dvdy in arcsec per pixel; +u West, +v North). It also
writes `galsim.roman.findSCA` answers (SCA or null, and `wcs.toImage` position) for seeded random
sky positions around each pointing, so chip gaps are covered.
"""
import json
import os
import shutil
import sys

import numpy as np
import galsim
import galsim.roman as roman

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "..", "shared", "data", "roman", "wcs")
SHARE = os.path.join(galsim.meta_data.share_dir, "roman")

POINTINGS = [(90.0, -30.0), (60.0, -45.0), (100.0, 10.0)]
PAS_DEG = [0.0, 30.0, 137.5]
SCAS = [1, 5, 9, 12, 18]
POSITIONS = [(2044.0, 2044.0), (1.0, 1.0), (4088.0, 17.0), (1000.0, 3000.0), (523.37, 3911.81)]


def data():
    os.makedirs(OUT, exist_ok=True)
    for name in ["sca_positions_20210204.txt", "sip_20210204.txt"]:
        shutil.copyfile(os.path.join(SHARE, name), os.path.join(OUT, name))
        print("copied", name)


def ref():
    points = []
    finds = []
    rng = np.random.default_rng(20261220)
    for ip, (ra, dec) in enumerate(POINTINGS):
        pointing = galsim.CelestialCoord(ra * galsim.degrees, dec * galsim.degrees)
        for ia, pa in enumerate(PAS_DEG):
            wcs = roman.getWCS(pointing, PA=pa * galsim.degrees, PA_is_FPA=True)
            # a subset of (SCA, position) per (pointing, PA) keeps the file small
            for k, sca in enumerate(SCAS):
                for m, (x, y) in enumerate(POSITIONS):
                    if (k + m + ip + ia) % 3 != 0 and (x, y) != (2044.0, 2044.0):
                        continue
                    pos = galsim.PositionD(x, y)
                    w = wcs[sca].toWorld(pos)
                    j = wcs[sca].local(pos)
                    points.append(dict(
                        pointing_ra=ra, pointing_dec=dec, pa_deg=pa, sca=sca, x=x, y=y,
                        ra=w.ra / galsim.degrees, dec=w.dec / galsim.degrees,
                        dudx=j.dudx, dudy=j.dudy, dvdx=j.dvdx, dvdy=j.dvdy))
            # random sky positions within 0.55 deg of the pointing (tangent plane)
            for _ in range(40):
                r = 0.55 * np.sqrt(rng.uniform())
                phi = rng.uniform(0, 2 * np.pi)
                u, v = r * np.cos(phi), r * np.sin(phi)
                w = pointing.deproject(u * galsim.degrees, v * galsim.degrees)
                sca = roman.findSCA(wcs, w)
                rec = dict(pointing_ra=ra, pointing_dec=dec, pa_deg=pa,
                           ra=w.ra / galsim.degrees, dec=w.dec / galsim.degrees,
                           sca=None if sca is None else int(sca))
                if sca is not None:
                    p = wcs[sca].toImage(w)
                    rec["x"], rec["y"] = p.x, p.y
                finds.append(rec)
    out = dict(
        source="galsim %s galsim.roman.getWCS(PA_is_FPA=True), wcs.local, findSCA" % galsim.__version__,
        points=points, finds=finds)
    os.makedirs(OUT, exist_ok=True)
    path = os.path.join(OUT, "galsim_wcs_reference.json")
    with open(path, "w") as f:
        json.dump(out, f, indent=1)
    print("wrote", path, len(points), "points", len(finds), "finds",
          sum(1 for f in finds if f["sca"] is not None), "on an SCA")
    # distortion across one SCA, for the docs
    pointing = galsim.CelestialCoord(90 * galsim.degrees, -30 * galsim.degrees)
    wcs = roman.getWCS(pointing, PA=0 * galsim.degrees, PA_is_FPA=True)
    for sca in [1, 9, 18]:
        a0 = wcs[sca].local(galsim.PositionD(2044, 2044))
        a1 = wcs[sca].local(galsim.PositionD(1, 1))
        d0 = abs(a0.dudx * a0.dvdy - a0.dudy * a0.dvdx)
        d1 = abs(a1.dudx * a1.dvdy - a1.dudy * a1.dvdx)
        print("SCA", sca, "area centre", d0, "corner", d1, "rel", d1 / d0 - 1,
              "matrix diff", np.max(np.abs(a1.getMatrix() - a0.getMatrix())))


if __name__ == "__main__":
    {"data": data, "ref": ref}[sys.argv[1]]()
