"""Table 20 at `small`, H100: what the coarse stage that finished shows (the unmodified model's rows and, per
candidate, its predictions over its prior grid), read from a copy of the diagnosis's own store (no simulation).

    python calibration/records/h100/table20_small_coarse_screen.py \
        calibration/records/h100/table20_small_coarse_runs.sqlite > table20_small_coarse_screen.json
"""
import json, shutil, sys, tempfile
from pathlib import Path

import numpy as np
from warpdem.calibration.gap.attribution import Runner, prior_grids, variant_key
from warpdem.calibration.gap.data import study_data
from warpdem.calibration.gap.parameters import catalogue
from warpdem.calibration.store import CampaignStore
from warpdem.scenes.base import get_scene

store_path = sys.argv[1]
copy = Path(tempfile.mkdtemp()) / "runs.sqlite"  # the Runner opens its campaign in the store: never the shipped file
shutil.copy(store_path, copy)
scene = get_scene("metering")
real = study_data()
conds = [c for s, c in real.conditions() if s == "metering"]
effects = "cohesion,size_width,shaft_ripple,delivery_tube,ground_bounce".split(",")
params = ("pair.fertilizer.fertilizer.sliding_friction,pair.fertilizer.fertilizer.rolling_friction,"
          "pair.fertilizer.PLA.sliding_friction,stiffness_scale,shared.all.sliding_friction,"
          "shared.all.rolling_friction,shared.all.restitution,setup.shaft_speed_rpm,setup.working_length_mm,"
          "setup.forward_speed_m_per_s,setup.fertilizer_mass_g").split(",")
cat = catalogue(scene, "small", conds, effects, params, None)
grids = prior_grids(cat, 3)
runner = Runner(scene, "small", conds, list(range(5)), "cpu", None, CampaignStore(copy))
obs = ("mean_cell_mass_g", "cvfu_pct", "mean_mass_flow_g_per_s", "wheel_flow_g_per_s")
def stats(res):
    out = {}
    for o in obs:
        v = np.array([r[o][0] for r in res[0] if o in r], float)
        out[o] = (float(v.mean()), float(v.std(ddof=1)), int(v.size))
    return out
base = stats(runner.cache[variant_key(None)])
rows = {"unmodified": base}
for name, grid in grids.items():
    got = [(g, runner.cache.get(variant_key({name: g}))) for g in grid]
    rows[name] = {"grid": [{**g, **({o: stats(r)[o][0] for o in obs} if r is not None else {"not run": True})}
                           for g, r in got]}
print(json.dumps({"store": store_path, "worlds_in_store": runner.loaded, "rows": rows}, indent=1))
