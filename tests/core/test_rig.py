"""The rig file as a specification: rig.schema.json describes every key nearfield.rig.read_rig
reads, read_rig validates against it first (one-line ConfigError naming the file and the key
path, the same errors a plain JSON Schema validator finds in the published file), builds the
Rig with the schema's defaults, and takes integers as the schema does (5 and 5.0 alike)."""
from __future__ import annotations

import copy
import datetime
import json
from pathlib import Path

import pytest
import tomli_w
from jsonschema import Draft202012Validator
from referencing import Registry, Resource
from referencing.jsonschema import DRAFT202012

from nearfield.camera import CURVES, SensorResponse
from nearfield.errors import ConfigError
from nearfield.process.calibration import RESPONSE_METHODS as CALIBRATION_METHODS
from nearfield.rig import RESPONSE_METHODS, RIG_FORMAT, RIG_VERSION, read_rig
from nearfield.validation import RIG_SCHEMA, first_error, load_schema, validator

from conftest import deleting as _del
from conftest import setting


def _set(path, value):
    return setting(path, value, create=True)

SCHEMAS = Path(__file__).resolve().parents[2] / "docs" / "schemas"

#: the smallest rig of each setup: only the keys without a default
MINIMAL = {
    "A": {"setup": "A", "z_s": 0.005, "d": 0.1, "grid": {"n_u": 3, "n_v": 2, "h": 0.01},
          "filter": {"basis": "bell", "dual_kind": "shift_invariant"},
          "sensor": {"n_s": 16, "n_t": 8, "pitch": 0.001}},
    "B": {"setup": "B", "z_s": 0.005, "d": 0.5, "grid": {"n_u": 3, "n_v": 2, "h": 0.01},
          "filter": {"basis": "bell", "dual_kind": "shift_invariant"},
          "screen": {"albedo": 0.8, "n_s": 24, "n_t": 12, "pitch": 0.03}},
}
#: every table of each setup, so that each key can be broken
FULL = {
    "A": {**copy.deepcopy(MINIMAL["A"]), "format": RIG_FORMAT, "version": RIG_VERSION, "channels": ["Y"]},
    "B": {**copy.deepcopy(MINIMAL["B"]),
          "camera": {"radiance_gain": 2000.0, "shot_noise_gain": 0.0, "response_method": "debevec",
                     "response": {"bit_depth": 8, "curve": "srgb"}},
          "targets": {"charuco": "targets/charuco.json", "registration": "targets/registration.json",
                      "flat_radiance": 0.05}},
}
FULL["A"]["sensor"].update(scale=2.5e-9, black_level=64, saturation=65000, angular_exponent=1.0)


def _write(folder: Path, doc: dict, name: str = "rig.toml") -> Path:
    path = folder / name
    path.write_text(tomli_w.dumps(doc))
    return path


#: (setup, change to FULL[setup], message after "PATH: ")
BAD_RIGS = [
    ("A", _set(("sensor", "pitch"), -1), "sensor.pitch: -1 is not > 0"),
    ("A", _set(("z_s",), -0.5), "z_s: -0.5 is not ≥ 0"),
    ("A", _set(("d",), 0), "d: 0 is not > 0"),
    ("A", _del("sensor"), "sensor: missing required key"),
    ("A", _del("setup"), "setup: missing required key"),
    ("A", _set(("setup",), "C"), 'setup: "C" is not one of "A", "B"'),
    ("A", _set(("version",), 2), "version: unsupported version 2 (this nearfield reads 1)"),
    ("A", _set(("format",), "nearfield-dataset"), 'format: expected "nearfield-rig", got "nearfield-dataset"'),
    ("A", _set(("channels",), ["R", "G"]), 'channels: expected ["R", "G", "B"] or ["Y"], got ["R", "G"]'),
    ("A", _set(("extra", "x"), 1), "extra: unknown key"),
    ("A", _set(("sensor", "gain"), 2.0), "sensor.gain: unknown key"),
    ("A", _set(("camera", "radiance_gain"), 1.0), "camera: a setup-A rig has no [camera] (setup B has)"),
    ("A", _set(("screen", "albedo"), 0.8), "screen: a setup-A rig has no [screen] (setup B has)"),
    ("A", _set(("targets", "flat_radiance"), 0.05), "targets: a setup-A rig has no [targets] (setup B has)"),
    ("A", _set(("grid", "n_u"), 0.5), "grid.n_u: expected an integer, got 0.5"),
    ("A", _set(("grid", "n_v"), 0), "grid.n_v: 0 is not ≥ 1"),
    ("A", _del("grid", "h"), "grid.h: missing required key"),
    ("A", _set(("grid", "centre"), [0.0]), "grid.centre: expected 2 items, got 1"),
    ("A", _del("filter", "basis"), "filter.basis: missing required key"),
    ("A", _set(("filter", "basis"), "gauss"), 'filter.basis: "gauss" is not one of "bell", "box", "cubic", "tent"'),
    ("A", _set(("filter", "split"), "yes"), 'filter.split: expected true or false, got "yes"'),
    ("A", _set(("filter", "file"), "slides/filters.json"),
     "filter.basis: not allowed beside file (the filters.json it names says what was printed)"),
    ("A", _set(("sensor", "scale"), 0), "sensor.scale: 0 is not > 0"),
    ("A", _set(("sensor", "black_level"), -1), "sensor.black_level: -1 is not ≥ 0"),
    ("A", _set(("sensor", "offset"), "centre"), 'sensor.offset: expected a list, got "centre"'),
    ("B", _set(("sensor", "n_s"), 4), "sensor: a setup-B rig has no [sensor] (setup A has)"),
    ("B", _del("screen"), "screen: missing required key"),
    ("B", _set(("screen", "albedo"), 1.5), "screen.albedo: 1.5 is not ≤ 1"),
    ("B", _set(("screen", "half_size"), [0.3, 0.0]), "screen.half_size[1]: 0.0 is not > 0"),
    ("B", _set(("camera", "response", "bit_depth"), 12), "camera.response.bit_depth: 12 is not one of 8, 16"),
    ("B", _del("camera", "response", "bit_depth"), "camera.response.bit_depth: missing required key"),
    ("B", _set(("camera", "response", "black_level"), 1.0), "camera.response.black_level: 1.0 is not < 1"),
    ("B", _set(("camera", "response", "curve"), "log"),
     'camera.response.curve: "log" is not one of "linear", "gamma", "srgb"'),
    ("B", _set(("camera", "response_method"), "mitsunaga"),
     'camera.response_method: "mitsunaga" is not one of "debevec", "robertson"'),
    ("B", _set(("camera", "radiance_gain"), 0.0), "camera.radiance_gain: 0.0 is not > 0"),
    ("B", _set(("targets", "charuco"), ""), "targets.charuco: expected a non-empty string"),
    ("B", _set(("targets", "flat_radiance"), -0.05), "targets.flat_radiance: -0.05 is not > 0"),
    ("B", _set(("targets", "markers"), "m.json"), "targets.markers: unknown key"),
]


@pytest.mark.parametrize("setup, mutate, message", BAD_RIGS, ids=[m for _, _, m in BAD_RIGS])
def test_bad_rig_files_give_one_line_naming_the_key(tmp_path, setup, mutate, message):
    doc = copy.deepcopy(FULL[setup])
    mutate(doc)
    path = _write(tmp_path, doc)
    with pytest.raises(ConfigError) as info:
        read_rig(path)
    assert str(info.value) == f"{path}: {message}"
    # the published schema, read by a plain validator, finds the same errors as the package's
    assert _reference_errors(doc) == _package_errors(doc) != set()


def test_the_full_rigs_read():
    """FULL is valid, so that each BAD_RIGS case breaks exactly one thing."""
    for doc in FULL.values():
        assert first_error(doc, RIG_SCHEMA) is None
        assert _reference_errors(doc) == set()


def test_a_foreign_table_and_an_error_inside_it_name_the_table(tmp_path):
    """The shallowest error first: the refused table, not the bad key inside it."""
    doc = copy.deepcopy(FULL["A"])
    doc["camera"] = {"radiance_gain": -1.0}
    path = _write(tmp_path, doc)
    with pytest.raises(ConfigError, match=r"rig\.toml: camera: a setup-A rig has no \[camera\]"):
        read_rig(path)


@pytest.mark.parametrize("value, shown", [(float("nan"), "nan"), (float("inf"), "inf"), (float("-inf"), "-inf")])
def test_non_finite_numbers_are_refused(tmp_path, value, shown):
    """TOML has nan and inf; JSON Schema's range keywords let NaN through, the reader does not."""
    doc = copy.deepcopy(MINIMAL["A"])
    doc["grid"]["h"] = value
    path = _write(tmp_path, doc)
    with pytest.raises(ConfigError) as info:
        read_rig(path)
    assert str(info.value) == f"{path}: grid.h: expected a finite number, got {shown}"
    doc = copy.deepcopy(MINIMAL["A"])
    doc["sensor"]["offset"] = [0.0, value]
    with pytest.raises(ConfigError, match=r"sensor\.offset\[1\]: expected a finite number"):
        read_rig(_write(tmp_path, doc))


def test_a_toml_date_is_refused_and_shown(tmp_path):
    doc = copy.deepcopy(MINIMAL["A"])
    doc["d"] = datetime.date(2026, 5, 1)
    path = _write(tmp_path, doc)
    with pytest.raises(ConfigError) as info:
        read_rig(path)
    assert str(info.value) == f"{path}: d: expected a number, got 2026-05-01"
    # validated again every time (no memo key for a document JSON cannot write)
    with pytest.raises(ConfigError):
        read_rig(path)


def test_integers_written_as_floats_are_integers(tmp_path):
    """The schema's integers accept 5.0 (JSON has one number type); the Rig holds ints."""
    doc = copy.deepcopy(FULL["B"])
    doc["grid"].update(n_u=3.0, n_v=2.0)
    doc["screen"].update(n_s=24.0, n_t=12.0)
    doc["camera"]["response"]["bit_depth"] = 8.0
    assert first_error(doc, RIG_SCHEMA) is None
    rig = read_rig(_write(tmp_path, doc))
    ref = read_rig(_write(tmp_path, FULL["B"], "ref.toml"))
    assert (rig.grid.n_u, rig.grid.n_v, rig.screen["n_s"], rig.screen["n_t"]) == (3, 2, 24, 12)
    ints = (rig.grid.n_u, rig.grid.n_v, rig.screen["n_s"], rig.camera["response"]["bit_depth"])
    assert all(type(v) is int for v in ints)
    assert rig.grid == ref.grid and rig.screen == ref.screen and rig.camera == ref.camera
    doc = copy.deepcopy(MINIMAL["A"])
    doc["sensor"].update(n_s=16.0, n_t=8.0)
    s = read_rig(_write(tmp_path, doc)).sensor
    assert (s["n_s"], s["n_t"]) == (16, 8) and type(s["n_s"]) is int


def _defaults(node, where=()):
    """(key path, default) of every property with a default annotation, $refs followed."""
    if "$ref" in node:
        name, _, frag = node["$ref"].partition("#")
        target = load_schema(name or RIG_SCHEMA)
        for part in frag.strip("/").split("/"):
            target = target[part]
        yield from _defaults({**target, **{k: v for k, v in node.items() if k != "$ref"}}, where)
        return
    if "default" in node:
        yield where, node["default"]
    for key, sub in node.get("properties", {}).items():
        yield from _defaults(sub, where + (key,))


def _rig_value(rig, path):
    """The Rig's value for a rig.toml key path (format and version are not kept)."""
    table, *rest = path
    if table == "channels":
        return list(rig.channels)
    if table == "grid":
        return list(rig.grid.middle) if rest == ["centre"] else getattr(rig.grid, rest[0])
    node = {"filter": rig.filter, "sensor": rig.sensor, "camera": rig.camera, "screen": rig.screen}[table]
    for k in rest:
        node = node[k]
    return list(node) if isinstance(node, tuple) else node


def test_the_schema_defaults_are_the_readers(tmp_path):
    """Every default the schema announces is what read_rig fills in for a key left out."""
    schema = load_schema(RIG_SCHEMA)
    found = dict(_defaults(schema))
    assert found.pop(("format",)) == RIG_FORMAT and found.pop(("version",)) == RIG_VERSION
    assert len(found) >= 15
    rigs = {s: read_rig(_write(tmp_path, MINIMAL[s], f"{s}.toml")) for s in "AB"}
    doc = copy.deepcopy(MINIMAL["B"])
    doc["camera"] = {"response": {"bit_depth": 16}}           # the curve's own defaults
    with_response = read_rig(_write(tmp_path, doc, "response.toml"))
    for path, default in found.items():
        rig = with_response if path[0] == "camera" else rigs["A" if path[0] == "sensor" else "B"]
        assert _rig_value(rig, path) == default, path
    # the defaults that depend on other keys (described in words)
    a, b = rigs["A"], rigs["B"]
    assert a.grid.h_v == a.grid.h_u == 0.01 and a.sensor["pitch_t"] == a.sensor["pitch"] == 0.001
    assert (a.sensor["scale"], a.sensor["black_level"], a.sensor["saturation"]) == (None, None, None)
    assert b.screen["pitch_t"] == 0.03 and b.screen["half_size"] == (0.75 * 24 * 0.03, 0.75 * 12 * 0.03)
    assert b.camera == {"radiance_gain": 1.0, "shot_noise_gain": 0.0, "response_method": None, "response": None}
    assert b.targets == {}


def test_file_names_resolve_against_the_rig_folder(tmp_path):
    doc = copy.deepcopy(FULL["B"])
    doc["filter"] = {"file": "slides/filters.json"}
    rig = read_rig(_write(tmp_path, doc))
    assert rig.filter == {"file": str(tmp_path / "slides" / "filters.json")}
    assert rig.targets["registration"] == str(tmp_path / "targets" / "registration.json")
    assert rig.targets["flat_radiance"] == 0.05


def test_the_datasheet_curve_is_a_valid_sensor_response(tmp_path):
    """The reader builds the curve as a whole after the schema (SensorResponse's own checks)."""
    rig = read_rig(_write(tmp_path, FULL["B"]))
    resp = SensorResponse(**rig.camera["response"])
    assert (resp.bit_depth, resp.curve, resp.gamma, resp.full_well, resp.black_level) == (8, "srgb", 2.2, 1.0, 0.0)


def test_enums_are_the_codes():
    schema = load_schema(RIG_SCHEMA)
    d = schema["$defs"]
    assert tuple(d["response"]["properties"]["curve"]["enum"]) == CURVES
    assert tuple(d["camera"]["properties"]["response_method"]["enum"]) == RESPONSE_METHODS == CALIBRATION_METHODS
    assert schema["properties"]["format"]["const"] == RIG_FORMAT
    assert schema["properties"]["version"]["const"] == RIG_VERSION
    assert validator(RIG_SCHEMA) is validator(RIG_SCHEMA)


# -- the published file without the package ---------------------------------------------------

def _retrieve(uri: str) -> Resource:
    return Resource.from_contents(json.loads((SCHEMAS / uri).read_text()), default_specification=DRAFT202012)


#: docs/schemas/rig.schema.json read by a plain Draft 2020-12 validator, $refs resolved as files beside it
_REFERENCE = Draft202012Validator(json.loads((SCHEMAS / RIG_SCHEMA).read_text()), registry=Registry(retrieve=_retrieve))


def _reference_errors(doc) -> set:
    return {(tuple(e.absolute_path), e.validator) for e in _REFERENCE.iter_errors(doc)}


def _package_errors(doc) -> set:
    return {(tuple(e.absolute_path), e.validator) for e in validator(RIG_SCHEMA).iter_errors(doc)}
