"""The default identification data of the NARX benchmarks (shared by the bench scripts).

``default_identification_signals()`` runs the shipped identification commands
(:mod:`models.excitation_reference`: the excitation of
:func:`optimizer.excitation.identification_run`, seed 0, 455,559 samples, made
once and rounded to 1 nm) on the default twin
(``simulate_machine(MachineParams.default(), ..., seed=0)``, bit-reproducible on
every machine) and returns the velocity demand and following error of both axes.
The hash of these signals (:func:`models.artifacts.training_data_sha256`) and the
reference file's hash are what the shipped model's card records, so a changed
twin or reference is detected. ``python bench/narx_data.py --write-reference``
regenerates the reference from the excitation code (on this machine's floating
point: only when the excitation itself changes).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from models.artifacts import axis_signals, training_data_sha256
from models.constants import COMMAND_PERIOD_S, IDENTIFICATION_SAMPLES
from models.twin import MachineParams, simulate_machine

IDENT_SEED = 0
TWIN_SEED = 0


@dataclass(frozen=True)
class IdentSignals:
    u_x: np.ndarray
    e_x: np.ndarray
    u_y: np.ndarray
    e_y: np.ndarray
    sha256: str
    machine_fingerprint: str
    generation_time_s: float
    excitation_sha256: str = ""

    @property
    def n(self) -> int:
        return self.u_x.size

    @property
    def n_train(self) -> int:
        return self.n // 2

    def axis(self, ax: str) -> tuple[np.ndarray, np.ndarray]:
        return (self.u_x, self.e_x) if ax == "x" else (self.u_y, self.e_y)

    def split(self, ax: str):
        u, e = self.axis(ax)
        n = self.n_train
        return u[:n], e[:n], u[n:], e[n:]


def default_identification_signals(n_samples: int = IDENTIFICATION_SAMPLES) -> IdentSignals:
    from models.excitation_reference import read_reference

    t0 = time.perf_counter()
    params = MachineParams.default()
    ref = read_reference()
    if n_samples > ref.n_samples:
        raise ValueError(f"the shipped reference has {ref.n_samples} samples, {n_samples} asked")
    xr, yr = ref.x_ref_mm[:n_samples], ref.y_ref_mm[:n_samples]
    twin = simulate_machine(params, xr, yr, seed=TWIN_SEED)
    u_x, e_x, u_y, e_y = axis_signals(xr, yr, twin.x_mm, twin.y_mm, COMMAND_PERIOD_S)
    return IdentSignals(u_x, e_x, u_y, e_y, training_data_sha256(u_x, e_x, u_y, e_y),
                        params.fingerprint(), time.perf_counter() - t0,
                        excitation_sha256=ref.sha256)


def write_reference(n_samples: int = IDENTIFICATION_SAMPLES) -> str:
    """Regenerate the shipped reference from the excitation code; returns its hash."""
    from models.excitation_reference import DEFAULT_REFERENCE_PATH, read_reference
    from models.excitation_reference import write_reference as write
    from optimizer.excitation import identification_run

    sp = identification_run(n_samples, seed=IDENT_SEED).setpoints
    write(sp.x_mm, sp.y_mm, DEFAULT_REFERENCE_PATH,
          source=f"optimizer.excitation.identification_run({n_samples}, seed={IDENT_SEED}), "
                 "commands rounded to 1 nm")
    return read_reference().sha256


def describe() -> dict[str, object]:
    return {
        "source": "models/registry/excitation/identification_seed0.parquet (the commands of "
                  "optimizer.excitation.identification_run(455559, seed=0), 1 nm) on "
                  "models.twin.simulate_machine(MachineParams.default(), seed=0)",
        "ident_seed": IDENT_SEED,
        "twin_seed": TWIN_SEED,
        "split": "first half trains, second half validates",
    }


if __name__ == "__main__":
    import sys

    if "--write-reference" in sys.argv:
        print(f"wrote the reference, sha256 {write_reference()}")
    s = default_identification_signals()
    print(f"generated in {s.generation_time_s:.1f} s, sha256 {s.sha256}")
    for ax in "xy":
        u, e = s.axis(ax)
        print(ax, f"|u|max {np.abs(u).max():.1f} mm/s  e std {e.std():.4f} mm  "
                  f"|e|max {np.abs(e).max():.4f} mm")
