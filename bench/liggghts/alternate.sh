#!/usr/bin/env bash
# Short alternating runs of both codes from their cached settled beds (made by run.sh), so
# that both see the same machine load: dem, LIGGGHTS, dem, LIGGGHTS, ... each timing STEPS
# discharge steps on one thread. Prints each figure, the load average, and the median ratio.
#   bench/liggghts/alternate.sh [STEPS] [PAIRS] [SETTLE]
# Needs WORK from a run.sh run (wedge.data, walls, in.wedge) with the same SETTLE.
set -euo pipefail
STEPS=${1:-1000}
PAIRS=${2:-3}
SETTLE=${3:-60000}
HERE=$(cd "$(dirname "$0")" && pwd)
ROOT=$(cd "$HERE/../.." && pwd)
: "${WORK:?set WORK to a run.sh work directory}"
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-$ROOT/target}
CACHE=${CACHE:-$CARGO_TARGET_DIR/dem-cache}
DEM="$CARGO_TARGET_DIR/release/dem"
KEY=$( (cat "$WORK/wedge.data" "$WORK/walls.stl" "$WORK/gate.stl" "$WORK/in.wedge"; echo "$SETTLE 1") \
  | sha256sum | cut -c1-16)
RESTART="$CACHE/liggghts-wedge-$KEY.restart"
[ -f "$RESTART" ] || { echo "no LIGGGHTS restart $RESTART: run run.sh first" >&2; exit 1; }
EVERY=$(( STEPS / 20 > 0 ? STEPS / 20 : 1 ))
ratios=()
for k in $(seq "$PAIRS"); do
  d=$("$DEM" bench --case wedge --threads 1 --steps "$STEPS" --settle-steps "$SETTLE" --cache-dir "$CACHE" --json \
      | python3 -c 'import json,sys; print(json.load(sys.stdin)["sphere_steps_per_s"])')
  ( cd "$WORK" && liggghts -in in.wedge -var cached 1 -var rfile "$RESTART" -var settle "$SETTLE" \
      -var steps "$STEPS" -var every "$EVERY" -log log.alt -screen screen.alt )
  l=$(python3 - "$WORK/log.alt" <<'PY'
import sys
log = open(sys.argv[1]).read().splitlines()
loop = [l for l in log if l.startswith("Loop time of")][-1]
secs = float(loop.split()[3])
rows, cur = [], False
for l in log:
    if l.strip().startswith("Step") and "Atoms" in l:
        rows, cur = [], True
        continue
    f = l.split()
    if cur and len(f) == 3 and f[0].isdigit():
        rows.append((int(f[0]), int(f[1])))
    elif l.startswith("Loop time"):
        cur = False
print(sum(a[1] * (b[0] - a[0]) for a, b in zip(rows, rows[1:])) / secs)
PY
)
  r=$(python3 -c "print($d / $l)")
  ratios+=("$r")
  echo "pair $k: dem $d  LIGGGHTS $l  ratio $r   ($(uptime | sed 's/.*load/load/'))"
done
python3 -c "import statistics,sys; print('median ratio dem/LIGGGHTS: %.3f' % statistics.median(map(float, sys.argv[1:])))" "${ratios[@]}"
