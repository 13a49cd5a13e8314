"""bench/simulate (b): setup B, the planned estimator (direct + exact projection) against a
brute-force Mitsuba volpath render of the full scene, at equal noise.

Scene: configs/slide_projector_B.toml's rig (camera 160×120, no distortion — Mitsuba's
pinhole has none), the centre position's printed positive filter (h/64 raster, the same
mask for both). Noise: relative RMS over lit pixels (≥ 5 % of max) of one image, measured
from two seeds (RMS(a − b)/√2 / mean), so stratified samplers are judged by their real
error. Time to reach 1 % is interpolated from a power-law fit of noise vs spp; the ratio
printed is time(volpath)/time(planned). Both run in this process, on the same machine.
"""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from nearfield.metrics import half_difference_noise

ROOT = Path(__file__).resolve().parents[1]


def _noise(a, b, floor=0.05):
    """Relative RMS noise of ONE of two independent renders a, b."""
    return half_difference_noise(a, b, floor, of="single")


def measure(target: float = 0.01) -> dict:
    from nearfield.acquire.config import load_config
    from nearfield.acquire.simulate import VOLPATH_PRINT_PIXEL, Acquisition
    from nearfield.acquire.transmittance import FilterTransmittance
    from nearfield.acquire.volpath import planned_setup_b, render_setup_b, setup_b_scene

    cfg = load_config(ROOT / "configs" / "slide_projector_B.toml",
                      ["camera.width=160", "camera.height=120", "camera.distortion=[0.0, 0.0, 0.0, 0.0, 0.0]"])
    acq = Acquisition(cfg)
    g, sc = cfg.grid, cfg.screen
    i, j = (g.n_u - 1) // 2, (g.n_v - 1) // 2
    t = FilterTransmittance.for_position(acq.split(i, j), "positive", g.centre(i, j), (g.h_u, g.h_v),
                                         print_pixel=VOLPATH_PRINT_PIXEL)
    cam = dataclasses.replace(cfg.camera.model, distortion=(0.0,) * 5)
    ext = ((sc.centre[0] - sc.half_size[0], sc.centre[0] + sc.half_size[0]),
           (sc.centre[1] - sc.half_size[1], sc.centre[1] + sc.half_size[1]))
    mi = acq.mi

    def planned(spp, seed):
        return planned_setup_b(mi, cfg.source, t, z_s=cfg.setup.z_s, z_m=cfg.z_m, albedo=sc.albedo,
                               camera=cam, spp=spp, seed=seed, sampler="multijitter")

    def volpath(spp, seed):
        scene = setup_b_scene(mi, cfg.source, t, z_s=cfg.setup.z_s, plate_half_size=max(sc.half_size),
                              z_m=cfg.z_m, screen_extent=ext, albedo=sc.albedo, camera=cam, spp=spp,
                              sampler="multijitter")
        return render_setup_b(mi, scene, spp, seed)

    out = {"scene": "slide_projector_B rig, 160×120 camera, centre position, positive printed filter",
           "target_noise": target}
    for name, fn, spps in (("planned", planned, [16, 64, 256]), ("volpath", volpath, [64, 256, 1024])):
        fn(16, 1)                                  # compile outside the timings
        rows = []
        for spp in spps:
            t0 = time.perf_counter()
            a = fn(spp, 11)
            dt = time.perf_counter() - t0
            b = fn(spp, 12)
            rows.append((spp, dt, _noise(a, b)))
        spp_arr = np.array([r[0] for r in rows], float)
        err = np.array([r[2] for r in rows])
        slope, loga = np.polyfit(np.log(spp_arr), np.log(err), 1)
        spp_t = float(np.exp((np.log(target) - loga) / slope))
        sec_per_spp = float(np.mean([r[1] / r[0] for r in rows]))
        out[name] = {"spp": spp_arr.tolist(), "seconds": [r[1] for r in rows], "noise": err.tolist(),
                     "fit_slope": float(slope), "spp_for_target": spp_t,
                     "seconds_for_target": spp_t * sec_per_spp}
    out["equal_noise_ratio"] = out["volpath"]["seconds_for_target"] / out["planned"]["seconds_for_target"]
    return out


if __name__ == "__main__":
    import json
    import nearfield  # noqa: F401
    print(json.dumps(measure(), indent=2))
