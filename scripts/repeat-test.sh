#!/usr/bin/env bash
# Runs one integration test N times in a row, optionally beside K busy loops, and counts
# how often it passed; the output of every failure goes to a log.
#
#   scripts/repeat-test.sh TARGET TEST [N] [K]
#
# TARGET is the test binary (`it` for the bench's integration tests, tests/it/; a crate's
# own, e.g. `no_alloc` for plant-daemon/tests/no_alloc.rs), TEST the exact test name with
# its module path (`live::tools::...` for tests/it/live/tools.rs), N the runs (default
# 100), K busy loops (`sh -c 'while :; do :; done'`, default 0) kept running for the whole
# time. Example, the realtime replay test 400 times beside two busy loops:
#
#   scripts/repeat-test.sh it live::tools::live_tuning_works_in_realtime_and_the_run_replays_exactly 400 2
#
# It builds the tests first (cargo test --release --no-run), then runs the test binary
# directly, one test at a time. Prints one line per run and a total; the failures' output
# is in target/repeat-TEST.log. Exit 0 only if every run passed.
set -euo pipefail
cd "$(dirname "$0")/.."
target=${1:?usage: scripts/repeat-test.sh TARGET TEST [N] [K]}
test=${2:?usage: scripts/repeat-test.sh TARGET TEST [N] [K]}
n=${3:-100}
k=${4:-0}

bin=$(cargo test --release --workspace --no-run --message-format=json 2>/dev/null |
    python3 -c '
import json, sys
want = sys.argv[1]
for line in sys.stdin:
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m.get("executable") and m["target"]["name"] == want and "test" in m["target"]["kind"]:
        print(m["executable"])
' "$target" | tail -1)
if [ -z "$bin" ]; then
    echo "no test binary named $target (cargo test --release --workspace --no-run)" >&2
    exit 2
fi

loops=()
cleanup() {
    for p in "${loops[@]}"; do kill "$p" 2>/dev/null || true; done
}
trap cleanup EXIT INT TERM
for _ in $(seq 1 "$k"); do
    sh -c 'while :; do :; done' &
    loops+=($!)
done

log=target/repeat-${test//::/-}.log
: >"$log"
pass=0
fail=0
for i in $(seq 1 "$n"); do
    if out=$("$bin" --exact "$test" --test-threads 1 2>&1) && grep -q "1 passed" <<<"$out"; then
        pass=$((pass + 1))
        echo "run $i: ok (load $(cut -d' ' -f1 /proc/loadavg))"
    else
        fail=$((fail + 1))
        echo "run $i: FAILED (load $(cut -d' ' -f1 /proc/loadavg))"
        { echo "=== run $i, $(date -u +%FT%TZ), load $(cut -d' ' -f1 /proc/loadavg)"; echo "$out"; } >>"$log"
    fi
done
where=""
[ "$fail" -eq 0 ] || where="; failures in $log"
echo "$test: $pass of $n passed, $fail failed, beside $k busy loop(s)$where"
[ "$fail" -eq 0 ]
