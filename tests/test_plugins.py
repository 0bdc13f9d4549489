"""Hardware backends as plug-ins: the example package installed into a virtual environment
of its own and run through its entry point; what a bad plug-in or section gets told."""

from __future__ import annotations

import os
import shutil
import site
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from prc_control.edge.hardware import HardwareError, make_hardware
from prc_control.edge.runtime.config import ConfigError, load_config
from prc_control.shared.backends import BackendError, find_backend
from tests.conftest import ROOT, run_cli

EXAMPLE = ROOT / "examples" / "backend_plugin"
ENV = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}


@pytest.fixture(scope="module")
def plugin_venv(tmp_path_factory) -> Path:
    """A fresh venv that sees this environment's packages (through a .pth) and has the
    example package installed for real (its dist-info carries the entry point)."""
    root = tmp_path_factory.mktemp("plugin-venv")
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(root)], check=True)
    py = root / "bin" / "python"
    purelib = subprocess.run([str(py), "-c", "import sysconfig; "
                              "print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, check=True).stdout.strip()
    parent = site.getsitepackages()[0]
    Path(purelib, "_parent_env.pth").write_text(f"import site; site.addsitedir({parent!r})\n")
    source = root / "src"  # a copy: the build leaves its files beside the sources
    shutil.copytree(EXAMPLE, source, ignore=shutil.ignore_patterns("build", "*.egg-info"))
    proc = subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-index",
                           "--no-build-isolation", str(source)],
                          capture_output=True, text=True, env=ENV, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return py


def edge(py: Path, *args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([str(py), "-m", "prc_control.edge", *args], capture_output=True,
                          text=True, env=ENV, cwd=ROOT, timeout=timeout)


def test_the_installed_plugin_is_found_through_its_entry_point(plugin_venv):
    proc = edge(plugin_venv, "check-config", str(EXAMPLE / "toyrig.toml"))
    assert proc.returncode == 0, proc.stderr
    assert "OK (toyrig hardware" in proc.stdout
    # The package is not importable from the test's own environment: only the venv has it.
    probe = subprocess.run([str(plugin_venv), "-c", "import prc_toyrig, sys; "
                            "print(prc_toyrig.__file__)"], capture_output=True, text=True)
    assert str(Path(plugin_venv).parents[1]) in probe.stdout
    with pytest.raises(ConfigError, match="'toyrig' is not a hardware backend"):
        load_config(EXAMPLE / "toyrig.toml")


def test_a_short_run_drives_the_plugin_backend(plugin_venv, tmp_path):
    record = tmp_path / "run.tlm"
    proc = edge(plugin_venv, "run", "--config", str(EXAMPLE / "toyrig.toml"), "--seconds",
                "1.5", "--reference", "sine:freq=0.5,min=20,max=40", "--record", str(record))
    assert proc.returncode == 0, proc.stderr
    assert "toyrig hardware" in proc.stderr and "outputs vented" in proc.stderr
    from prc_control.edge.runtime.telemetry import read_record_file

    rows = read_record_file(record)
    angle, cmd = rows["angle_deg"], rows["command_kpa"]
    assert rows.shape[0] >= 250  # 1.5 s at 200 Hz, less the start
    # The controller drove the toy rig: commands rose from the vent value and the angle
    # the backend reported followed them up.
    assert cmd.max() > 20.0 and angle[-50:].mean() > angle[:5].mean() + 3.0


def test_the_plugins_bad_section_is_rejected_with_file_key_and_reason(plugin_venv, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(textwrap.dedent("""\
        [hardware]
        backend = "toyrig"
        [hardware.toyrig]
        time_constant_s = -1.0
        colour = "red"
        """))
    proc = edge(plugin_venv, "check-config", str(bad))
    assert proc.returncode == 2
    assert f"{bad}: invalid configuration" in proc.stderr
    assert "hardware.toyrig.time_constant_s: -1.0 is out of range [0.001, 10]" in proc.stderr
    assert "hardware.toyrig.colour: unknown key" in proc.stderr
    # The plug-in's own check between keys (types and ranges fine, the pair is not).
    bad.write_text('[hardware]\nbackend = "toyrig"\n[hardware.toyrig]\nprecharge_kpa = 450.0\n')
    proc = edge(plugin_venv, "check-config", str(bad))
    assert proc.returncode == 2
    assert "hardware.toyrig.precharge_kpa: 450 must be below max_kpa 400" in proc.stderr


def test_the_plugin_refuses_a_flow_valve_it_does_not_drive(plugin_venv, tmp_path):
    cfg = tmp_path / "flow.toml"
    cfg.write_text((EXAMPLE / "toyrig.toml").read_text()
                   + '\n[hardware.outputs.actuator]\nmode = "flow_valve"\n')
    proc = edge(plugin_venv, "run", "--config", str(cfg), "--seconds", "0.2", "--reference",
                "sine:freq=0.5,min=20,max=40")
    assert proc.returncode == 1
    assert ("hardware.outputs.actuator.mode: flow_valve: the toyrig backend drives "
            "regulator outputs only") in proc.stderr


def test_an_unknown_backend_names_what_is_available(tmp_path):
    cfg = tmp_path / "contec.toml"
    cfg.write_text('[hardware]\nbackend = "contec"\n')
    proc = run_cli("prc-edge", "check-config", str(cfg), check=False)
    assert proc.returncode == 2
    assert (f"{cfg}: invalid configuration:\n  hardware.backend: 'contec' is not a hardware "
            f"backend (built in: sim, iio; installed plug-ins: none" in proc.stderr)


def _fake_distribution(where: Path, target: str) -> None:
    """A distribution whose entry point ``broken`` names ``target``."""
    info = where / "fakeplug-1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: fakeplug\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(f"[prc_control.hardware]\nbroken = {target}\n")


def test_a_plugin_that_fails_to_import_is_named_with_its_package(tmp_path, monkeypatch):
    _fake_distribution(tmp_path, "fakeplug_missing_module:Backend")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(BackendError, match=r"plug-in 'broken' \('fakeplug_missing_module:"
                       r"Backend' of fakeplug 1.0\) failed to load: ModuleNotFoundError"):
        find_backend("broken")
    cfg = tmp_path / "c.toml"
    cfg.write_text('[hardware]\nbackend = "broken"\n')
    with pytest.raises(ConfigError, match="hardware.backend: plug-in 'broken'"):
        load_config(cfg)


def test_a_plugin_that_is_not_a_backend_class_is_refused(tmp_path, monkeypatch):
    (tmp_path / "notabackend.py").write_text("class Backend:\n    CONFIG_SCHEMA = {}\n")
    _fake_distribution(tmp_path, "notabackend:Backend")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(BackendError, match="is not a hardware backend class: it lacks "
                                           "check_config, from_config"):
        find_backend("broken")


def test_a_plugins_from_config_that_returns_no_hardware_is_a_hardware_error(tmp_path,
                                                                            monkeypatch):
    (tmp_path / "oddplug.py").write_text(textwrap.dedent("""\
        class Backend:
            CONFIG_SCHEMA = {}
            @classmethod
            def check_config(cls, section):
                return []
            @classmethod
            def from_config(cls, cfg, period_s):
                return object()
        """))
    _fake_distribution(tmp_path, "oddplug:Backend")
    monkeypatch.syspath_prepend(str(tmp_path))
    cfg_path = tmp_path / "c.toml"
    cfg_path.write_text('[hardware]\nbackend = "broken"\n')
    cfg = load_config(cfg_path)
    assert cfg["hardware"]["broken"] == {}
    with pytest.raises(HardwareError, match="returned object, not a prc_control"):
        make_hardware(cfg, 0.005)
