#!/usr/bin/env bash
# Alternates two builds of the `dem` binary on the same hopper cases, so that both see the
# same machine load, and prints each run's CPU time (user + system) and the median ratio
# of the old build's time to the new one's per case. A discharge's trajectory is chaotic,
# so two builds whose arithmetic differs in the last bits follow different (equally valid)
# flows: compare several seeds, not one.
#   bench/dem/ab.sh OLD_BIN NEW_BIN [CASES] [SEEDS]
# CASES: space-separated CLASS:BAFFLE_MM (default "C:30 B:28 A:28"); SEEDS default "1 2 3".
# Each run is the cheap case (120 g in the default slice, bin 80 mm wide, 0.3 s of flow
# after the fill and settle), uncached, on one thread.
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
for c in $CASES; do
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
