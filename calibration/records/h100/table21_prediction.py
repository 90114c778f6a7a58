"""The Table 21 prediction of README.md (this folder): the model at the study's operating optimum at the reduced
preset, and the same scaled by Table 20's measured / simulated cell mass (the soil bin's set-up factor), with a
90 % interval for the mean of a five-repeat soil-bin test. Reads the two run summaries here and Table 20 as shipped.

    python calibration/records/h100/table21_prediction.py
"""
import json
from pathlib import Path

import numpy as np

from warpdem.calibration.gap.bounds import counting_cv
from warpdem.calibration.gap.data import study_data

here = Path(__file__).parent


def seeds(name: str, key: str) -> np.ndarray:
    runs = json.loads((here / name).read_text())["worlds"]
    return np.array([w["results"][key]["value"] if isinstance(w["results"][key], dict) else w["results"][key]
                     for w in runs], float)


real = next(o for o in study_data(["table20_soilbin"]).observations.values() if o.observable == "mean_cell_mass_g")
t20 = np.asarray(real.values, float)
sim20 = seeds("table20_wheel_paper-soft-0.03_3seeds_summary.json", "mean_cell_mass_g")
opt = seeds("table21_optimum_paper-soft-0.03_5seeds_summary.json", "mean_cell_mass_g")
opt_cv = seeds("table21_optimum_paper-soft-0.03_5seeds_summary.json", "cvfu_pct")
k = t20.mean() / sim20.mean()
rel_k = np.hypot(t20.std(ddof=1) / np.sqrt(t20.size) / t20.mean(), sim20.std(ddof=1) / np.sqrt(sim20.size) / sim20.mean())
rel_opt = opt.std(ddof=1) / np.sqrt(opt.size) / opt.mean()
pred = k * opt.mean()
se_model = pred * np.hypot(rel_k, rel_opt)
se_repeats = t20.std(ddof=1) / np.sqrt(t20.size) / t20.mean() * pred  # a five-repeat mean scatters as Table 20's
se = np.hypot(se_model, se_repeats)
print(json.dumps({
    "model_mean_cell_mass_g": [opt.mean(), opt.std(ddof=1), list(np.percentile(opt, [5, 95]))],
    "model_cvfu_pct": [opt_cv.mean(), opt_cv.std(ddof=1), list(np.percentile(opt_cv, [5, 95]))],
    "table20_factor": [k, rel_k],
    "scaled_mean_cell_mass_g": pred, "se_g": se, "interval_90_g": [pred - 1.645 * se, pred + 1.645 * se],
    "counting_cv_pct": {"model": 100 * counting_cv(opt.mean()), "scaled": 100 * counting_cv(pred)},
}, indent=1))
