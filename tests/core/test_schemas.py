"""The published file schemas (nearfield/schemas = docs/schemas, nearfield.validation):
valid schemas, every field described, enums equal to the code's, committed datasets and the
docs' examples valid (the rig files' TOML examples also read by read_rig, the captures example
by read_captures), one-line messages naming the JSON path, the package's compiled validators
agreeing with the published files read by a plain JSON Schema validator, load_filter_set
validating against the filters schema, and setup B reading the camera's integers as the
dataset schema accepts them (160 and 160.0 alike)."""
from __future__ import annotations

import functools
import json
import os
import re
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest
from jsonschema import Draft202012Validator
from referencing import Registry, Resource
from referencing.jsonschema import DRAFT202012

import nearfield.io as nio
from nearfield import validation
from nearfield.basis import basis_names
from nearfield.camera import CURVES
from nearfield.dataset import DATASET_FORMAT, DATASET_VERSION, OPTIONAL_BLOCKS, SIGNS, load_dataset
from nearfield.dual import DUAL_KINDS
from nearfield.errors import FormatError
from nearfield.filterpages import PAPER_NAMES
from nearfield.filterset import (ENCODING_CODES, ENCODING_LINEAR, FILTERSET_FORMAT, FilterSetSpec, load_filter_set,
                                 write_filter_set)
from nearfield.model import MODEL_KINDS
from nearfield.modelfile import (ATTRIBUTE, FLOAT16_SCALE_RANGE, MODEL_FORMAT, MODEL_VERSION, STORAGE_ALIASES,
                                 STORAGES, load_model)
from nearfield.process.setup_b import SetupBCalibration
from nearfield.rig import ROLES, read_captures, read_rig
from nearfield.validation import (DATASET_SCHEMA, FILTERS_SCHEMA, MODEL_HEADER_SCHEMA, RIG_SCHEMA, first_error,
                                  load_schema, schema_names, validate)

from conftest import deleting as _del
from conftest import setting as _set

ROOT = Path(__file__).resolve().parents[2]
COMMITTED = sorted((ROOT / "datasets_synthetic").glob("*/dataset.json"))
DOCS = ROOT / "docs"
EXAMPLE = re.compile(r"<!-- schema: (\S+) -->\s*```json\n(.*?)```", re.S)
TOML_EXAMPLE = re.compile(r"<!-- schema: (\S+) -->\s*```toml\n(.*?)```", re.S)
CSV_EXAMPLE = re.compile(r"<!-- captures example -->\s*```csv\n(.*?)```", re.S)
ANNOTATION_ONLY = {"description", "title", "$comment", "errorMessage"}


def _target(ref: str, base: str):
    name, _, frag = ref.partition("#")
    node = load_schema(name or base)
    for part in frag.strip("/").split("/") if frag.strip("/") else []:
        node = node[part]
    return node, name or base


def _properties(node, base: str, where: str = "", seen=()):
    """(path, property subschema, file) of every declared property in a schema, following
    $refs (each target once)."""
    if isinstance(node, list):
        for x in node:
            yield from _properties(x, base, where, seen)
        return
    if not isinstance(node, dict):
        return
    if "$ref" in node and (node["$ref"], base) not in seen:
        target, name = _target(node["$ref"], base)
        yield from _properties(target, name, where, seen + ((node["$ref"], base),))
    for key, value in node.items():
        if key == "properties":
            for prop, sub in value.items():
                yield f"{where}.{prop}", sub, base
                yield from _properties(sub, base, f"{where}.{prop}", seen)
        elif key not in ("$defs", "$ref") and isinstance(value, (dict, list)):
            yield from _properties(value, base, where, seen)


def _described(sub, base: str) -> bool:
    if "description" in sub:
        return True
    return "$ref" in sub and "description" in _target(sub["$ref"], base)[0]


# -- the schemas themselves -----------------------------------------------------------------

def test_every_schema_is_a_valid_draft_2020_12_schema():
    assert set(schema_names()) >= {"common.schema.json", DATASET_SCHEMA, MODEL_HEADER_SCHEMA, FILTERS_SCHEMA,
                                   RIG_SCHEMA}
    for name in schema_names():
        doc = load_schema(name)
        assert doc["$schema"] == "https://json-schema.org/draft/2020-12/schema", name
        Draft202012Validator.check_schema(doc)


@pytest.mark.parametrize("name", [DATASET_SCHEMA, MODEL_HEADER_SCHEMA, FILTERS_SCHEMA, RIG_SCHEMA])
def test_every_field_has_a_description(name):
    props = list(_properties(load_schema(name), name))
    assert len(props) > 20
    missing = [f"{base}: {path}" for path, sub, base in props if not _described(sub, base)]
    assert missing == []


def test_published_schemas_are_the_package_files():
    link = DOCS / "schemas"
    assert link.is_symlink() and os.readlink(link) == "../nearfield/schemas"
    assert sorted(p.name for p in link.iterdir()) == sorted(
        p.name for p in (ROOT / "nearfield" / "schemas").iterdir())


def test_enums_and_constants_are_the_codes():
    ds, mh, common = (load_schema(n) for n in (DATASET_SCHEMA, MODEL_HEADER_SCHEMA, "common.schema.json"))
    assert sorted(common["$defs"]["basis"]["enum"]) == sorted(basis_names())
    assert tuple(common["$defs"]["dualKind"]["enum"]) == DUAL_KINDS
    assert tuple(ds["$defs"]["image"]["properties"]["sign"]["enum"]) == SIGNS
    assert (ds["properties"]["format"]["const"], ds["properties"]["version"]["const"]) == (DATASET_FORMAT,
                                                                                         DATASET_VERSION)
    assert set(OPTIONAL_BLOCKS) <= set(ds["properties"]) and set(ds["required"]) | set(OPTIONAL_BLOCKS) == set(
        ds["properties"])
    assert tuple(ds["$defs"]["camera"]["properties"]["response"]["properties"]["curve"]["enum"]) == CURVES
    assert tuple(mh["properties"]["kind"]["enum"]) == MODEL_KINDS
    assert tuple(mh["properties"]["storage"]["enum"]) == STORAGES + tuple(STORAGE_ALIASES)
    assert (mh["properties"]["format"]["const"], mh["properties"]["version"]["const"]) == (MODEL_FORMAT,
                                                                                         MODEL_VERSION)
    scale = mh["properties"]["storage_scale"]
    assert (scale["minimum"], scale["maximum"]) == FLOAT16_SCALE_RANGE
    fs = load_schema(FILTERS_SCHEMA)["properties"]
    assert fs["format"]["const"] == FILTERSET_FORMAT
    assert tuple(fs["encoding"]["enum"]) == (ENCODING_LINEAR, ENCODING_CODES)
    assert tuple(fs["paper"]["properties"]["name"]["enum"]) == PAPER_NAMES
    assert tuple(fs["pages"]["items"]["properties"]["slides"]["items"]["properties"]["sign"]["enum"]) == SIGNS[:2]


def test_validators_are_compiled_once():
    assert validation.validator(DATASET_SCHEMA) is validation.validator(DATASET_SCHEMA)
    assert validation.validator(MODEL_HEADER_SCHEMA) is validation.validator(MODEL_HEADER_SCHEMA)


# -- what must validate -----------------------------------------------------------------------

@pytest.mark.parametrize("manifest", COMMITTED, ids=[p.parent.name for p in COMMITTED])
def test_committed_datasets_validate(manifest):
    doc = json.loads(manifest.read_text())
    assert first_error(doc, DATASET_SCHEMA) is None
    load_dataset(manifest.parent)


def test_committed_datasets_cover_both_setups_and_the_optional_blocks():
    docs = [json.loads(p.read_text()) for p in COMMITTED]
    assert {d["setup"] for d in docs} == {"A", "B"}
    assert {"sensor", "camera", "screen", "calibration", "truth", "config"} <= {k for d in docs for k in d}
    assert {"registration", "flat", "dark"} <= {k for d in docs for k in d.get("calibration", {})}


@functools.cache
def _fenced(kind: str) -> tuple:
    """(schema name, text) of every ``kind`` ("json" or "toml") example in docs/formats.md."""
    text = (DOCS / "formats.md").read_text()
    found = tuple({"json": EXAMPLE, "toml": TOML_EXAMPLE}[kind].findall(text))
    assert len(found) == text.count(f"```{kind}"), f"every {kind.upper()} example in formats.md names its schema"
    return found


def _examples() -> list[tuple[str, dict]]:
    """(schema name, document) of every JSON example in docs/formats.md (fresh copies)."""
    return [(name, json.loads(body)) for name, body in _fenced("json")]


def _example(schema: str, setup: str | None = None) -> dict:
    (doc,) = [d for n, d in _examples() if n == schema and d.get("setup") == setup]
    return doc


def test_docs_examples_validate():
    examples = _examples()
    assert sorted(n for n, _ in examples) == sorted([DATASET_SCHEMA, DATASET_SCHEMA, MODEL_HEADER_SCHEMA,
                                                     FILTERS_SCHEMA])
    assert sorted(d["setup"] for n, d in examples if n == DATASET_SCHEMA) == ["A", "B"]
    for name, doc in examples:
        assert first_error(doc, name) is None, name
        assert _reference_errors(doc, name) == set()


def _named_files(obj):
    if isinstance(obj, dict):
        for k, v in obj.items():
            if k == "file":
                yield v
            elif k == "files":
                yield from v
            else:
                yield from _named_files(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from _named_files(v)


def test_docs_dataset_examples_pass_the_loaders_own_checks(tmp_path):
    """The examples also satisfy what the loader checks after the schema (shapes, coverage,
    files inside the folder, none named twice): written out with empty stand-ins for the files."""
    for n, (name, doc) in enumerate(e for e in _examples() if e[0] == DATASET_SCHEMA):
        root = tmp_path / f"ds{n}"
        files = list(_named_files({k: doc[k] for k in ("images", "calibration")}))
        for f in files:
            (root / f).parent.mkdir(parents=True, exist_ok=True)
            (root / f).write_bytes(b"")
        (root / "dataset.json").write_text(json.dumps(doc))
        ds = load_dataset(root)
        assert ds.setup == doc["setup"] and len(ds.images) == len(doc["images"])


def test_docs_model_example_is_a_loadable_header(tmp_path):
    head = _example(MODEL_HEADER_SCHEMA)
    g, p = head["geometry"]["grid"], head["geometry"]["pixels"]
    pixels = np.full((g["n_v"] * p["n_t"], g["n_u"] * p["n_s"], len(head["channels"])), 0.25, np.float16)
    path = tmp_path / "m.exr"
    nio.write_image(path, pixels, attributes={ATTRIBUTE: json.dumps(head)}, channel_names=head["channels"])
    m = load_model(path)
    assert m.kind == head["kind"] and m.coefficients.shape == (2, 1, 32, 32, 1)
    assert np.all(m.coefficients == 0.25 / head["storage_scale"])


def test_docs_rig_examples_validate_and_read(tmp_path):
    """Both setups' rig files in formats.md: valid against the schema (package and plain
    validator) and read by read_rig (the filters.json and target files they name are read by
    dataset init, not by read_rig, so they need not exist here)."""
    examples = _fenced("toml")
    assert [n for n, _ in examples] == [RIG_SCHEMA, RIG_SCHEMA]
    docs = [tomllib.loads(body) for _, body in examples]
    assert sorted(d["setup"] for d in docs) == ["A", "B"]
    for n, ((_, body), doc) in enumerate(zip(examples, docs)):
        assert first_error(doc, RIG_SCHEMA) is None
        assert _reference_errors(doc, RIG_SCHEMA) == set()
        path = tmp_path / f"rig{n}.toml"
        path.write_text(body)
        rig = read_rig(path)
        assert rig.setup == doc["setup"] and (rig.grid.n_u, rig.grid.n_v) == (doc["grid"]["n_u"], doc["grid"]["n_v"])
        assert (rig.sensor is None) == (doc["setup"] == "B")


def test_docs_captures_example_reads(tmp_path):
    (body,) = CSV_EXAMPLE.findall((DOCS / "formats.md").read_text())
    path = tmp_path / "captures.csv"
    path.write_text(body)
    rows = read_captures(path)
    assert [r.row for r in rows] == list(range(2, 2 + len(body.strip().splitlines()) - 1))
    assert {r.role for r in rows} <= set(ROLES) and {r.role for r in rows} >= {"position", "dark", "registration"}
    brackets = [r.exposure for r in rows if r.index == (0, 0) and r.sign == "positive"]
    assert brackets == [0.25, 1.0]
    assert next(r for r in rows if r.sign == "negative").exposure is None      # from the file's metadata
    assert all(r.path == tmp_path / r.file for r in rows)


def test_a_written_filter_set_validates(tmp_path):
    """A finite-grid set (per-position scales and files; the docs' example is shift-invariant)."""
    doc = write_filter_set(FilterSetSpec(dual_kind="finite_grid", grid=(2, 1), dpi=60, spacing=0.01), tmp_path)
    saved = nio.read_json(tmp_path / "filters.json")
    assert first_error(saved, FILTERS_SCHEMA) is None
    assert saved["positions"] == json.loads(nio.dumps(doc["positions"]))


# -- what must not -------------------------------------------------------------------------------

SRC = "DS/dataset.json"
#: (setup of the docs' example the document starts from, change, message after "SRC: ")
BAD_DATASETS = [
    ("A", _set(("images", 3, "exposure"), -1), "images[3].exposure: -1 is not > 0"),
    ("A", _del("setup"), "setup: missing required key"),
    ("A", _set(("colour",), 1), "colour: unknown key"),
    ("A", _del("geometry", "grid", "h_u"), "geometry.grid.h_u: missing required key"),
    ("A", _set(("version",), 2), "version: unsupported version 2 (this nearfield reads 1)"),
    ("A", _set(("format",), "nearfield-model"), 'format: expected "nearfield-dataset", got "nearfield-model"'),
    ("A", _set(("images", 0, "sign"), "both"), 'images[0].sign: "both" is not one of "positive", "negative", "signed"'),
    ("A", _set(("images", 1, "index"), [0.5, 1]), "images[1].index[0]: expected an integer, got 0.5"),
    ("A", _set(("images", 1, "index"), [0]), "images[1].index: expected 2 items, got 1"),
    ("A", _set(("images", 2, "file"), ""), "images[2].file: expected a non-empty string"),
    ("A", _set(("filter", "split"), "yes"), 'filter.split: expected true or false, got "yes"'),
    ("A", _set(("filter", "scales", 1, 0), [1.0]), "filter.scales[1][0]: expected 2 items, got 1"),
    ("A", _set(("sensor", "scale"), -1), "sensor.scale: -1 is not > 0"),
    ("A", _set(("sensor", "angular_exponent"), "cos"), 'sensor.angular_exponent: expected a number or null, got "cos"'),
    ("A", _set(("calibration", "dark"), [{"exposure": 1.0}]), "calibration.dark[0].file: missing required key"),
    ("A", _set(("truth",), [1, 2]), "truth: expected an object, got [1, 2]"),
    ("B", _set(("screen", "albedo"), 1.5), "screen.albedo: 1.5 is not ≤ 1"),
    ("B", _set(("camera", "response", "bit_depth"), 12), "camera.response.bit_depth: 12 is not one of 8, 16"),
    ("B", _set(("camera", "response", "black_level"), 1.0), "camera.response.black_level: 1.0 is not < 1"),
    ("B", _set(("camera", "radiance_gain"), 0), "camera.radiance_gain: 0 is not > 0"),
    ("B", _set(("calibration", "registration", "markers", "0"), [[0, 0]] * 3),
     "calibration.registration.markers.0: expected 4 items, got 3"),
    ("B", _set(("calibration", "registration", "markers", "a"), [[0, 0]] * 4),
     'calibration.registration.markers: marker id "a" is not a non-negative integer'),
    ("B", _set(("calibration", "charuco", "board", "squares"), 7), "calibration.charuco.board.squares: unknown key"),
    ("B", _set(("calibration", "response"), {"method": "gauss", "brackets": []}),
     'calibration.response.method: "gauss" is not one of "debevec", "robertson"'),
    ("B", _set(("images", 0, "file"), "x.png"),
     "images[0].file: not allowed in an entry with brackets (each bracket has its own file and exposure)"),
    ("B", _set(("images", 0, "brackets"), []), "images[0].brackets: expected at least 1 item, got 0"),
    ("B", _del("images", 0, "brackets"), "images[0].file: missing required key"),
]


@pytest.mark.parametrize("setup_kind, mutate, message", BAD_DATASETS, ids=[m for _, _, m in BAD_DATASETS])
def test_bad_dataset_documents_give_one_line_naming_the_path(setup_kind, mutate, message):
    doc = _example(DATASET_SCHEMA, setup_kind)
    mutate(doc)
    with pytest.raises(FormatError) as info:
        validate(doc, DATASET_SCHEMA, SRC)
    assert str(info.value) == f"{SRC}: {message}"
    # the published files, read by a plain validator, find the same errors
    assert _reference_errors(doc, DATASET_SCHEMA) == _package_errors(doc, DATASET_SCHEMA) != set()


BAD_HEADERS = [
    (_set(("storage_scale",), 5e-324), "storage_scale: 5e-324 is outside [2^-1000, 2^1000], the scales save_model "
                                       "writes (dividing by it would leave float64's range)"),
    (_set(("pose",), np.eye(3).tolist()), "pose: expected 4 items, got 3"),
    (_set(("units", "length"), "mm"), 'units.length: expected "m", got "mm"'),
    (_set(("kind",), "approximate"), 'kind: "approximate" is not one of "exact", "shift_invariant", "normalised"'),
    (_set(("storage_loss", "zero_fraction"), 1.5), "storage_loss.zero_fraction: 1.5 is not ≤ 1"),
    (_del("metadata"), "metadata: missing required key"),
    (_set(("geometry", "d"), 0.0), "geometry.d: 0.0 is not > 0"),
    (_set(("channels",), []), "channels: expected at least 1 item, got 0"),
]


@pytest.mark.parametrize("mutate, message", BAD_HEADERS, ids=[m[:30] for _, m in BAD_HEADERS])
def test_bad_model_headers_give_one_line_naming_the_path(mutate, message):
    doc = _example(MODEL_HEADER_SCHEMA)
    mutate(doc)
    with pytest.raises(FormatError) as info:
        validate(doc, MODEL_HEADER_SCHEMA, "m.exr")
    assert str(info.value) == f"m.exr: {message}"
    assert _reference_errors(doc, MODEL_HEADER_SCHEMA) == _package_errors(doc, MODEL_HEADER_SCHEMA) != set()


def test_bad_filters_document():
    doc = _example(FILTERS_SCHEMA)
    doc["positions"][0]["files"] = {"negative": "n.png"}
    with pytest.raises(FormatError, match=r"^f\.json: positions\[0\]\.files\.positive: missing required key$"):
        validate(doc, FILTERS_SCHEMA, "f.json")


@pytest.fixture(scope="module")
def small_set(tmp_path_factory):
    """A box set without PDFs (the cheapest: no negative slide, no PDF pages)."""
    out = tmp_path_factory.mktemp("fs") / "set"
    write_filter_set(FilterSetSpec(basis="box", grid=(2, 1), dpi=60, spacing=0.01, pdf=False), out)
    return out


def _copy_with(small_set, tmp_path, mutate):
    out = tmp_path / "set"
    shutil.copytree(small_set, out)
    doc = nio.read_json(out / "filters.json")
    mutate(doc)
    (out / "filters.json").write_text(json.dumps(doc))
    return out


def test_load_filter_set_reads_a_set_without_pdfs(small_set):
    doc = load_filter_set(small_set)
    assert doc == nio.read_json(small_set / "filters.json")
    assert doc["pdf_images"] is None and doc["pages"][0]["pdf"] is None and "negative" not in doc["positions"][0]["files"]
    assert load_filter_set(small_set / "filters.json") == doc


#: (change to a written filters.json, message after "<set>/filters.json: " or a regex for a file)
BAD_FILTER_SETS = [
    (_set(("format",), "nearfield-dataset"), 'format: expected "nearfield-filters", got "nearfield-dataset"'),
    (_set(("version",), 2), "version: unsupported version 2 (this nearfield reads 1)"),
    (_del("positions", 0, "printed"), "positions[0].printed: missing required key"),
    (_del("grid"), "grid: missing required key"),
    (_del("paper"), "paper: missing required key (a document with pages has it)"),
    (_set(("pages", 0, "pdf"), 5), "pages[0].pdf: expected a string or null, got 5"),
    (_set(("pages", 0, "slides", 0, "sign"), "signed"),
     'pages[0].slides[0].sign: "signed" is not one of "positive", "negative"'),
    (_set(("step_wedge", "steps", 0, "code"), 70000), "step_wedge.steps[0].code: 70000 is not ≤ 65535"),
    (_set(("encoding",), "sRGB"), 'encoding: "sRGB" is not one of "linear transmittance", "printer codes through '
                                  'the print model\'s density curve"'),
    (_set(("page",), "page_1.svg"), "page: 'page_1.svg' is not the first page's SVG 'page.svg'"),
    (_set(("positions", 0, "files", "positive"), "../positive.png"),
     "filter image '../positive.png' points outside the filter set's folder"),
]


@pytest.mark.parametrize("mutate, message", BAD_FILTER_SETS, ids=[m[:40] for _, m in BAD_FILTER_SETS])
def test_load_filter_set_refuses_in_one_line(small_set, tmp_path, mutate, message):
    out = _copy_with(small_set, tmp_path, mutate)
    with pytest.raises(FormatError) as info:
        load_filter_set(out)
    assert str(info.value) == f"{out / 'filters.json'}: {message}"


def test_load_filter_set_needs_every_file_it_names(small_set, tmp_path):
    out = tmp_path / "set"
    shutil.copytree(small_set, out)
    for name, what in (("step_wedge.png", "step wedge"), ("positive.png", "filter image"), ("page.svg", "page")):
        (out / name).rename(out / f"{name}.away")
        with pytest.raises(FormatError) as info:
            load_filter_set(out)
        assert str(info.value) == f"{out / name}: {what} listed in {out / 'filters.json'} is missing"
        (out / f"{name}.away").rename(out / name)
    load_filter_set(out)


def test_setup_b_reads_integers_as_the_dataset_schema_accepts_them(tmp_path):
    """camera.width/height and camera.response.bit_depth written 160.0 / 8.0 pass the schema
    (JSON has one number type), so setup B's calibration takes them too, with the same result."""
    src = ROOT / "datasets_synthetic" / "slide_projector_B"
    root = tmp_path / "ds"
    shutil.copytree(src, root, ignore=shutil.ignore_patterns("truth", "config.toml"))
    doc = json.loads((src / "dataset.json").read_text())
    for key in ("truth", "config"):
        doc.pop(key, None)
    (root / "dataset.json").write_text(json.dumps(doc))
    ref = SetupBCalibration.from_dataset(load_dataset(root))
    cam = doc["camera"]
    assert (cam["width"], cam["height"], cam["response"]["bit_depth"]) == (160, 120, 8)
    cam.update(width=160.0, height=120.0)
    cam["response"]["bit_depth"] = 8.0
    assert first_error(doc, DATASET_SCHEMA) is None
    (root / "dataset.json").write_text(json.dumps(doc))
    cal = SetupBCalibration.from_dataset(load_dataset(root))
    assert np.array_equal(cal.response, ref.response) and np.array_equal(cal.H, ref.H)
    assert cal.resampler.image_shape == ref.resampler.image_shape == (120, 160)
    assert np.array_equal(cal.resampler.coverage, ref.resampler.coverage)


def test_the_first_error_is_the_shallowest():
    doc = _example(DATASET_SCHEMA, "B")
    doc["images"][3]["brackets"][1]["exposure"] = 0
    del doc["filter"]
    assert first_error(doc, DATASET_SCHEMA) == ("filter", "missing required key")


def test_a_changed_document_is_validated_again():
    doc = _example(DATASET_SCHEMA, "A")
    assert first_error(doc, DATASET_SCHEMA) is None
    doc["images"][0]["exposure"] = -2.0
    assert first_error(doc, DATASET_SCHEMA) == ("images[0].exposure", "-2.0 is not > 0")


def test_validate_with_a_prefix_names_the_full_path():
    with pytest.raises(FormatError, match=r"^x\.json: geometry\.grid\.n_u: 0 is not ≥ 1$"):
        validate({"z_s": 0, "d": 1, "grid": {"n_u": 0, "n_v": 1, "h_u": 1, "h_v": 1, "u0": 0, "v0": 0},
                  "pixels": {"n_s": 1, "n_t": 1, "pitch_s": 1, "pitch_t": 1, "origins": [[[0, 0]]]}},
                 "common.schema.json#/$defs/geometry", "x.json", where="geometry")


# -- the published files without the package -------------------------------------------------------

def _retrieve(uri: str) -> Resource:
    return Resource.from_contents(json.loads((DOCS / "schemas" / uri).read_text()),
                                  default_specification=DRAFT202012)


_REFERENCE = {}


def _reference_errors(doc, name) -> set:
    """(JSON path, keyword) of every error a plain Draft 2020-12 validator reports for ``doc``
    against docs/schemas/``name``, its $refs resolved as files beside it."""
    if name not in _REFERENCE:
        _REFERENCE[name] = Draft202012Validator(json.loads((DOCS / "schemas" / name).read_text()),
                                                registry=Registry(retrieve=_retrieve))
    return {(tuple(e.absolute_path), e.validator) for e in _REFERENCE[name].iter_errors(doc)}


def _package_errors(doc, name) -> set:
    return {(tuple(e.absolute_path), e.validator) for e in validation.validator(name).iter_errors(doc)}
