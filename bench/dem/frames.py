#!/usr/bin/env python3
"""Where a gated discharge stalls, from its particle frames (`dem discharge --dump-dir DIR`).

usage: bench/dem/frames.py [--slice-mm S] RUN ... , each RUN either DIR RUN.json (the
        run's `dem discharge` JSON since session 28, which names its slice, gate and baffle)
        or DIR GATE_MM BAFFLE_MM (older runs; the slice is --slice-mm, default 500, the
        gate centred in it; GATE_MM = the slice for a gate over the whole slice); needs numpy

For each run: which 10 mm band along the trough every pellet left through between two
frames (its centre past the monitoring zone, 5 mm beyond the gate plane y = 250 mm), the
longest time any three adjacent bands at least 20 mm clear of the cheeks passed no pellet
(from 0.2 s of flow on: before that the baffle lifts and the pile in front of it spills),
the share of such band-frames, and, for the pellets 0-40 mm behind the gate plane and
below the baffle's lift + 10 mm at the last frame, the median distance moved and angle
turned since the opening, per band (docs/dem.md, session 27).
"""
import collections
import glob
import json
import sys

import numpy as np

from edges import opening_mm

GATE_Y = 0.25  # the stock bin's gate plane, m (dem::mesh::BinGeometry::seed)
ZONE = 0.005  # the monitoring zone past it, m (hopper::ZONE_PAST_GATE)
BAND = 0.01


def pellets(path):
    """{mol: (centre, unit axis)} of one frame; columns as dem::dump::COLUMNS."""
    lines = open(path).read().split("\n")
    h = next(k for k, l in enumerate(lines) if l.startswith("ITEM: ATOMS"))
    cols = lines[h].split()[2:]
    a = np.array([[float(v) for v in l.split()] for l in lines[h + 1:] if l.strip()])
    mol, pos = a[:, cols.index("mol")].astype(int), a[:, [cols.index(c) for c in "xyz"]]
    out = {}
    for m in np.unique(mol):
        p = pos[mol == m]
        ax = p[-1] - p[0]
        out[m] = (p.mean(0), ax / np.linalg.norm(ax))
    return out


def report(d, slice_mm, gate_mm, baffle_mm):
    # the slice runs from x = 0 to its length (dem::scenario::hopper), the gate centred in it
    lo, hi = (slice_mm - gate_mm) / 2000, (slice_mm + gate_mm) / 2000
    inside = [b for b in range(round(slice_mm / 1000 / BAND)) if b * BAND >= lo + 0.02 and (b + 1) * BAND <= hi - 0.02]
    if len(inside) < 3:
        sys.exit(f"{d}: a {gate_mm:.0f} mm opening has fewer than three 10 mm bands 20 mm clear of its ends")
    files = sorted(glob.glob(d + "/flow_*ms.dump"))
    ms = [int(f.rsplit("flow_", 1)[1][:-len("ms.dump")]) for f in files]
    frames = [pellets(f) for f in files]
    rows, prev = [], None
    for k, fr in enumerate(frames):
        out = {m for m, (c, _) in fr.items() if c[1] > GATE_Y + ZONE}
        # the intervals that start 0.2 s or more after the opening
        if prev is not None and ms[k - 1] >= 200:
            n = collections.Counter(int(fr[m][0][0] / BAND) for m in out - prev)
            rows.append([n[b] for b in inside])
        prev = out
    if not rows:
        sys.exit(f"{d}: no frame interval from 0.2 s of flow on ({len(files)} frames)")
    step_s = (ms[-1] - ms[0]) / (len(ms) - 1) / 1000  # the frames' interval (--dump-every-s)
    r = np.array(rows)
    stalled = np.array([[r[t, k:k + 3].sum() == 0 for k in range(r.shape[1] - 2)] for t in range(r.shape[0])])
    best = (0, 0)
    for k in range(stalled.shape[1]):
        run = 0
        for t in range(stalled.shape[0]):
            run = run + 1 if stalled[t, k] else 0
            if run > best[0]:
                best = (run, inside[k] * 10)
    print(f"{d}: {len(files)} frames; longest 30 mm stall {best[0] * step_s:.1f} s at x = {best[1]}-{best[1] + 30} mm; "
          f"band-frames stalled {100 * stalled.mean():.1f} %")
    first, last = frames[0], frames[-1]
    moved, turned = collections.defaultdict(list), collections.defaultdict(list)
    for m, (c, ax) in last.items():
        if GATE_Y - 0.04 < c[1] <= GATE_Y + ZONE and c[2] < (baffle_mm + 10) / 1000 and lo + 0.02 <= c[0] <= hi - 0.02:
            c0, a0 = first[m]
            b = int(c[0] / BAND)
            moved[b].append(1000 * np.linalg.norm(c - c0))
            turned[b].append(np.degrees(np.arccos(min(1.0, abs(ax @ a0)))))
    print("  band x mm: pellets behind the gate, median moved mm, median turned deg (last frame against the opening)")
    for b in sorted(moved):
        print(f"  {b * 10:4d} {len(moved[b]):3d} {np.median(moved[b]):6.1f} {np.median(turned[b]):6.1f}")


def runs(argv):
    """(DIR, slice mm, gate mm, baffle mm) per RUN of the command line."""
    slice_mm = 500.0
    if argv[:1] == ["--slice-mm"]:
        if len(argv) < 2:
            sys.exit(__doc__)
        slice_mm, argv = float(argv[1]), argv[2:]
    out = []
    while argv:
        if len(argv) >= 2 and argv[1].endswith(".json"):
            case = json.load(open(argv[1])).get("case")
            if case is None:
                sys.exit(f"{argv[1]}: no case in the JSON (written before session 28): give DIR GATE_MM BAFFLE_MM")
            out.append((argv[0], *opening_mm(case), case["baffle_mm"]))
            argv = argv[2:]
        elif len(argv) >= 3:
            out.append((argv[0], slice_mm, float(argv[1]), float(argv[2])))
            argv = argv[3:]
        else:
            sys.exit(__doc__)
    return out


if __name__ == "__main__":
    todo = runs(sys.argv[1:])
    if not todo:
        sys.exit(__doc__)
    for run in todo:
        report(*run)
