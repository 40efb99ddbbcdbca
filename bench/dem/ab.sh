#!/usr/bin/env bash
# Alternates two builds of the `dem` binary on the same hopper cases, so that both see the
# same machine load, and prints each run's CPU time (user + system) and the median ratio
# of the old build's time to the new one's per case. A discharge's trajectory is chaotic,
# so two builds whose arithmetic differs in the last bits follow different (equally valid)
# flows: compare several seeds, not one.
#   bench/dem/ab.sh OLD_BIN NEW_BIN [CASES] [SEEDS]
# CASES: space-separated CLASS:BAFFLE_MM (default "C:30 B:28 A:28"); SEEDS default "1 2 3".
# Each run is the cheap case (120 g in the default slice, bin 80 mm wide, 0.3 s of flow
# after the fill and settle), uncached, on one thread. The case `wedge` instead times 1,000
# discharge steps of the LIGGGHTS comparison case from its settled bed (cached by the first
# run; 60,000 settling steps) and compares sphere-steps per second, new/old, once per
# "seed" (the seed is only a repeat count there: the bed is the same).
set -euo pipefail
OLD=$1
NEW=$2
CASES=${3:-"C:30 B:28 A:28"}
SEEDS=${4:-"1 2 3"}
run() {
  /usr/bin/time -f "%U %S" "$1" discharge --class "$2" --baffle-mm "$3" --seed "$4" \
    --fill-g 120 --width-mm 80 --max-flow-s 0.3 --no-cache --progress-s 0 2>&1 >/dev/null \
    | tail -1 | awk '{print $1 + $2}'
}
wedge() {
  "$1" bench --case wedge --threads 1 --steps 1000 --settle-steps 60000 --json \
    | python3 -c 'import json,sys; print(json.load(sys.stdin)["sphere_steps_per_s"])'
}
for c in $CASES; do
  if [ "$c" = wedge ]; then
    ratios=()
    for s in $SEEDS; do
      a=$(wedge "$OLD")
      b=$(wedge "$NEW")
      r=$(python3 -c "print('%.3f' % ($b / $a))")
      ratios+=("$r")
      echo "wedge run $s: old $a  new $b sphere-steps/s  new/old $r   ($(uptime | sed 's/.*load/load/'))"
    done
    python3 -c "import statistics,sys; print('wedge: median new/old %.3f over %d runs' % (statistics.median(map(float, sys.argv[1:])), len(sys.argv) - 1))" "${ratios[@]}"
    continue
  fi
  cls=${c%%:*}
  mm=${c##*:}
  ratios=()
  for s in $SEEDS; do
    a=$(run "$OLD" "$cls" "$mm" "$s")
    b=$(run "$NEW" "$cls" "$mm" "$s")
    r=$(python3 -c "print('%.3f' % ($a / $b))")
    ratios+=("$r")
    echo "$cls $mm mm seed $s: old $a s  new $b s  old/new $r   ($(uptime | sed 's/.*load/load/'))"
  done
  python3 -c "import statistics,sys; print('%s %s mm: median old/new %.3f over %d seeds' % (sys.argv[1], sys.argv[2], statistics.median(map(float, sys.argv[3:])), len(sys.argv) - 3))" "$cls" "$mm" "${ratios[@]}"
done
