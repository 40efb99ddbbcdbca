#!/usr/bin/env bash
# The representative hopper case in the dem engine and in LIGGGHTS (multisphere rods), seed
# by seed, with both steady rates and their comparison.
#   bench/liggghts/hopper.sh CLASS BAFFLE_MM "SEEDS" [dem case flags ...]
# e.g. bench/liggghts/hopper.sh C 30 "1 2 3 4 5 6"
# Both codes run the case without cohesion (--surface-energy 0: LIGGGHTS-PUBLIC has no
# JKR), with cdt rolling friction and the paper's stiffness; the engine fills with
# --fill-orientation random, the like of LIGGGHTS's insert/pack. Extra flags go to both
# (through the export): e.g. --sliding-scale 1.5 or --rolling none. Needs `liggghts`
# (Debian package) and python3. JOBS (default 2) runs are in flight at once, one thread or
# rank each; WORK (default a new temporary directory) keeps every seed's inputs and logs;
# REPORT_ONLY=1 with the WORK of an earlier call only prints its report again.
#
# Each seed S: `dem discharge ... --seed S --no-cache --threads 1` (JSON in WORK/sS/dem.json)
# and LIGGGHTS on `dem discharge ... --export-liggghts WORK/sS` with bench/liggghts/in.hopper
# (log in WORK/sS/log.liggghts), then the engine again from LIGGGHTS's settled bed
# (`--start-bed WORK/sS/settled.dump`, JSON in WORK/sS/dem-bed.json): the same start for both
# codes, so that what the fill does and what the codes do come apart; and once more from that
# bed with LIGGGHTS's Coulomb rule (`--coulomb-limit spring`, WORK/sS/dem-bed-spring.json). LIGGGHTS's rate is the engine's estimator on its samples
# (hopper::steady_rate: least-squares slope of the passed mass from 0.1 s after the stroke
# to 80 % of the bed, scaled from the slice to the 500 mm trough).
set -euo pipefail
if [ $# -lt 3 ]; then
  sed -n '2,9p' "$0" >&2
  exit 2
fi
CLASS=$1; BAFFLE=$2; SEEDS=$3; shift 3
HERE=$(cd "$(dirname "$0")" && pwd)
ROOT=$(cd "$HERE/../.." && pwd)
WORK=${WORK:-$(mktemp -d)}
JOBS=${JOBS:-2}
mkdir -p "$WORK"
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-$ROOT/target}
cargo build -q -p dem --release --bin dem --manifest-path "$ROOT/Cargo.toml"
DEM="$CARGO_TARGET_DIR/release/dem"
CASE=(--class "$CLASS" --baffle-mm "$BAFFLE" --surface-energy 0 --fill-orientation random "$@")
if [ -z "${REPORT_ONLY:-}" ]; then
  : > "$WORK/jobs"
  for S in $SEEDS; do
    D="$WORK/s$S"
    "$DEM" discharge "${CASE[@]}" --seed "$S" --export-liggghts "$D" > "$D.export.json"
    cp "$HERE/in.hopper" "$D/"
    printf '%s\n' "cd '$D' && '$DEM' discharge ${CASE[*]} --seed $S --no-cache --threads 1 --progress-s 0 > dem.json 2> dem.err" \
      "cd '$D' && liggghts -in in.hopper -log log.liggghts -screen screen.liggghts > /dev/null && '$DEM' discharge ${CASE[*]} --seed $S --start-bed settled.dump --no-cache --threads 1 --progress-s 0 > dem-bed.json 2> dem-bed.err && '$DEM' discharge ${CASE[*]} --seed $S --start-bed settled.dump --coulomb-limit spring --no-cache --threads 1 --progress-s 0 > dem-bed-spring.json 2> dem-bed-spring.err" >> "$WORK/jobs"
  done
  echo "load before: $(uptime)"
  tr '\n' '\0' < "$WORK/jobs" | xargs -0 -P "$JOBS" -I{} bash -c {}
  echo "load after:  $(uptime)"
fi

python3 - "$WORK" "$CLASS" "$BAFFLE" $SEEDS <<'PY'
import itertools, json, math, re, statistics as st, sys
work, cls, baffle, seeds = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4:]
TROUGH, STALL = 0.5, 0.3

def case_vars(d):
    v = {}
    for l in open(f"{d}/case.in"):
        f = l.split()
        if len(f) >= 4 and f[0] == "variable":
            v[f[1]] = f[3]
    return v

def steady(samples, lift, total):
    # hopper::steady_rate: the slope over t >= lift + 0.1 s and passed <= 80 % of the bed.
    win = [(t, c) for t, c in samples if t >= lift + 0.1 - 1e-9 and c <= 0.8 * total]
    if len(win) < 3:
        return samples[-1][1] / max(samples[-1][0], 1e-9)
    mt = sum(t for t, _ in win) / len(win); mc = sum(c for _, c in win) / len(win)
    return max(0.0, sum((t - mt) * (c - mc) for t, c in win) / sum((t - mt) ** 2 for t, _ in win))

def liggghts(d, lift=0.05):
    v = case_vars(d)
    m, n, slice_m = float(v["mass"]), int(v["nspheres"]), float(v["xhi"])
    t_open = None; rows = []; top = None; last = None; cols = None
    for l in open(f"{d}/log.liggghts"):
        mo = re.match(r"OPEN at (\S+) atoms (\d+)", l)
        if mo:
            t_open, n0 = float(mo.group(1)), int(mo.group(2)); top = last; continue
        f = l.split()
        if f[:2] == ["Step", "Time"]:
            cols = f; continue
        if cols and len(f) == len(cols) and f[0].isdigit():
            last = float(f[cols.index("ztop")])
            if t_open is not None:
                rows.append((float(f[1]) - t_open, (n0 - float(f[cols.index("nin")])) / n * m))
    if t_open is None or not rows:
        raise SystemExit(f"{d}/log.liggghts: no discharge (no OPEN line or no samples after it)")
    total = n0 / n * m
    # Wall time and steps of all runs (fill, settle, stroke, flow): "Loop time of S on P
    # procs for N steps".
    loops = [l.split() for l in open(f"{d}/log.liggghts") if l.startswith("Loop time of")]
    wall = (sum(float(f[3]) for f in loops), sum(int(f[8]) for f in loops))
    k = round(STALL / 0.02)
    stalled = rows[-1][0] > lift + STALL and total - rows[-1][1] > 0.1 * total \
        and rows[-1][1] - rows[-1 - k][1] < 1e-12
    rate = 0.0 if stalled else steady(rows, lift, total) * TROUGH / slice_m
    if n0 // n != int(v["pellets"]):
        print(f"{d}: LIGGGHTS holds {n0 // n} pellets at the stroke, the case {v['pellets']}")
    return rate, stalled, total, n0 // n, top, wall

res = []; per_step = []
print(f"class {cls}, baffle {baffle} mm, no cohesion; rates in kg/s over the 500 mm trough")
print("seed | dem | dem clogged | LIGGGHTS | LIGGGHTS stalled | dem from LIGGGHTS's bed | clogged"
      " | the same, --coulomb-limit spring | clogged"
      " | bodies | LIGGGHTS bed top (sphere centre), mm | dem s / steps | LIGGGHTS s / steps")
for s in seeds:
    d = f"{work}/s{s}"
    j = json.load(open(f"{d}/dem.json"))
    jb = json.load(open(f"{d}/dem-bed.json"))
    js = json.load(open(f"{d}/dem-bed-spring.json"))
    lr, ls, total, bodies, top, (lw, ln) = liggghts(d)
    res.append((j["rate_kg_s"], lr, jb["rate_kg_s"], js["rate_kg_s"]))
    per_step.append((lw / ln) / (j["wall_seconds"] / j["steps"]))
    print(f"{s} | {j['rate_kg_s']:.4f} | {j['clogged']} | {lr:.4f} | {ls} | {jb['rate_kg_s']:.4f}"
          f" | {jb['clogged']} | {js['rate_kg_s']:.4f} | {js['clogged']} | {bodies} | {top*1e3:.1f}"
          f" | {j['wall_seconds']:.0f} / {j['steps']} | {lw:.0f} / {ln}")
a = [r[0] for r in res]; b = [r[1] for r in res]; c = [r[2] for r in res]; e = [r[3] for r in res]
def msd(x):
    return (st.mean(x), st.stdev(x) if len(x) > 1 else float("nan"))
for name, x in [("dem, own fill", a), ("LIGGGHTS", b), ("dem, LIGGGHTS's bed", c),
                ("the same, spring rule", e)]:
    m, sd = msd(x)
    print(f"{name:21} mean {m:.4f} SD {sd:.4f} median {st.median(x):.4f} (n {len(x)})")
mb = st.mean(b)
if mb > 0:
    print(f"ratio of means dem/LIGGGHTS {st.mean(a) / mb:.3f}; same start {st.mean(c) / mb:.3f}; "
          f"same start and Coulomb rule {st.mean(e) / mb:.3f}")
print(f"wall time per step LIGGGHTS/dem, median over seeds {st.median(per_step):.2f} "
      f"(range {min(per_step):.2f}-{max(per_step):.2f}; runs side by side, JOBS at once: not a benchmark)")

def mann_whitney(x, y):
    """U (pairs with x above y, ties one half) and its exact two-sided p: by the counting
    recurrence when nothing ties, else by enumerating the labellings."""
    u = sum((xi > yi) + 0.5 * (xi == yi) for xi in x for yi in y)
    m, n = len(x), len(y); mid = m * n / 2
    if len(set(x + y)) == m + n:
        f = [[[0] * (m * n + 1) for _ in range(n + 1)] for _ in range(m + 1)]
        for i in range(m + 1):
            for j in range(n + 1):
                for v in range(i * j + 1):
                    if i == 0 or j == 0:
                        f[i][j][v] = 1 if v == 0 else 0
                    else:
                        f[i][j][v] = (f[i - 1][j][v - j] if v >= j else 0) + f[i][j - 1][v]
        dist = f[m][n]; total = sum(dist)
        p = sum(cnt for v, cnt in enumerate(dist) if abs(v - mid) >= abs(u - mid) - 1e-12) / total
    else:
        pooled = x + y
        us = [sum((pooled[i] > pooled[k]) + 0.5 * (pooled[i] == pooled[k])
                  for i in cb for k in range(m + n) if k not in cb)
              for cb in itertools.combinations(range(m + n), m)]
        p = sum(abs(w - mid) >= abs(u - mid) - 1e-12 for w in us) / len(us)
    return u, m * n, p

def signed_rank(x, y):
    """Wilcoxon's signed-rank statistic W+ of the paired differences x - y and its exact
    two-sided p over the 2^n sign flips (zero differences dropped, ties get mean ranks)."""
    d = [xi - yi for xi, yi in zip(x, y) if xi != yi]
    order = sorted(range(len(d)), key=lambda k: abs(d[k])); ranks = [0.0] * len(d); k = 0
    while k < len(d):
        e = k
        while e + 1 < len(d) and abs(d[order[e + 1]]) == abs(d[order[k]]):
            e += 1
        for t in range(k, e + 1):
            ranks[order[t]] = (k + e) / 2 + 1
        k = e + 1
    w = sum(r for r, di in zip(ranks, d) if di > 0); mid = sum(ranks) / 2
    ws = [sum(r for r, bit in zip(ranks, bits) if bit)
          for bits in itertools.product([0, 1], repeat=len(d))]
    return w, sum(ranks), sum(abs(v - mid) >= abs(w - mid) - 1e-12 for v in ws) / len(ws)

u, un, p = mann_whitney(a, b)
print(f"Mann-Whitney U (dem own fill > LIGGGHTS pairs) {u:g} of {un}, exact two-sided p {p:.3f}")
u, un, p = mann_whitney(a, c)
print(f"Mann-Whitney U (dem own fill > dem from LIGGGHTS's bed pairs) {u:g} of {un}, exact two-sided p {p:.3f}")
if len(c) <= 20:
    for name, x in [("same start", c), ("same start and Coulomb rule", e)]:
        w, wn, p = signed_rank(x, b)
        ratios = [xi / bi for xi, bi in zip(x, b) if bi > 0]
        print(f"{name}, per seed dem/LIGGGHTS: median {st.median(ratios):.3f} "
              f"(range {min(ratios):.3f}-{max(ratios):.3f}); Wilcoxon signed-rank W+ {w:g} of "
              f"{wn:g}, exact two-sided p {p:.3f}")
PY
