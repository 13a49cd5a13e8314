"""Tests for nearfield.backend: libLLVM discovery, variant selection, GL probe, report."""
from __future__ import annotations

import os
import platform
import re
import subprocess
import sys
from pathlib import Path

import pytest

from nearfield import backend
from nearfield.errors import BackendError


# --------------------------------------------------------------------------- #
# libLLVM version parsing and discovery
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize(
    ("name", "version"),
    [
        ("libLLVM.so.19.1", (19, 1)),
        ("libLLVM.so.18.1.8", (18, 1, 8)),
        ("libLLVM-19.so", (19,)),
        ("libLLVM-17.so.1", (17,)),
        ("libLLVM-14.0.6.so.1", (14, 0, 6)),
        ("libLLVM-15.so", (15,)),
        ("libLLVM-17git.so", (17,)),
        ("/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1", (19, 1)),
        ("libLLVM.so", None),
        ("libLLVMCore.a", None),
        ("libLLVMX86CodeGen.so.19", None),
        ("libLLVM-19.a", None),
        ("liblldb-19.so", None),
    ],
)
def test_parse_llvm_version(name: str, version: tuple[int, ...] | None) -> None:
    assert backend.parse_llvm_version(name) == version


def test_version_from_llvm_dir(tmp_path: Path) -> None:
    lib = tmp_path / "llvm-18" / "lib"
    lib.mkdir(parents=True)
    (lib / "libLLVM.so").write_bytes(b"")
    assert backend._version_of(lib / "libLLVM.so") == (18,)


def test_find_libllvm_finds_a_recent_one_here(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(backend.ENV_LIBLLVM, raising=False)
    path = backend.find_libllvm()
    assert path is not None, "no libLLVM >= 16 on this machine (make setup installs libllvm19)"
    assert path.is_file()
    version = backend._version_of(path)
    assert version is not None and version[0] >= 16


def test_find_libllvm_respects_min_version(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(backend.ENV_LIBLLVM, raising=False)
    assert backend.find_libllvm(min_version=10_000) is None


def _fake_elf(path: Path) -> Path:
    """Write a file whose ELF header claims this machine's architecture."""
    machine = backend._ELF_MACHINES.get(platform.machine().lower(), 0)
    header = b"\x7fELF" + bytes([2, 1, 1]) + bytes(9) + (3).to_bytes(2, "little")
    path.write_bytes(header + machine.to_bytes(2, "little") + bytes(44))
    return path


def test_find_libllvm_picks_the_highest(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(backend.ENV_LIBLLVM, raising=False)
    names = ["libLLVM-15.so.1", "libLLVM-17.so.1", "libLLVM.so.19.1", "libLLVM.so.18.1"]
    files = [_fake_elf(tmp_path / n) for n in names]
    link = tmp_path / "libLLVM-19.so"
    link.symlink_to("libLLVM.so.19.1")
    (tmp_path / "libLLVM.so.21.1").write_bytes(b"not an ELF file")  # ignored: not loadable
    monkeypatch.setattr(backend, "_candidate_paths",
                        lambda **kw: [*files, link, tmp_path / "libLLVM.so.21.1"])
    asked = []
    monkeypatch.setattr(backend, "_ldconfig_candidates", lambda: asked.append(1) or [])
    assert backend.find_libllvm() == (tmp_path / "libLLVM.so.19.1").resolve()
    assert not asked                      # the folders had one: no ldconfig subprocess
    assert backend.find_libllvm(min_version=20) is None
    assert asked == [1]                   # nothing suitable in the folders: ldconfig asked


def test_find_libllvm_falls_back_to_ldconfig(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    lib = _fake_elf(tmp_path / "libLLVM.so.18.1")
    monkeypatch.delenv(backend.ENV_LIBLLVM, raising=False)
    monkeypatch.setattr(backend, "_candidate_paths", lambda **kw: [])
    monkeypatch.setattr(backend, "_ldconfig_candidates", lambda: [lib])
    assert backend.find_libllvm() == lib.resolve()


def test_find_libllvm_keeps_existing_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    chosen = tmp_path / "libLLVM-custom.so"
    chosen.write_bytes(b"")
    monkeypatch.setenv(backend.ENV_LIBLLVM, str(chosen))
    assert backend.find_libllvm() == chosen


def test_find_libllvm_ignores_stale_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(backend.ENV_LIBLLVM, str(tmp_path / "missing.so"))
    path = backend.find_libllvm()
    assert path is not None and path != tmp_path / "missing.so"


def test_configure_llvm_returns_the_path_in_effect() -> None:
    first = backend.configure_llvm()
    assert first is not None
    assert backend.configure_llvm() == first
    assert os.environ[backend.ENV_LIBLLVM] == str(first)


def _fresh_python(code: str) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter (nothing imported yet); fails on a non-zero exit."""
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                          check=True)


def test_importing_backend_is_lazy() -> None:
    code = (
        "import sys, nearfield\n"
        "before = set(sys.modules)\n"
        "import nearfield.backend\n"
        "heavy = {'mitsuba', 'drjit', 'moderngl', 'numpy', 'cv2', 'OpenImageIO'}\n"
        "print(sorted(heavy & (set(sys.modules) - before)))\n"
    )
    out = _fresh_python(code)
    assert out.stdout.strip() == "[]"


def test_configure_llvm_before_drjit_in_fresh_process() -> None:
    code = (
        "import os, sys\n"
        "os.environ.pop('DRJIT_LIBLLVM_PATH', None)\n"
        "from nearfield import backend\n"
        "p = backend.configure_llvm()\n"
        "import drjit as dr\n"
        "print(p, os.environ.get('DRJIT_LIBLLVM_PATH'), dr.detail.llvm_version()[0])\n"
    )
    out = _fresh_python(code)
    path, env, major = out.stdout.split()
    assert path == env
    assert int(major) >= 16


# --------------------------------------------------------------------------- #
# Mitsuba variants
# --------------------------------------------------------------------------- #


@pytest.fixture
def no_variant_env(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(backend.ENV_VARIANT, raising=False)


@pytest.mark.usefixtures("no_variant_env")
def test_select_variant_auto_is_llvm_here() -> None:
    if backend.cuda_available():
        pytest.skip("CUDA present: auto-selection prefers cuda_ad_rgb")
    assert backend.select_variant() == "llvm_ad_rgb"
    assert backend.select_variant(spectral=True) == "llvm_ad_spectral"
    assert backend.select_variant("auto") == "llvm_ad_rgb"


@pytest.mark.usefixtures("no_variant_env")
def test_select_variant_validates_requested() -> None:
    assert backend.select_variant("scalar_rgb") == "scalar_rgb"
    with pytest.raises(BackendError, match="llvm_ad_bogus") as info:
        backend.select_variant("llvm_ad_bogus")
    message = str(info.value)
    assert "\n" not in message
    assert "llvm_ad_rgb" in message  # lists the available ones


@pytest.mark.usefixtures("no_variant_env")
def test_select_variant_refuses_cuda_without_gpu() -> None:
    if backend.cuda_available():
        pytest.skip("CUDA present")
    with pytest.raises(BackendError, match="cuda_ad_rgb.*CUDA"):
        backend.select_variant("cuda_ad_rgb")


def test_select_variant_env_override(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(backend.ENV_VARIANT, "scalar_spectral")
    assert backend.select_variant() == "scalar_spectral"
    assert backend.select_variant("llvm_ad_rgb") == "llvm_ad_rgb"  # explicit request wins
    monkeypatch.setenv(backend.ENV_VARIANT, "auto")
    assert backend.select_variant() in ("llvm_ad_rgb", "cuda_ad_rgb")
    monkeypatch.setenv(backend.ENV_VARIANT, "nonsense_rgb")
    with pytest.raises(BackendError, match="nonsense_rgb.*NEARFIELD_VARIANT"):
        backend.select_variant()


@pytest.mark.usefixtures("no_variant_env")
def test_select_variant_scalar_fallback_warns(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(backend, "cuda_available", lambda: False)
    monkeypatch.setattr(backend, "llvm_available", lambda: False)
    with pytest.warns(backend.SlowBackendWarning, match="scalar_rgb"):
        assert backend.select_variant() == "scalar_rgb"
    with pytest.warns(backend.SlowBackendWarning, match="scalar_spectral"):
        assert backend.select_variant(spectral=True) == "scalar_spectral"
    with pytest.raises(BackendError, match="llvm_ad_rgb"):
        backend.select_variant("llvm_ad_rgb")


@pytest.mark.usefixtures("no_variant_env")
def test_select_variant_prefers_cuda(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(backend, "cuda_available", lambda: True)
    assert backend.select_variant() == "cuda_ad_rgb"


@pytest.mark.usefixtures("no_variant_env")
def test_import_mitsuba_gives_a_working_variant() -> None:
    mi = backend.import_mitsuba()
    previous = mi.variant()
    assert previous in ("llvm_ad_rgb", "cuda_ad_rgb")
    assert list(mi.Float([1, 2]) * 2) == [2.0, 4.0]
    try:
        assert backend.import_mitsuba("scalar_rgb").variant() == "scalar_rgb"
        assert backend.import_mitsuba() is mi  # keeps the variant already set
        assert mi.variant() == "scalar_rgb"
        assert backend.import_mitsuba(previous).variant() == previous
        assert list(mi.Float([1, 2]) * 2) == [2.0, 4.0]
    finally:
        mi.set_variant(previous)


# --------------------------------------------------------------------------- #
# GL and the system report
# --------------------------------------------------------------------------- #


@pytest.mark.gl(require=330, egl=False)
def test_gl_renderer_info() -> None:
    info = backend.gl_renderer_info(timeout_s=30)
    assert info is not None and info["error"] is None, info
    assert info["renderer"]
    assert info["version"] and info["vendor"] is not None
    assert info["version_code"] >= 330


def test_gl_renderer_info_reports_timeout(monkeypatch: pytest.MonkeyPatch) -> None:
    import threading

    gate = threading.Event()

    def hang() -> dict:
        gate.wait(5)
        return {}

    monkeypatch.setattr(backend, "_probe_gl", hang)
    try:
        info = backend.gl_renderer_info(timeout_s=0.05)
    finally:
        gate.set()
    assert info is not None and info["renderer"] is None
    assert "did not finish" in info["error"]


EXPECTED_KEYS = {
    "python", "platform", "numpy", "mitsuba", "drjit", "moderngl", "OpenImageIO", "cv2",
    "libllvm", "libllvm_env", "llvm_version", "variant", "variants", "cuda", "llvm", "gl",
}


@pytest.mark.usefixtures("no_variant_env")
def test_system_info_and_format() -> None:
    info = backend.system_info()
    assert EXPECTED_KEYS <= set(info)
    assert isinstance(info["cuda"], bool) and isinstance(info["llvm"], bool)
    assert info["llvm"] is True
    assert info["variant"] == backend.select_variant()
    assert "llvm_ad_rgb" in info["variants"]
    assert info["mitsuba"] == "3.9.1"
    text = backend.format_system_info(info)
    lines = text.splitlines()
    assert len(lines) >= len(EXPECTED_KEYS)
    assert all(": " in line for line in lines)
    value_columns = {re.match(r"^\S+:\s+", line).end() for line in lines}
    assert len(value_columns) == 1  # aligned
    assert any(line.startswith("variant:") for line in lines)


def test_format_system_info_small() -> None:
    text = backend.format_system_info(
        {"a": 1, "long_key": None, "flag": True, "gl": {"renderer": "x"}, "variant_error": None}
    )
    assert text.splitlines() == [
        "a:           1",
        "long_key:    -",
        "flag:        yes",
        "gl.renderer: x",
    ]


_MMAPPED_BYTES = """
import ctypes, sys
import numpy as np
import nearfield.backend as backend


class MallInfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks",
                 "fordblks", "keepcost")]


libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype = MallInfo2
tuned = sys.argv[1] == "tuned" and backend.tune_allocator()
before = libc.mallinfo2().hblkhd
a = np.ones(4 << 20, np.uint8)                  # 4 MiB: above glibc's starting mmap threshold
print(tuned, libc.mallinfo2().hblkhd - before)
"""


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc only")
def test_tuned_allocator_serves_temporaries_of_a_few_mb_from_the_heap():
    """A fresh process gives a 4 MiB array pages of their own (glibc's mmap threshold starts at
    128 KiB); after :func:`tune_allocator` the heap serves it, so freeing it keeps the pages
    for the next temporary."""
    out = {}
    for mode in ("default", "tuned"):
        done = subprocess.run([sys.executable, "-c", _MMAPPED_BYTES, mode], capture_output=True, text=True,
                              timeout=120, check=True)
        tuned, mmapped = done.stdout.split()
        out[mode] = (tuned == "True", int(mmapped))
    assert out["default"] == (False, out["default"][1]) and out["default"][1] >= 4 << 20
    assert out["tuned"] == (True, 0)


def test_tune_allocator_does_nothing_without_glibc(monkeypatch):
    monkeypatch.setattr(backend.platform, "libc_ver", lambda *a, **k: ("", ""))
    assert backend.tune_allocator() is False
    monkeypatch.setattr(backend.platform, "system", lambda: "Darwin")
    assert backend.tune_allocator() is False
