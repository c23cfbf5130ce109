#!/usr/bin/env python3
"""Combine the summaries of independent campaigns of the same variants (disjoint objects and
noise, e.g. a campaign and its extension by more regions) into one estimate per variant.

Each of m1, m2, c1, c2 is combined by inverse-variance weights, w_i = 1 / err_i^2:
  x = sum(w_i x_i) / sum(w_i),  err = 1 / sqrt(sum(w_i)).
For independent, unbiased estimates this is the minimum-variance unbiased combination. It is
not bit-equal to running one campaign over all the objects (which takes <e>/<R> over the pooled
objects), but the two agree to well within the errors when the responses R of the parts are
equal within their errors; the script prints R of each part so this can be checked.

Usage:
  scripts/combine_summaries.py A/summary.json B/summary.json [...] [--md]
"""

import json
import math
import sys


def main(argv):
    md = "--md" in argv
    paths = [a for a in argv if a != "--md"]
    if len(paths) < 2:
        sys.exit(__doc__)
    parts = []
    for p in paths:
        with open(p) as f:
            parts.append((p, json.load(f)))
    names = [v["name"] for v in parts[0][1]["variants"]]
    rows = []
    for name in names:
        vs = []
        for p, s in parts:
            v = next((v for v in s["variants"] if v["name"] == name), None)
            if v is None or not v.get("has_estimate", True):
                sys.exit(f"{p}: variant {name} has no estimate")
            vs.append((p, v))
        out = {"name": name, "n_objects": sum(v["n_objects"] for _, v in vs)}
        for q in ["m1", "m2", "c1", "c2"]:
            w = [1.0 / v[q + "_err"] ** 2 for _, v in vs]
            out[q] = sum(wi * v[q] for wi, (_, v) in zip(w, vs)) / sum(w)
            out[q + "_err"] = 1.0 / math.sqrt(sum(w))
        for p, v in vs:
            print(
                f"# {p}: {name}: {v['n_objects']} objects, R11 {v['R11']:.5f} R22 {v['R22']:.5f}, "
                f"c2 = ({v['c2'] * 1e4:.2f} +- {v['c2_err'] * 1e4:.2f})e-4",
                file=sys.stderr,
            )
        rows.append(out)
    if md:
        print("| variant | objects | m1 × 10² | m2 × 10² | c1 × 10⁴ | c2 × 10⁴ |")
        print("|---|---|---|---|---|---|")
        for r in rows:
            print(
                f"| {r['name']} | {r['n_objects']} | {r['m1'] * 1e2:.2f} ± {r['m1_err'] * 1e2:.2f} | "
                f"{r['m2'] * 1e2:.2f} ± {r['m2_err'] * 1e2:.2f} | {r['c1'] * 1e4:.2f} ± {r['c1_err'] * 1e4:.2f} | "
                f"{r['c2'] * 1e4:.2f} ± {r['c2_err'] * 1e4:.2f} |"
            )
    else:
        print(json.dumps({"combined_from": paths, "variants": rows}, indent=2))


if __name__ == "__main__":
    main(sys.argv[1:])
