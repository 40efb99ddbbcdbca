#!/usr/bin/env python3
"""Where a gated discharge stalls, from its particle frames (`dem discharge --dump-dir DIR`).

usage: bench/dem/frames.py DIR GATE_MM BAFFLE_MM [DIR GATE_MM BAFFLE_MM ...]
(GATE_MM 500 for the whole walled trough; needs numpy)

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
import sys

import numpy as np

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


def report(d, gate_mm, baffle_mm):
    lo, hi = 0.25 - gate_mm / 2000, 0.25 + gate_mm / 2000
    inside = [b for b in range(int(0.5 / BAND)) if b * BAND >= lo + 0.02 and (b + 1) * BAND <= hi - 0.02]
    files = sorted(glob.glob(d + "/flow_*ms.dump"))
    frames = [pellets(f) for f in files]
    rows, prev = [], None
    for fr in frames:
        out = {m for m, (c, _) in fr.items() if c[1] > GATE_Y + ZONE}
        if prev is not None:
            n = collections.Counter(int(fr[m][0][0] / BAND) for m in out - prev)
            rows.append([n[b] for b in inside])
        prev = out
    r = np.array(rows)[2:]
    stalled = np.array([[r[t, k:k + 3].sum() == 0 for k in range(r.shape[1] - 2)] for t in range(r.shape[0])])
    best = (0, 0)
    for k in range(stalled.shape[1]):
        run = 0
        for t in range(stalled.shape[0]):
            run = run + 1 if stalled[t, k] else 0
            if run > best[0]:
                best = (run, inside[k] * 10)
    print(f"{d}: {len(files)} frames; longest 30 mm stall {best[0] / 10:.1f} s at x = {best[1]}-{best[1] + 30} mm; "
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


if __name__ == "__main__":
    a = sys.argv[1:]
    if not a or len(a) % 3:
        sys.exit(__doc__)
    for i in range(0, len(a), 3):
        report(a[i], float(a[i + 1]), float(a[i + 2]))
