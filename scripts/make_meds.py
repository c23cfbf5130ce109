#!/usr/bin/env python3
"""Writes the small MEDS test files of shared/tests/data/meds/ and a JSON sidecar of what it wrote.

Stamps are drawn with GalSim (galsim 2.8.5); the files are written with the `fitsio` Python
package following the MEDS format spec (github.com/esheldon/meds/wiki/MEDS-Format, and
meds/maker.py's layout as summarised in shared/docs/meds-psc-roman-imsim.md §A) -- not with the
`meds` package, which is not installed. Run from the repository root:

    python3 scripts/make_meds.py

Files (all deterministic, seeded):
* standard.fits      standard MEDS: coadd + 2 single epochs with different WCS Jacobians,
                     image/weight/seg/bmask/noise cutouts (f4, i4), per-cutout PSFs in `psf`
                     with psf_row_size/psf_col_size (one PSF is non-square);
* standard.fits.gz   the same file gzip'ed;
* standard.fits.fz   the same content, cutout and psf HDUs tile-compressed (lossless GZIP_2
                     for floats, RICE_1 for integers);
* psfbox.fits        older layout: one psf_box_size per object, no seg/bmask/noise;
* roman.fits         roman_imsim style: empty coadd slot, 1-offset orig_* columns, float64
                     image/weight cutouts, no psf HDU, sca/dither columns;
* bad.fits           a NaN pixel, an all-zero weight, ncutout = 0, a PSF overrunning its HDU;
* noweight.fits      no weight_cutouts HDU;  stringid.fits: `id` is a string column;
* meds.json          sidecar: per object and cutout the ids, Jacobians, centres, PSF shapes,
                     pixel sums (float64 sum of the stored values) and selected pixel values.
"""
import gzip
import json
import os
import shutil

import fitsio
import galsim
import numpy as np

OUT = os.path.join(os.path.dirname(__file__), "..", "shared", "tests", "data", "meds")
DEFVAL = -9999


def jacobian_wcs(scale, rot_deg, g1, g2):
    """A local affine WCS: scale × rotation × small shear (GalSim x = u = col, y = v = row)."""
    th = np.radians(rot_deg)
    r = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    s = np.array([[1 + g1, g2], [g2, 1 - g1]]) / np.sqrt(1 - g1 * g1 - g2 * g2)
    m = scale * r @ s
    return galsim.JacobianWCS(m[0, 0], m[0, 1], m[1, 0], m[1, 1])


def make_objects(nobj, box, psf_sizes, rng_seed, nepoch=2, coadd=True):
    """Draws every object's cutouts: list of dicts with pixel arrays and WCS info."""
    rng = np.random.default_rng(rng_seed)
    objs = []
    for iobj in range(nobj):
        gal = galsim.Exponential(half_light_radius=0.3 + 0.1 * iobj, flux=2000.0 + 500 * iobj)
        gal = gal.shear(g1=0.1 * rng.uniform(-1, 1), g2=0.1 * rng.uniform(-1, 1))
        cuts = []
        for icut in range(nepoch + 1):
            if icut == 0:
                wcs = galsim.PixelScale(0.11)
                psf = galsim.Gaussian(fwhm=0.2)
                sigma = 1.0
            else:
                wcs = jacobian_wcs(0.11, 20.0 * icut + 7 * iobj, 0.02 * icut, -0.01 * icut)
                psf = galsim.Moffat(beta=3.0, fwhm=0.18 + 0.01 * icut).shear(g1=0.02 * icut, g2=-0.01)
                sigma = 2.0
            offset = galsim.PositionD(rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5))
            im = galsim.ImageF(box, box, wcs=wcs)
            galsim.Convolve(gal, psf).drawImage(im, offset=offset)
            noise_rng = galsim.BaseDeviate(rng_seed * 1000 + iobj * 10 + icut)
            im.addNoise(galsim.GaussianNoise(noise_rng, sigma=sigma))
            noise = galsim.ImageF(box, box)
            noise.addNoise(galsim.GaussianNoise(noise_rng, sigma=sigma))
            weight = np.full((box, box), 1.0 / sigma**2, dtype="f4")
            seg = np.zeros((box, box), dtype="i4")
            seg[box // 4 : 3 * box // 4, box // 4 : 3 * box // 4] = iobj + 1
            bmask = np.zeros((box, box), dtype="i4")
            bmask[0, icut] = 1 << icut
            pr, pc = psf_sizes(iobj, icut)
            pim = galsim.ImageF(pc, pr, wcs=wcs)  # GalSim takes (ncol, nrow)
            psf.drawImage(pim)
            # Zero-offset object centre in the cutout: GalSim's true centre (1-offset) − 1 + offset.
            tc = im.true_center
            row0 = tc.y - 1 + offset.y
            col0 = tc.x - 1 + offset.x
            jac = wcs.jacobian()
            # Sky offset (u, v) in arcsec of the pixel offset (Δrow, Δcol) = (2, 3), from GalSim.
            uv = wcs.toWorld(galsim.PositionD(3.0, 2.0)) - wcs.toWorld(galsim.PositionD(0.0, 0.0))
            cuts.append(
                dict(
                    image=im.array.astype("f4"),
                    weight=weight,
                    seg=seg,
                    bmask=bmask,
                    noise=noise.array.astype("f4"),
                    psf=pim.array.astype("f4"),
                    cutout_row=row0,
                    cutout_col=col0,
                    # GalSim dudx = dudcol, dudy = dudrow, dvdx = dvdcol, dvdy = dvdrow.
                    dudcol=jac.dudx,
                    dudrow=jac.dudy,
                    dvdcol=jac.dvdx,
                    dvdrow=jac.dvdy,
                    psf_cutout_row=(pr - 1) / 2.0,
                    psf_cutout_col=(pc - 1) / 2.0,
                    orig_start_row=100 * icut + 10 * iobj,
                    orig_start_col=200 * icut + 10 * iobj,
                    file_id=icut,
                    uv_at_offset=[uv.x, uv.y],
                )
            )
        objs.append(dict(id=1000 + 7 * iobj, ra=10.0 + 0.001 * iobj, dec=-5.0 + 0.001 * iobj, box=box, cuts=cuts))
    return objs


def layout(objs, nmax, psf_kind, extra_cols=()):
    """object_data struct array, and the flat cutout/psf arrays, as meds/maker.py lays them out."""
    dt = [
        ("id", "i8"), ("number", "i8"), ("box_size", "i8"), ("ra", "f8"), ("dec", "f8"),
        ("ncutout", "i8"), ("file_id", "i8", nmax), ("start_row", "i8", nmax),
        ("orig_row", "f8", nmax), ("orig_col", "f8", nmax),
        ("orig_start_row", "i8", nmax), ("orig_start_col", "i8", nmax),
        ("cutout_row", "f8", nmax), ("cutout_col", "f8", nmax),
        ("dudrow", "f8", nmax), ("dudcol", "f8", nmax), ("dvdrow", "f8", nmax), ("dvdcol", "f8", nmax),
    ]
    if psf_kind == "rowcol":
        dt += [("psf_row_size", "i4", nmax), ("psf_col_size", "i4", nmax),
               ("psf_cutout_row", "f8", nmax), ("psf_cutout_col", "f8", nmax), ("psf_start_row", "i8", nmax)]
    elif psf_kind == "box":
        dt += [("psf_box_size", "i8"), ("psf_start_row", "i8", nmax)]
    dt += list(extra_cols)
    od = np.zeros(len(objs), dtype=dt)
    for name in od.dtype.names:
        if od.dtype[name].shape:
            od[name] = DEFVAL
    pix = 0
    ppix = 0
    for i, o in enumerate(objs):
        od["id"][i] = o["id"]
        od["number"][i] = i + 1
        od["box_size"][i] = o["box"]
        od["ra"][i] = o["ra"]
        od["dec"][i] = o["dec"]
        od["ncutout"][i] = len(o["cuts"])
        for j, c in enumerate(o["cuts"]):
            od["start_row"][i, j] = pix
            pix += o["box"] ** 2
            for k in ("file_id", "orig_start_row", "orig_start_col", "cutout_row", "cutout_col",
                      "dudrow", "dudcol", "dvdrow", "dvdcol"):
                od[k][i, j] = c[k]
            od["orig_row"][i, j] = c["orig_start_row"] + c["cutout_row"]
            od["orig_col"][i, j] = c["orig_start_col"] + c["cutout_col"]
            if psf_kind:
                od["psf_start_row"][i, j] = ppix
                pr, pc = c["psf"].shape
                ppix += pr * pc
                if psf_kind == "rowcol":
                    od["psf_row_size"][i, j] = pr
                    od["psf_col_size"][i, j] = pc
                    od["psf_cutout_row"][i, j] = c["psf_cutout_row"]
                    od["psf_cutout_col"][i, j] = c["psf_cutout_col"]
                else:
                    od["psf_box_size"][i] = pr
    flat = {}
    for kind in ("image", "weight", "seg", "bmask", "noise", "psf"):
        arrs = [c[kind].ravel() for o in objs for c in o["cuts"]]
        flat[kind] = np.concatenate(arrs) if arrs else np.zeros(0, dtype="f4")
    return od, flat


def image_info(nimage, path_len=40):
    dt = [("image_path", f"S{path_len}"), ("image_ext", "i2"), ("weight_path", f"S{path_len}"),
          ("weight_ext", "i2"), ("image_id", "i8"), ("image_flags", "i8"), ("magzp", "f4"),
          ("scale", "f4"), ("position_offset", "f8")]
    ii = np.zeros(nimage, dtype=dt)
    for k in range(nimage):
        ii["image_path"][k] = "coadd.fits" if k == 0 else f"se_{k:02d}.fits"
        ii["weight_path"][k] = ii["image_path"][k]
        ii["image_ext"][k] = 1
        ii["weight_ext"][k] = 2
        ii["image_id"][k] = 500 + k
        ii["magzp"][k] = 30.0 - 0.1 * k
        ii["scale"][k] = 1.0
        ii["position_offset"][k] = 1.0
    return ii


def metadata():
    m = np.zeros(1, dtype=[("magzp_ref", "f8"), ("meds_version", "S10"), ("meds_fmt_version", "S10"),
                           ("medsconf", "S20"), ("nobj_written", "i8")])
    m["magzp_ref"] = 30.0
    m["meds_version"] = "0.9.17"
    m["meds_fmt_version"] = "0.9.1"
    m["medsconf"] = "shearfarm-test"
    return m


def write_file(path, od, ii, meta, flat, kinds, compress=False, float_dtype="f4"):
    if os.path.exists(path):
        os.remove(path)
    with fitsio.FITS(path, "rw") as f:
        f.write(od, extname="object_data")
        f.write(ii, extname="image_info")
        f.write(meta, extname="metadata")
        for kind in kinds:
            name = "psf" if kind == "psf" else f"{kind}_cutouts"
            data = flat[kind]
            if kind in ("seg", "bmask"):
                data = data.astype("i4")
            else:
                data = data.astype(float_dtype)
            kw = {}
            if compress:
                if data.dtype.kind == "f":
                    kw = dict(compress="GZIP_2", qlevel=None, tile_dims=[1000])
                else:
                    kw = dict(compress="RICE_1", tile_dims=[1000])
            f.write(data, extname=name, **kw)


def sidecar(objs, od, flat, first_real=0):
    out = []
    for i, o in enumerate(objs):
        cuts = []
        for j, c in enumerate(o["cuts"]):
            b = o["box"]
            s = int(od["start_row"][i, j])
            img = flat["image"][s : s + b * b].reshape(b, b)
            pix = [[r, cc, float(img[r, cc])] for (r, cc) in ((0, 0), (b // 2, b // 2), (b // 2 - 1, b // 2 + 1), (b - 1, 3))]
            d = dict(
                icut=j,
                start_row=s,
                file_id=int(od["file_id"][i, j]),
                cutout_row=float(od["cutout_row"][i, j]),
                cutout_col=float(od["cutout_col"][i, j]),
                orig_row=float(od["orig_row"][i, j]),
                orig_col=float(od["orig_col"][i, j]),
                orig_start_row=int(od["orig_start_row"][i, j]),
                orig_start_col=int(od["orig_start_col"][i, j]),
                dudrow=float(od["dudrow"][i, j]),
                dudcol=float(od["dudcol"][i, j]),
                dvdrow=float(od["dvdrow"][i, j]),
                dvdcol=float(od["dvdcol"][i, j]),
                image_sum=float(np.sum(img.astype("f8"))),
                image_pixels=pix,
                weight_sum=float(np.sum(c["weight"].astype("f8"))),
                weight_00=float(c["weight"][0, 0]),
                noise_sum=float(np.sum(c["noise"].astype("f8"))),
                seg_sum=int(np.sum(c["seg"])),
                bmask_sum=int(np.sum(c["bmask"])),
                psf_shape=list(c["psf"].shape),
                psf_sum=float(np.sum(c["psf"].astype("f8"))),
                psf_center_value=float(c["psf"][c["psf"].shape[0] // 2, c["psf"].shape[1] // 2]),
                psf_cutout_row=float(c["psf_cutout_row"]),
                psf_cutout_col=float(c["psf_cutout_col"]),
                uv_at_offset=[float(x) for x in c["uv_at_offset"]],
            )
            cuts.append(d)
        out.append(dict(id=int(od["id"][i]), number=int(od["number"][i]), box_size=o["box"], ncutout=len(o["cuts"]),
                        ra=o["ra"], dec=o["dec"], cutouts=cuts))
    return out


def main():
    os.makedirs(OUT, exist_ok=True)
    side = {}
    all_kinds = ["image", "weight", "seg", "bmask", "noise", "psf"]

    # --- standard ---
    psz = lambda iobj, icut: (17, 19) if (iobj, icut) == (1, 2) else (17, 17)
    objs = make_objects(3, 24, psz, rng_seed=11)
    objs[2]["cuts"] = objs[2]["cuts"][:2]  # one object with a single epoch: ncutout = 2
    od, flat = layout(objs, 3, "rowcol")
    ii = image_info(3)
    write_file(os.path.join(OUT, "standard.fits"), od, ii, metadata(), flat, all_kinds)
    with open(os.path.join(OUT, "standard.fits"), "rb") as fi, open(
        os.path.join(OUT, "standard.fits.gz"), "wb"
    ) as raw, gzip.GzipFile(fileobj=raw, mode="wb", compresslevel=9, mtime=0) as fo:
        shutil.copyfileobj(fi, fo)
    write_file(os.path.join(OUT, "standard.fits.fz"), od, ii, metadata(), flat, all_kinds, compress=True)
    side["standard"] = dict(nmax=3, objects=sidecar(objs, od, flat),
                            image_info=[dict(image_path=ii["image_path"][k].decode(), image_id=int(ii["image_id"][k]),
                                             magzp=float(ii["magzp"][k])) for k in range(len(ii))],
                            magzp_ref=30.0, medsconf="shearfarm-test")

    # --- psf_box_size layout ---
    objs_b = make_objects(2, 16, lambda i, j: (13, 13), rng_seed=12)
    od_b, flat_b = layout(objs_b, 3, "box")
    write_file(os.path.join(OUT, "psfbox.fits"), od_b, image_info(3), metadata(), flat_b, ["image", "weight", "psf"])
    side["psfbox"] = dict(nmax=3, objects=sidecar(objs_b, od_b, flat_b))

    # --- roman_imsim style ---
    objs_r = make_objects(2, 16, lambda i, j: (9, 9), rng_seed=13)
    for o in objs_r:
        z = o["cuts"][0]
        for k in ("image", "weight", "noise"):
            z[k] = np.zeros_like(z[k])
        for k in ("cutout_row", "cutout_col", "dudrow", "dudcol", "dvdrow", "dvdcol"):
            z[k] = 0.0
        # 1-offset SCA coordinates for orig_start_*, as roman_imsim's dump_meds_wcs_info.
        for j, c in enumerate(o["cuts"][1:], start=1):
            c["orig_start_row"] = 1000 + 37 * j
            c["orig_start_col"] = 2000 + 53 * j
    extra = [("psf_box_size2", "i8"), ("psf_start_row2", "i8", 3), ("dither", "i8", 3), ("sca", "i8", 3)]
    od_r, flat_r = layout(objs_r, 3, "box", extra)
    od_r["id"] = np.arange(len(objs_r))
    od_r["number"] = [4242, 4343]
    od_r["psf_box_size"] = 8
    od_r["psf_box_size2"] = 32
    for i in range(len(objs_r)):
        od_r["orig_row"][i, 0] = od_r["orig_col"][i, 0] = 0
        od_r["orig_start_row"][i, 0] = od_r["orig_start_col"][i, 0] = 0
        od_r["dither"][i, :] = [0, 22535 + i, 22600 + i]
        od_r["sca"][i, :] = [0, 3 + i, 17 - i]
        od_r["psf_start_row"][i, :] = 0
        od_r["psf_start_row2"][i, :] = 0
    ii_r = np.zeros(len(objs_r), dtype=[("image_path", "S20"), ("image_ext", "S20"), ("weight_path", "S20"),
                                        ("weight_ext", "S20"), ("magzp", "f4"), ("scale", "f4"), ("position_offset", "f8")])
    ii_r["image_path"] = ii_r["weight_path"] = "generated_by_galsim"
    ii_r["image_ext"] = ii_r["weight_ext"] = "generated_by_galsim"
    ii_r["magzp"] = 30.0
    meta_r = np.zeros(1, dtype=[("magzp_ref", "f8"), ("DESDATA", "S20"), ("cat_file", "S20")])
    meta_r["magzp_ref"] = 30.0
    meta_r["DESDATA"] = "generated_by_galsim"
    write_file(os.path.join(OUT, "roman.fits"), od_r, ii_r, meta_r, flat_r, ["image", "weight"], float_dtype="f8")
    side["roman"] = dict(nmax=3, objects=sidecar(objs_r, od_r, flat_r),
                         sca=od_r["sca"].tolist(), dither=od_r["dither"].tolist(), number=[4242, 4343])

    # --- bad input ---
    objs_x = make_objects(4, 8, lambda i, j: (5, 5), rng_seed=14)
    objs_x[0]["cuts"][1]["image"][3, 4] = np.nan  # object 0, epoch 1: a NaN pixel
    objs_x[1]["cuts"][2]["weight"][:] = 0.0  # object 1, epoch 2: all-zero weight
    od_x, flat_x = layout(objs_x, 3, "rowcol")
    od_x["ncutout"][2] = 0  # object 2: no cutouts
    od_x["psf_row_size"][3, 2] = 9  # object 3, epoch 2: the PSF overruns the psf HDU
    od_x["psf_col_size"][3, 2] = 9
    write_file(os.path.join(OUT, "bad.fits"), od_x, image_info(3), metadata(), flat_x, all_kinds)
    write_file(os.path.join(OUT, "noweight.fits"), od_x[:1], image_info(3), metadata(), flat_x, ["image", "psf"])
    od_s = np.zeros(1, dtype=[("id", "S8")] + [(n, od_x.dtype[n]) for n in od_x.dtype.names if n != "id"])
    for n in od_x.dtype.names:
        if n != "id":
            od_s[n] = od_x[n][:1]
    od_s["id"] = "abc"
    write_file(os.path.join(OUT, "stringid.fits"), od_s, image_info(3), metadata(), flat_x, ["image", "weight", "psf"])
    side["bad"] = dict(objects=sidecar(objs_x[:2], od_x[:2], flat_x))

    def clean(x):  # NaN is not JSON: write null
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, list):
            return [clean(v) for v in x]
        if isinstance(x, float) and not np.isfinite(x):
            return None
        return x

    with open(os.path.join(OUT, "meds.json"), "w") as f:
        json.dump(clean(side), f, indent=1, allow_nan=False)
    total = sum(os.path.getsize(os.path.join(OUT, n)) for n in os.listdir(OUT))
    print(f"wrote {OUT}: {total / 1024:.0f} KiB")


if __name__ == "__main__":
    main()
