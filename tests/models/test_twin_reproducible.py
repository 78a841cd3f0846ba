"""The twin gives the same bits on every machine: compiled or not, whatever the CPU target.

A different CPU cannot be run here; what differs between machines is the
compiled code (CPU features, FMA) and the libm behind transcendental functions.
The kernel uses neither (models.twin.detmath: IEEE-exact operations only, no
fastmath), so a run compiled for a generic x86-64 target, and the same run as
plain Python (NUMBA_DISABLE_JIT=1: CPython floats, no contraction), must hash the
same as the run compiled for this CPU.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from models.twin.detmath import det_exp, det_log, det_pow, det_sin, fill_standard_normal

ROOT = Path(__file__).resolve().parents[2]
PROBE = """
import hashlib, numpy as np
from models.twin import MachineParams, simulate_machine
t = np.arange(2500) * 250e-6
x = 300 + 20 * (1 - np.cos(2 * np.pi * 2 * t)); y = 300 + 20 * np.sin(2 * np.pi * 2 * t) ** 2
r = simulate_machine(MachineParams.default(), x, y, seed=3)
h = hashlib.sha256()
for a in (r.x_mm, r.y_mm, r.x.position_true_mm, r.y.current_a):
    h.update(np.ascontiguousarray(a).tobytes())
print(h.hexdigest())
"""


def _probe(tmp_path: Path, **env: str) -> str:
    full = {**os.environ, "PYTHONPATH": str(ROOT), **env}
    out = subprocess.run([sys.executable, "-c", PROBE], env=full, cwd=tmp_path,
                         capture_output=True, text=True, timeout=300, check=True)
    return out.stdout.strip().splitlines()[-1]


def test_jit_generic_target_and_pure_python_give_the_same_bits(tmp_path: Path) -> None:
    native = _probe(tmp_path)
    generic = _probe(tmp_path, NUMBA_CPU_NAME="generic",
                     NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    pure = _probe(tmp_path, NUMBA_DISABLE_JIT="1")
    assert len(native) == 64
    assert generic == native
    assert pure == native


@pytest.mark.parametrize("x", [-37.0, -3.3, -1e-9, 0.0, 0.2, 1.0, 5.5])
def test_det_exp_is_accurate(x: float) -> None:
    assert det_exp(x) == pytest.approx(math.exp(x), rel=4e-16)


def test_det_functions_match_libm_to_a_few_ulp() -> None:
    rng = np.random.default_rng(0)
    xs = rng.uniform(-700.0, 700.0, 2000)
    assert max(abs(det_sin(x) - math.sin(x)) for x in xs) < 1e-15
    ys = np.exp(rng.uniform(-30.0, 30.0, 2000))
    assert max(abs(det_log(y) / math.log(y) - 1.0) for y in ys if abs(math.log(y)) > 1e-3) \
        < 1e-15
    zs = rng.uniform(0.01, 40.0, 2000)
    assert max(abs(det_pow(z, 1.6) / z**1.6 - 1.0) for z in zs) < 3e-15


def test_standard_normal_has_unit_variance_and_is_seeded() -> None:
    a = fill_standard_normal(np.random.default_rng(5), 200_001)
    b = fill_standard_normal(np.random.default_rng(5), 200_001)
    np.testing.assert_array_equal(a, b)
    assert abs(a.mean()) < 0.01 and abs(a.std() - 1.0) < 0.01
    assert 0.0025 < np.mean(np.abs(a) > 3.0) < 0.0030   # 2 (1 - Phi(3)) = 0.0027
