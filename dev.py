#!/usr/bin/env python3
"""Set everything up and run contourfeed: the two Quickstart commands.

    python3 dev.py serve    # venv + install, then the REST service on 127.0.0.1:8000
    python3 dev.py test     # venv + install (with test extras), PostgreSQL, then pytest

Needs only python3 (3.11, 3.12 or 3.13). The virtual environment lives in ``.venv``
(or where ``CONTOURFEED_VENV`` points, e.g. one per Python version); it is
re-installed when ``pyproject.toml`` changes. ``test`` installs PostgreSQL from
Debian packages when it is missing (as root, with apt-get) and starts a
throwaway server for the tests, and Debian's ``chromium`` for the browser
tests; every other server the tests need (uvicorn,
a Dask scheduler and workers) is started by the tests themselves.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = Path(os.environ.get("CONTOURFEED_VENV", ROOT / ".venv")).resolve()
PY = VENV / "bin" / "python"
SUPPORTED_PYTHONS = ((3, 11), (3, 12), (3, 13))


def run(cmd: list[str], **kw) -> None:
    print("+", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True, **kw)


def ensure_venv(extras: str) -> None:
    here = sys.version_info[:2]
    if here not in SUPPORTED_PYTHONS:
        sys.exit(f"contourfeed needs Python 3.11, 3.12 or 3.13, this is {sys.version.split()[0]}")
    cfg = VENV / "pyvenv.cfg"
    if cfg.exists():
        made_by = next((line.split("=", 1)[1].strip() for line in cfg.read_text().splitlines()
                        if line.startswith("version")), "")
        if tuple(int(p) for p in made_by.split(".")[:2]) != here:
            sys.exit(f"{VENV} was made by Python {made_by}, this is {sys.version.split()[0]}: "
                     f"set CONTOURFEED_VENV to another folder (e.g. "
                     f"CONTOURFEED_VENV=.venv-{here[0]}.{here[1]}) or remove {VENV}")
    if not PY.exists():
        run([sys.executable, "-m", "venv", str(VENV)])
    digest = hashlib.sha256((ROOT / "pyproject.toml").read_bytes() + extras.encode()).hexdigest()
    stamp = VENV / f".installed-{extras or 'base'}"
    if stamp.exists() and stamp.read_text() == digest:
        return
    spec = f".[{extras}]" if extras else "."
    # torch==2.13.0 is pinned in pyproject (a looser pin lets pip pick a newer, larger build).
    run([str(PY), "-m", "pip", "install", "--quiet", "--upgrade", "pip"])
    run([str(PY), "-m", "pip", "install", "--quiet", "-e", spec], cwd=ROOT)
    stamp.write_text(digest)


def find_pg_bin() -> Path | None:
    base = Path("/usr/lib/postgresql")
    if base.is_dir():
        for version in sorted(base.iterdir(), reverse=True):
            if (version / "bin" / "initdb").exists():
                return version / "bin"
    return None


def ensure_postgres_installed() -> Path | None:
    pg_bin = find_pg_bin()
    if pg_bin is None and shutil.which("apt-get") and os.geteuid() == 0:
        env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
        run(["apt-get", "update", "-qq"], env=env)
        run(["apt-get", "install", "-y", "-qq", "postgresql"], env=env)
        pg_bin = find_pg_bin()
    return pg_bin


#: The browser the browser tests drive (Playwright's ``executable_path``): Debian's package,
#: not a browser build Playwright would download.
CHROMIUM = Path("/usr/bin/chromium")


def ensure_chromium_installed() -> bool:
    """Install Debian's ``chromium`` when it is missing (as root, with apt-get)."""
    if not CHROMIUM.exists() and shutil.which("apt-get") and os.geteuid() == 0:
        env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
        run(["apt-get", "update", "-qq"], env=env)
        run(["apt-get", "install", "-y", "-qq", "chromium"], env=env)
    return CHROMIUM.exists()


def start_postgres(pg_bin: Path) -> tuple[str, callable]:
    """Start a throwaway PostgreSQL cluster on a free loopback port."""
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    data = Path(tempfile.mkdtemp(prefix="contourfeed-pg-"))
    as_user: list[str] = []
    if os.geteuid() == 0:  # initdb refuses to run as root
        shutil.chown(data, "postgres", "postgres")
        as_user = ["runuser", "-u", "postgres", "--"]
    run(as_user + [str(pg_bin / "initdb"), "-D", str(data), "-A", "trust", "-U", "postgres"],
        stdout=subprocess.DEVNULL)
    run(as_user + [str(pg_bin / "pg_ctl"), "-D", str(data), "-w", "-l", str(data / "log"),
                   "-o", f"-p {port} -k {data} -h 127.0.0.1", "start"],
        stdout=subprocess.DEVNULL)

    def stop() -> None:
        subprocess.run(as_user + [str(pg_bin / "pg_ctl"), "-D", str(data), "-m", "fast", "stop"],
                       stdout=subprocess.DEVNULL, check=False)
        shutil.rmtree(data, ignore_errors=True)

    return f"postgresql+psycopg://postgres@127.0.0.1:{port}/postgres", stop


def cmd_test(args: list[str]) -> int:
    ensure_venv("test")
    env = dict(os.environ)
    stop = None
    pg_bin = ensure_postgres_installed()
    if pg_bin is not None:
        url, stop = start_postgres(pg_bin)
        env["CONTOURFEED_TEST_POSTGRES_URL"] = url
    else:
        print("warning: PostgreSQL not available; PostgreSQL tests will fail", flush=True)
    if not ensure_chromium_installed():
        print(f"warning: {CHROMIUM} not available; the browser tests will fail", flush=True)
    try:
        t0 = time.time()
        proc = subprocess.run([str(PY), "-m", "pytest", *args], cwd=ROOT, env=env)
        print(f"test suite took {time.time() - t0:.0f} s", flush=True)
        return proc.returncode
    finally:
        if stop is not None:
            stop()


def cmd_serve(args: list[str]) -> int:
    ensure_venv("")
    os.execv(str(VENV / "bin" / "contourfeed"), ["contourfeed", "serve", *args])
    return 0


def main() -> int:
    commands = {"test": cmd_test, "serve": cmd_serve}
    if len(sys.argv) < 2 or sys.argv[1] not in commands:
        print(__doc__)
        return 2
    return commands[sys.argv[1]](sys.argv[2:])


if __name__ == "__main__":
    sys.exit(main())
