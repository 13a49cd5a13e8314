#!/bin/sh
# Regenerate every committed synthetic dataset from its preset's "ci" variant (run from the
# repository root):
#   sh datasets_synthetic/regenerate.sh           replace the committed folders
#   sh datasets_synthetic/regenerate.sh --check   regenerate into a temporary folder and compare
#                                                 with the committed ones (compare.py: byte-exact
#                                                 on the machine that made them, within 1e-5 of
#                                                 each image's peak on another CPU)
set -eu
cd "$(dirname "$0")/.."
NF="${NEARFIELD:-.venv/bin/nearfield}"
PY="${PYTHON:-.venv/bin/python}"
check=0
[ "${1:-}" = "--check" ] && check=1
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
status=0
for preset in slide_projector_A slide_projector_B flashlight_A led_cluster_B lambertian_disk_A lambertian_disk_B goniometric_A; do
    out="datasets_synthetic/$preset"
    "$NF" simulate-acquire "configs/$preset.ci.toml" -o "$work/$preset" >/dev/null
    if [ "$check" = 1 ]; then
        "$PY" datasets_synthetic/compare.py "$out" "$work/$preset" || status=1
    else
        rm -rf "$out"
        mv "$work/$preset" "$out"
    fi
done
[ "$check" = 1 ] || du -sh datasets_synthetic
exit $status
