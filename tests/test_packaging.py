"""What an installed distribution shows its user: versions, a licence, a numba cache that
follows the sources."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

from prc_control.shared.numba_cache import source_hash
from prc_control.shared.version import version
from tests.conftest import ROOT, run_cli


def test_both_programs_print_their_version():
    for tool in ("prc-edge", "prc-host"):
        proc = run_cli(tool, "--version")
        assert proc.stdout.strip() == f"{tool} {version()}" and version() != "0+unknown"


def test_the_licence_named_in_pyproject_is_shipped():
    assert 'license = "MIT"' in (ROOT / "pyproject.toml").read_text()
    assert (ROOT / "LICENSE").read_text().startswith("MIT License")
    assert (ROOT / "CHANGELOG.md").exists()


def test_without_a_cache_dir_numba_caches_under_the_version_and_source_hash(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    proc = subprocess.run([sys.executable, "-c", "import edge, os, numba.core.config as c; "
                           "print(os.environ['NUMBA_CACHE_DIR']); print(c.CACHE_DIR)"],
                          capture_output=True, text=True, env=env, cwd=ROOT, check=True)
    chosen, seen_by_numba = proc.stdout.split()
    expected = tmp_path / "prc-control" / "numba" / f"{version()}-{source_hash(ROOT)}"
    assert chosen == seen_by_numba == str(expected) and expected.is_dir()


def test_an_edit_of_any_source_changes_the_cache_key(tmp_path):
    for pkg in ("edge", "host", "shared"):
        shutil.copytree(ROOT / pkg, tmp_path / pkg,
                        ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
    before = source_hash(tmp_path)
    assert before == source_hash(ROOT)
    rls = tmp_path / "edge" / "control" / "rls.py"
    rls.write_text(rls.read_text() + "\n# an edit\n")
    assert source_hash(tmp_path) != before


def test_a_cache_dir_that_is_set_is_left_alone(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "mine")}
    proc = subprocess.run([sys.executable, "-c", "import host, os; "
                           "print(os.environ['NUMBA_CACHE_DIR'])"],
                          capture_output=True, text=True, env=env, cwd=ROOT, check=True)
    assert proc.stdout.strip() == str(tmp_path / "mine")
