"""The presets (sources, setups, scenes, studies) as package data, ``nearfield.configs``:
a wheel install finds them here (:func:`nearfield.app.presets.presets_dir`)."""
