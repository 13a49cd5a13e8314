"""File helpers shared by every stage: atomic writes, JSON, EXR/PNG through OpenImageIO.

Nothing is ever half-written: files go to a temporary name in the target folder and
are renamed into place (``os.replace`` is atomic on POSIX); folders are built under a
temporary name and swapped in at the end.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import re
import shutil
import tempfile
from pathlib import Path
from typing import Iterator

import numpy as np

from .errors import FormatError

def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


__all__ = ["atomic_path", "atomic_dir", "write_json", "read_json", "write_image", "read_image",
           "read_image_metadata", "read_image_and_attributes", "check_finite", "check_content_type", "remove_stale_temporaries",
           "fsync_path", "sha256_file"]


#: Temporary names: ``.<name>.<pid>.<random>.tmp<suffix>``. The writer's process id makes a
#: temporary left by a killed run recognisable as stale (no such process) without touching
#: one that a live process is still writing.
_TMP_RE = re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)\.[A-Za-z0-9_]{8}\.(?:tmp|old)(?:\..*)?$")


def _tmp_prefix(name: str) -> str:
    return f".{name}.{os.getpid()}."


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:       # someone else's live process
        return True
    return True


def _stale(entry: Path, name: str | None = None) -> bool:
    m = _TMP_RE.match(entry.name)
    if m is None or (name is not None and m.group("name") != name):
        return False
    return not _pid_alive(int(m.group("pid")))


def _remove(entry: Path) -> None:
    if entry.is_dir() and not entry.is_symlink():
        shutil.rmtree(entry, ignore_errors=True)
    else:
        entry.unlink(missing_ok=True)


def remove_stale_temporaries(folder: str | os.PathLike, *, recursive: bool = True) -> list[Path]:
    """Remove the temporary files and folders that a killed run of this project left in
    ``folder`` (names written by :func:`atomic_path` / :func:`atomic_dir` whose writing
    process no longer exists); return what was removed."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    removed, todo = [], [folder]
    while todo:
        here = todo.pop()
        for entry in sorted(here.iterdir()):
            if _stale(entry):
                _remove(entry)
                removed.append(entry)
            elif recursive and entry.is_dir() and not entry.is_symlink():
                todo.append(entry)
    return removed


def _remove_stale_siblings(path: Path) -> None:
    """Stale temporaries of this very target (a killed earlier write of the same file). A
    folder swap killed between its two renames left the previous folder inside ``.old``:
    it is put back first, so that nothing finished is lost."""
    try:
        for entry in sorted(path.parent.iterdir()):
            if not (entry.name.startswith(f".{path.name}.") and _stale(entry, path.name)):
                continue
            kept = entry / path.name
            if entry.name.endswith(".old") and kept.exists() and not path.exists():
                os.replace(kept, path)
            _remove(entry)
    except OSError:
        pass


def fsync_path(path: Path) -> None:
    """Flush a written file (or a folder's entries) to the device; a full or failing disk
    reports here at the latest (delayed allocation, network file systems)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(path: Path) -> None:
    try:
        fsync_path(path)
    except OSError:          # some file systems refuse fsync on a folder: the rename stands
        pass


@contextlib.contextmanager
def _target_named(path: Path):
    """An OSError of the body names the target file, not the temporary name beside it."""
    try:
        yield
    except OSError as e:
        if e.errno is None:
            raise
        raise type(e)(e.errno, e.strerror or str(e), str(path)) from None


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; when the body succeeds the file is flushed to
    the device (fsync) and renamed to ``path``. On any error the temporary is removed and
    an existing ``path`` is left as it was; an OSError names ``path``."""
    path = Path(path)
    with _naming(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        _remove_stale_siblings(path)
        suffix = path.suffix if suffix is None else suffix
        fd, tmp = tempfile.mkstemp(prefix=_tmp_prefix(path.name), suffix=f".tmp{suffix}", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        with _target_named(path):
            yield tmp
            if tmp.exists():
                os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual mode
                fsync_path(tmp)
        with _naming(path):
            os.replace(tmp, path)
        _fsync_dir(path.parent)
    finally:
        if tmp.exists():
            tmp.unlink()


@contextlib.contextmanager
def _naming(path: Path):
    """Re-raise an OSError of the atomic writers with the *target* path as its filename
    (not the temporary name beside it), so that callers can report it in one line."""
    try:
        yield
    except (FileExistsError, NotADirectoryError) as e:
        raise type(e)(e.errno, "cannot create it: a file stands where a folder on its path "
                      f"should be ({e.strerror})", str(path)) from None
    except OSError as e:
        raise type(e)(e.errno, e.strerror or str(e), str(path)) from None


def _fsync_tree(root: Path) -> None:
    for here, _dirs, files in os.walk(root):
        for f in files:
            fsync_path(Path(here) / f)
        _fsync_dir(Path(here))


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary folder; on success its files are flushed to the device and it
    replaces ``path`` as a whole."""
    path = Path(path)
    with _naming(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        _remove_stale_siblings(path)
        tmp = Path(tempfile.mkdtemp(prefix=_tmp_prefix(path.name), suffix=".tmp", dir=path.parent))
    try:
        with _target_named(path):
            yield tmp
            os.chmod(tmp, 0o777 & ~_umask())
            _fsync_tree(tmp)
        with _naming(path):
            if path.exists():
                old = Path(tempfile.mkdtemp(prefix=_tmp_prefix(path.name), suffix=".old", dir=path.parent))
                os.replace(path, old / path.name)
                os.replace(tmp, path)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(tmp, path)
        _fsync_dir(path.parent)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def sha256_file(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's bytes (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def dumps(obj) -> str:
    return json.dumps(obj, indent=2, default=_json_default, allow_nan=False)


def write_json(path, obj) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(dumps(obj) + "\n")


def read_json(path) -> dict:
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise FormatError(f"{path}: file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise FormatError(f"{path}: unreadable ({e.__class__.__name__})") from None
    return loads_checked(text, str(path))


def loads_checked(text: str, source: str) -> dict:
    """Parse a JSON object; a NaN/Infinity anywhere is an error naming its key path."""
    if not isinstance(text, str):   # e.g. an EXR attribute of another type
        raise FormatError(f"{source}: expected JSON text, got a value of type {type(text).__name__}")
    try:
        text.encode("utf-8")        # undecodable bytes reach us as lone surrogates
    except UnicodeEncodeError:
        raise FormatError(f"{source}: corrupt text (not valid UTF-8)") from None
    try:
        obj = json.loads(text, parse_constant=float)
    except RecursionError:
        raise FormatError(f"{source}: invalid JSON (nested deeper than the parser's limit)") from None
    except (json.JSONDecodeError, ValueError) as e:
        raise FormatError(f"{source}: invalid JSON ({e})") from None
    if not isinstance(obj, dict):
        raise FormatError(f"{source}: top level must be a JSON object")
    deep = _too_deep(obj)
    if deep is not None:
        raise FormatError(f"{source}: {deep}: nested deeper than {MAX_NESTING} levels")
    bad = _non_finite_key(obj, "")
    if bad is not None:
        raise FormatError(f"{source}: {bad or '(top level)'}: non-finite number (NaN/Inf) is not allowed")
    return obj


#: Deepest nesting of JSON objects/arrays (and TOML tables/arrays) we accept: our own files
#: nest at most 6 deep; a document far deeper is damaged or hostile and would exhaust the
#: stack of every recursive reader after us.
MAX_NESTING = 64


def _too_deep(obj):
    """Key path at which ``obj`` nests deeper than :data:`MAX_NESTING`, or None (iterative)."""
    todo = [(obj, "", 0)]
    while todo:
        o, where, depth = todo.pop()
        if isinstance(o, (dict, list)) and depth >= MAX_NESTING:
            return (where[:48] + "…") if len(where) > 48 else (where or "(top level)")
        if isinstance(o, dict):
            todo.extend((v, f"{where}.{k}" if where else str(k), depth + 1) for k, v in o.items())
        elif isinstance(o, list):
            todo.extend((v, f"{where}[{n}]", depth + 1) for n, v in enumerate(o))
    return None


def _non_finite_key(obj, where: str):
    if isinstance(obj, float):
        return None if math.isfinite(obj) else where
    if isinstance(obj, dict):
        items = ((f"{where}.{k}" if where else str(k), v) for k, v in obj.items())
    elif isinstance(obj, list):
        items = ((f"{where}[{n}]", v) for n, v in enumerate(obj))
    else:
        return None
    for key, v in items:
        bad = _non_finite_key(v, key)
        if bad is not None:
            return bad
    return None


def check_finite(array: np.ndarray, what: str) -> None:
    """Raise FormatError naming ``what`` if ``array`` holds NaN or Inf."""
    if not np.all(np.isfinite(array)):
        bad = int(np.count_nonzero(~np.isfinite(array)))
        raise FormatError(f"{what}: {bad} non-finite value(s) (NaN/Inf)")


# -- images through OpenImageIO --------------------------------------------------

def _oiio():
    import OpenImageIO as oiio
    return oiio


def write_image(path, pixels: np.ndarray, *, dtype: str | None = None,
                attributes: dict[str, str | int | float] | None = None, channel_names=None,
                allow_non_finite: bool = False) -> None:
    """Write an (H, W[, C]) array atomically. EXR keeps float32 (or half with
    ``dtype='half'``) losslessly (ZIP); PNG/TIFF take uint8/uint16. Float pixels must be
    finite (NaN/Inf are refused naming ``path``) unless ``allow_non_finite`` — meant for
    writing damaged test inputs. The written file is read back and compared before it
    replaces ``path``."""
    oiio = _oiio()
    path = Path(path)
    pixels = np.ascontiguousarray(pixels)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    h, w, c = pixels.shape
    fmt = {np.dtype(np.float32): oiio.FLOAT, np.dtype(np.float16): oiio.HALF,
           np.dtype(np.uint8): oiio.UINT8, np.dtype(np.uint16): oiio.UINT16}.get(pixels.dtype)
    if fmt is None:
        raise FormatError(f"{path}: cannot write pixels of type {pixels.dtype}")
    out_fmt = {"half": oiio.HALF, "float": oiio.FLOAT}.get(dtype, fmt)
    spec = oiio.ImageSpec(w, h, c, out_fmt)
    if channel_names:
        spec.channelnames = tuple(channel_names)
    if path.suffix.lower() == ".exr":
        spec.attribute("compression", "zip")
    # no capture timestamp: the same pixels must give the same bytes (same seed, same files);
    # TIFF cannot take an empty one (its Exif block then fails to write)
    if path.suffix.lower() not in (".tif", ".tiff"):
        spec.attribute("DateTime", "")
    for k, v in (attributes or {}).items():
        # numbers keep their type (PNG's pHYs comes from float XResolution/YResolution)
        spec.attribute(k, v if isinstance(v, (int, float)) and not isinstance(v, bool) else str(v))
    if not allow_non_finite and pixels.dtype.kind == "f" and not np.all(np.isfinite(pixels)):
        bad = int(np.count_nonzero(~np.isfinite(pixels)))
        raise FormatError(f"{path}: refusing to write an image with {bad} non-finite value(s) (NaN/Inf)")
    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None or not out.open(str(tmp), spec):
            raise FormatError(f"{path}: cannot open for writing ({_oiio_error(oiio, out)})")
        ok = out.write_image(pixels)
        ok = out.close() and ok
        err = _oiio_error(oiio, out)   # OpenImageIO reports some short writes here, not by close()
        if not ok or err or not _reads_back(tmp, pixels, out_fmt == oiio.HALF):
            _raise_write_error(path, tmp, err)


def _reads_back(tmp: Path, pixels: np.ndarray, half: bool) -> bool:
    """Whether the file holds exactly ``pixels``: OpenImageIO's writers flush their buffers
    at close and ignore a failure there (a full disk leaves a short or empty file and no
    error), so the written file is read back before it may replace anything."""
    try:
        back = read_image(tmp)
    except FormatError:
        return False
    want = pixels.astype(np.float16) if half else pixels
    return back.shape == want.shape and np.array_equal(back, want, equal_nan=want.dtype.kind == "f")


def _raise_write_error(path: Path, tmp: Path, err: str):
    """The writer failed: find the operating system's reason by writing past the end of
    what it managed to write (a full disk says ENOSPC there), else report its own text."""
    try:
        with open(tmp, "ab") as f:
            f.write(b"\0" * (1 << 16))
            f.flush()
            os.fsync(f.fileno())
    except OSError as e:
        raise OSError(e.errno, e.strerror or str(e), str(path)) from None
    raise FormatError(f"{path}: write failed ({_first_line(err, 'the image writer reported an error')})")


#: Largest image read (values): 2²⁹ (2 GiB of float32), far above any image of this project;
#: a corrupt header claiming more is refused before allocating it.
MAX_IMAGE_VALUES = 1 << 29


def read_image(path, *, dtype=None) -> np.ndarray:
    """Read an image as (H, W, C) in its native type (or ``dtype``); one-line errors."""
    return read_image_and_attributes(path, (), dtype=dtype)[0]


def read_image_and_attributes(path, names, *, dtype=None) -> tuple[np.ndarray, dict[str, str]]:
    """:func:`read_image`, plus the header attributes ``names`` that the file has (one
    opening of the file for both)."""
    oiio = _oiio()
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: file not found")
    check_content_type(path)
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise FormatError(f"{path}: unreadable image ({_first_line(_oiio_error(oiio), 'unknown format')})")
    try:
        spec = inp.spec()
        n = int(spec.width) * int(spec.height) * int(spec.nchannels)
        if spec.width < 1 or spec.height < 1 or spec.nchannels < 1 or n > MAX_IMAGE_VALUES:
            raise FormatError(f"{path}: corrupt header (image of {spec.width}×{spec.height}×"
                              f"{spec.nchannels} values)")
        fmt = oiio.UNKNOWN if dtype is None else {np.float32: oiio.FLOAT, np.uint16: oiio.UINT16,
                                                  np.uint8: oiio.UINT8, np.float16: oiio.HALF}[dtype]
        attrs = _attributes(spec, path, names) if names else {}
        data = inp.read_image(fmt)
        err = _oiio_error(oiio, inp)
    finally:
        inp.close()
    if data is None or (hasattr(data, "size") and data.size != spec.width * spec.height * spec.nchannels):
        raise FormatError(f"{path}: truncated or corrupt image ({_first_line(err, 'short read')})")
    return np.asarray(data).reshape(spec.height, spec.width, spec.nchannels), attrs


#: The first bytes of each image format we read, by file extension.
_MAGIC = {
    "OpenEXR": (b"\x76\x2f\x31\x01",),
    "PNG": (b"\x89PNG\r\n\x1a\n",),
    "TIFF": (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+"),
    "JPEG": (b"\xff\xd8\xff",),
    "Radiance HDR": (b"#?",),
}
_FORMAT_OF_SUFFIX = {".exr": "OpenEXR", ".png": "PNG", ".tif": "TIFF", ".tiff": "TIFF",
                     ".jpg": "JPEG", ".jpeg": "JPEG", ".hdr": "Radiance HDR"}


def check_content_type(path: Path) -> None:
    """Refuse a file whose first bytes are not those of the format its extension names
    (a PNG renamed ``.exr`` would otherwise be read by content and taken as radiometric
    float data). Extensions without a known signature are not checked."""
    want = _FORMAT_OF_SUFFIX.get(path.suffix.lower())
    if want is None:
        return
    try:
        with open(path, "rb") as f:
            head = f.read(8)
    except OSError as e:
        raise FormatError(f"{path}: unreadable ({e.strerror or e})") from None
    if any(head.startswith(m) for m in _MAGIC[want]):
        return
    found = next((name for name, magics in _MAGIC.items() if any(head.startswith(m) for m in magics)), None)
    what = f"{found} data" if found else "not an image of a known format"
    raise FormatError(f"{path}: content is {what}, not the {want} its extension '{path.suffix}' names")


def _first_line(text: str, default: str) -> str:
    lines = [l for l in (text or "").splitlines() if l.strip()]
    return lines[0] if lines else default


def _oiio_error(oiio, obj=None) -> str:
    """OpenImageIO's pending error text (of ``obj``, an ImageInput/ImageOutput, and the
    global one); a corrupt file can put undecodable bytes in it (the name of a damaged
    attribute), which the binding raises as UnicodeDecodeError."""
    texts = []
    for source in ((obj,) if obj is not None else ()) + (oiio,):
        geterror = getattr(source, "geterror", None)
        if geterror is None:
            continue
        try:
            texts.append(geterror())
        except UnicodeDecodeError as e:
            texts.append(e.object.decode("utf-8", "replace") if isinstance(e.object, bytes)
                         else "undecodable error text")
    return "\n".join(t for t in texts if t)


def read_image_metadata(path) -> dict[str, str]:
    oiio = _oiio()
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise FormatError(f"{path}: unreadable image ({_first_line(_oiio_error(oiio), 'unknown format')})")
    try:
        return _attributes(inp.spec(), path)
    finally:
        inp.close()


def _attributes(spec, path, names=None) -> dict[str, str]:
    """The header's extra attributes (those in ``names`` only, when given)."""
    try:
        return {a.name: spec.getattribute(a.name) for a in spec.extra_attribs
                if names is None or a.name in names}
    except (UnicodeDecodeError, TypeError):   # a damaged attribute name or value
        raise FormatError(f"{path}: corrupt header (an attribute name or value is unreadable)") from None


def finite_float(value, what: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise FormatError(f"{what}: expected a number, got {value!r}") from None
    if not math.isfinite(v):
        raise FormatError(f"{what}: expected a finite number, got {value!r}")
    return v


def read_toml(path, what: str = "config") -> dict:
    """A TOML file as a dict; one-line ConfigError naming the file when it is missing,
    not UTF-8 or not valid TOML."""
    import tomllib

    from .errors import ConfigError
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: {what} file not found")
    try:
        # utf-8-sig: a byte-order mark, as some Windows editors write, is accepted
        data = tomllib.loads(path.read_text(encoding="utf-8-sig"))
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: invalid TOML: {e}") from None
    except RecursionError:
        raise ConfigError(f"{path}: invalid TOML (nested deeper than the parser's limit)") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a UTF-8 text file") from None
    except OSError as e:
        raise ConfigError(f"{path}: unreadable ({e.strerror or e})") from None
    deep = _too_deep(data)
    if deep is not None:
        raise ConfigError(f"{path}: {deep}: nested deeper than {MAX_NESTING} levels")
    return data
