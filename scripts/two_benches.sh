#!/usr/bin/env bash
# Bench A (realtime, 20 s) while bench B starts and stops beside it 5 times; prints A's
# worst plant lateness, its held reads and the controller's worst wake lateness.
set -u
BIN=${BIN:-target/release/msr-hil}
OUT=${OUT:-/tmp/two}
rm -rf "$OUT"; mkdir -p "$OUT"
$BIN run --instance benchA --duration 20 --out "$OUT/A" --quiet > "$OUT/A.log" 2>&1 &
A=$!
sleep 3
for i in 1 2 3 4 5; do
  $BIN run --instance benchB --duration 1.5 --out "$OUT/B$i" --quiet > "$OUT/B$i.log" 2>&1
  sleep 1
done
wait $A
echo "A exit $?"
grep -o "p99 latency.*" "$OUT/A.log" | head -1
python3 - "$OUT/A/summary.json" <<'PY'
import json,sys
s=json.load(open(sys.argv[1]))
print("safe_stop", s.get("safe_stop"), "timing", s.get("timing"))
PY
grep -h "worst lateness" "$OUT/A/plant-daemon.log" | head -2
