#!/usr/bin/env python3
"""A discharge's rate against the length of its opening, from `dem discharge` JSON.

usage: bench/dem/lengths.py [--target-kg-s R] [--stall-ref-mm M] [--boot N] RUN ...
(numpy and scipy). Each RUN is RUN.json (since session 28 its `case` names the slice and
the gate) or MM:RUN.json for older JSON, MM the opening's length in mm (slice = gate: a
walled trough open over its whole length). Runs of one case at several lengths, differing
in seed.

Per length: the runs' per-mm rates (the slice's own rate, `slice_rate_kg_s`, over the
opening), their mean and SD, the clogged runs, and, with --stall-ref-mm M, the length of
opening 20 mm or more from the slice's ends whose 10 mm bands of `passed_by_x_g` passed
less than half the median band of the runs of opening M (e.g. the 500 mm trough's) over
the run: a standing stall. Over every run: the least-squares line rate = q (L - L0), an F test of a
quadratic term against it (curvature: something other than a fixed cost at the ends), and
with --target-kg-s the length at which the line gives that rate, with a bootstrap 95 %
interval that resamples the runs within each length (docs/dem.md, session 29).
"""
import argparse
import json
import statistics
import sys

import numpy as np
from scipy import stats

from edges import BAND_MM, inner, opening_mm

END_MM = 20.0  # bands this close to the slice's ends are the walls' own (session 20)


def load(arg):
    """(opening mm, slice mm, the slice's rate kg/s, clogged, passed_by_x_g) of one RUN."""
    mm, path = (float(arg.split(":", 1)[0]), arg.split(":", 1)[1]) if ":" in arg else (None, arg)
    try:
        d = json.load(open(path))
    except (OSError, json.JSONDecodeError) as e:
        sys.exit(f"{path}: not a discharge's JSON ({e})")
    if "case" in d:
        slice_mm, gate_mm = opening_mm(d["case"])
    elif mm is None:
        sys.exit(f"{path}: no case in the JSON (written before session 28): give it as MM:{path}")
    else:
        slice_mm = gate_mm = mm
    return gate_mm, slice_mm, d["slice_rate_kg_s"], bool(d.get("clogged")), d.get("passed_by_x_g") or []


def fit(x, y):
    """(a, b) of y = a + b x."""
    b, a = np.polyfit(x, y, 1)
    return a, b


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--target-kg-s", type=float, help="the rate whose length to find (a 500 mm trough's, kg/s)")
    ap.add_argument("--stall-ref-mm", type=float, help="opening whose runs' median band is the reference (stall: under half)")
    ap.add_argument("--boot", type=int, default=4000, help="bootstrap resamples (default 4000)")
    ap.add_argument("--seed", type=int, default=29, help="the bootstrap's random seed")
    ap.add_argument("runs", nargs="+")
    a = ap.parse_args(argv)
    rows = [load(r) for r in a.runs]
    by = {}
    for gate, slice_mm, rate, clogged, bands in rows:
        by.setdefault(gate, []).append((slice_mm, rate, clogged, bands))
    ref = None
    if a.stall_ref_mm is not None:
        if a.stall_ref_mm not in by:
            sys.exit(f"--stall-ref-mm {a.stall_ref_mm:.0f}: no run of that opening")
        ref = statistics.median(g for s, _, _, bands in by[a.stall_ref_mm] for x, g in inner(bands, s, a.stall_ref_mm, END_MM))
        print(f"stall reference: median band of the {a.stall_ref_mm:.0f} mm runs, {ref:.2f} g")
    print("opening mm: runs, g/s per mm per run, mean ± SD, clogged" + (", stalled mm per run" if ref is not None else ""))
    for gate in sorted(by):
        pm = [1000 * r / gate for _, r, _, _ in by[gate]]
        sd = f"{statistics.stdev(pm):.2f}" if len(pm) > 1 else "-"
        line = f"  {gate:4.0f}: {len(pm)}, {', '.join(f'{v:.2f}' for v in pm)}, {statistics.mean(pm):.2f} ± {sd}, {sum(c for _, _, c, _ in by[gate])}"
        if ref is not None:
            held = []
            for slice_mm, _, _, bands in by[gate]:
                held.append(BAND_MM * sum(1 for _, g in inner(bands, slice_mm, gate, END_MM) if g < ref / 2))
            line += f", {', '.join(f'{h:.0f}' for h in held)}"
        print(line)
    x = np.array([r[0] for r in rows])
    y = np.array([r[2] for r in rows])
    if len(by) < 2:
        sys.exit("one length only: no line to fit")
    a0, b0 = fit(x, y)
    l0 = -a0 / b0
    print(f"line over {len(y)} runs: rate = {1000 * b0:.3f} g/s per mm x (L {'-' if l0 >= 0 else '+'} {abs(l0):.0f} mm)")
    if len(by) >= 3 and len(y) > 3:
        rss1 = float(((y - a0 - b0 * x) ** 2).sum())
        c = np.polyfit(x, y, 2)
        rss2 = float(((y - np.polyval(c, x)) ** 2).sum())
        f = (rss1 - rss2) / (rss2 / (len(y) - 3))
        print(f"  quadratic term: F = {f:.2f}, p = {1 - stats.f.cdf(f, 1, len(y) - 3):.3f}")
    if a.target_kg_s is not None:
        rng = np.random.default_rng(a.seed)
        groups = {g: np.array([r for _, r, _, _ in v]) for g, v in by.items()}
        boot = []
        for _ in range(a.boot):
            xs = np.concatenate([[g] * len(v) for g, v in groups.items()])
            ys = np.concatenate([rng.choice(v, len(v)) for v in groups.values()])
            aa, bb = fit(xs, ys)
            if bb > 0:
                boot.append((a.target_kg_s - aa) / bb)
        lo, hi = np.percentile(boot, [2.5, 97.5])
        print(f"  {a.target_kg_s} kg/s at L = {(a.target_kg_s - a0) / b0:.0f} mm (bootstrap 95 %: {lo:.0f} .. {hi:.0f}, {len(boot)} resamples)")


if __name__ == "__main__":
    main(sys.argv[1:])
