#!/usr/bin/env bash
# Runs the wedge benchmark in the dem engine and in LIGGGHTS on the same lattice and walls,
# and prints both figures and their ratios.
#   bench/liggghts/run.sh [STEPS] [SETTLE] [THREADS]
# Defaults: STEPS=20000 SETTLE=60000 THREADS=1. Needs `liggghts` (Debian package) on PATH;
# THREADS > 1 runs LIGGGHTS under mpirun with that many ranks.
#
# Fill and settle are set-up and are cached by both codes: dem in
# $CACHE/wedge-<hash>.json (bodies and contact histories; `--cache-dir "$CACHE"`), LIGGGHTS as
# a restart file in $CACHE keyed by the SHA-256 of its inputs; CACHE defaults to
# $CARGO_TARGET_DIR/dem-cache.
# SETTLE_ONLY=1 stops after both settled beds exist (nothing timed). PART=dem or
# PART=liggghts runs only that code's timed discharge (a later PART=liggghts run in the same
# WORK prints the comparison with the dem.json left there). The load average is printed
# before and after each timed run, and each timed run's CPU time (user + system, from
# /usr/bin/time) is printed next to its wall-clock figure, since the machine may be shared.
set -euo pipefail
STEPS=${1:-20000}
SETTLE=${2:-60000}
THREADS=${3:-1}
HERE=$(cd "$(dirname "$0")" && pwd)
ROOT=$(cd "$HERE/../.." && pwd)
WORK=${WORK:-$(mktemp -d)}
mkdir -p "$WORK"
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-$ROOT/target}
CACHE=${CACHE:-$CARGO_TARGET_DIR/dem-cache}
mkdir -p "$CACHE"
cargo build -q -p dem --release --bin dem --manifest-path "$ROOT/Cargo.toml"
DEM="$CARGO_TARGET_DIR/release/dem"
if [ "$THREADS" -gt 1 ]; then
  LAUNCH=(mpirun --allow-run-as-root --oversubscribe -np "$THREADS" liggghts)
else
  LAUNCH=(liggghts)
fi
EVERY=$(( STEPS / 20 > 0 ? STEPS / 20 : 1 ))

# Settled beds (untimed). dem: a run of 0 steps settles and caches if needed.
"$DEM" bench --case wedge --steps 0 --settle-steps "$SETTLE" --cache-dir "$CACHE" --json --export-liggghts "$WORK" \
  > /dev/null 2> "$WORK/dem-settle.txt"
cp "$HERE/in.wedge" "$WORK/"
KEY=$( (cat "$WORK/wedge.data" "$WORK/walls.stl" "$WORK/gate.stl" "$WORK/in.wedge"; echo "$SETTLE $THREADS") \
  | sha256sum | cut -c1-16)
RESTART="$CACHE/liggghts-wedge-$KEY.restart"
PART=${PART:-both}
if [ "$PART" != dem ] && [ ! -f "$RESTART" ]; then
  ( cd "$WORK" && "${LAUNCH[@]}" -in in.wedge -var settle "$SETTLE" -var steps 0 \
      -var every 2000 -var rfile "$RESTART" -log log.settle -screen screen.settle )
fi
if [ "${SETTLE_ONLY:-0}" = 1 ]; then
  echo "settled beds cached: dem in $CACHE, LIGGGHTS $RESTART"
  exit 0
fi

if [ "$PART" != liggghts ]; then
  echo "load before dem:      $(uptime)"
  /usr/bin/time -f "%U %S %e" -o "$WORK/dem.time" \
    "$DEM" bench --case wedge --threads "$THREADS" --steps "$STEPS" --settle-steps "$SETTLE" --cache-dir "$CACHE" --json \
    > "$WORK/dem.json"
  echo "load after dem:       $(uptime)"
fi
if [ "$PART" = dem ]; then
  cat "$WORK/dem.json"; echo "dem CPU user/sys/wall s: $(cat "$WORK/dem.time")"; exit 0
fi
echo "load before LIGGGHTS: $(uptime)"
( cd "$WORK" && /usr/bin/time -f "%U %S %e" -o lig.time "${LAUNCH[@]}" -in in.wedge -var cached 1 \
    -var rfile "$RESTART" -var settle "$SETTLE" -var steps "$STEPS" -var every "$EVERY" \
    -log log.liggghts -screen screen.liggghts )
echo "load after LIGGGHTS:  $(uptime)"

python3 - "$WORK" "$STEPS" "$THREADS" <<'PY'
import json, math, re, sys
work, steps, threads = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
dem = json.load(open(f"{work}/dem.json"))
log = open(f"{work}/log.liggghts").read().splitlines()
# The last thermo block and the last "Loop time" line belong to the timed discharge run.
loops = [l for l in log if l.startswith("Loop time of")]
loop_s = float(loops[-1].split()[3])
blocks, cur = [], None
for l in log:
    if l.strip().startswith("Step") and "Atoms" in l:
        cur = []
        blocks.append(cur)
        continue
    if cur is not None:
        f = l.split()
        if len(f) == 3 and f[0].isdigit():
            cur.append((int(f[0]), int(f[1])))
        elif l.startswith("Loop time"):
            cur = None
dis = blocks[-1]
dt, m = 8.97e-6, 1160.0 * math.pi / 6 * 3.2e-3 ** 3
# Sphere-steps: atoms present in each thermo interval times its steps (as the dem engine counts).
ss = sum(a[1] * (b[0] - a[0]) for a, b in zip(dis, dis[1:]))
lig_rate_ss = ss / loop_s
half = dis[len(dis) // 2:]
xs = [s * dt for s, _ in half]
ys = [n * m for _, n in half]
mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
slope = sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sum((x - mx) ** 2 for x in xs)
lig = {"spheres": dis[0][1], "steps": steps, "threads": threads,
       "sphere_steps_per_s": lig_rate_ss, "discharge_rate_kg_s": -slope}
print("dem      :", json.dumps(dem))
print("LIGGGHTS :", json.dumps(lig))
print("speed ratio dem/LIGGGHTS (sphere-steps/s, wall clock): %.3f" % (dem["sphere_steps_per_s"] / lig_rate_ss))
# CPU seconds of each whole timed process (includes its start-up: reading the cached bed).
cpu = {}
for name in ("dem", "lig"):
    u, s_, w = (float(x) for x in open(f"{work}/{name}.time").read().split()[-3:])
    cpu[name] = (u + s_, w)
print("CPU s (user+sys) / wall s of the timed processes: dem %.1f / %.1f, LIGGGHTS %.1f / %.1f"
      % (cpu["dem"][0], cpu["dem"][1], cpu["lig"][0], cpu["lig"][1]))
dem_cpu_rate = dem["sphere_steps"] / cpu["dem"][0]
lig_cpu_rate = ss / cpu["lig"][0]
print("sphere-steps per CPU second: dem %.3e, LIGGGHTS %.3e, ratio %.3f"
      % (dem_cpu_rate, lig_cpu_rate, dem_cpu_rate / lig_cpu_rate))
if lig["discharge_rate_kg_s"] > 0:
    print("discharge rate ratio dem/LIGGGHTS: %.3f" % (dem["discharge_rate_kg_s"] / lig["discharge_rate_kg_s"]))
PY
echo "work dir: $WORK"
