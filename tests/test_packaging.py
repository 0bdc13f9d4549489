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
    proc = subprocess.run([sys.executable, "-c", "import prc_control.edge, os; "
                           "import numba.core.config as c; "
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


def _pyproject_packages() -> set[str]:
    import tomllib

    return set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
               ["packages"])


def test_every_package_folder_is_listed_for_the_wheel():
    folders = {"prc_control." + ".".join(p.parent.relative_to(ROOT).parts)
               for pkg in ("edge", "host", "shared") for p in (ROOT / pkg).rglob("__init__.py")}
    assert folders == _pyproject_packages()


def test_the_installed_wheel_claims_no_generic_name_and_its_programs_run(tmp_path):
    """Build the wheel from a copy of the sources, install it into a fresh virtual
    environment (dependencies seen through this one's site-packages), run both programs
    from outside the checkout."""
    import site
    import venv
    import zipfile

    src = tmp_path / "src"
    for name in ("edge", "host", "shared"):
        shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns(
            "__pycache__", "*.nbi", "*.nbc"))
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(ROOT / name, src / name)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps",
                    "--no-build-isolation", "-w", str(tmp_path / "dist"), str(src)],
                   check=True, capture_output=True, cwd=tmp_path)
    (wheel,) = (tmp_path / "dist").glob("prc_control-*.whl")
    tops = {n.split("/")[0] for n in zipfile.ZipFile(wheel).namelist()}
    assert tops == {"prc_control", f"prc_control-{version()}.dist-info"}, tops
    env_dir = tmp_path / "env"
    venv.create(env_dir, with_pip=False)
    (purelib,) = (env_dir / "lib").glob("python3*/site-packages")
    (purelib / "deps.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    py = env_dir / "bin" / "python"
    subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q",
                    "--no-deps", str(wheel)], check=True, capture_output=True, cwd=tmp_path)
    clean = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    probe = ("import importlib.util as u, prc_control.edge as e; "
             "print([n for n in ('edge', 'host', 'shared') if u.find_spec(n)], e.__file__)")
    out = subprocess.run([str(py), "-c", probe], capture_output=True, text=True, check=True,
                         cwd=tmp_path, env=clean).stdout.split()
    assert out[0] == "[]" and out[1].startswith(str(purelib)), out
    for tool in ("prc-edge", "prc-host"):
        proc = subprocess.run([str(env_dir / "bin" / tool), "--version"], capture_output=True,
                              text=True, cwd=tmp_path, env=clean)
        assert proc.stdout.strip() == f"{tool} {version()}", proc.stderr
    (tmp_path / "edge.toml").write_text('[device]\nname = "t1"\n')
    check = subprocess.run([str(env_dir / "bin" / "prc-edge"), "check-config", "edge.toml"],
                           capture_output=True, text=True, cwd=tmp_path, env=clean)
    assert check.returncode == 0, check.stderr
    mod = subprocess.run([str(py), "-m", "prc_control.host", "--help"], capture_output=True,
                         text=True, cwd=tmp_path, env=clean)
    assert mod.returncode == 0 and "prc-host" in mod.stdout, mod.stderr
