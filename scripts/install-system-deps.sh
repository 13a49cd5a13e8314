#!/bin/sh
# Install the Debian/Ubuntu packages nearfield needs, and only those missing.
# Idempotent; called by `make setup`.
#
#   libllvm19            Dr.Jit 1.5's LLVM backend needs libLLVM >= 16 (Debian 12's
#                        default LLVM 15 aborts); skipped when one is already present.
#   python3-venv         `python3 -m venv` needs ensurepip (only if no venv exists yet).
#   libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri
#                        headless OpenGL via EGL + Mesa llvmpipe (moderngl backend='egl').
#   libglx-mesa0 xvfb    windowed viewer / GLX tests under a virtual X server.
#
# As root with apt-get, missing packages are installed (one `apt-get update` first).
# Otherwise the script stops with one line naming exactly what to install.
# Keep the libLLVM name patterns in step with nearfield/backend.py (find_libllvm).
set -eu

PYTHON=${PYTHON:-python3}
VENV=${VENV:-.venv}
MIN_LLVM=16

# Version-major of a libLLVM file name, or nothing: libLLVM-19.so, libLLVM-17.so.1,
# libLLVM-14.0.6.so.1, libLLVM.so.19.1
llvm_major() {
    printf '%s\n' "${1##*/}" | sed -n -E \
        -e 's/^libLLVM-([0-9]+)([.][0-9]+)*(git|rc[0-9]*)?[.]so([.][0-9]+)*$/\1/p' \
        -e 's/^libLLVM[.]so[.]([0-9]+)([.][0-9]+)*(git|rc[0-9]*)?$/\1/p'
}

have_libllvm() {
    if [ -n "${DRJIT_LIBLLVM_PATH:-}" ] && [ -f "$DRJIT_LIBLLVM_PATH" ]; then
        return 0
    fi
    ldc=$(command -v ldconfig 2>/dev/null || true)
    [ -n "$ldc" ] || { [ -x /sbin/ldconfig ] && ldc=/sbin/ldconfig; } || true
    from_ldconfig=""
    if [ -n "$ldc" ]; then
        from_ldconfig=$("$ldc" -p 2>/dev/null | sed -n 's/^.*libLLVM.* => //p' || true)
    fi
    for f in /usr/lib/x86_64-linux-gnu/libLLVM* /usr/lib/aarch64-linux-gnu/libLLVM* \
             /usr/lib/llvm-*/lib/libLLVM* /usr/lib64/libLLVM* /usr/local/lib/libLLVM* \
             $from_ldconfig; do
        [ -f "$f" ] || continue
        v=$(llvm_major "$f")
        if [ -n "$v" ] && [ "$v" -ge "$MIN_LLVM" ]; then
            return 0
        fi
    done
    return 1
}

if ! command -v dpkg >/dev/null 2>&1; then
    # Not a Debian-like system: we cannot check packages; say what is needed and go on.
    if ! have_libllvm; then
        echo "note: no libLLVM >= $MIN_LLVM found; install LLVM >= $MIN_LLVM's shared library (or set DRJIT_LIBLLVM_PATH) for the fast llvm_ad_* variants" >&2
    fi
    exit 0
fi

installed() {
    dpkg -s "$1" 2>/dev/null | grep -q '^Status: install ok installed'
}

missing=""
for pkg in libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri libglx-mesa0 xvfb; do
    installed "$pkg" || missing="$missing $pkg"
done
if ! have_libllvm; then
    missing="$missing libllvm19"
fi
if [ ! -x "$VENV/bin/python" ] && ! "$PYTHON" -c 'import ensurepip' >/dev/null 2>&1; then
    installed python3-venv || missing="$missing python3-venv"
fi

[ -n "$missing" ] || exit 0
missing=${missing# }

if [ "$(id -u)" -ne 0 ] || ! command -v apt-get >/dev/null 2>&1; then
    echo "error: missing system packages; run as root: apt-get update && apt-get install -y --no-install-recommends $missing" >&2
    exit 1
fi

echo "installing system packages: $missing"
export DEBIAN_FRONTEND=noninteractive
apt-get update
# shellcheck disable=SC2086  # word splitting of the package list is intended
apt-get install -y --no-install-recommends $missing
