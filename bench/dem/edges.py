#!/usr/bin/env python3
"""How much of a discharge's opening its two ends cost, from `dem discharge` JSON.

usage: bench/dem/edges.py [--slice-mm S --gate-mm G] RUN.json [RUN.json ...]
(the runs of one case, differing in seed; standard library only). The slice and the gate's
length come from each run's `case` (printed since session 28); --slice-mm and --gate-mm
give them for JSON written before (G = S for a gate over the whole slice).

A run's `passed_by_x_g` says how many grams left through each 10 mm band along the trough.
The inner bands (wholly 50 mm or more inside the opening's ends, past the reach of a wall's
own slowing in the 500 mm trough: docs/dem.md, session 20) give the per-mm rate away from
the ends: the slice's steady rate times the inner bands' share of the outflow per mm. The
edge loss is
the length of opening the two ends cost together: the opening's length less the length that
would pass the run's outflow at the inner per-mm rate. So

    rate = inner per-mm rate x (gate length - edge loss)

splits a per-mm deficit between a gate's ends and its middle (docs/dem.md, session 28).
Per run and as the case's mean and SD over its runs.
"""
import argparse
import json
import statistics
import sys

BAND_MM = 10.0  # dem::scenario::hopper::BED_TOP_BAND
INNER_MM = 50.0


def opening_mm(case):
    """(slice, gate) of a run's `case` in mm (its lengths are in m; a gate of 0, or none, is
    the whole slice). Shared by frames.py and lengths.py."""
    slice_mm = 1000 * case["slice"]
    return slice_mm, 1000 * case.get("gate", 0.0) or slice_mm


def inner(bands, slice_mm, gate_mm, margin_mm):
    """The (x mm, g) bands of `passed_by_x_g` wholly margin_mm or more inside the opening's
    ends (the gate centred in the slice, which runs from x = 0)."""
    lo, hi = (slice_mm - gate_mm) / 2 + margin_mm, (slice_mm + gate_mm) / 2 - margin_mm
    return [(x, g) for x, g in bands if x - BAND_MM / 2 >= lo and x + BAND_MM / 2 <= hi]


def split(path, slice_mm, gate_mm):
    """(gate mm, the slice's rate kg/s, inner per-mm rate g/s/mm, edge loss mm) of one run."""
    d = json.load(open(path))
    if "case" in d:
        slice_mm, gate_mm = opening_mm(d["case"])
    elif slice_mm is None or gate_mm is None:
        sys.exit(f"{path}: no case in the JSON: give --slice-mm and --gate-mm")
    bands = d["passed_by_x_g"]
    if not bands:
        sys.exit(f"{path}: no passed_by_x_g (a cache entry from before session 20?)")
    total = sum(g for _, g in bands)
    mid = [g for _, g in inner(bands, slice_mm, gate_mm, INNER_MM)]
    if not mid or total <= 0:
        sys.exit(f"{path}: no outflow in bands {INNER_MM:.0f} mm inside a {gate_mm:.0f} mm gate")
    per_mm = statistics.mean(mid) / BAND_MM  # g per mm of opening over the run
    rate = d["slice_rate_kg_s"]  # the slice's own rate (rate_kg_s is scaled to a 500 mm trough)
    return gate_mm, rate, 1000 * rate * per_mm / total, gate_mm - total / per_mm


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--slice-mm", type=float)
    ap.add_argument("--gate-mm", type=float)
    ap.add_argument("runs", nargs="+")
    a = ap.parse_args(argv)
    rows = [(p, *split(p, a.slice_mm, a.gate_mm)) for p in a.runs]
    print("run: gate mm, the slice's rate kg/s, per mm of gate g/s, inner per mm g/s, edge loss mm")
    for p, gate, rate, inner_pm, loss in rows:
        print(f"  {p}: {gate:.0f} {rate:.3f} {1000 * rate / gate:.3f} {inner_pm:.3f} {loss:5.1f}")
    if len(rows) > 1:
        cols = list(zip(*[(r, 1000 * r / g, i, l) for _, g, r, i, l in rows]))
        ms = "  ".join(f"{statistics.mean(c):.{k}f} ± {statistics.stdev(c):.{k}f}" for c, k in zip(cols, (3, 3, 3, 1)))
        print(f"  mean ± SD over {len(rows)} runs: {ms}")


if __name__ == "__main__":
    main(sys.argv[1:])
