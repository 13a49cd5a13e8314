"""File helpers shared by every stage: atomic writes, JSON, EXR/PNG/TIFF through OpenImageIO,
camera RAW files through LibRaw (``rawpy``), and the camera metadata files carry
(:func:`camera_metadata`).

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
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from .errors import FormatError

def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


__all__ = ["atomic_path", "atomic_dir", "write_json", "read_json", "write_image", "read_image",
           "read_image_metadata", "read_image_and_attributes", "read_image_and_channels", "check_finite", "check_content_type", "remove_stale_temporaries",
           "fsync_path", "sha256_file", "RAW_SUFFIXES", "is_raw", "RawImage", "read_raw", "CameraMetadata",
           "camera_metadata", "read_camera_image", "ISO_ATTRIBUTES"]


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
    replaces ``path``.

    ``attributes`` become header metadata: numbers keep their type, a sequence of 2, 3 or
    more numbers becomes a float vector (EXR ``v2f``/``v3f``; float32, as tev and hdrview
    show them), a 4×4 array a matrix (EXR ``m44f``, row-major as given), anything else is
    written as text. The display window equals the data window (origin 0, 0; W × H), and
    row 0 of ``pixels`` is the top row in every format. The camera settings ``"ExposureTime"`` [s] and ``"Exif:ISOSpeedRatings"`` are
    read back by :func:`camera_metadata` from TIFF, PNG and EXR files (TIFF stores the ISO as
    Exif ISOSpeed with SensitivityType 3, see :func:`_tiff_sensitivity`)."""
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
    # EXR displayWindow = dataWindow = (0, 0)–(W−1, H−1): viewers show the whole image, row 0 on top
    spec.x = spec.y = spec.full_x = spec.full_y = 0
    spec.full_width, spec.full_height = w, h
    for k, v in (attributes or {}).items():
        _set_attribute(oiio, spec, path, k, v)
    if path.suffix.lower() in (".tif", ".tiff"):
        _tiff_sensitivity(spec, attributes or {})
        # libtiff fails on an empty Exif directory (OpenImageIO then reports "failed
        # TIFFWriteCustomDirectory() of the Exif data"): write none when there is nothing for it
        if not any(k.startswith("Exif:") or k in ("ExposureTime", "FNumber") for k in (attributes or {})):
            spec.attribute("tiff:write_exif", 0)
    if not allow_non_finite and pixels.dtype.kind == "f" and not np.all(np.isfinite(pixels)):
        bad = int(np.count_nonzero(~np.isfinite(pixels)))
        raise FormatError(f"{path}: refusing to write an image with {bad} non-finite value(s) (NaN/Inf)")
    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None or not out.open(str(tmp), spec):
            err = _oiio_error(oiio, out)
            _raise_os_reason(path, tmp)    # OpenEXR writes its header at open: a full disk fails here
            raise FormatError(f"{path}: cannot open for writing ({err})")
        ok = out.write_image(pixels)
        ok = out.close() and ok
        err = _oiio_error(oiio, out)   # OpenImageIO reports some short writes here, not by close()
        if not ok or err or not _reads_back(tmp, pixels, out_fmt == oiio.HALF, channel_names):
            _raise_write_error(path, tmp, err)


def _set_attribute(oiio, spec, path: Path, key: str, value) -> None:
    """One header attribute: numbers keep their type (PNG's pHYs comes from float
    XResolution/YResolution), number sequences become float vectors, a 4×4 array a matrix,
    anything else text."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        spec.attribute(key, value)
        return
    if isinstance(value, (tuple, list, np.ndarray)):
        a = np.asarray(value)
        if a.dtype.kind not in "iuf" or a.size < 2 or a.ndim not in (1, 2) or (a.ndim == 2 and a.shape != (4, 4)):
            raise FormatError(f"{path}: attribute {key!r}: expected 2 or more numbers or a 4×4 matrix, "
                              f"got an array of shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise FormatError(f"{path}: attribute {key!r}: non-finite number (NaN/Inf)")
        kind = oiio.TypeDesc("matrix") if a.ndim == 2 else oiio.TypeDesc(f"float[{a.size}]")
        spec.attribute(key, kind, tuple(float(x) for x in a.ravel()))
        return
    spec.attribute(key, str(value))


#: Header attributes that carry the ISO sensitivity, in the order :func:`camera_metadata`
#: trusts them: Exif 2.3's ISOSpeed (a LONG, for sensitivities past 65535) first, then the
#: classic tag 0x8827 under both of OpenImageIO's names, then the other Exif 2.3 values.
ISO_ATTRIBUTES = ("Exif:ISOSpeed", "Exif:ISOSpeedRatings", "Exif:PhotographicSensitivity",
                  "Exif:RecommendedExposureIndex", "Exif:StandardOutputSensitivity")


def _tiff_sensitivity(spec, attributes: dict) -> None:
    """OpenImageIO's TIFF writer skips Exif tag 0x8827 (ISOSpeedRatings/PhotographicSensitivity:
    libtiff takes it only as a counted array), so a numeric ISO given under that name is also
    written as Exif 2.3 ISOSpeed (0x8833, a plain LONG) with SensitivityType 3 ("ISO speed"),
    which libtiff writes and every Exif reader knows."""
    if "Exif:ISOSpeed" in attributes:
        return
    iso = attributes.get("Exif:ISOSpeedRatings", attributes.get("Exif:PhotographicSensitivity"))
    if isinstance(iso, (int, float)) and not isinstance(iso, bool) and math.isfinite(iso) and iso > 0:
        spec.attribute("Exif:SensitivityType", 3)
        spec.attribute("Exif:ISOSpeed", int(round(iso)))


def _reads_back(tmp: Path, pixels: np.ndarray, half: bool, channel_names=None) -> bool:
    """Whether the file holds exactly ``pixels``: OpenImageIO's writers flush their buffers
    at close and ignore a failure there (a full disk leaves a short or empty file and no
    error), so the written file is read back before it may replace anything. Named channels
    are compared by name (OpenEXR stores them sorted, and OpenImageIO reads R, G, B, A first
    within each layer)."""
    try:
        back, names = read_image_and_channels(tmp)
    except FormatError:
        return False
    if channel_names and tuple(names) != tuple(channel_names):
        if sorted(names) != sorted(channel_names):
            return False
        where = {n: k for k, n in enumerate(names)}
        back = back[..., [where[n] for n in channel_names]]
    want = pixels.astype(np.float16) if half else pixels
    return back.shape == want.shape and np.array_equal(back, want, equal_nan=want.dtype.kind == "f")


def _raise_os_reason(path: Path, tmp: Path) -> None:
    """Raise the operating system's reason for a failed write, if it has one, as an OSError
    naming ``path`` (not the temporary): found by writing past the end of what the writer
    managed to write (a full disk says ENOSPC there)."""
    try:
        with open(tmp, "ab") as f:
            f.write(b"\0" * (1 << 16))
            f.flush()
            os.fsync(f.fileno())
    except OSError as e:
        raise OSError(e.errno, e.strerror or str(e), str(path)) from None


def _raise_write_error(path: Path, tmp: Path, err: str):
    """The writer failed: the operating system's reason (:func:`_raise_os_reason`), else
    the writer's own text."""
    _raise_os_reason(path, tmp)
    raise FormatError(f"{path}: write failed ({_first_line(err, 'the image writer reported an error')})")


#: Largest image read (values): 2²⁹ (2 GiB of float32), far above any image of this project;
#: a corrupt header claiming more is refused before allocating it.
MAX_IMAGE_VALUES = 1 << 29


def read_image(path, *, dtype=None) -> np.ndarray:
    """Read an image as (H, W, C) in its native type (or ``dtype``); one-line errors.

    Camera RAW files (:data:`RAW_SUFFIXES`) are decoded linearly by :func:`read_raw` and
    returned as uint16 **sensor counts with the black level still in them** (demosaiced RGB,
    no white balance, no gamma, no scaling): :func:`camera_metadata` reports that black level
    and the white level, exactly as for any other integer image of a raw sensor. A float
    ``dtype`` scales integer codes by the type's maximum, as OpenImageIO does."""
    return read_image_and_attributes(path, (), dtype=dtype)[0]


def read_image_and_attributes(path, names, *, dtype=None) -> tuple[np.ndarray, dict[str, str]]:
    """:func:`read_image`, plus the header attributes ``names`` that the file has (None:
    all of them; one opening of the file for both)."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: file not found")
    if is_raw(path):
        return _raw_as_image(path, names, dtype)
    oiio = _oiio()
    inp = _open_input(path)
    try:
        spec = inp.spec()
        n = int(spec.width) * int(spec.height) * int(spec.nchannels)
        if spec.width < 1 or spec.height < 1 or spec.nchannels < 1 or n > MAX_IMAGE_VALUES:
            raise FormatError(f"{path}: corrupt header (image of {spec.width}×{spec.height}×"
                              f"{spec.nchannels} values)")
        fmt = oiio.UNKNOWN if dtype is None else {np.float32: oiio.FLOAT, np.uint16: oiio.UINT16,
                                                  np.uint8: oiio.UINT8, np.float16: oiio.HALF}[dtype]
        attrs = _attributes(spec, path, names) if names is None or names else {}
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


def _open_input(path: Path, *, check_content: bool = True):
    """An open OpenImageIO ImageInput of ``path`` (the caller closes it); the file's content
    must match its suffix unless ``check_content`` is false. One-line FormatError otherwise."""
    oiio = _oiio()
    if check_content:
        check_content_type(path)
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise FormatError(f"{path}: unreadable image ({_first_line(_oiio_error(oiio), 'unknown format')})")
    return inp


def read_image_and_channels(path) -> tuple[np.ndarray, tuple[str, ...]]:
    """:func:`read_image` in the file's native type, plus the channel names in the order of
    the returned array's last axis (OpenImageIO's order: for OpenEXR, layers sorted by name,
    R, G, B, A first within each)."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: file not found")
    if is_raw(path):
        return read_image(path), ("R", "G", "B")
    inp = _open_input(path)
    try:
        names = tuple(inp.spec().channelnames)
    except UnicodeDecodeError:
        raise FormatError(f"{path}: corrupt header (a channel name is unreadable)") from None
    finally:
        inp.close()
    pixels = read_image(path)
    if len(names) != pixels.shape[-1]:
        raise FormatError(f"{path}: corrupt header ({len(names)} channel names for {pixels.shape[-1]} channels)")
    return pixels, names


def read_image_metadata(path) -> dict[str, str]:
    inp = _open_input(Path(path), check_content=False)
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


# -- camera RAW through LibRaw -----------------------------------------------------

#: File extensions decoded by LibRaw instead of OpenImageIO (this OpenImageIO build has no RAW
#: plugin; its TIFF reader would take a DNG's or NEF's mosaic, or its preview, for the image).
RAW_SUFFIXES = frozenset({
    ".dng", ".cr2", ".cr3", ".crw", ".nef", ".nrw", ".arw", ".srf", ".sr2", ".raf", ".orf",
    ".rw2", ".rwl", ".pef", ".srw", ".x3f", ".3fr", ".fff", ".iiq", ".mos", ".mrw", ".erf",
    ".kdc", ".dcr", ".mef", ".raw"})


def is_raw(path) -> bool:
    """Whether ``path`` names a camera RAW file (by its extension, :data:`RAW_SUFFIXES`)."""
    return Path(path).suffix.lower() in RAW_SUFFIXES


def _rawpy():
    import rawpy
    return rawpy


@dataclass(frozen=True)
class RawImage:
    """A camera RAW file decoded linearly (:func:`read_raw`).

    pixels: float64 **sensor counts above the black level**, (H, W, 3) demosaiced (R, G, B of
    the camera's own primaries; the two greens of an RGBG mosaic are one G) or (H, W, 1), the
    mosaic as recorded. The black level of every site is subtracted and nothing is clipped: the
    read noise of a dark pixel keeps its negative values, so dark frames average to zero.
    black_level: the black level [counts] of each colour of ``color_desc``, as the file gives it.
    white_level: the raw code at which the sensor saturates (black included, as in the file).
    saturation: the smallest count above black at which some colour saturates,
    ``white_level − max(black_level)``: pixels at or above it may be clipped.
    color_desc: the colours of the mosaic, e.g. "RGBG"; pattern: the CFA's repeat cell of colour
    indices into ``color_desc`` ((2, 2) Bayer, (6, 6) X-Trans; None for linear-RGB raws);
    colors: (H, W) colour index of every site of the mosaic (``mosaic=True`` only, else None).
    """

    pixels: np.ndarray
    black_level: tuple[float, ...]
    white_level: float
    color_desc: str
    pattern: np.ndarray | None = None
    colors: np.ndarray | None = None

    @property
    def saturation(self) -> float:
        return float(self.white_level - max(self.black_level))


#: LibRaw's processing reduced to demosaicing: no black subtraction (done on the mosaic
#: beforehand, see :func:`_decode_raw`), no scaling to 16 bits (no_auto_scale), unit white
#: balance, the camera's own primaries (no colour matrix), linear output (gamma 1, no auto
#: brightness), no rotation (the sensor's raster order), and bilinear interpolation: every
#: output value is a weighted mean of same-colour counts (weights in 1/256, truncated to
#: the count below), so demosaicing stays linear in the counts; AHD and the other edge-directed
#: methods choose directions from the data and are not.
def _raw_params(rawpy):
    return rawpy.Params(demosaic_algorithm=rawpy.DemosaicAlgorithm.LINEAR, use_camera_wb=False,
                        use_auto_wb=False, user_wb=[1.0, 1.0, 1.0, 1.0], output_color=rawpy.ColorSpace.raw,
                        output_bps=16, gamma=(1.0, 1.0), no_auto_bright=True, no_auto_scale=True,
                        user_black=0, user_cblack=[0, 0, 0, 0], user_flip=0, adjust_maximum_thr=0.0,
                        highlight_mode=rawpy.HighlightMode.Clip, half_size=False, four_color_rgb=False)


@dataclass(frozen=True)
class _Decoded:
    counts: np.ndarray            # uint16 (H, W, C): sensor counts, common black ``black0`` kept
    black0: float                 # the one black level left in ``counts``
    black: tuple[float, ...]      # per colour, as in the file
    white: float
    desc: str
    pattern: np.ndarray | None
    colors: np.ndarray | None
    iso: float | None
    exposure: float | None


def _decode_raw(path: Path, mosaic: bool) -> _Decoded:
    """Decode a RAW file with LibRaw. The black levels of the colours can differ (per-channel
    or per-site black of a DNG, Canon's per-channel black): each site is first lowered by its
    colour's excess over the lowest black, in LibRaw's own buffer before demosaicing, so the
    counts hold one common black level ``black0`` and demosaicing (linear) keeps it; a count
    below that excess — more than black0 below its own black — cannot occur in a real file
    and would be clipped at 0."""
    rawpy = _rawpy()
    try:
        with rawpy.imread(str(path)) as r:
            black = np.asarray(r.black_level_per_channel, dtype=np.float64)
            white = float(r.white_level)
            per = r.camera_white_level_per_channel
            if per:
                white = min(white, float(min(per)))
            desc = r.color_desc.decode("ascii", "replace")
            ncol = max(1, min(int(r.num_colors), 4))
            other = r.other
            flat = r.raw_type == rawpy.RawType.Flat
            raw = r.raw_image
            if flat:
                sites = r.raw_colors
                used = np.unique(r.raw_colors_visible)
                black0 = float(black[used].min())
                excess = np.maximum(black - black0, 0).astype(np.uint16)[sites]
            else:
                used = np.arange(min(ncol, raw.shape[2]))
                black0 = float(black[used].min())
                excess = np.broadcast_to(np.maximum(black - black0, 0).astype(np.uint16)[:raw.shape[2]], raw.shape)
            if np.any(excess):
                raw -= np.minimum(raw, excess)        # LibRaw's buffer, read by postprocess
            pattern = None if r.raw_pattern is None else np.array(r.raw_pattern)
            if mosaic:
                vis = np.array(r.raw_image_visible)
                counts = vis[:, :, None] if vis.ndim == 2 else vis[:, :, :len(used)]
                colors = np.array(r.raw_colors_visible) if flat else None
            else:
                counts = np.asarray(r.postprocess(_raw_params(rawpy)))
                colors = None
    except rawpy.LibRawError as e:
        text = e.args[0].decode("utf-8", "replace") if e.args and isinstance(e.args[0], bytes) else str(e)
        raise FormatError(f"{path}: not a camera RAW file that LibRaw can decode "
                          f"({_first_line(text, type(e).__name__)})") from None
    except (rawpy.NotSupportedError, NotImplementedError) as e:
        raise FormatError(f"{path}: camera RAW layout not supported ({_first_line(str(e), type(e).__name__)})") from None
    if counts.ndim != 3 or counts.shape[0] < 1 or counts.shape[1] < 1:
        raise FormatError(f"{path}: corrupt camera RAW file (decoded to shape {counts.shape})")
    shutter = float(other.shutter_speed)
    iso = float(other.iso_speed)
    return _Decoded(counts, black0, tuple(float(b) for b in black[used]), white, desc, pattern, colors,
                    iso if math.isfinite(iso) and iso > 0 else None,
                    shutter if math.isfinite(shutter) and shutter > 0 else None)


def read_raw(path, *, mosaic: bool = False) -> RawImage:
    """Decode a camera RAW file (DNG, CR2, NEF, ARW, …: whatever LibRaw reads) linearly into
    float64 counts above black (:class:`RawImage`): no white balance, no gamma, no brightness
    scaling, the black level of every site subtracted, demosaiced bilinearly to the camera's
    RGB, or with ``mosaic=True`` the mosaic itself (one channel, ``colors`` gives each site's
    colour). A file LibRaw cannot decode is a one-line FormatError naming it."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: file not found")
    d = _decode_raw(path, mosaic)
    return RawImage(d.counts.astype(np.float64) - d.black0, d.black, d.white, d.desc, d.pattern, d.colors)


def _raw_as_image(path: Path, names, dtype) -> tuple[np.ndarray, dict]:
    """read_image_and_attributes for a RAW file: the uint16 counts (common black kept), and the
    attributes ``names`` from its TIFF container's header where it has one (DNG, NEF, CR2, …)."""
    counts = _decode_raw(path, False).counts
    attrs = {}
    if names:
        header = _tiff_container_header(path)
        attrs = {k: v for k, v in header.items() if k in names}
    return _convert(counts, dtype), attrs


def _convert(a: np.ndarray, dtype) -> np.ndarray:
    """Integer codes in another type, as OpenImageIO converts: floats scaled by the type's
    maximum, integers rescaled to the new type's range."""
    if dtype is None or np.dtype(dtype) == a.dtype:
        return a
    want = np.dtype(dtype)
    top = float(np.iinfo(a.dtype).max)
    if want.kind == "f":
        return (a.astype(np.float64) / top).astype(want)
    if want.kind in "ui":
        return np.rint(a.astype(np.float64) * (np.iinfo(want).max / top)).astype(want)
    raise FormatError(f"cannot convert pixels to {want}")


def _tiff_container_header(path: Path) -> dict:
    """The first IFD's attributes of a TIFF-based RAW file through OpenImageIO's TIFF reader
    (Make, Model, ExposureTime, the ISO tags of its Exif block), or {} when the file is not a
    TIFF container (CR3, RAF, …) or the header is unreadable."""
    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except OSError:
        return {}
    if not any(head.startswith(m) for m in _MAGIC["TIFF"]):
        return {}
    oiio = _oiio()
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        _oiio_error(oiio)            # clear the pending error
        return {}
    try:
        return _attributes(inp.spec(), path)
    except FormatError:
        return {}
    finally:
        inp.close()


# -- camera metadata ---------------------------------------------------------------------

@dataclass(frozen=True)
class CameraMetadata:
    """What an image file says about how it was taken (:func:`camera_metadata`).

    exposure_s: exposure time [s] (None when the file does not say); iso: ISO sensitivity
    (None when absent); gain: the radiometric gain [counts per unit signal] — no file format
    records it, so always None here (a rig declares it); bits_per_sample: bits of each sample
    as recorded (a 12-bit TIFF says 12; for RAW the bits of the white level, i.e. the ADC's
    range); dtype: the numpy type name of the pixels :func:`read_image` returns ("uint8",
    "uint16", "float16", "float32"); black_level: the code of zero signal in those pixels
    (RAW: the sensor's black level, kept in :func:`read_image`'s counts; 0 for other files,
    which carry no black level); white_level: the code at which the sensor saturates in those
    pixels (integer images: the type's maximum unless the file says less, as a RAW file's white
    level does; None for float images, which have no clipping code); make, model: the camera's
    (None when absent)."""

    exposure_s: float | None
    iso: float | None
    gain: float | None
    bits_per_sample: int
    dtype: str
    black_level: float
    white_level: float | None
    make: str | None
    model: str | None


def _positive(value) -> float | None:
    """A positive finite number from a header value, else None (cameras write 0 for unknown)."""
    if isinstance(value, bool):
        return None
    if isinstance(value, (tuple, list)) and value:
        value = value[0]
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) and v > 0 else None


def _text(value) -> str | None:
    if not isinstance(value, str):
        return None
    value = value.strip().strip("\x00").strip()
    return value or None


def _iso_of(attrs: dict) -> float | None:
    for name in ISO_ATTRIBUTES:
        v = _positive(attrs.get(name))
        if v is not None:
            return v
    return None


_NUMPY_OF_OIIO = {"uint8": "uint8", "uint16": "uint16", "uint32": "uint32", "int8": "int8",
                  "int16": "int16", "int32": "int32", "half": "float16", "float": "float32",
                  "double": "float64"}


def camera_metadata(path) -> CameraMetadata:
    """The camera settings and sensor levels an image file records (:class:`CameraMetadata`).

    TIFF, PNG, JPEG, EXR and the other OpenImageIO formats: the header attributes
    ``ExposureTime``, the ISO (:data:`ISO_ATTRIBUTES`), ``oiio:BitsPerSample``, ``Make`` and
    ``Model``; the pixel type gives ``dtype`` and the white level. Camera RAW: LibRaw's exposure,
    ISO, black and white levels (see :func:`read_image` for what the levels refer to), and Make /
    Model (and an exposure or ISO LibRaw did not find) from the TIFF container's header where the
    format has one. One-line FormatError for a missing or unreadable file."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: file not found")
    if is_raw(path):
        return _raw_metadata(path, _decode_raw(path, True))
    inp = _open_input(path)
    try:
        spec = inp.spec()
        attrs = _attributes(spec, path)
        fmt = str(spec.format)
    finally:
        inp.close()
    return _metadata_of(path, attrs, fmt)


def read_camera_image(path) -> tuple[np.ndarray, CameraMetadata]:
    """(:func:`read_image`, :func:`camera_metadata`) of a photograph from one reading and, for
    camera RAW, one decoding of the file: what ``dataset init`` needs of every capture."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: file not found")
    if is_raw(path):
        d = _decode_raw(path, False)
        return d.counts, _raw_metadata(path, d)
    pixels, attrs = read_image_and_attributes(path, None)
    fmt = {np.dtype(v): k for k, v in _NUMPY_OF_OIIO.items()}.get(pixels.dtype)
    if fmt is None:
        raise FormatError(f"{path}: pixel type {pixels.dtype} is not one this project reads")
    return pixels, _metadata_of(path, attrs, fmt)


def _metadata_of(path: Path, attrs: dict, fmt: str) -> CameraMetadata:
    """CameraMetadata of an OpenImageIO file from its header attributes and pixel type."""
    dtype = _NUMPY_OF_OIIO.get(fmt)
    if dtype is None:
        raise FormatError(f"{path}: pixel type {fmt!r} is not one this project reads")
    nbits = np.dtype(dtype).itemsize * 8
    bits = attrs.get("oiio:BitsPerSample")
    bits = int(bits) if isinstance(bits, int) and 0 < bits <= nbits else nbits
    integer = np.dtype(dtype).kind in "ui"
    return CameraMetadata(exposure_s=_positive(attrs.get("ExposureTime")), iso=_iso_of(attrs), gain=None,
                          bits_per_sample=bits, dtype=dtype, black_level=0.0,
                          white_level=float(np.iinfo(dtype).max) if integer else None,
                          make=_text(attrs.get("Make")), model=_text(attrs.get("Model")))


def _raw_metadata(path: Path, d: _Decoded) -> CameraMetadata:
    """CameraMetadata of a RAW file from its decoding ``d`` (levels, exposure, ISO) and its TIFF
    container's header (Make, Model, what LibRaw did not find)."""
    header = _tiff_container_header(path)
    # the counts read_image returns hold the common black black0; the colour with the highest
    # black saturates first, at white − (its excess over black0)
    white = d.white - (max(d.black) - d.black0)
    return CameraMetadata(exposure_s=d.exposure if d.exposure is not None else _positive(header.get("ExposureTime")),
                          iso=d.iso if d.iso is not None else _iso_of(header), gain=None,
                          bits_per_sample=max(1, int(d.white).bit_length()), dtype="uint16",
                          black_level=d.black0, white_level=float(white),
                          make=_text(header.get("Make")), model=_text(header.get("Model")))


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
