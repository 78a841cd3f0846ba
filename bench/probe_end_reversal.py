"""``bench/bench_nlp.py`` with one more terminal row in every window: no reversal at ``s_N``.

An ordinary window whose horizon reaches the path end may end at ``s_N = L`` with
``sd_N = 0`` and ``sdd_N < 0`` (the terminal set ``sd_N <= v_ref(s_N)``,
``sdd_N <= min(0, a_ref(s_N))`` bounds both from above only): a state from which every
continuation runs back. Its committed stages then leave the last window no stop. From
``(sd, sdd)`` with ``sdd < 0`` and the path jerk at most ``J`` afterwards, the feed falls
by at least ``sdd^2 / (2 J)`` before the acceleration is back at 0, so a motion that
never runs back needs

    sd_N >= min(sdd_N, 0)^2 / (2 J),        J = the reference jerk (max axis jerk),

the row this probe adds to the window NLP (scaled by the feed scale; after the stage
rows, before the two terminal-set rows; dropped, like those, in the last window, where
the arrival node is held at rest). It patches ``WindowSolver._build_nlp`` and
``_arrival_bounds`` for this process only, then runs ``bench_nlp.main`` with the same
arguments:

    nice -n 5 .venv/bin/python bench/probe_end_reversal.py \
        --files g6_curva_mazatrol_v1-xy.ngc --tolerances 0.02
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

import optimizer.planning.ocp as ocp

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_nlp  # noqa: E402

_build = ocp.WindowSolver._build_nlp
_bounds = ocp._arrival_bounds


def _build_nlp(self: ocp.WindowSolver, n_mono: int, compile_stage: bool = False
               ) -> dict[str, Any]:
    nlp = _build(self, n_mono, compile_stage)
    z_n = nlp["x"][-self.nz:]
    sc = nlp["p"][self._p_off["scale"]]
    sd, sdd = z_n[1] * sc[1], z_n[2] * sc[2]
    row = (sd - ca.fmin(sdd, 0) ** 2 / (2 * sc[3])) / sc[1]
    g = nlp["g"]
    n = g.shape[0]
    nlp["g"] = ca.vertcat(g[:n - 2], row, g[n - 2:])
    self.lbg = np.r_[self.lbg[:-2], 0.0, self.lbg[-2:]]
    self.ubg = np.r_[self.ubg[:-2], np.inf, self.ubg[-2:]]
    return nlp


def _arrival_bounds(ws: ocp.WindowSolver, n: int, s_end: float, lbx: np.ndarray,
                    ubx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    lb, ub, lg, ug = _bounds(ws, n, s_end, lbx, ubx)
    lg[-3] = -np.inf  # at rest the row is identically active
    return lb, ub, lg, ug


ocp.WindowSolver._build_nlp = _build_nlp  # type: ignore[method-assign]
ocp._arrival_bounds = _arrival_bounds

if __name__ == "__main__":
    bench_nlp.main()
