#!/usr/bin/env python3
"""Roman optical PSF: data extraction and GalSim reference images for shearfarm.

Two jobs, both with GalSim 2.8.5 from PyPI (`pip install galsim==2.8.5`):

  python3 scripts/roman_psf_reference.py data  # -> shared/data/roman/
  python3 scripts/roman_psf_reference.py ref   # -> shared/tests/data/roman/psf_reference.json

`data` copies GalSim's share/roman tables that shearfarm embeds (Cycle-9 Zernike tables, the
effective-area table) and writes the pupil masks exactly as `galsim.roman.getPSF` uses them
with the default pupil_bin=4: the 2048^2 RST_WIM_Filter_{skinny,F184}_SCA_<n> masks binned 4x4
(a binned pixel is open if any sub-pixel is), flipped up-down (GalSim 2.8: exit-pupil to WFI
orientation), as a run-length-encoded 512x512 bitmap (row = pupil v, column = pupil u; the pupil
centre u = v = 0 is at index 256).

`ref` writes small reference PSF images from `galsim.roman.getPSF(SCA, band, SCA_pos,
wavelength=bandpass)` (achromatic at the band's effective wavelength, pupil_bin=4): the PSF
convolved with the 0.11" pixel on a 33x33 stamp at 0.11"/pixel (method 'auto'), and on a 97x97
stamp at 0.0275"/pixel (4x oversampled) both with method 'auto' (the 0.0275" pixel, drawn by FFT)
and with method 'no_pixel' (GalSim then evaluates its Quintic-interpolated PSF image in real
space), all centred on the stamp's true centre, optionally rotated counter-clockwise by
`rot_deg` on the sky.
"""
import json
import os
import shutil
import sys

import numpy as np
import galsim
import galsim.roman
from galsim.roman import roman_psfs

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
SHARE = os.path.join(os.path.dirname(galsim.__file__), "share", "roman")
BANDS = ["Y106", "J129", "H158", "F184"]


def rle_rows(mask):
    lines = []
    for row in mask:
        runs = []
        c, n = 0, len(row)
        while c < n:
            if row[c]:
                s = c
                while c < n and row[c]:
                    c += 1
                runs += [s, c - s]
            else:
                c += 1
        lines.append(" ".join(str(x) for x in runs))
    return lines


def write_data():
    out = os.path.join(ROOT, "shared", "data", "roman")
    os.makedirs(os.path.join(out, "zernikes"), exist_ok=True)
    os.makedirs(os.path.join(out, "pupil"), exist_ok=True)
    for sca in range(1, 19):
        name = "Roman_Cycle-9_WFI_zim_zernikes_082623_%02d.txt" % sca
        shutil.copyfile(os.path.join(SHARE, name), os.path.join(out, "zernikes", name))
    shutil.copyfile(os.path.join(SHARE, "Roman_effarea_20210614.txt"),
                    os.path.join(out, "Roman_effarea_20210614.txt"))
    for kind, label in [("short", "skinny"), ("long", "F184")]:
        for sca in range(1, 19):
            aper = roman_psfs._make_aperture(sca, kind, 4, 1579.0, None)
            ill = aper.illuminated
            n = ill.shape[0]
            scale = aper.pupil_plane_scale
            # Central 512^2 of the zero-padded array: the binned mask itself.
            lo = n // 2 - 256
            m = ill[lo:lo + 512, lo:lo + 512]
            assert ill.sum() == m.sum()
            path = os.path.join(out, "pupil", "%s_sca_%02d.rle" % (label, sca))
            with open(path, "w") as f:
                f.write("# Roman pupil mask RST_WIM_Filter_%s_SCA_%d.fits.gz (GalSim %s share/roman),\n"
                        % (label, sca, galsim.__version__))
                f.write("# binned 4x4 (open if any sub-pixel open) and flipped up-down as galsim.roman.getPSF\n")
                f.write("# (pupil_bin=4). Rows = pupil v, columns = pupil u; centre at index 256.\n")
                f.write("# Each data line: one row, pairs 'start length' of open pixels.\n")
                f.write("npix 512\nscale_m %.15g\nopen_pixels %d\n" % (scale, int(m.sum())))
                f.write("\n".join(rle_rows(m)) + "\n")
    print("data written to", out)


CASES = [
    # (sca, band, sca_pos (x, y) pixels or None = centre, rotation deg)
    (1, "H158", None, 0.0),
    (1, "H158", None, 30.0),
    (7, "J129", (1000.0, 3000.0), 0.0),
    (14, "F184", None, 0.0),
    (9, "Y106", (3500.0, 500.0), -60.0),
    (3, "H158", (500.0, 3600.0), 0.0),
]


def write_ref():
    bps = galsim.roman.getBandpasses()
    out = {
        "provenance": "scripts/roman_psf_reference.py ref, GalSim %s (PyPI), galsim.roman.getPSF "
                      "pupil_bin=4, wavelength=bandpass (achromatic at effective wavelength)"
                      % galsim.__version__,
        "bands": {},
        "cases": [],
    }
    for b in BANDS:
        bp = bps[b]
        out["bands"][b] = {
            "effective_wavelength_nm": bp.effective_wavelength,
            "blue_limit_nm": bp.blue_limit,
            "red_limit_nm": bp.red_limit,
        }
    for sca, band, pos, rot in CASES:
        bp = bps[band]
        sca_pos = None if pos is None else galsim.PositionD(*pos)
        psf = galsim.roman.getPSF(sca, band, SCA_pos=sca_pos, wavelength=bp)
        if rot != 0.0:
            psf = psf.rotate(rot * galsim.degrees)
        nat = psf.drawImage(nx=33, ny=33, scale=0.11, method="auto")
        ovs = psf.drawImage(nx=97, ny=97, scale=0.0275, method="auto")
        ovs_np = psf.drawImage(nx=97, ny=97, scale=0.0275, method="no_pixel")
        ab, x, y = roman_psfs._read_aberrations(sca)
        use = roman_psfs._interp_aberrations_bilinear(
            ab, x, y, sca_pos if sca_pos is not None else galsim.PositionD(2044, 2044))
        use[0:4] = 0.0
        # HSM adaptive moments of the oversampled image (the native one is too undersampled).
        mom = galsim.hsm.FindAdaptiveMom(ovs_np)
        out["cases"].append({
            "sca": sca,
            "band": band,
            "sca_pos": [2044.0, 2044.0] if pos is None else list(pos),
            "rot_deg": rot,
            "aberrations_waves_1293nm": [float(v) for v in use],
            "native": {"scale": 0.11, "n": 33,
                       "image": [float("%.7g" % v) for v in nat.array.ravel()]},
            "oversampled": {"scale": 0.0275, "n": 97,
                            "image": [float("%.7g" % v) for v in ovs.array.ravel()]},
            "oversampled_no_pixel": {"scale": 0.0275, "n": 97,
                                     "image": [float("%.7g" % v) for v in ovs_np.array.ravel()]},
            "galsim_hsm_oversampled": {"sigma_pix": mom.moments_sigma,
                                  "e1": mom.observed_shape.e1, "e2": mom.observed_shape.e2},
        })
        print(sca, band, pos, rot, "flux", nat.array.sum(), ovs.array.sum() * 16)
    path = os.path.join(ROOT, "shared", "tests", "data", "roman")
    os.makedirs(path, exist_ok=True)
    with open(os.path.join(path, "psf_reference.json"), "w") as f:
        json.dump(out, f, separators=(",", ":"))
    print("reference written to", path)


if __name__ == "__main__":
    what = sys.argv[1] if len(sys.argv) > 1 else ""
    if what == "data":
        write_data()
    elif what == "ref":
        write_ref()
    else:
        sys.exit(__doc__)
