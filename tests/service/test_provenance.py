"""The generic top-level names cannot shadow contourfeed's packages unnoticed.

Real processes: the installed console script and the interpreter, with another
project's package or distribution placed on ``PYTHONPATH``.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from contourfeed import TOP_LEVEL, check_top_level_packages

BIN = Path(sys.executable).parent


def _run(cmd: list[str], pythonpath: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(pythonpath)}
    return subprocess.run(cmd, cwd=pythonpath, env=env, capture_output=True, text=True,
                          timeout=120)


def test_this_environment_passes() -> None:
    check_top_level_packages()


def test_another_projects_package_first_on_the_path_is_refused(tmp_path: Path) -> None:
    for name in TOP_LEVEL:
        run_dir = tmp_path / name
        (run_dir / name).mkdir(parents=True)
        (run_dir / name / "__init__.py").write_text("raise RuntimeError('not ours')\n")
        proc = _run([str(BIN / "contourfeed"), "--help"], run_dir)
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.startswith(f"error: the package {name!r} is imported from "
                                      f"{(run_dir / name).resolve()}"), proc.stderr
        assert "virtual environment" in proc.stderr
        assert "Traceback" not in proc.stderr and "not ours" not in proc.stderr


def test_another_distribution_installing_the_same_name_is_refused(tmp_path: Path) -> None:
    dist = tmp_path / "other_models-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: other-models\nVersion: 1.0\n")
    (dist / "top_level.txt").write_text("models\n")
    code = ("from contourfeed import check_top_level_packages as c, ShadowedPackage\n"
            "try:\n    c()\nexcept ShadowedPackage as e:\n    print(e)\n    raise SystemExit(3)\n")
    proc = _run([sys.executable, "-c", code], tmp_path)
    assert proc.returncode == 3, proc.stdout + proc.stderr
    assert "the distribution other-models also installs a top-level package 'models'" \
        in proc.stdout


def test_serve_refuses_to_start_beside_a_shadowing_package(tmp_path: Path) -> None:
    (tmp_path / "optimizer").mkdir()
    (tmp_path / "optimizer" / "__init__.py").write_text("")
    proc = _run([str(BIN / "contourfeed"), "serve", "--port", "1"], tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "error: the package 'optimizer' is imported from" in proc.stderr
