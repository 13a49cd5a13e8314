"""File helpers shared by every stage: atomic writes, JSON, EXR/PNG through OpenImageIO.

Nothing is ever half-written: files go to a temporary name in the target folder and
are renamed into place (``os.replace`` is atomic on POSIX); folders are built under a
temporary name and swapped in at the end.
"""
from __future__ import annotations

import contextlib
import json
import math
import os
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
           "read_image_metadata", "check_finite"]


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it to ``path``."""
    path = Path(path)
    with _naming(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        suffix = path.suffix if suffix is None else suffix
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{suffix}", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        if tmp.exists():
            os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual mode
        with _naming(path):
            os.replace(tmp, path)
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


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary folder; on success it replaces ``path`` as a whole."""
    path = Path(path)
    with _naming(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~_umask())
        if path.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".old", dir=path.parent))
            os.replace(path, old / path.name)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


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
    except (json.JSONDecodeError, ValueError) as e:
        raise FormatError(f"{source}: invalid JSON ({e})") from None
    if not isinstance(obj, dict):
        raise FormatError(f"{source}: top level must be a JSON object")
    bad = _non_finite_key(obj, "")
    if bad is not None:
        raise FormatError(f"{source}: {bad or '(top level)'}: non-finite number (NaN/Inf) is not allowed")
    return obj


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
                attributes: dict[str, str] | None = None, channel_names=None) -> None:
    """Write an (H, W[, C]) array atomically. EXR keeps float32 (or half with
    ``dtype='half'``) losslessly (ZIP); PNG/TIFF take uint8/uint16."""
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
    # no capture timestamp: the same pixels must give the same bytes (same seed, same files)
    spec.attribute("DateTime", "")
    for k, v in (attributes or {}).items():
        spec.attribute(k, str(v))
    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None or not out.open(str(tmp), spec):
            raise FormatError(f"{path}: cannot open for writing ({_oiio_error(oiio)})")
        ok = out.write_image(pixels)
        out.close()
        if not ok:
            raise FormatError(f"{path}: write failed ({_oiio_error(oiio)})")


#: Largest image read (values): 2²⁹ (2 GiB of float32), far above any image of this project;
#: a corrupt header claiming more is refused before allocating it.
MAX_IMAGE_VALUES = 1 << 29


def read_image(path, *, dtype=None) -> np.ndarray:
    """Read an image as (H, W, C) in its native type (or ``dtype``); one-line errors."""
    oiio = _oiio()
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: file not found")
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
        data = inp.read_image(fmt)
        err = _oiio_error(oiio)
    finally:
        inp.close()
    if data is None or (hasattr(data, "size") and data.size != spec.width * spec.height * spec.nchannels):
        raise FormatError(f"{path}: truncated or corrupt image ({_first_line(err, 'short read')})")
    return np.asarray(data).reshape(spec.height, spec.width, spec.nchannels)


def _first_line(text: str, default: str) -> str:
    lines = [l for l in (text or "").splitlines() if l.strip()]
    return lines[0] if lines else default


def _oiio_error(oiio) -> str:
    """OpenImageIO's pending error text; a corrupt file can put undecodable bytes in it
    (the name of a damaged attribute), which the binding raises as UnicodeDecodeError."""
    try:
        return oiio.geterror()
    except UnicodeDecodeError as e:
        return e.object.decode("utf-8", "replace") if isinstance(e.object, bytes) else "undecodable error text"


def read_image_metadata(path) -> dict[str, str]:
    oiio = _oiio()
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise FormatError(f"{path}: unreadable image ({_first_line(_oiio_error(oiio), 'unknown format')})")
    try:
        spec = inp.spec()
        return {a.name: spec.getattribute(a.name) for a in spec.extra_attribs}
    except (UnicodeDecodeError, TypeError):   # a damaged attribute name or value
        raise FormatError(f"{path}: corrupt header (an attribute name or value is unreadable)") from None
    finally:
        inp.close()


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
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: invalid TOML: {e}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a UTF-8 text file") from None
