#!/bin/bash
# The README's main-job series (issue 8.5): `make trials` N times in this checkout, beside an optional
# load, one line per run: exit code, wall time, the host's steal over the run (/proc/stat), every
# attempt's status, and the INVALID / FAIL reasons.  Logs in /tmp/series-LABEL-I.log.
#
#   bench/trials_series.sh LABEL N none|light|busy
#     light: a process waking every 5 ms; busy: two busy-loop processes
set -u
label=$1; n=$2; load=$3
cd "$(dirname "$0")/.."
out=/tmp/series-$label.txt; : > "$out"
pids=()
case $load in
  light) python3 -c $'import time\nwhile True: time.sleep(0.005)' & pids+=($!);;
  busy)  for _ in 1 2; do python3 -c 'while True: pass' & pids+=($!); done;;
  none)  ;;
  *) echo "load must be none, light or busy" >&2; exit 2;;
esac
trap 'kill "${pids[@]}" 2>/dev/null' EXIT
steal_ms() { awk '/^cpu /{print $9 * 10}' /proc/stat; }     # USER_HZ ticks of all CPUs -> ms
for i in $(seq 1 "$n"); do
  log=/tmp/series-$label-$i.log
  s0=$(steal_ms); t0=$(date +%s.%N)
  make trials > "$log" 2>&1; rc=$?
  t1=$(date +%s.%N); s1=$(steal_ms)
  attempts=$(grep -oE "trial [ABC] \(attempt [0-9]\): [A-Z]+" "$log" | sed 's/trial //; s/(attempt //; s/)//' | tr '\n' ' ')
  why=$(grep -oE "\(attempt [0-9]\): (INVALID|FAIL) — .{0,160}" "$log" | tr '\n' ';')
  printf '%s run %d exit %d wall %.1f s steal %d ms | %s| %s\n' "$(date +%H:%M)" "$i" "$rc" \
    "$(echo "$t1 - $t0" | bc)" "$((s1 - s0))" "$attempts" "$why" | tee -a "$out"
done
