"""Compute and graphics backend selection, in one place.

Everything that decides *how* nearfield computes lives here:

* which libLLVM Dr.Jit's LLVM backend loads (:func:`find_libllvm`,
  :func:`configure_llvm`). Dr.Jit 1.5 fails on LLVM 15, Debian 12's default
  ("Cannot select ... fminimum", the process aborts), so we point
  ``DRJIT_LIBLLVM_PATH`` at a libLLVM >= 16 (Debian's ``libllvm19``) before
  Dr.Jit is first imported. Users never have to export anything;
* which Mitsuba variant runs (:func:`select_variant`, :func:`import_mitsuba`):
  an explicit request, else the ``NEARFIELD_VARIANT`` environment variable,
  else ``cuda_ad_*`` when Dr.Jit has a usable CUDA backend, else ``llvm_ad_*``,
  else ``scalar_*`` with a :class:`SlowBackendWarning` (scalar variants are
  40-300x slower: a last resort);
* which OpenGL implementation a headless context gets (:func:`gl_renderer_info`);
* how glibc's allocator keeps freed memory for the host side of long runs
  (:func:`tune_allocator`, called by the CLI and by cluster workers);
* a report of all of it for ``nearfield info`` and bug reports
  (:func:`system_info`, :func:`format_system_info`).

Environment variables read here:

``NEARFIELD_VARIANT``
    Mitsuba variant to use when the caller does not request one (for instance
    ``llvm_ad_rgb`` or ``scalar_rgb``); ``auto`` or empty means automatic
    selection. An explicit ``requested`` argument (config file, command line)
    takes precedence over it.
``DRJIT_LIBLLVM_PATH``
    Dr.Jit's own variable. Kept when it names an existing file; otherwise set
    by :func:`configure_llvm` to the newest libLLVM >= 16 found.

Importing this module imports only the standard library (and
:mod:`nearfield.errors`); mitsuba, drjit and moderngl are imported lazily inside
the functions that need them, so the CLI starts fast. Library code here never
prints or exits: it raises :class:`~nearfield.errors.BackendError` with a
one-line message, or warns.
"""
from __future__ import annotations

import glob
import os
import platform
import re
import shutil
import subprocess
import sys
import threading
import warnings
from pathlib import Path
from typing import Any, Callable

from .errors import BackendError

__all__ = [
    "SlowBackendWarning",
    "find_libllvm",
    "parse_llvm_version",
    "configure_llvm",
    "available_variants",
    "cuda_available",
    "llvm_available",
    "select_variant",
    "import_mitsuba",
    "on_variant",
    "gl_renderer_info",
    "system_info",
    "format_system_info",
]

ENV_VARIANT = "NEARFIELD_VARIANT"
ENV_LIBLLVM = "DRJIT_LIBLLVM_PATH"

#: Oldest LLVM that Dr.Jit 1.5's LLVM backend works with.
MIN_LLVM_VERSION = 16


class SlowBackendWarning(UserWarning):
    """Only a ``scalar_*`` Mitsuba variant is usable: correct, but 40-300x slower."""


# --------------------------------------------------------------------------- #
# libLLVM discovery
# --------------------------------------------------------------------------- #

# libLLVM-19.so, libLLVM-17.so.1, libLLVM-14.0.6.so.1, libLLVM-17git.so
_RE_DASH = re.compile(r"^libLLVM-(\d+(?:\.\d+)*)(?:git|rc\d*)?\.so(?:\.\d+)*$")
# libLLVM.so.19.1, libLLVM.so.18.1.8, libLLVM.so.20.1git
_RE_DOT = re.compile(r"^libLLVM\.so\.(\d+(?:\.\d+)*)(?:git|rc\d*)?$")
# /usr/lib/llvm-19/lib/libLLVM.so: the version is in the directory name
_RE_DIR = re.compile(r"^llvm-(\d+(?:\.\d+)*)$")

_SEARCH_DIRS = (
    "/usr/lib/x86_64-linux-gnu",
    "/usr/lib/aarch64-linux-gnu",
    "/lib/x86_64-linux-gnu",
    "/lib/aarch64-linux-gnu",
    "/usr/lib64",
    "/usr/local/lib",
    "/usr/lib",
)
_SEARCH_GLOBS = ("/usr/lib/llvm-*/lib", "/usr/lib64/llvm*/lib", "/usr/local/opt/llvm*/lib")

# ELF e_machine for the interpreter's architecture, to skip foreign multiarch libraries.
_ELF_MACHINES = {
    "x86_64": 62, "amd64": 62, "aarch64": 183, "arm64": 183, "i386": 3, "i686": 3,
    "armv7l": 40, "ppc64le": 21, "ppc64": 21, "s390x": 22, "riscv64": 243,
}


def parse_llvm_version(name: str) -> tuple[int, ...] | None:
    """Return the LLVM version encoded in a shared-library file name, or None.

    >>> parse_llvm_version("libLLVM.so.19.1")
    (19, 1)
    >>> parse_llvm_version("libLLVM-17.so.1")
    (17,)

    Static archives (``libLLVMCore.a``), component libraries and the
    unversioned ``libLLVM.so`` give None.
    """
    base = os.path.basename(str(name))
    for rx in (_RE_DASH, _RE_DOT):
        m = rx.match(base)
        if m:
            return tuple(int(p) for p in m.group(1).split("."))
    return None


def _version_of(path: Path) -> tuple[int, ...] | None:
    """Version of a candidate library: from its name, its link target, or its llvm-N dir."""
    v = parse_llvm_version(path.name)
    if v is not None:
        return v
    try:
        real = path.resolve()
    except OSError:
        return None
    v = parse_llvm_version(real.name)
    if v is not None:
        return v
    if path.name.startswith("libLLVM.so") or path.name.startswith("libLLVM-"):
        for parent in (path.parent, path.parent.parent):
            m = _RE_DIR.match(parent.name)
            if m:
                return tuple(int(p) for p in m.group(1).split("."))
    return None


def _elf_matches_machine(path: Path) -> bool:
    """True unless the file is an ELF object for a different CPU architecture."""
    want = _ELF_MACHINES.get(platform.machine().lower())
    if want is None:
        return True
    try:
        with open(path, "rb") as f:
            head = f.read(20)
    except OSError:
        return False
    if len(head) < 20 or head[:4] != b"\x7fELF":
        return False
    order = "little" if head[5] == 1 else "big"
    return int.from_bytes(head[18:20], order) == want


def _ldconfig_candidates(timeout_s: float = 5.0) -> list[Path]:
    exe = shutil.which("ldconfig") or next(
        (p for p in ("/sbin/ldconfig", "/usr/sbin/ldconfig") if os.access(p, os.X_OK)), None
    )
    if exe is None:
        return []
    try:
        out = subprocess.run(
            [exe, "-p"], capture_output=True, text=True, timeout=timeout_s, check=False
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return []
    found = []
    for line in out.splitlines():
        # "\tlibLLVM.so.19.1 (libc6,x86-64) => /lib/x86_64-linux-gnu/libLLVM.so.19.1"
        if "libLLVM" in line and "=>" in line:
            found.append(Path(line.split("=>", 1)[1].strip()))
    return found


def _candidate_paths(*, ldconfig: bool = True) -> list[Path]:
    dirs: list[Path] = [Path(d) for d in _SEARCH_DIRS]
    for pattern in _SEARCH_GLOBS:
        dirs.extend(Path(p) for p in sorted(glob.glob(pattern)))
    dirs.append(Path(sys.prefix) / "lib")  # conda environments ship libLLVM here
    for d in os.environ.get("LD_LIBRARY_PATH", "").split(os.pathsep):
        if d:
            dirs.append(Path(d))
    out: list[Path] = []
    for d in dirs:
        try:
            if d.is_dir():
                out.extend(sorted(d.glob("libLLVM*.so*")))
        except OSError:
            continue
    if ldconfig:
        out.extend(_ldconfig_candidates())
    return out


def find_libllvm(min_version: int = MIN_LLVM_VERSION) -> Path | None:
    """Locate a libLLVM shared library of version >= ``min_version``.

    An already-set ``DRJIT_LIBLLVM_PATH`` naming an existing file is returned as
    is (the user's choice wins, whatever its version). Otherwise the usual
    Debian/Ubuntu/Fedora library directories, ``/usr/lib/llvm-*/lib``,
    ``LD_LIBRARY_PATH`` and ``ldconfig -p`` are searched and the highest
    version is returned (resolved to the real file). Returns None when nothing
    suitable exists.
    """
    env = os.environ.get(ENV_LIBLLVM)
    if env and Path(env).is_file():
        return Path(env)
    # the library folders first; `ldconfig -p` (a subprocess, ~10 ms at every import) only
    # when they hold nothing suitable
    return _best_libllvm(_candidate_paths(ldconfig=False), min_version) or \
        _best_libllvm(_ldconfig_candidates(), min_version)


def _best_libllvm(candidates, min_version: int) -> Path | None:
    """The highest-version libLLVM ≥ ``min_version`` among ``candidates`` (resolved), or None."""
    best: tuple[tuple[int, ...], Path] | None = None
    seen: set[Path] = set()
    for cand in candidates:
        version = _version_of(cand)
        if version is None or version[0] < min_version:
            continue
        try:
            real = cand.resolve(strict=True)
        except (OSError, RuntimeError):
            continue
        if real in seen or not real.is_file():
            continue
        seen.add(real)
        if not _elf_matches_machine(real):
            continue
        if best is None or version > best[0]:
            best = (version, real)
    return None if best is None else best[1]


_configured: Path | None = None
_config_lock = threading.Lock()


def configure_llvm() -> Path | None:
    """Point Dr.Jit at a libLLVM >= 16 before Dr.Jit is first imported.

    Idempotent. Sets ``os.environ["DRJIT_LIBLLVM_PATH"]`` (unless it already
    names an existing file) and returns the path in effect, or None when no
    suitable library exists (then the LLVM backend is unavailable and
    :func:`select_variant` falls back). If drjit is already imported, changes
    nothing and returns what ``DRJIT_LIBLLVM_PATH`` says, if anything.
    """
    global _configured
    with _config_lock:
        if "drjit" in sys.modules:
            env = os.environ.get(ENV_LIBLLVM)
            return Path(env) if env else _configured
        if _configured is not None and os.environ.get(ENV_LIBLLVM) == str(_configured):
            return _configured
        path = find_libllvm()
        if path is not None:
            os.environ[ENV_LIBLLVM] = str(path)
        _configured = path
        return path


# --------------------------------------------------------------------------- #
# Dr.Jit backends and Mitsuba variants
# --------------------------------------------------------------------------- #


#: glibc malloc settings of :func:`tune_allocator` [bytes]: allocations below the mmap
#: threshold come from the heap, and up to the trim threshold of free memory at its top is
#: kept for the next ones
MALLOC_MMAP_THRESHOLD = 32 << 20
MALLOC_TRIM_THRESHOLD = 128 << 20


def tune_allocator() -> bool:
    """Let glibc keep freed numpy temporaries of a few MB for reuse; True where it applied
    (Linux with glibc), False elsewhere (nothing changes).

    glibc serves an allocation above its mmap threshold (128 KiB at first) with pages of its
    own and hands them back at free, so every new temporary of the host side (a 300² image's
    per-pixel sums are 2 MB) is zero-filled page by page again: max(sq − mean², 0) on
    90 000 × 3 float64 values took 1.9 ms, against 0.34 ms with these settings. Memory freed
    by the process stays with it, up to :data:`MALLOC_TRIM_THRESHOLD` above what is in use.
    A process-wide setting: the CLI and the cluster workers call it, importing the library
    does not."""
    import ctypes
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3          # <malloc.h>
    return bool(libc.mallopt(m_mmap_threshold, MALLOC_MMAP_THRESHOLD)) and \
        bool(libc.mallopt(m_trim_threshold, MALLOC_TRIM_THRESHOLD))


def _drjit():
    configure_llvm()
    import drjit

    return drjit


def _mitsuba():
    configure_llvm()
    try:
        import mitsuba
    except ImportError as exc:  # pragma: no cover - mitsuba is a hard dependency
        raise BackendError(f"cannot import mitsuba: {exc}") from exc
    return mitsuba


def available_variants() -> list[str]:
    """Mitsuba variants compiled into the installed mitsuba package."""
    return list(_mitsuba().variants())


def cuda_available() -> bool:
    """True when Dr.Jit reports a usable CUDA backend (a GPU and its driver)."""
    try:
        dr = _drjit()
        return bool(dr.has_backend(dr.JitBackend.CUDA))
    except Exception:  # noqa: BLE001 - any failure means "not usable"
        return False


def loaded_llvm_version() -> tuple[int, ...] | None:
    """Version of the libLLVM Dr.Jit loaded, or None when its LLVM backend is inactive."""
    try:
        dr = _drjit()
        if not dr.has_backend(dr.JitBackend.LLVM):
            return None
        v = tuple(int(x) for x in dr.detail.llvm_version())
    except Exception:  # noqa: BLE001
        return None
    return v if v and v[0] >= 0 else None


def llvm_available() -> bool:
    """True when Dr.Jit's LLVM backend is active *and* its libLLVM is >= 16.

    LLVM 15 loads, but Dr.Jit 1.5 aborts the process on the first kernel that
    needs ``fminimum``; treat it as unusable.
    """
    v = loaded_llvm_version()
    return v is not None and v[0] >= MIN_LLVM_VERSION


def _llvm_problem() -> str:
    v = loaded_llvm_version()
    path = os.environ.get(ENV_LIBLLVM)
    if v is None:
        where = f" ({ENV_LIBLLVM}={path})" if path else ""
        return f"no libLLVM >= {MIN_LLVM_VERSION} could be loaded{where}; install libllvm19"
    return (
        f"Dr.Jit loaded LLVM {'.'.join(map(str, v))}"
        + (f" from {path}" if path else "")
        + f", which it cannot use (needs >= {MIN_LLVM_VERSION}); install libllvm19"
        + (f" or unset {ENV_LIBLLVM}" if path else "")
    )


def select_variant(requested: str | None = None, *, spectral: bool = False) -> str:
    """Return the name of the Mitsuba variant to use.

    Order: ``requested`` (validated), else ``$NEARFIELD_VARIANT`` (validated),
    else ``cuda_ad_rgb`` if Dr.Jit has a usable CUDA backend, else
    ``llvm_ad_rgb`` if its LLVM backend is usable, else ``scalar_rgb`` with a
    :class:`SlowBackendWarning`. With ``spectral=True`` the ``*_spectral``
    variants are chosen instead. ``None``, ``""`` and ``"auto"`` mean
    automatic selection.

    Raises BackendError for an unknown variant name (listing the available
    ones), for a known variant whose backend is unusable here, or when no
    variant at all can run.
    """
    source = "requested"
    name = (requested or "").strip()
    if name.lower() in ("", "auto"):
        name = os.environ.get(ENV_VARIANT, "").strip()
        source = ENV_VARIANT
        if name.lower() == "auto":
            name = ""
    available = available_variants()
    if name:
        origin = "" if source == "requested" else f" (from {ENV_VARIANT})"
        if name not in available:
            raise BackendError(
                f"unknown Mitsuba variant {name!r}{origin}; available: {', '.join(available)}"
            )
        if name.startswith("cuda_") and not cuda_available():
            raise BackendError(
                f"Mitsuba variant {name!r}{origin} needs CUDA, but Dr.Jit finds no usable "
                "CUDA device/driver; use an llvm_* variant or leave the variant on auto"
            )
        if name.startswith("llvm_") and not llvm_available():
            raise BackendError(f"Mitsuba variant {name!r}{origin} is unusable: {_llvm_problem()}")
        return name

    kind = "spectral" if spectral else "rgb"
    for prefix, usable in (("cuda_ad_", cuda_available), ("llvm_ad_", llvm_available)):
        if prefix + kind in available and usable():
            return prefix + kind
    fallback = "scalar_" + kind
    if fallback in available:
        warnings.warn(
            f"using Mitsuba variant {fallback!r}, 40-300x slower than llvm_ad_{kind}: "
            + _llvm_problem(),
            SlowBackendWarning,
            stacklevel=2,
        )
        return fallback
    raise BackendError(
        f"no usable Mitsuba variant for {kind}: {_llvm_problem()}; available: {', '.join(available)}"
    )


_mi_lock = threading.RLock()
#: callables run with the module after import_mitsuba sets a variant (:func:`on_variant`)
_variant_hooks: list[Callable[[Any], None]] = []


def import_mitsuba(variant: str | None = None, *, spectral: bool = False):
    """Configure libLLVM, import mitsuba, set a variant and return the module.

    ``variant`` names one explicitly (validated by :func:`select_variant`);
    switching to another later is allowed (objects made under the old variant
    must not be mixed with the new one). With ``variant=None`` a variant that is
    already set (by an earlier call, a config file, the user) is kept, as long
    as it matches ``spectral``; otherwise one is selected automatically
    (``$NEARFIELD_VARIANT`` first). So library code can call
    ``mi = import_mitsuba()`` freely without undoing the session's choice.
    """
    with _mi_lock:
        mi = _mitsuba()
        current = mi.variant()
        if variant is None and current is not None and ("spectral" in current) == spectral:
            return mi
        chosen = select_variant(variant, spectral=spectral)
        if current != chosen:
            try:
                mi.set_variant(chosen)
            except Exception as exc:  # noqa: BLE001 - Mitsuba raises plain exceptions
                cause = exc
                while cause is not None:          # Ctrl-C while the variant's modules load
                    if isinstance(cause, KeyboardInterrupt):
                        raise KeyboardInterrupt from exc
                    cause = cause.__cause__ or cause.__context__
                msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                raise BackendError(f"cannot set Mitsuba variant {chosen!r}: {msg}") from exc
        for hook in list(_variant_hooks):
            hook(mi)
        return mi


def on_variant(hook: Callable[[Any], None]) -> None:
    """Call ``hook(mi)`` after every variant :func:`import_mitsuba` sets, and at once when
    a variant is set already: how a stage registers its Mitsuba plugins (the render stage's
    light-field emitter) without the core knowing them. A hook is kept once."""
    with _mi_lock:
        if hook not in _variant_hooks:
            _variant_hooks.append(hook)
        mi = sys.modules.get("mitsuba")
        if mi is not None and mi.variant() is not None:
            hook(mi)


# --------------------------------------------------------------------------- #
# OpenGL
# --------------------------------------------------------------------------- #


def _probe_gl() -> dict[str, Any]:
    import moderngl

    errors = []
    for backend in ("egl", None):
        kwargs = {"backend": backend} if backend else {}
        try:
            ctx = moderngl.create_standalone_context(**kwargs)
        except Exception as exc:  # noqa: BLE001 - glcontext raises bare Exception
            errors.append(f"{backend or 'default'}: {str(exc).strip() or type(exc).__name__}")
            continue
        try:
            info = ctx.info
            return {
                "renderer": str(info.get("GL_RENDERER", "")),
                "vendor": str(info.get("GL_VENDOR", "")),
                "version": str(info.get("GL_VERSION", "")),
                "version_code": int(ctx.version_code),
                "backend": backend or "default",
                "error": None,
            }
        finally:
            ctx.release()
    return {
        "renderer": None, "vendor": None, "version": None, "version_code": None,
        "backend": None, "error": "no OpenGL context: " + "; ".join(errors),
    }


def gl_renderer_info(timeout_s: float = 20.0) -> dict[str, Any] | None:
    """Describe the OpenGL implementation a headless moderngl context gets.

    Tries ``backend='egl'`` (headless Mesa/NVIDIA) first, then moderngl's
    default standalone context (GLX, needs a display). Returns a dict with
    ``renderer``, ``vendor``, ``version`` (strings), ``version_code`` (e.g.
    450), ``backend`` ('egl' or 'default') and ``error`` (None on success).
    When no context can be made, or the driver takes longer than ``timeout_s``,
    the string fields are None and ``error`` says why; it never raises.
    Returns None only when moderngl itself is not installed.

    The probe runs in a worker thread, so it neither disturbs the calling
    thread's current GL context nor blocks past the timeout.
    """
    try:
        import moderngl  # noqa: F401
    except ImportError:
        return None
    result: dict[str, Any] = {}

    def work() -> None:
        try:
            result.update(_probe_gl())
        except Exception as exc:  # noqa: BLE001
            result.update(error=f"{type(exc).__name__}: {exc}")

    t = threading.Thread(target=work, name="nearfield-gl-probe", daemon=True)
    t.start()
    t.join(timeout_s)
    if t.is_alive() or not result:
        return {
            "renderer": None, "vendor": None, "version": None, "version_code": None,
            "backend": None, "error": f"OpenGL context creation did not finish in {timeout_s:g} s",
        }
    base = {"renderer": None, "vendor": None, "version": None, "version_code": None,
            "backend": None, "error": None}
    base.update(result)
    return base


# --------------------------------------------------------------------------- #
# System report
# --------------------------------------------------------------------------- #


def _module_version(module: str, dist: str | None = None) -> str | None:
    from importlib import metadata

    if dist is not None:
        try:
            return metadata.version(dist)
        except metadata.PackageNotFoundError:
            pass
    try:
        mod = __import__(module)
    except Exception:  # noqa: BLE001 - a broken install is still "not available"
        return None
    for attr in ("__version__", "VERSION_STRING", "version"):
        v = getattr(mod, attr, None)
        if isinstance(v, str):
            return v
    return "installed"


def _safe(fn: Callable[[], Any]) -> Any:
    try:
        return fn()
    except Exception as exc:  # noqa: BLE001
        return f"error: {str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__}"


def system_info(*, gl: bool = True, gl_timeout_s: float = 20.0,
                variant: str | None = None) -> dict[str, Any]:
    """Collect what nearfield runs on, for ``nearfield info`` and bug reports.

    Never raises: a failing probe records ``"error: ..."`` in its field.
    Keys: python, platform, numpy, mitsuba, drjit, moderngl, OpenImageIO, cv2
    (versions or None), libllvm (path found by :func:`find_libllvm` or None),
    libllvm_env (``DRJIT_LIBLLVM_PATH`` in effect), llvm_version (the one Dr.Jit
    loaded), variant (what :func:`select_variant` picks; None with the reason
    in ``variant_error``), variant_warning, variants (available), cuda, llvm
    (bools), gl (:func:`gl_renderer_info`, or None with ``gl=False``).
    ``variant`` is passed to :func:`select_variant` (as ``--variant`` would be).
    """
    configure_llvm()
    info: dict[str, Any] = {
        "python": f"{platform.python_implementation()} {platform.python_version()}",
        "platform": platform.platform(),
        "numpy": _module_version("numpy", "numpy"),
        "mitsuba": _module_version("mitsuba", "mitsuba"),
        "drjit": _module_version("drjit", "drjit"),
        "moderngl": _module_version("moderngl", "moderngl"),
        "OpenImageIO": _module_version("OpenImageIO"),
        "cv2": _module_version("cv2"),
    }
    found = _safe(find_libllvm)
    info["libllvm"] = str(found) if found is not None else None
    info["libllvm_env"] = os.environ.get(ENV_LIBLLVM)
    v = _safe(loaded_llvm_version)
    info["llvm_version"] = ".".join(map(str, v)) if isinstance(v, tuple) else v
    info["cuda"] = bool(_safe(cuda_available) is True)
    info["llvm"] = bool(_safe(llvm_available) is True)
    info["variants"] = _safe(available_variants)
    info["variant"] = None
    info["variant_error"] = None
    info["variant_warning"] = None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", SlowBackendWarning)
        try:
            info["variant"] = select_variant(variant)
        except Exception as exc:  # noqa: BLE001
            info["variant_error"] = str(exc)
    slow = [str(w.message) for w in caught if issubclass(w.category, SlowBackendWarning)]
    if slow:
        info["variant_warning"] = slow[0]
    info["gl"] = _safe(lambda: gl_renderer_info(gl_timeout_s)) if gl else None
    return info


def _fmt_value(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (list, tuple)):
        return ", ".join(map(str, value)) if value else "-"
    return str(value)


def format_system_info(info: dict[str, Any]) -> str:
    """Render :func:`system_info` output as aligned ``key: value`` lines.

    Nested dicts (``gl``) become ``gl.renderer``-style keys; None shows as '-'.
    """
    rows: list[tuple[str, str]] = []
    for key, value in info.items():
        if isinstance(value, dict):
            for sub, subvalue in value.items():
                rows.append((f"{key}.{sub}", _fmt_value(subvalue)))
        elif value is None and key in ("variant_error", "variant_warning"):
            continue  # only shown when there is something to say
        else:
            rows.append((key, _fmt_value(value)))
    width = max((len(k) for k, _ in rows), default=0)
    return "\n".join(f"{k + ':':<{width + 1}} {v}" for k, v in rows)
