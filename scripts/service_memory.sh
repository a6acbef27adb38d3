#!/usr/bin/env bash
# Memory a realtime bench's processes hold: RSS and locked memory of msr-hil, plant-daemon
# and controller 4 s into a 8 s run, and the size of the iceoryx2 shared-memory files it
# created (run it with no other bench of this user on the box: the files are per user).
# Usage: scripts/service_memory.sh [path/to/msr-hil]
set -euo pipefail
bin=${1:-target/release/msr-hil}
inst=memprobe$$
out=$(mktemp -d)
"$bin" run --instance "$inst" --duration 8 --out "$out/run" >"$out/log" 2>&1 &
bench=$!
sleep 4
for p in $(pgrep -f -- "--instance $inst"); do
    printf '%-13s RSS %7s kB  locked %7s kB\n' "$(cat /proc/$p/comm)" \
        "$(awk '/VmRSS/{print $2}' /proc/$p/status)" "$(awk '/VmLck/{print $2}' /proc/$p/status)"
done
prefix="iox2_msr$(id -u)_"
total=$(find /dev/shm -maxdepth 1 -name "${prefix}*" -printf '%s\n' | awk '{s+=$1} END {printf "%.1f", s/1048576}')
echo "iceoryx2 shared memory (${prefix}*): ${total} MiB"
wait "$bench" || true
rm -rf "$out"
