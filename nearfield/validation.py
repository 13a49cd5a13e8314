"""Validation of nearfield's JSON documents against the published JSON Schemas.

The file formats are specified as JSON Schemas (draft 2020-12) shipped as package data in
``nearfield/schemas`` (published in the repository as ``docs/schemas``, a link to that
folder; prose in ``docs/formats.md``):

* ``dataset.schema.json`` — a dataset folder's ``dataset.json`` (:mod:`nearfield.dataset`);
* ``model-header.schema.json`` — the JSON header ``nearfield:model`` of a model file
  (:mod:`nearfield.modelfile`);
* ``filters.schema.json`` — ``filters.json`` of a printable filter set (written by
  :mod:`nearfield.filterset`; keys it does not list are allowed at its top level);
* ``rig.schema.json`` — the parsed TOML of ``rig.toml``, what a person measures at a real
  rig (:mod:`nearfield.rig`, which raises :class:`~nearfield.errors.ConfigError`: pass
  ``error=`` to :func:`validate`);
* ``common.schema.json`` — definitions the others share (geometry block, basis names, …),
  referenced relatively (``"$ref": "common.schema.json#/$defs/geometry"``) so that the files
  also work together from any folder that holds all of them.

The loaders call :func:`validate` first and check in code only what a schema cannot say
(lengths that depend on other values, files on disk, coverage of the grid).

Messages. The first error (the one nearest the document's top: a missing or ill-typed block
before a bad value inside it; among equally deep ones the first the validator reports)
becomes one line ``SOURCE: PATH: MESSAGE`` naming the JSON path of the bad key, e.g.
``DS/dataset.json: images[3].exposure: -1 is not > 0``; a missing key and an unknown key are
named in the path (``…: setup: missing required key``, ``…: colour: unknown key``). A
subschema may carry the annotation ``errorMessage`` (a string, or an object keyed by the
failing keyword) to say more than the generic message; ``{value}`` in it is replaced by the
offending value.

Documents parsed from TOML may hold values JSON has no type for (dates and times): they fail
any ``type`` the schemas name and are shown in messages in their ISO form.

Each schema is read and compiled once per process (:func:`validator` is cached).
"""
from __future__ import annotations

import datetime
import functools
import hashlib
import json
import re
from importlib import resources

import numpy as np
from jsonschema import Draft202012Validator

from .errors import FormatError

__all__ = ["validate", "first_error", "validator", "load_schema", "schema_names", "shaped_array",
           "DATASET_SCHEMA", "MODEL_HEADER_SCHEMA", "FILTERS_SCHEMA", "RIG_SCHEMA", "COMMON_SCHEMA"]

DATASET_SCHEMA = "dataset.schema.json"
MODEL_HEADER_SCHEMA = "model-header.schema.json"
FILTERS_SCHEMA = "filters.schema.json"
RIG_SCHEMA = "rig.schema.json"
COMMON_SCHEMA = "common.schema.json"
_SUFFIX = ".schema.json"
#: longest rendering of an offending value in a message (characters)
_SHOW_MAX = 60
_KEY = re.compile(r"[A-Za-z0-9_:+\-]+")
#: documents whose validation result is remembered (see :func:`first_error`)
_MEMO_SIZE = 64
_memo: dict = {}
_NOUNS = {"object": "an object", "array": "a list", "string": "a string", "number": "a number",
          "integer": "an integer", "boolean": "true or false", "null": "null"}


def _folder():
    return resources.files("nearfield") / "schemas"


@functools.cache
def schema_names() -> tuple[str, ...]:
    """File names of the shipped schemas (``*.schema.json``), sorted."""
    return tuple(sorted(p.name for p in _folder().iterdir() if p.name.endswith(_SUFFIX)))


@functools.cache
def _contents(name: str) -> dict:
    if name not in schema_names():
        raise FormatError(f"{name}: no such schema in nearfield/schemas (have {', '.join(schema_names())})")
    return json.loads((_folder() / name).read_text(encoding="utf-8"))


def load_schema(name: str) -> dict:
    """The schema document ``name`` (e.g. ``"dataset.schema.json"``) as shipped (a copy)."""
    return json.loads(json.dumps(_contents(name)))


#: keywords that only annotate: a ``$ref`` with nothing else beside it is replaced by its
#: target with these merged in (anything else beside a ``$ref`` keeps the target in an allOf)
_ANNOTATIONS = {"description", "title", "$comment", "errorMessage", "examples", "default"}


def _pointer(document, fragment: str):
    node = document
    for part in (fragment.lstrip("/").split("/") if fragment.strip("/") else []):
        part = part.replace("~1", "/").replace("~0", "~")
        node = node[int(part)] if isinstance(node, list) else node[part]
    return node


def _inline(node, base: str, seen: tuple = ()):
    """``node`` of schema file ``base`` with every ``$ref`` (``#/…`` in the same file or
    ``other.schema.json#/…``) replaced by its target, recursively: a self-contained schema
    that validates the same documents without a reference lookup at every node (the
    schemas are not recursive; a cycle is refused)."""
    if isinstance(node, list):
        return [_inline(x, base, seen) for x in node]
    if not isinstance(node, dict):
        return node
    if "$ref" in node:
        ref = node["$ref"]
        name, _, fragment = ref.partition("#")
        name = name or base
        if (name, fragment) in seen:
            raise FormatError(f"{base}: $ref {ref!r} is recursive")
        target = _inline(_pointer(_contents(name), fragment), name, seen + ((name, fragment),))
        rest = {k: _inline(v, base, seen) for k, v in node.items() if k != "$ref"}
        if isinstance(target, dict) and set(rest) <= _ANNOTATIONS:
            return {**target, **rest}
        return {"allOf": [target], **rest}
    return {k: _inline(v, base, seen) for k, v in node.items() if k != "$defs"}


@functools.cache
def validator(ref: str) -> Draft202012Validator:
    """The compiled validator of a schema file name, or of a reference into one
    (``"common.schema.json#/$defs/geometry"``), its references resolved once (built once per
    process)."""
    name, _, fragment = ref.partition("#")
    return Draft202012Validator(_inline({"$ref": f"{name}#{fragment}"}, name))


def _iso(value):
    """JSON stand-in of a TOML date, time or date-time (its ISO text) for messages."""
    if isinstance(value, (datetime.date, datetime.time)):
        return value.isoformat()
    raise TypeError(f"{type(value).__name__} is not a JSON or TOML value")


def _show(value) -> str:
    if isinstance(value, (datetime.date, datetime.time)):
        text = value.isoformat()
    else:
        text = json.dumps(value, ensure_ascii=False, default=_iso)
    return text if len(text) <= _SHOW_MAX else text[:_SHOW_MAX - 1] + "…"


def _path_text(parts) -> str:
    out = ""
    for p in parts:
        if isinstance(p, int):
            out += f"[{p}]"
        elif _KEY.fullmatch(p):
            out += f".{p}" if out else p
        else:
            out += f"[{json.dumps(p, ensure_ascii=False)}]"
    return out


def _unknown_keys(error) -> list[str]:
    schema, inst = error.schema, error.instance
    props = schema.get("properties", {})
    patterns = [re.compile(p) for p in schema.get("patternProperties", {})]
    return [k for k in inst if k not in props and not any(p.search(k) for p in patterns)]


def _count(n: int, one: str = "item", many: str = "items") -> str:
    return f"{n} {one if n == 1 else many}"


def _describe(error) -> tuple[list, str]:
    """(JSON path parts, message) of one jsonschema error."""
    path = list(error.absolute_path)
    kw, val, inst = error.validator, error.validator_value, error.instance
    schema = error.schema if isinstance(error.schema, dict) else {}
    if kw == "required":
        missing = [k for k in val if k not in inst]
        path.append(missing[0])
        message = "missing required key"
    elif kw == "dependentRequired":
        present = next(k for k, needs in val.items() if k in inst and any(n not in inst for n in needs))
        path.append(next(n for n in val[present] if n not in inst))
        message = f"missing required key (a document with {present} has it)"
    elif kw in ("additionalProperties", "unevaluatedProperties"):
        extra = _unknown_keys(error) or sorted(inst)
        path.append(extra[0])
        message = "unknown key" + (f" (and {len(extra) - 1} more)" if len(extra) > 1 else "")
    elif kw == "type":
        types = val if isinstance(val, list) else [val]
        message = f"expected {' or '.join(_NOUNS.get(t, t) for t in types)}, got {_show(inst)}"
    elif kw == "enum":
        message = f"{_show(inst)} is not one of {', '.join(map(_show, val))}"
    elif kw == "const":
        message = f"expected {_show(val)}, got {_show(inst)}"
    elif kw in ("minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum"):
        op = {"minimum": "≥", "maximum": "≤", "exclusiveMinimum": ">", "exclusiveMaximum": "<"}[kw]
        message = f"{_show(inst)} is not {op} {_show(val)}"
    elif kw in ("minItems", "maxItems"):
        lo, hi = schema.get("minItems"), schema.get("maxItems")
        want = (f"{_count(lo)}" if lo == hi else f"at least {_count(lo)}" if kw == "minItems"
                else f"at most {_count(hi)}")
        message = f"expected {want}, got {len(inst)}"
    elif kw == "minProperties":
        message = f"expected at least {_count(val, 'entry', 'entries')}, got {len(inst)}"
    elif kw == "minLength" and val == 1:
        message = "expected a non-empty string"
    elif kw == "pattern":
        message = f"{_show(inst)} does not match {val}"
    elif kw == "not" or error.schema is False:
        message = f"{_show(inst)} is not allowed here"
    else:
        message = error.message
    custom = schema.get("errorMessage")
    if isinstance(custom, dict):
        custom = custom.get(kw)
    if isinstance(custom, str):
        message = custom.replace("{value}", _show(inst))
    return path, message


def first_error(document, schema: str) -> tuple[str, str] | None:
    """(JSON path, message) of the first error of ``document`` against ``schema`` (a schema
    file name or a reference into one), or None when it is valid. The first error is the one
    nearest the top of the document, then the first in the validator's order. Results are
    remembered for the last :data:`_MEMO_SIZE` documents (keyed by their JSON text), so a
    manifest loaded again in the same process is not validated again; a document holding values
    JSON cannot write (a TOML date) is validated every time."""
    try:
        key = (schema, hashlib.sha256(json.dumps(document).encode()).digest())
    except (TypeError, ValueError):
        key = None
    if key in _memo:
        return _memo[key]
    best = None
    for n, error in enumerate(validator(schema).iter_errors(document)):
        path, message = _describe(error)
        rank = (len(path), n)
        if best is None or rank < best[0]:
            best = (rank, path, message)
    found = None if best is None else (_path_text(best[1]), best[2])
    if key is not None:
        _memo[key] = found
        while len(_memo) > _MEMO_SIZE:
            _memo.pop(next(iter(_memo)))
    return found


def validate(document, schema: str, source, *, where: str = "", error: type[Exception] = FormatError) -> None:
    """Raise ``error`` (:class:`FormatError` unless told: a file; ``ConfigError`` for a config
    a person writes) ``"SOURCE: PATH: MESSAGE"`` (one line) for the first error of
    ``document`` against ``schema`` (see :func:`first_error`); ``where`` is the document's
    own path inside a larger one (e.g. ``"geometry"``), put in front of PATH."""
    found = first_error(document, schema)
    if found is None:
        return
    path, message = found
    if where:
        path = where + (path if path.startswith("[") or not path else "." + path)
    raise error(f"{source}: {path}: {message}" if path else f"{source}: {message}")


def shaped_array(value, shape: tuple[int, ...], source, path: str, names: str) -> np.ndarray:
    """``value`` (nested lists of numbers that passed a schema) as a float64 array of
    ``shape``, whose sizes depend on other values of the document (a schema cannot say
    "n_u × n_v"): :class:`FormatError` ``"SOURCE: PATH: expected shape …"`` naming the sizes
    (``names``, e.g. ``"n_u × n_v × 2"``) otherwise."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):        # ragged lists: rows of different lengths
        a = None
    if a is not None and a.shape == tuple(shape):
        return a
    got = ("×".join(map(str, a.shape)) or "a number") if a is not None else "rows of different lengths"
    raise FormatError(f"{source}: {path}: expected shape {'×'.join(map(str, shape))} ({names}), got {got}")
