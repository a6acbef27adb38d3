#!/usr/bin/env bash
# Checks the workspace's module structure: no module dependencies in a circle, in any
# crate, and the bench crate's layers used downward only.
#
#   scripts/check-layers.sh
#
# 1. scripts/module_cycles.py for each crate of the workspace (the msr-hil library and
#    binary, msr-shared, plant-daemon and controller with their binaries, msr-client):
#    a module that names a path into another (a `use`, or a path in its code) depends on
#    it; a circle of such dependencies fails, naming its modules and edges.
# 2. The layers of src/ (lib.rs, "Layers"), bottom to top: recording, analysis, live,
#    machine, tools, reference (the CLI's pages). A `crate::LAYER` path (outside
#    comments) in a layer below LAYER fails, naming the file and line.
#
# Exit 0 when both hold, 1 when one does not.
set -euo pipefail
cd "$(dirname "$0")/.."
status=0

tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

for root in src/lib.rs src/main.rs shared/src/lib.rs plant-daemon/src/lib.rs \
    plant-daemon/src/main.rs controller/src/lib.rs controller/src/main.rs client/src/lib.rs; do
    python3 scripts/module_cycles.py "$root" || status=1
done

layers=(recording analysis live machine tools reference)
for ((i = 0; i < ${#layers[@]}; i++)); do
    for above in "${layers[@]:i+1}"; do
        if grep -rnE "\bcrate::$above\b" "src/${layers[i]}" | grep -vE '^[^:]+:[0-9]+:\s*//' >"$tmp/up"; then
            echo "LAYER: src/${layers[i]} uses the layer above it, $above:" >&2
            cat "$tmp/up" >&2
            status=1
        fi
    done
done
[ "$status" -eq 0 ] && echo "layers: recording < analysis < live < machine < tools < reference, used downward only"
exit "$status"
