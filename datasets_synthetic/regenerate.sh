#!/bin/sh
# Regenerate every committed synthetic dataset from its preset's "ci" variant, exactly:
# the same seed gives byte-identical files (run from the repository root: sh datasets_synthetic/regenerate.sh).
set -eu
cd "$(dirname "$0")/.."
NF="${NEARFIELD:-.venv/bin/nearfield}"
for preset in slide_projector_A slide_projector_B flashlight_A led_cluster_B lambertian_disk_A lambertian_disk_B goniometric_A; do
    out="datasets_synthetic/$preset"
    rm -rf "$out"
    "$NF" simulate-acquire "configs/$preset.ci.toml" -o "$out"
done
du -sh datasets_synthetic
