"""acquire.config and acquire.planner: TOML presets, extends, --set overrides, strict
errors that name the file and the key, geometry checks, the resolved config, and the
effects planner with its explanation."""
from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w

import nearfield  # noqa: F401
from nearfield.acquire.config import (EFFECTS, UNSUPPORTED_EFFECTS, apply_overrides,
                                      load_config, parse_config, read_config)
from nearfield.acquire.planner import explain, make_plan
from nearfield.errors import ConfigError

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
PRESET = CONFIGS / "slide_projector_A.toml"
PRESET_CI = CONFIGS / "slide_projector_A.ci.toml"


def base_data() -> dict:
    """The merged preset as plain data (a fresh copy each time)."""
    return read_config(PRESET_CI)


def parse(data, source="test.toml"):
    return parse_config(data, source, CONFIGS)


def setup_b(**effects) -> dict:
    """A minimal setup-B config: the preset projector, a screen and a camera."""
    d = base_data()
    d.pop("sensor")
    d["setup"]["kind"] = "B"
    d["screen"] = {"n_s": 40, "n_t": 40, "pitch": 0.012}
    d["camera"] = {"width": 64, "height": 48, "fov": 50.0, "position": [0.3, 0.0, 0.2],
                   "look_at": [0.0, 0.0, 0.9]}
    if effects:
        d["effects"] = dict(effects)
    return d


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


# --------------------------------------------------------------------------------------
# presets
# --------------------------------------------------------------------------------------

def test_preset_values():
    c = load_config(PRESET)
    assert c.path == str(PRESET)
    assert c.source.type_name == "slide_projector"
    assert (c.source.aperture_radius, c.source.focus_distance, c.source.image_width) == (0.02, 3.0, 1.2)
    assert (c.setup.kind, c.setup.z_s, c.setup.d) == ("A", 0.02, 0.88)
    assert c.z_m == pytest.approx(0.90)
    assert (c.grid.n_u, c.grid.n_v, c.grid.h_u, c.grid.h_v) == (9, 7, 0.01, 0.01)
    assert c.grid.u0 == pytest.approx(-0.04) and c.grid.v0 == pytest.approx(-0.03)
    assert (c.filter.basis, c.filter.dual_kind, c.filter.split) == ("bell", "shift_invariant", True)
    assert (c.sensor.n_s, c.sensor.n_t, c.sensor.pitch, c.sensor.pitch_t) == (300, 300, 0.00175, 0.00175)
    assert c.screen is None and c.camera is None
    assert c.effects.enabled() == []
    assert (c.simulation.spp, c.simulation.seed, c.simulation.sampler) == (64, 1, "sobol")
    assert c.evaluation.planes == (0.04, 0.11, 3.0) and c.evaluation.cells == 64


def test_ci_preset_extends_the_full_one():
    full, ci = load_config(PRESET), load_config(PRESET_CI)
    assert (ci.grid.n_u, ci.grid.n_v) == (7, 7) and ci.grid.h_u == full.grid.h_u
    assert (ci.sensor.n_s, ci.sensor.n_t, ci.sensor.pitch) == (48, 48, 0.011)
    assert ci.sensor.pitch_t == 0.011 and ci.sensor.exposure == full.sensor.exposure
    assert (ci.simulation.spp, ci.simulation.truth_spp, ci.simulation.seed) == (64, 64, 1)
    assert ci.evaluation.cells == 24 and ci.evaluation.planes == full.evaluation.planes
    assert ci.source.to_dict() == full.source.to_dict()
    assert ci.setup == full.setup and ci.filter == full.filter


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*.toml")), ids=lambda p: p.name)
def test_every_preset_loads_plans_and_round_trips(path):
    """to_dict() is the resolved config saved beside every output: written as TOML and
    parsed again it gives the same config."""
    c = load_config(path)
    plan = make_plan(c)
    assert plan.estimator in ("direct", "volpath", "light")
    d = c.to_dict()
    text = tomli_w.dumps(d)
    again = parse_config(tomllib.loads(text), "resolved.toml", path.parent)
    assert again.to_dict() == d
    assert parse_config(copy.deepcopy(d), "resolved.toml", path.parent).to_dict() == d


def test_resolved_config_fills_defaults():
    d = load_config(PRESET_CI).to_dict()
    assert set(d) == {"source", "setup", "grid", "filter", "effects", "simulation", "evaluation", "sensor"}
    assert d["grid"] == {"n_u": 7, "n_v": 7, "h": 0.01, "h_v": 0.01, "centre": [0.0, 0.0]}
    assert d["filter"]["print"] == {"t_min": 0.0, "t_max": 1.0, "levels": 0}
    assert set(d["effects"]) == set(EFFECTS) and not any(d["effects"].values())
    assert d["simulation"]["truth_max_spp"] == 65536 and d["sensor"]["dark_frames"] == 4


def test_setup_b_round_trips():
    c = parse(setup_b())
    assert c.sensor is None and c.screen is not None and c.camera is not None
    assert c.screen.half_size == pytest.approx((0.75 * 40 * 0.012, 0.75 * 40 * 0.012))
    d = c.to_dict()
    assert "camera" in d and "screen" in d and "sensor" not in d
    assert parse_config(tomllib.loads(tomli_w.dumps(d)), "again.toml", CONFIGS).to_dict() == d


# --------------------------------------------------------------------------------------
# extends
# --------------------------------------------------------------------------------------

def test_extends_deep_merges_chain(tmp_path):
    write(tmp_path / "base.toml", (PRESET.read_text(encoding="utf-8")))
    write(tmp_path / "sub" / "mid.toml", 'extends = "../base.toml"\n[grid]\nn_u = 11\n'
                                        '[source]\nradiance = [2.0, 2.0, 2.0]\n[filter.print]\nlevels = 8\n')
    leaf = write(tmp_path / "sub" / "leaf.toml", 'extends = "mid.toml"\n[grid]\nh = 0.008\n'
                                                '[simulation]\nseed = 9\n')
    c = load_config(leaf)
    assert (c.grid.n_u, c.grid.n_v, c.grid.h_u) == (11, 7, 0.008)       # leaf, mid, base
    assert c.source.radiance == (2.0, 2.0, 2.0) and c.source.focus_distance == 3.0
    assert c.filter.print_model.levels == 8 and c.filter.basis == "bell"
    assert c.simulation.seed == 9 and c.simulation.spp == 64
    assert c.path == str(leaf)


def test_extends_errors(tmp_path):
    a = write(tmp_path / "a.toml", 'extends = "b.toml"\n')
    write(tmp_path / "b.toml", 'extends = "a.toml"\n')
    with pytest.raises(ConfigError, match="includes itself"):
        load_config(a)
    selfish = write(tmp_path / "self.toml", 'extends = "self.toml"\n')
    with pytest.raises(ConfigError, match="includes itself"):
        load_config(selfish)
    missing = write(tmp_path / "m.toml", 'extends = "nowhere.toml"\n')
    with pytest.raises(ConfigError, match=r"nowhere\.toml: config file not found"):
        load_config(missing)
    bad = write(tmp_path / "n.toml", "extends = 3\n")
    with pytest.raises(ConfigError, match=r"n\.toml: extends: expected a file name, got 3"):
        load_config(bad)
    broken = write(tmp_path / "broken.toml", "[grid\nn_u = 1\n")
    with pytest.raises(ConfigError, match=r"broken\.toml: invalid TOML"):
        load_config(broken)
    with pytest.raises(ConfigError, match=r"absent\.toml: config file not found"):
        load_config(tmp_path / "absent.toml")
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ConfigError, match=r"bin\.toml: not a UTF-8 text file"):
        load_config(binary)


# --------------------------------------------------------------------------------------
# --set overrides
# --------------------------------------------------------------------------------------

def test_apply_overrides_types():
    d = apply_overrides({"grid": {"n_u": 1}}, [
        "grid.n_u=5", "setup.d = 0.5", "filter.split=false", "effects.sensor_noise=true",
        'source.slide="my slide.png"', "source.texture=plain.png", "source.radiance=[1, 2.5, 3]",
        "simulation.sampler=ldsampler", "evaluation.planes=[0.1, 0.2]", "camera.response.bit_depth=8",
        "source.name=a=b"])
    assert d["grid"]["n_u"] == 5 and type(d["grid"]["n_u"]) is int
    assert d["setup"]["d"] == 0.5 and type(d["setup"]["d"]) is float
    assert d["filter"]["split"] is False and d["effects"]["sensor_noise"] is True
    assert d["source"]["slide"] == "my slide.png"
    assert d["source"]["texture"] == "plain.png"          # bare word: a string
    assert d["source"]["radiance"] == [1, 2.5, 3]
    assert d["simulation"]["sampler"] == "ldsampler"
    assert d["evaluation"]["planes"] == [0.1, 0.2]
    assert d["camera"]["response"]["bit_depth"] == 8       # nested tables are created
    assert d["source"]["name"] == "a=b"                    # only the first '=' splits


def test_apply_overrides_does_not_mutate_and_orders():
    data = {"grid": {"n_u": 1}}
    out = apply_overrides(data, ["grid.n_u=2", "grid.n_u=3"])
    assert data == {"grid": {"n_u": 1}} and out["grid"]["n_u"] == 3
    assert apply_overrides(data, None) == data and apply_overrides(data, ()) is not data


@pytest.mark.parametrize("item,match", [("grid.n_u", "expected key.path=value"),
                                        ("=5", "empty key"), ("grid..n_u=5", "empty key"),
                                        ("grid.=5", "empty key"),
                                        ("setup.kind.x=1", "kind is not a table")])
def test_apply_overrides_errors(item, match):
    with pytest.raises(ConfigError, match=match):
        apply_overrides({"setup": {"kind": "A"}}, [item])


def test_overrides_are_validated_like_the_file():
    c = load_config(PRESET_CI, ["grid.n_u=7", "simulation.spp=36", "filter.basis=cubic",
                                "source.radiance=2"])
    assert c.grid.n_u == 7 and c.simulation.spp == 36 and c.filter.basis == "cubic"
    assert c.source.radiance == (2.0, 2.0, 2.0)
    for item, match in [("grid.n_u=5.5", r"grid\.n_u: expected an integer, got 5\.5"),
                        ("filter.split=yes", r"filter\.split: expected true/false, got 'yes'"),
                        ("setup.z_s=inf", r"setup\.z_s: expected a finite number"),
                        ("grid.bogus=1", r"grid\.bogus: unknown key"),
                        ("extends=x.toml", r"extends: unknown key")]:
        with pytest.raises(ConfigError, match=rf"slide_projector_A\.ci\.toml: {match}"):
            load_config(PRESET_CI, [item])


# --------------------------------------------------------------------------------------
# strict errors naming the file and key
# --------------------------------------------------------------------------------------

@pytest.mark.parametrize("where", ["", "source", "setup", "grid", "filter", "filter.print", "sensor",
                                   "simulation", "evaluation"])
def test_unknown_key_names_file_and_key(tmp_path, where):
    path = write(tmp_path / "typo.toml", f'extends = "{PRESET_CI}"\n'
                 + (f"[{where}]\n" if where else "") + "colour = 1\n")
    key = f"{where}.colour" if where else "colour"
    with pytest.raises(ConfigError, match=rf"typo\.toml: {key}: unknown key"):
        load_config(path)


def test_unknown_effect_names_it(tmp_path):
    path = write(tmp_path / "fx.toml", f'extends = "{PRESET_CI}"\n[effects]\nmotion_blur = true\n')
    with pytest.raises(ConfigError, match=r"fx\.toml: effects\.motion_blur: unknown effect; known: print_model"):
        load_config(path)


@pytest.mark.parametrize("where", ["screen", "camera", "camera.response"])
def test_unknown_key_setup_b_tables(where):
    d = setup_b()
    node = d
    for p in where.split("."):
        node = node.setdefault(p, {})
    node["colour"] = 1
    with pytest.raises(ConfigError, match=rf"b\.toml: {where}\.colour: unknown key"):
        parse(d, "b.toml")


def test_tables_of_the_other_setup_are_errors():
    d = base_data()
    d["camera"] = {"width": 4, "height": 4, "fov": 40.0}
    with pytest.raises(ConfigError, match=r"camera: only setup B has a screen and a camera"):
        parse(d)
    d = setup_b()
    d["sensor"] = {}
    with pytest.raises(ConfigError, match=r"sensor: setup B records with \[camera\]"):
        parse(d)
    d = setup_b()
    d.pop("camera")
    with pytest.raises(ConfigError, match=r"camera: missing required key"):
        parse(d)


def _set(d, key, value):
    *path, last = key.split(".")
    node = d
    for p in path:
        node = node.setdefault(p, {})
    if value is None:
        node.pop(last, None)
    else:
        node[last] = value
    return d


@pytest.mark.parametrize("key,value,match", [
    ("setup.d", 0, r"setup\.d: must be > 0"),
    ("setup.d", -0.3, r"setup\.d: must be > 0"),
    ("setup.d", "far", r"setup\.d: expected a finite number"),
    ("setup.kind", "C", r"setup\.kind: must be one of A, B"),
    ("setup.z_s", -0.01, r"setup\.z_s = -0\.01 cuts through the source"),
    ("grid.n_u", 2, r"grid\.n_u: the grid does not cover the source"),
    ("grid.n_v", 3, r"grid\.n_v: the grid does not cover the source"),
    ("grid.h", 0.002, r"grid\.n_u: the grid does not cover the source"),
    ("grid.h", 0.0, r"grid\.h: must be > 0"),
    ("grid.n_u", 0, r"grid\.n_u: must be ≥ 1"),
    ("simulation.spp", 0, r"simulation\.spp: must be ≥ 1"),
    ("simulation.spp", 2.0, r"simulation\.spp: expected an integer"),
    ("simulation.sampler", "halton", r"simulation\.sampler: must be one of"),
    ("simulation.estimator", "bdpt", r"simulation\.estimator: must be one of auto, direct, volpath"),
    ("effects.occluders", True, r"effects\.occluders: not simulated yet"),
    ("effects.spectral", True, r"effects\.spectral: not simulated yet"),
    ("effects.print_model", 1, r"effects\.print_model: expected true/false"),
    ("filter.basis", "sinc", r"filter\.basis: must be one of"),
    ("filter.dual_kind", "exact", r"filter\.dual_kind: must be one of"),
    ("filter.print.t_max", 1.5, r"filter\.print\.t_max: must be ≤ 1"),
    ("evaluation.planes", [0.01, 0.5], r"evaluation\.planes: truth plane z = 0\.01 must lie beyond S"),
    ("evaluation.half_width", [0.1], r"evaluation\.half_width: give one half-width per plane \(3\)"),
    ("evaluation.half_width", [0.1, 0.0, 0.2], r"evaluation\.half_width: half-widths must be > 0"),
    ("sensor.n_s", -1, r"sensor\.n_s: must be ≥ 1"),
    ("source", None, r"source: missing required key"),
])
def test_bad_values_name_the_key(key, value, match):
    with pytest.raises(ConfigError, match=rf"^bad\.toml: {match}"):
        parse(_set(base_data(), key, value), "bad.toml")


def test_ldsampler_needs_power_of_four():
    d = _set(base_data(), "simulation.sampler", "ldsampler")
    for spp in (32, 8, 2, 48):
        with pytest.raises(ConfigError, match=rf"simulation\.spp: must be a power of 4 .*got {spp}"):
            parse(_set(copy.deepcopy(d), "simulation.spp", spp))
    for spp in (1, 4, 16, 64, 256):
        assert parse(_set(copy.deepcopy(d), "simulation.spp", spp)).simulation.spp == spp


def test_sobol_sampler_needs_power_of_two():
    d = _set(base_data(), "simulation.sampler", "sobol")
    for spp in (48, 3, 100):
        with pytest.raises(ConfigError, match=rf"simulation\.spp: must be a power of 2 .*got {spp}"):
            parse(_set(copy.deepcopy(d), "simulation.spp", spp))
    with pytest.raises(ConfigError, match=r"simulation\.truth_spp: must be a power of 2 .*got 300"):
        parse(_set(copy.deepcopy(d), "simulation.truth_spp", 300))
    for spp in (1, 2, 32, 128):
        assert parse(_set(copy.deepcopy(d), "simulation.spp", spp)).simulation.spp == spp


def test_sobol_sampler_cannot_drive_the_traced_reflector():
    """Mitsuba's integrator behind the flashlight needs a Mitsuba sampler: refused when the
    config is read, before anything is written, naming the key."""
    with pytest.raises(ConfigError, match=r"flashlight_A\.ci\.toml: simulation\.sampler: 'sobol' cannot drive "
                                          r"the traced reflector"):
        load_config(CONFIGS / "flashlight_A.ci.toml", ['simulation.sampler="sobol"'])
    assert load_config(CONFIGS / "flashlight_A.ci.toml").simulation.sampler == "multijitter"


def test_source_behind_or_through_the_plate():
    # a disk 5 cm in front of the lens plane, the filter at 2 cm: S cuts the source
    d = base_data()
    d["source"] = {"type": "lambertian_disk", "radius": 0.01, "z": 0.05}
    with pytest.raises(ConfigError, match=r"setup\.z_s = 0\.02 cuts through the source .*z = 0\.05"):
        parse(d)
    d["setup"]["z_s"] = 0.06
    d["evaluation"]["planes"] = [0.1, 0.5]
    assert parse(d).setup.z_s == 0.06
    # the default LED cluster's tilted LEDs reach slightly above z = 0
    d = setup_b()
    d["source"] = {"type": "led_cluster"}
    d["setup"]["z_s"] = 0.0001
    d["evaluation"]["planes"] = [0.1]
    with pytest.raises(ConfigError, match=r"setup\.z_s = 0\.0001 cuts through the source"):
        parse(d)


def test_grid_coverage_uses_the_sensor_extent():
    """A hemispherical emitter: a wider sensor sees light crossing S further out, so the
    same grid stops covering (in u only: the sensor grows along s)."""
    ok = _set(_set(base_data(), "grid.n_u", 5), "grid.n_v", 5)
    ok["source"] = {"type": "lambertian_disk", "radius": 0.01}
    assert parse(ok).grid.n_u == 5
    with pytest.raises(ConfigError, match=r"grid\.n_u: the grid does not cover the source"):
        parse(_set(copy.deepcopy(ok), "sensor.n_s", 200))
    assert parse(_set(copy.deepcopy(ok), "sensor.n_t", 60)).sensor.n_t == 60
    # the projector's beam cone bounds the crossing whatever the sensor size
    assert parse(_set(base_data(), "sensor.n_s", 200)).sensor.n_s == 200


def test_camera_behind_the_screen():
    d = setup_b()
    d["camera"]["position"] = [0.3, 0.0, 1.0]
    with pytest.raises(ConfigError, match=r"camera\.position: the camera \(z = 1\.0\) must be in front of the screen"):
        parse(d)


# --------------------------------------------------------------------------------------
# planner
# --------------------------------------------------------------------------------------

def test_plan_for_presets_is_direct():
    for path in (PRESET, PRESET_CI):
        c = load_config(path)
        p = make_plan(c)
        assert p.estimator == "direct" and p.camera is None and p.source_transport == "analytic"
        assert p.positions == c.grid.n_u * c.grid.n_v and p.images == 2 * p.positions
        assert p.samples_per_image == c.sensor.n_s * c.sensor.n_t * c.simulation.spp
        assert p.effects_on == [] and p.effects_off == list(EFFECTS)
        assert any(r.startswith("direct:") for r in p.reasons)


@pytest.mark.parametrize("effect", ["stray_light", "non_lambertian_screen"])
def test_screen_effects_need_setup_b(effect):
    c = parse(_set(base_data(), f"effects.{effect}", True), "a.toml")
    with pytest.raises(ConfigError, match=rf"a\.toml: effects\.{effect} needs setup B"):
        make_plan(c)


@pytest.mark.parametrize("effect", ["stray_light", "non_lambertian_screen"])
def test_screen_effects_choose_volpath_in_setup_b(effect):
    c = parse(setup_b(**{effect: True}), "b.toml")
    p = make_plan(c)
    assert p.estimator == "volpath" and p.camera == "path traced"
    assert p.effects_on == [effect] and effect not in p.effects_off
    assert p.samples_per_image == 64 * 48 * c.simulation.spp
    assert any("volpath" in r and effect in r for r in p.reasons)


def test_setup_b_without_screen_effects_is_projection():
    p = make_plan(parse(setup_b()))
    assert p.estimator == "direct" and p.camera == "projection"


def test_estimator_requests():
    c = parse(setup_b(stray_light=True) | {"simulation": {"estimator": "direct"}})
    with pytest.raises(ConfigError, match=r'simulation\.estimator = "direct" cannot simulate effects\.stray_light'):
        make_plan(c)
    assert make_plan(parse(_set(setup_b(), "simulation.estimator", "volpath"))).estimator == "volpath"
    with pytest.raises(ConfigError, match=r'simulation\.estimator = "volpath" needs setup B'):
        make_plan(parse(_set(base_data(), "simulation.estimator", "volpath")))


def test_point_and_traced_sources_transport():
    d = base_data()
    d["source"] = {"type": "goniometric", "ies": "ies/downlight_example.ies"}
    d["evaluation"]["planes"] = [0.1]
    p = make_plan(parse(d))
    assert p.estimator == "direct" and p.source_transport == "point"
    assert any("point source" in r for r in p.reasons)
    d["source"] = {"type": "reflector_flashlight"}
    p = make_plan(parse(d))
    assert p.source_transport.startswith("traced by Mitsuba path (depth")
    p2 = make_plan(parse(_set(d, "effects.source_interreflection", True)))
    assert "full path depth" in p2.source_transport


def test_unsplit_filter_counts_one_image_per_position():
    d = _set(_set(base_data(), "filter.split", False), "filter.basis", "box")
    p = make_plan(parse(d))
    assert p.images == p.positions


@pytest.mark.parametrize("basis, split, words", [("bell", False, "negative lobes"),
                                                 ("box", True, "nothing to split")])
def test_split_must_match_the_sign_of_the_dual(basis, split, words):
    d = _set(_set(base_data(), "filter.split", split), "filter.basis", basis)
    with pytest.raises(ConfigError, match=f"filter.split: .*{words}"):
        parse(d)


@pytest.mark.parametrize("effects", [{}, {"sensor_noise": True, "print_model": True},
                                     {"sensor_angular_response": True}])
def test_explain_mentions_every_effect_and_the_estimator(effects):
    d = base_data()
    d["effects"] = dict(effects)
    c = parse(d, "cfg.toml")
    p = make_plan(c)
    text = explain(c, p)
    assert text.splitlines()[0] == "plan for cfg.toml"
    assert "estimator: direct" in text
    on = next(line for line in text.splitlines() if line.startswith("  effects on:"))
    off = next(line for line in text.splitlines() if line.startswith("  effects off"))
    for k in EFFECTS:
        assert (k in on) == (k in effects) and (k in off) == (k not in effects), k
    for k in effects:
        assert f"+ {k}: {EFFECTS[k]}" in text
    assert f"{p.images} images" in text and "seed 1" in text
    assert "truth: irradiance on planes z = 0.04, 0.11, 3 m" in text


def test_explain_setup_b_volpath():
    c = parse(setup_b(stray_light=True, camera_vignetting=True), "b.toml")
    text = explain(c, make_plan(c))
    assert "estimator: volpath; camera: path traced" in text
    assert "+ stray_light:" in text and "+ camera_vignetting:" in text
    assert "setup B" in text


def test_unsupported_effects_are_known_effects():
    assert set(UNSUPPORTED_EFFECTS) <= set(EFFECTS)
    assert np.all([isinstance(v, str) and v for v in EFFECTS.values()])


def test_sensor_noise_is_declared_once_and_configs_resolve_to_the_committed_text():
    """The [sensor] noise fields come from nearfield.camera.SensorNoise; the resolved config
    still writes every key in the committed datasets' order (their config.toml is hashed)."""
    import dataclasses

    import tomli_w

    from nearfield.acquire.config import SensorConfig
    from nearfield.camera import NOISE_FIELDS, SensorNoise, SensorResponse
    assert issubclass(SensorConfig, SensorNoise) and issubclass(SensorResponse, SensorNoise)
    assert sorted(f.name for f in dataclasses.fields(SensorConfig)) == sorted(SensorConfig.TOML_ORDER)
    assert set(NOISE_FIELDS) <= set(SensorConfig.TOML_ORDER)
    root = Path(__file__).resolve().parents[2] / "datasets_synthetic"
    for folder in sorted(p for p in root.iterdir() if (p / "config.toml").is_file()):
        assert tomli_w.dumps(load_config(folder / "config.toml").to_dict()) == \
            (folder / "config.toml").read_text(encoding="utf-8"), folder.name
