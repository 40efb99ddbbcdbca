#!/usr/bin/env bash
# Alternates two builds of the `dem` binary on the same hopper cases, so that both see the
# same machine load, and prints each run's CPU time (user + system) and the median
# speed-up of the new build (old time / new time) per case. A discharge's trajectory is
# chaotic, so two builds whose arithmetic differs in the last bits follow different
# (equally valid) flows: compare several seeds, not one.
#   bench/dem/ab.sh OLD_BIN NEW_BIN [CASES] [SEEDS]
# CASES: space-separated CLASS:BAFFLE_MM (default "C:30 B:28 A:28"); SEEDS default "1 2 3".
# Each run is the cheap case (120 g in the default slice, bin 80 mm wide, 0.3 s of flow
# after the fill and settle), uncached, on one thread. The case `wedge` instead times 1,000
# discharge steps of the LIGGGHTS comparison case from its settled bed (cached by the first
# run; 60,000 settling steps) and takes the speed-up as new/old sphere-steps per second,
# once per "seed" (the seed is only a repeat count there: the bed is the same).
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
# The wedge's end-state digests of the two builds go to wedge-digest-{old,new}.txt in the
# temporary directory: equal digests say the builds computed the same states bit for bit.
DIGESTS=$(mktemp -d)
trap 'rm -rf "$DIGESTS"' EXIT
wedge() {
  "$1" bench --case wedge --threads 1 --steps 1000 --settle-steps 60000 --json \
    | python3 -c 'import json,sys; d = json.load(sys.stdin); print(d["sphere_steps_per_s"]); open(sys.argv[1], "w").write(d.get("state_digest", "(none: an older build)"))' "$DIGESTS/wedge-digest-$2.txt"
}
# One loop for both kinds: the speed-up of the new build is old/new of a CPU time, or
# new/old of a rate.
for c in $CASES; do
  if [ "$c" = wedge ]; then
    label="wedge"; unit="sphere-steps/s"; ratio='b / a'
    measure() { wedge "$1" "$3"; }
  else
    cls=${c%%:*}; mm=${c##*:}
    label="$cls $mm mm"; unit="CPU s"; ratio='a / b'
    measure() { run "$1" "$cls" "$mm" "$2"; }
  fi
  ratios=()
  for s in $SEEDS; do
    a=$(measure "$OLD" "$s" old)
    b=$(measure "$NEW" "$s" new)
    r=$(python3 -c "a, b = $a, $b; print('%.3f' % ($ratio))")
    ratios+=("$r")
    same=""
    if [ "$c" = wedge ]; then
      if cmp -s "$DIGESTS/wedge-digest-old.txt" "$DIGESTS/wedge-digest-new.txt"; then
        same="  states: the same bit for bit"
      else
        same="  states: differ"
      fi
    fi
    echo "$label seed $s: old $a  new $b $unit  speed-up $r$same   ($(uptime | sed 's/.*load/load/'))"
  done
  python3 -c "import statistics,sys; print('%s: median speed-up %.3f over %d runs' % (sys.argv[1], statistics.median(map(float, sys.argv[2:])), len(sys.argv) - 2))" "$label" "${ratios[@]}"
done
