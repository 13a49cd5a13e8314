"""nearfield for Mitsuba 3 users: a light-field model as a Mitsuba emitter (docs/mitsuba.md).

Importing this module imports Mitsuba and registers the emitter plugin
``nearfield_lightfield`` in the variant that is set, and — through Mitsuba's variant
callback — in every variant set afterwards::

    import mitsuba as mi, nearfield.mitsuba as nfm
    mi.set_variant("llvm_ad_rgb")
    scene = nfm.load_scene("room.xml", model="lamp.exr", emitter_id="lamp")   # or a dict
    img = mi.render(scene, spp=64)

The plugin runs in the JIT variants with RGB or monochrome spectra
(:func:`supported_variants`: ``llvm_ad_rgb``, ``cuda_ad_rgb``, ``llvm_ad_mono``,
``cuda_ad_mono``). In every other variant (``scalar_*``, ``*_spectral``, ``*_polarized``)
the name is registered as well, and a scene naming it fails with one line naming the
supported variants and the current one.

* :func:`emitter_dict` — the scene-dict entry: a ``rectangle`` exactly covering the
  model's support on its sampling plane S, with the emitter attached;
* :func:`xml_fragment` — the same as XML, to paste into a ``<scene>``;
* :func:`load_scene` — an XML file, XML text or scene dict loaded with the library's
  errors as one line, optionally lit by a model replacing (or added beside) an emitter,
  every light-field emitter checked against its rectangle;
* :func:`check_scene` — that check for a scene loaded with ``mi.load_dict`` /
  ``mi.load_file`` (a render checks too, from the rectangle's bounding box, when it
  first traces the emitter: a wrong rectangle is an error, never a black image);
* :func:`register` — the registration for the current variant, explicitly.

This module is a facade above the render stage (it imports :mod:`nearfield.render`);
the core and the stages do not import it, and ``import nearfield`` does not import it
(nor Mitsuba). Mitsuba's command-line tool ``mitsuba`` runs no Python and so cannot load
this (Python) plugin: render such scenes from Python.
"""
from __future__ import annotations

from pathlib import Path

import mitsuba as mi
import numpy as np

from nearfield.backend import configure_llvm
from nearfield.errors import ConfigError
from nearfield.render.emitter import PLUGIN_NAME, check_scene, emitter_dict, emitter_xml
from nearfield.render.emitter import register as _register_emitter
from nearfield.render.emitter import register_if_supported, supported_variants as _supported
from nearfield.render.xml_scene import XmlScene, load_checked, load_xml, xml_scene_dict

__all__ = ["PLUGIN_NAME", "register", "supported_variants", "emitter_dict", "xml_fragment",
           "load_scene", "check_scene"]

configure_llvm()     # a no-op once Dr.Jit is imported; before that, its libLLVM ≥ 16


def register():
    """Register ``nearfield_lightfield`` in the current variant (importing this module does
    it already, for this and every later variant) and return its emitter class; a
    variant it cannot run in is a one-line :class:`~nearfield.errors.ConfigError`."""
    return _register_emitter(mi)


def supported_variants() -> list[str]:
    """The installed Mitsuba variants the plugin runs in."""
    return _supported(mi)


def xml_fragment(model, to_world=None, *, id: str | None = None, sampling_weight: float = 1.0) -> str:
    """The ``<shape type="rectangle">`` element with the ``nearfield_lightfield`` emitter for
    ``model`` (a model file, written as an absolute path, or a LightFieldModel), placed by
    the rigid ``to_world`` (4×4 array or ``ScalarTransform4f``; after the model's own
    pose): the rectangle's exact size and frame, so the scene loads and renders the model."""
    if isinstance(model, (str, Path)):
        model = Path(model).resolve()
    return emitter_xml(model, to_world, id=id, sampling_weight=sampling_weight)


def load_scene(xml_or_dict, *, model=None, emitter_id: str | None = None, to_world=None,
               integrator: dict | None = None, **parameters):
    """A loaded ``mi.Scene`` from a scene dict, an XML file (a path ending ``.xml``) or
    XML text (a string starting with ``<``); ``parameters``: the file's ``$name``
    substitutions. With ``model`` (a model file or a LightFieldModel) the model lights the
    scene: it replaces the emitter ``emitter_id`` (an emitter on a shape takes its shape
    with it) or is added, at the pose ``to_world`` (rigid 4×4 or ``ScalarTransform4f``;
    default: the replaced point, spot or projector light's frame, whose +z is its axis).
    ``integrator``: a scene-dict entry replacing the scene's. A library error — a plugin
    in a variant it cannot run in, a bad model file, a rectangle not the model's support
    (:func:`check_scene`) — is one line."""
    if mi.variant() is None:
        raise ConfigError(f"no Mitsuba variant is set: mi.set_variant({(supported_variants() or ['llvm_ad_rgb'])[0]!r}) "
                          "first")
    register_if_supported(mi)
    if to_world is not None:
        to_world = np.array(getattr(to_world, "matrix", to_world), np.float64).reshape(4, 4)
    if isinstance(xml_or_dict, dict):
        if model is not None or emitter_id is not None or to_world is not None:
            raise ConfigError("load_scene: a scene dict takes the model as an entry "
                              "(emitter_dict(model, to_world)); model, emitter_id and to_world are for XML")
        d = dict(xml_or_dict)
        if integrator is not None:
            d["integrator"] = integrator
        return load_checked(mi, d)
    text = str(xml_or_dict)
    if text.lstrip().startswith("<"):
        return _load_xml_text(text, model, emitter_id, to_world, integrator, parameters)
    scene = XmlScene(Path(text), emitter_id, to_world, dict(parameters))
    if model is None and emitter_id is None and integrator is None:
        loaded = load_xml(mi, scene.path, scene.parameters)
        check_scene(loaded)
        return loaded
    return load_checked(mi, xml_scene_dict(mi, scene, model, integrator=integrator))


def _load_xml_text(text, model, emitter_id, to_world, integrator, parameters):
    """:func:`load_scene` of XML text (``mi.load_string``: relative paths resolve against
    the working directory; errors name ``<string>``)."""
    loaded = load_xml(mi, text, parameters)
    if model is None and emitter_id is None and integrator is None:
        check_scene(loaded)
        return loaded
    scene = XmlScene(Path("<string>"), emitter_id, to_world, dict(parameters))
    return load_checked(mi, xml_scene_dict(mi, scene, model, integrator=integrator, loaded=loaded))


register_if_supported(mi)
