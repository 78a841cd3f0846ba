"""The repository stands alone: no tracked file reaches a folder beside it or a machine path."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# A path up and out of the repository into a sibling folder, or an absolute path of a
# development machine (home folders, the usual work folders).
OUTSIDE = re.compile(
    r"\.\./shared\b"
    r"|/ \"shared\" /"
    r"|(?<![\w.])/(?:work|root|home/\w+|Users/\w+)/[\w.-]+"
)


def tracked_text_files() -> list[Path]:
    out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True)
    names = [n for n in out.stdout.decode().split("\0") if n]
    files = []
    for name in names:
        path = ROOT / name
        if path.suffix in {".png", ".parquet", ".safetensors", ".ngc"} or not path.is_file():
            continue
        if path == Path(__file__).resolve():  # its own examples of what is refused
            continue
        files.append(path)
    return files


def test_no_tracked_file_reaches_outside_the_repository():
    hits = []
    for path in tracked_text_files():
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue
        for number, line in enumerate(text.splitlines(), 1):
            if OUTSIDE.search(line):
                hits.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()[:100]}")
    assert not hits, "tracked files name paths outside the repository:\n" + "\n".join(hits)


def test_the_pattern_catches_what_it_must():
    up, work, sibling = "..", "/wo" + "rk", '"sha' + 'red"'
    for bad in [f'p = Path("{up}/shared/toolpaths")', f"x = '{work}/shared/a.ngc'",
                f"root / {sibling} / \"toolpaths\"", "see /root/.venv/bin", "/home/alice/cnc"]:
        assert OUTSIDE.search(bad), bad
    for good in ["tests/data/linuxcnc/g6_homer_v1.ngc", "http://127.0.0.1:8000/docs",
                 "shared by the bench scripts", "/v1/jobs/items"]:
        assert not OUTSIDE.search(good), good
