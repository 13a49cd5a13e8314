"""nearfield.render — see DESIGN §2.

Importing the package registers the light-field emitter plugin ``nearfield_lightfield``
(:mod:`nearfield.render.emitter`) in every Mitsuba variant that
:func:`nearfield.backend.import_mitsuba` sets, and — once Mitsuba is imported — in every
variant ``mi.set_variant`` sets (Mitsuba's variant callback), so scene dicts and XML can
name it; in a variant it cannot run in, the name gives one line saying so. It imports no
Mitsuba itself: Mitsuba users ``import nearfield.mitsuba`` (docs/mitsuba.md).
"""
import sys

from nearfield.backend import on_variant

from .emitter import install_variant_callback, register_if_supported

on_variant(register_if_supported)
if "mitsuba" in sys.modules:
    install_variant_callback(sys.modules["mitsuba"])
