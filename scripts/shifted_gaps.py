"""Shifted paper passage, structure layer alone: literal (eq. 7) vs path guidance (the README table).

    python scripts/shifted_gaps.py
"""
import numpy as np

from formation_env.config import FormationConfig
from formation_env.geometry import ellipse_polygon_intersection_areas, pack_polygons
from formation_env.scenarios import Scenario
from formation_env.structure_mpc import plan_structure

print("| gap shift dy [m] | guidance | reached (step) | max overlap / ellipse area | max area deviation |")
print("|---|---|---|---|---|")
for dy in (0, 25, -25, 60, -60, 150, -150):
    obs = (((900, 120 + dy), (1100, 120 + dy), (1100, 520 + dy), (900, 520 + dy)),
           ((900, -520 + dy), (1100, -520 + dy), (1100, -120 + dy), (900, -120 + dy)))
    scen = Scenario(name=f"shift{dy}", obstacles=obs, target=(2000.0, dy / 2), uav_start="line")
    for g in ("literal", "path"):
        cfg = FormationConfig(guidance=g)
        p = plan_structure(scen, cfg)
        s = p.states
        areas = ellipse_polygon_intersection_areas(s[:, :2], s[:, 5], s[:, 6], s[:, 4], pack_polygons(scen.obstacles))
        ov = float(np.max(areas.sum(-1) / (np.pi * s[:, 5] * s[:, 6])))
        dev = float(np.max(np.abs(np.pi * s[:, 5] * s[:, 6] / cfg.area0 - 1)))
        r = f"yes ({p.reached_step})" if p.reached_step else "no (600)"
        print(f"| {dy:+d} | {g} | {r} | {100 * ov:.2f} % | {100 * dev:.1f} % |")
