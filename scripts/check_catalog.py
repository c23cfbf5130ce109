#!/usr/bin/env python3
"""Check a shearfarm FITS shape catalog with both `fitsio` and `astropy.io.fits`.

Usage: python3 scripts/check_catalog.py CATALOG.fits [--rows N] [--csv FILE.csv]

Checks, with each library independently, that the `SHAPES` table has exactly the documented
columns (see shared/src/catalog.rs), with the documented element counts, TUNITn units and
header keywords, that both libraries read identical values, and (with --rows) the row count.
With --csv it also checks that a CSV export of the same rows holds the same values.
Prints one line per check; exits 1 on the first failure.
"""

import argparse
import csv
import sys

import numpy as np
import fitsio
from astropy.io import fits

TYPES = ["noshear", "1p", "1m", "2p", "2m"]

# name -> (elements per row, unit or "")
COLUMNS = [
    ("region", 1, ""),
    ("realisation", 1, ""),
    ("object", 1, ""),
    ("variant", 1, ""),
    ("ring_twin", 1, ""),
    ("stamp", 1, "pix"),
    ("flags", 1, ""),
    ("mcal_flags", 1, ""),
    ("shear", 2, ""),
]
for _t in TYPES:
    COLUMNS += [
        (f"mcal_g_{_t}", 2, ""),
        (f"mcal_g_cov_{_t}", 4, ""),
        (f"mcal_T_{_t}", 1, "arcsec**2"),
        (f"mcal_T_err_{_t}", 1, "arcsec**2"),
        (f"mcal_s2n_{_t}", 1, ""),
        (f"mcal_flux_{_t}", 1, "electron"),
        (f"mcal_flux_err_{_t}", 1, "electron"),
        (f"mcal_psf_g_{_t}", 2, ""),
        (f"mcal_psf_T_{_t}", 1, "arcsec**2"),
        (f"mcal_n_iter_{_t}", 1, ""),
        (f"mcal_flags_{_t}", 1, ""),
    ]
COLUMNS += [
    ("true_mag", 1, "mag"),
    ("true_hlr", 1, "arcsec"),
    ("true_g", 2, ""),
    ("true_offset", 2, "pix"),
    ("true_flux", 1, "electron"),
]
# MCALSTEP and VSHEARk are written only when known (FITS keywords cannot hold NaN).
KEYWORDS = ["CREATOR", "CATVERS", "CAMPAIGN", "SOURCE", "SEED", "NVARIANT"]


def fail(msg):
    print(f"FAIL: {msg}")
    sys.exit(1)


def ok(msg):
    print(f"ok: {msg}")


def flat(a):
    a = np.asarray(a)
    return a.reshape(a.shape[0], -1) if a.ndim > 1 else a.reshape(-1, 1)


def same(a, b):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and bool(np.all((a == b) | (np.isnan(a) & np.isnan(b))))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("catalog")
    ap.add_argument("--rows", type=int)
    ap.add_argument("--csv")
    a = ap.parse_args()
    names = [c[0] for c in COLUMNS]

    # fitsio
    with fitsio.FITS(a.catalog) as f:
        if "SHAPES" not in f:
            fail("fitsio: no SHAPES extension")
        data_f = f["SHAPES"].read()
        hdr_f = f["SHAPES"].read_header()
    if list(data_f.dtype.names) != names:
        fail(f"fitsio: columns {list(data_f.dtype.names)} != documented {names}")
    for name, n, unit in COLUMNS:
        shape = data_f[name].shape[1:]
        if int(np.prod(shape)) != n:
            fail(f"fitsio: {name} has {shape} elements per row, expected {n}")
        i = names.index(name) + 1
        got = hdr_f.get(f"TUNIT{i}", "")
        if got != unit:
            fail(f"fitsio: TUNIT{i} of {name} is {got!r}, expected {unit!r}")
    for k in KEYWORDS:
        if k not in hdr_f:
            fail(f"fitsio: keyword {k} missing")
    for v in range(int(hdr_f["NVARIANT"])):
        if f"VNAME{v}" not in hdr_f:
            fail(f"fitsio: VNAME{v} missing")
    ok(f"fitsio: {len(data_f)} rows, {len(names)} documented columns, units and keywords")

    # astropy
    with fits.open(a.catalog) as hl:
        if "SHAPES" not in hl:
            fail("astropy: no SHAPES extension")
        t = hl["SHAPES"]
        cols = t.columns
        if cols.names != names:
            fail(f"astropy: columns {cols.names} != documented {names}")
        for name, n, unit in COLUMNS:
            c = cols[name]
            if (c.unit or "") != unit:
                fail(f"astropy: unit of {name} is {c.unit!r}, expected {unit!r}")
            if int(np.prod(t.data[name].shape[1:])) != n:
                fail(f"astropy: {name} has shape {t.data[name].shape}, expected {n} per row")
            if not same(flat(t.data[name]), flat(data_f[name])):
                fail(f"astropy and fitsio disagree on {name}")
        for k in KEYWORDS:
            if k not in t.header:
                fail(f"astropy: keyword {k} missing")
        nrows = len(t.data) if t.data is not None else 0
    ok(f"astropy: {nrows} rows, same columns, units, keywords and values as fitsio")

    if a.rows is not None and nrows != a.rows:
        fail(f"{nrows} rows, expected {a.rows}")
    if a.rows is not None:
        ok(f"row count {a.rows}")
    if nrows and not np.all(data_f["flags"] == data_f["mcal_flags"]):
        fail("flags != mcal_flags")

    if a.csv:
        with open(a.csv, newline="") as fh:
            rows = list(csv.DictReader(fh))
        if len(rows) != nrows:
            fail(f"csv has {len(rows)} rows, catalog {nrows}")
        for name, n, _ in COLUMNS:
            fcol = flat(data_f[name])
            for j in range(n):
                key = name if n == 1 else f"{name}_{j}"
                vals = np.array([float(r[key]) for r in rows])
                if not same(vals, fcol[:, j]):
                    fail(f"csv column {key} differs from the FITS catalog")
        ok("csv: same rows and values as the FITS catalog")
    print("catalog OK")


if __name__ == "__main__":
    main()
