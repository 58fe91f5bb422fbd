"""A non-editable install holds the whole tree: the wheel pip builds from pyproject.toml carries every
module and the annotation page's files. (`make setup` installs editable, which imports from the tree
whatever pyproject lists, so a package left out of `packages` only shows in a wheel.)"""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# Where each installed package's files sit in the repo (pyproject's package-dir).
SOURCES = {"lerobot_p3po": "lerobot_p3po", "lerobot_policy_p3po": "lerobot_policy_p3po",
           "lerobot_p3po/policies": "policies", "lerobot_p3po/processors": "processors"}
SHIPPED = {".py", ".html", ".js", ".css"}


def expected_files(tree: Path) -> set[str]:
    out = set()
    for installed, src in SOURCES.items():
        for f in (tree / src).rglob("*"):
            rel = f.relative_to(tree / src)
            if f.suffix in SHIPPED and "__pycache__" not in rel.parts:
                out.add(f"{installed}/{rel.as_posix()}")
    return out


def test_wheel_holds_every_module_and_the_page(tmp_path):
    # A copy of the tracked files the build reads (the build writes build/ and *.egg-info, which the checkout
    # keeps out of): pyproject, the README it names, the package folders.
    src = tmp_path / "src"
    files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    needed = {"pyproject.toml", "README.md", *SOURCES.values()}
    for f in filter(None, files.split("\0")):
        if f.split("/", 1)[0] not in needed:
            continue
        (src / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / f, src / f)
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", str(src),
                        "-w", str(tmp_path / "dist")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    # setuptools warns (and would drop the files) when package data sits in a directory `packages` leaves out.
    assert "absent from the `packages` configuration" not in r.stderr, r.stderr[-2000:]
    (wheel,) = (tmp_path / "dist").glob("*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    missing = sorted(expected_files(src) - names)
    assert not missing, f"pyproject.toml's packages leave these out of a wheel: {missing}"
    assert any(n.endswith("entry_points.txt") for n in names)
