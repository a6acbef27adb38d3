#!/usr/bin/env bash
# Healthy realtime runs under overload: ROUNDS rounds of 4 benches at once (--no-rt, 1.5 s
# of the paper scenario each) on this box; prints how many stopped on a sensor-mismatch
# (a false stop: no fault is injected). Usage: scripts/parallel_benches.sh [msr-hil] [ROUNDS]
set -uo pipefail
bin=${1:-target/release/msr-hil}
rounds=${2:-3}
dir=$(mktemp -d)
n=0
mm=0
for r in $(seq "$rounds"); do
    for k in 1 2 3 4; do
        "$bin" run --no-rt --quiet --duration 1.5 --instance "par$$-$r-$k" \
            --out "$dir/$r-$k" >"$dir/$r-$k.log" 2>&1 &
    done
    wait
    for k in 1 2 3 4; do
        n=$((n + 1))
        if grep -q "sensor-mismatch" "$dir/$r-$k.log"; then mm=$((mm + 1)); fi
    done
done
echo "$mm of $n healthy runs stopped on sensor-mismatch"
rm -rf "$dir"
