#!/usr/bin/env python3
"""Does a wall hold the bed's bottom layer? Speeds by layer from a run's particle frames.

usage: bench/dem/floor_layer.py [--d-mm D] [--slope-deg S] DIR ...   (needs numpy)

DIR holds the frames of one `dem discharge --dump-dir DIR` run of the stock bin (gate plane
y = 250 mm, floor rising from the gate at 90° − S). For each frame, among the pellets
0–60 mm behind the gate plane: the mean speed of the floor layer (centre within 0.75 D of
the floor's plane), of the layers 1–3 D above it, and of the pellets against the baffle's
face (centre within 0.75 D behind the gate plane), each with its count and how many are
slower than 5 mm/s. D defaults to class C's 6.5 mm, S to 63°. docs/dem.md, section
"Cohesive walls" (session 36).
"""
import argparse
import glob
import math
import re

import numpy as np

GATE_Y = 0.25  # the stock bin's gate plane and width, m (dem::mesh::BinGeometry::seed)
BEHIND = 0.06  # how far behind the gate plane the pellets are taken, m
SLOW = 0.005  # m/s


def pellets(path):
    """[(centre, velocity)] of one frame's pellets; columns as dem::dump::COLUMNS."""
    lines = open(path).read().split("\n")
    h = next(i for i, l in enumerate(lines) if l.startswith("ITEM: ATOMS"))
    cols = lines[h].split()[2:]
    a = np.array([[float(v) for v in l.split()] for l in lines[h + 1:] if l.strip()])
    mol = a[:, cols.index("mol")]
    pos = a[:, [cols.index(c) for c in ("x", "y", "z")]]
    vel = a[:, [cols.index(c) for c in ("vx", "vy", "vz")]]
    return [(pos[mol == m].mean(axis=0), vel[mol == m].mean(axis=0)) for m in np.unique(mol)]


def summary(speeds):
    if not speeds:
        return "-"
    slow = sum(1 for s in speeds if s < SLOW)
    return f"{np.mean(speeds):.3f} m/s (n {len(speeds)}, {slow} below 5 mm/s)"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--d-mm", type=float, default=6.5)
    ap.add_argument("--slope-deg", type=float, default=63.0)
    ap.add_argument("dirs", nargs="+")
    a = ap.parse_args()
    d = a.d_mm * 1e-3
    rise = 1.0 / math.tan(math.radians(a.slope_deg))  # floor rise per m behind the gate
    norm = math.sqrt(1.0 + rise * rise)
    for run in a.dirs:
        print("==", run)
        frames = glob.glob(f"{run}/flow_*ms.dump")
        ms = lambda f: int(re.search(r"flow_(\d+)ms", f).group(1))
        for f in sorted(frames, key=ms):
            floor, above, face = [], [], []
            for (x, y, z), v in pellets(f):
                if not GATE_Y - BEHIND <= y <= GATE_Y:
                    continue
                h = (z - (GATE_Y - y) * rise) / norm  # height above the floor's plane
                s = float(np.linalg.norm(v))
                if h < 0.75 * d:
                    floor.append(s)
                elif h < 3 * d:
                    above.append(s)
                if GATE_Y - y < 0.75 * d and h > 0:
                    face.append(s)
            print(
                f"  t {ms(f) / 1000:.2f} s: floor layer {summary(floor)}; 1-3 d above "
                f"{summary(above)}; at the baffle face {summary(face)}"
            )


if __name__ == "__main__":
    main()
