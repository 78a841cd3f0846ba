"""CPU time of one evaluation of each function of the window NLP, with and without jit.

Builds (or loads from the disk cache) the window solver of the default model for
``OcpOptions()`` and ``OcpOptions(jit=True)`` and times ``nlp_hess_l``, ``nlp_jac_g`` and
``nlp_g`` at one random point (the same for both), averaged over ``--repeat`` calls
(``time.process_time``); prints the CPU time of building each solver (with the
compiler's; for jit from the disk cache: the load).

    .venv/bin/python bench/bench_ocp_functions.py
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from optimizer.planning.ocp import OcpOptions, window_solver
from optimizer.planning.pipeline import load_default_model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--solver", default="ipopt", choices=("ipopt",))
    args = ap.parse_args()
    model = load_default_model()
    names = ("nlp_hess_l", "nlp_jac_g", "nlp_g")
    times: dict[bool, dict[str, float]] = {}
    point: dict[str, list[np.ndarray]] = {}
    rng = np.random.default_rng(0)
    for jit in (False, True):
        t = os.times()
        c0 = time.process_time() + t.children_user + t.children_system
        ws, _ = window_solver(model, OcpOptions(solver=args.solver, jit=jit))
        t = os.times()
        build = time.process_time() + t.children_user + t.children_system - c0
        print(f"jit {jit}: build or load CPU {build:.2f} s (with the compiler's)")
        times[jit] = {}
        for name in names:
            f = ws.solver.get_function(name)
            if name not in point:
                point[name] = [0.1 * rng.standard_normal(f.size_in(i)) for i in range(f.n_in())]
            f(*point[name])
            c = time.process_time()
            for _ in range(args.repeat):
                f(*point[name])
            times[jit][name] = 1e3 * (time.process_time() - c) / args.repeat
    print("| function | no jit ms | jit ms | ratio |")
    print("|---|---|---|---|")
    for name in names:
        a, b = times[False][name], times[True][name]
        print(f"| {name} | {a:.2f} | {b:.2f} | {a / b:.2f} |")


if __name__ == "__main__":
    main()
