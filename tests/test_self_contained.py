"""Nothing in the repository points outside it: no paths into the reference material
beside the project, no absolute paths of a machine."""

from __future__ import annotations

import subprocess

from tests.conftest import ROOT

PATTERNS = ("../shared/", "/work/shared", "/work/main")


def test_no_tracked_file_points_outside_the_repository():
    files = subprocess.run(["git", "ls-files"], capture_output=True, text=True, cwd=ROOT,
                           check=True).stdout.split()
    this = "tests/test_self_contained.py"
    hits = []
    for name in files:
        path = ROOT / name
        if name == this or not path.is_file():
            continue
        try:
            text = path.read_text()
        except UnicodeDecodeError:
            continue
        hits += [f"{name}: {p}" for p in PATTERNS if p in text]
    assert hits == []
