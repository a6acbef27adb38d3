#!/usr/bin/env bash
# Checks the workspace's module structure: no module dependencies in a circle, in any
# crate, and the bench crate's layers used downward only.
#
#   scripts/check-layers.sh
#
# 1. `cargo modules dependencies --acyclic` (cargo-modules, from crates.io; CARGO_MODULES
#    names its binary, default `cargo-modules` on PATH) for each crate of the workspace:
#    the msr-hil library and binary, msr-shared, plant-daemon (library and binary),
#    controller (library and binary), msr-client. It fails naming the first circle it
#    finds, drawn.
# 2. The layers of src/ (lib.rs, "Layers"), bottom to top: recording, analysis, live,
#    machine, tools, reference (the CLI's pages). A `crate::LAYER` path in a layer below LAYER (outside comments)
#    fails, naming the file and line.
#
# Exit 0 when both hold, 1 when one does not.
set -euo pipefail
cd "$(dirname "$0")/.."
cmod=${CARGO_MODULES:-cargo-modules}
status=0

check() {
    local what=$1
    shift
    if "$cmod" dependencies "$@" --acyclic --layout none >/dev/null 2>"$tmp/err"; then
        echo "no circle: $what"
    else
        echo "CIRCLE in $what:" >&2
        cat "$tmp/err" >&2
        status=1
    fi
}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

check "msr-hil (library)" -p msr-hil --lib
check "msr-hil (binary)" -p msr-hil --bin msr-hil
check "msr-shared" -p msr-shared --lib
check "plant-daemon (library)" -p plant-daemon --lib
check "plant-daemon (binary)" -p plant-daemon --bin plant-daemon
check "controller (library)" -p controller --lib
check "controller (binary)" -p controller --bin controller
check "msr-client" -p msr-client --lib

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
