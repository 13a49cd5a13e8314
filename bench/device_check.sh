#!/usr/bin/env bash
# The device check of issue 17's GPU goal (bench/device/check.py says what it measures):
# unpacks the bundle built by bench/device/build_bundle.py (the chunk folders carried under
# bench/device/bundle/), then times the cuda acquisition, the GL frames and sample_ray within
# one wall-clock budget, writing device_check.json and device_check.log into $OUT (the device
# tool's folder that comes back; elsewhere bench/results/device).
#
#   bench/device_check.sh [--cpu] [--unpack-only] [--budget SECONDS] [--steps acquire,gl,emitter,light]
#
# The interpreter is $NEARFIELD_DEVICE_PYTHON, else python3: it must be the Python the bundle
# was built for (3.12 on the device machine) with numpy, scipy, click, tqdm, matplotlib,
# Pillow, tifffile and opencv-python-headless.
set -o pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
py="${NEARFIELD_DEVICE_PYTHON:-python3}"
out="${OUT:-$root/bench/results/device}"
mkdir -p "$out" || exit 1
export PYTHONUNBUFFERED=1
"$py" "$root/bench/device/check.py" --out "$out" "$@" 2>&1 | tee -a "$out/device_check.log"
