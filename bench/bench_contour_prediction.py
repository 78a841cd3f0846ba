"""Contour-error prediction on the butterfly test path (not used in training), paper fig. 13.

The butterfly (:func:`optimizer.geometry.examples.butterfly_curve`) is run with a
feedrate profile under the identification limits (2500 mm/s, 25000 mm/s^2,
500000 mm/s^3 per axis): the jerk-limited kinematic profile at full limits, and
the same profile with a feed override, so slow motion is scored too. For each:

* predicted: the model's free run from the velocity demand, then the
  second-order contour estimate (:func:`optimizer.planning.contour.predict_errors`);
* actual: the twin run, exact contour error by projection
  (:func:`optimizer.verify.verify_on_twin`).

Prints the MSE of predicted vs actual following errors (X, Y) and contour
error, against the paper's 2.6921e-4 mm^2, and writes the fig. 13 plots.

    .venv/bin/python bench/bench_contour_prediction.py [--model DIR] [--out plots]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from models.artifacts import get_model, load_model
from optimizer.geometry.examples import butterfly_curve
from optimizer.planning.contour import predict_errors
from optimizer.planning.limits import MachineLimits
from optimizer.planning.pipeline import jerk_limited_profile, time_scaled
from optimizer.plots import plot_prediction
from optimizer.verify import verify_on_twin

PAPER_CONTOUR_MSE_MM2 = 2.6921e-4


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, default=None, help="model folder (default: shipped)")
    ap.add_argument("--out", type=Path, default=Path("plots"), help="folder for the PNGs")
    args = ap.parse_args()
    model = get_model() if args.model is None else load_model(args.model)
    args.out.mkdir(parents=True, exist_ok=True)
    curve = butterfly_curve()
    limits = MachineLimits()
    t0 = time.perf_counter()
    full = jerk_limited_profile(curve, limits).profile
    print(f"load average {os.getloadavg()[0]:.1f}; butterfly {curve.length:.1f} mm; "
          f"jerk-limited profile {full.duration_s:.3f} s "
          f"({time.perf_counter() - t0:.1f} s to build)")
    print(f"{'profile':<22}{'motion s':>9}{'MSE ex mm2':>12}{'MSE ey mm2':>12}"
          f"{'MSE contour':>13}{'paper':>11}{'max |c| act':>12}{'max |c| pred':>13}")
    for label, factor in (("full limits", 1.0), ("feed override 0.5", 0.5),
                          ("feed override 0.2", 0.2)):
        prof = full if factor == 1.0 else time_scaled(full, factor)
        pred = predict_errors(curve, prof, model)
        act = verify_on_twin(curve, prof, seed=1)
        mse_x = float(np.mean((pred.ex_mm - act.following_error_mm[:, 0]) ** 2))
        mse_y = float(np.mean((pred.ey_mm - act.following_error_mm[:, 1]) ** 2))
        mse_c = float(np.mean((pred.contour_mm - act.contour_error_mm) ** 2))
        print(f"{label:<22}{prof.duration_s:>9.3f}{mse_x:>12.3e}{mse_y:>12.3e}{mse_c:>13.3e}"
              f"{PAPER_CONTOUR_MSE_MM2:>11.3e}{act.max_contour_error_mm:>12.5f}"
              f"{pred.max_contour_error_mm:>13.5f}")
        name = f"fig13_butterfly_{label.replace(' ', '_').replace('.', '')}.png"
        path = plot_prediction(
            t_s=prof.t_s,
            actual={"ex": act.following_error_mm[:, 0], "ey": act.following_error_mm[:, 1],
                    "contour": act.contour_error_mm},
            predicted={"ex": pred.ex_mm, "ey": pred.ey_mm, "contour": pred.contour_mm},
            out_dir=args.out, name=name,
            title=f"butterfly, {label}: predicted (NARX + estimate) vs actual (twin, exact)",
        )
        print(f"  wrote {path}")


if __name__ == "__main__":
    main()
