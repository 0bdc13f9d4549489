"""The test side of the fake ``libcaio.so`` (``tests/fakes/fake_caio.c``) and of a rig
that runs on it.

``build_fake_caio(dir)`` compiles the C fake with gcc into ``dir`` (``FakeUnavailable``
when gcc is absent: the tests skip with that reason). ``FakeCaio`` reads and steers it
through its ``FakeCaio*`` functions. ``fake_paper_rig(dir)`` writes
``deploy/rigs/paper-rig.toml`` as it is, except the library (the fake), the Bend Labs bus
(the loopback plant's) and a ``loopback`` device whose simulated plant feeds both;
``fake_gripper_rig(dir, lib)`` does the same for ``deploy/rigs/gripper-rig.toml`` (three
fingers on one board, one plant each).

    python tests/fakes/caio.py DIR             # build the fake and both rig files; paths
    python tests/fakes/caio.py DIR --compare   # then the Section 5 table: rig vs simulated
"""

from __future__ import annotations

import ctypes
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SOURCE = Path(__file__).with_name("fake_caio.c")
PAPER_RIG = ROOT / "deploy" / "rigs" / "paper-rig.toml"
GRIPPER_RIG = ROOT / "deploy" / "rigs" / "gripper-rig.toml"
AI_ID, AO_ID = 0, 1  # the fake's ids of AIO000 and AIO001


class FakeUnavailable(RuntimeError):
    """The fake cannot be built here (no gcc)."""


def build_fake_caio(out_dir: Path) -> Path:
    """Compile the fake into ``out_dir/libcaio.so`` and return its path."""
    gcc = shutil.which("gcc")
    if gcc is None:
        raise FakeUnavailable("gcc is not installed: the fake libcaio.so cannot be built")
    out = Path(out_dir) / "libcaio.so"
    subprocess.run([gcc, "-Wall", "-Werror", "-shared", "-fPIC", "-o", str(out),
                    str(SOURCE)], check=True, capture_output=True, text=True)
    return out


class FakeCaio:
    """The fake library as a test sees it (the same loaded copy as the edge's)."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)
        lib = self.lib = ctypes.CDLL(self.path)
        lib.FakeCaioLog.restype = ctypes.c_char_p
        lib.FakeCaioFail.argtypes = [ctypes.c_char_p, ctypes.c_long, ctypes.c_long,
                                     ctypes.c_long]
        lib.FakeCaioSetAi.argtypes = [ctypes.c_short, ctypes.c_short, ctypes.c_float]
        lib.FakeCaioGetAo.argtypes = [ctypes.c_short, ctypes.c_short]
        lib.FakeCaioGetAo.restype = ctypes.c_float
        lib.FakeCaioCalls.restype = ctypes.c_long

    def reset(self) -> None:
        self.lib.FakeCaioReset()

    def reset_log(self) -> None:
        """Empty the call log (and its count); the boards stay as they are."""
        self.lib.FakeCaioClearLog()

    def log(self) -> list[str]:
        return self.lib.FakeCaioLog().decode().splitlines()

    def calls(self, name: str) -> list[str]:
        return [line for line in self.log() if line.split()[0] == name]

    def fail(self, function: str, code: int, after: int = 0, count: int = -1) -> None:
        """Make ``function`` return ``code`` ``count`` times (-1: always) after ``after``
        good calls."""
        self.lib.FakeCaioFail(function.encode(), code, after, count)

    def set_ai(self, ident: int, channel: int, volts: float) -> None:
        self.lib.FakeCaioSetAi(ident, channel, volts)

    def ao(self, ident: int, channel: int) -> float:
        return float(self.lib.FakeCaioGetAo(ident, channel))

    def is_open(self, ident: int) -> bool:
        return bool(self.lib.FakeCaioIsOpen(ident))

    def method(self, ident: int) -> int:
        return int(self.lib.FakeCaioGetMethod(ident))

    def ai_range(self, ident: int, channel: int) -> int:
        return int(self.lib.FakeCaioGetAiRange(ident, channel))

    def ao_range(self, ident: int) -> int:
        return int(self.lib.FakeCaioGetAoRange(ident))


def fake_paper_rig(out_dir: Path, lib: Path, extra: str = "") -> Path:
    """``deploy/rigs/paper-rig.toml`` on the fakes, plus ``extra`` TOML; its path."""
    text = PAPER_RIG.read_text()
    text = text.replace('library = ""', f'library = "{lib}"')
    text = text.replace('bus = "/dev/i2c-1"', 'bus = "loopback"')
    text = text.replace("[hardware.rig.devices.ai] ",
                        f'[hardware.rig.devices.plant]\nbackend = "loopback"\n'
                        f'library = "{lib}"\n\n[hardware.rig.devices.ai] ', 1)
    assert "devices.plant" in text and text.count(str(lib)) == 3, "paper-rig.toml changed"
    out = Path(out_dir) / "paper-rig-fake.toml"
    out.write_text(text + "\n" + extra)
    return out


def fake_gripper_rig(out_dir: Path, lib: Path, extra: str = "",
                     source: Path = GRIPPER_RIG) -> Path:
    """``deploy/rigs/gripper-rig.toml`` (or a variant of it, ``source``) on the fakes (the
    board's library, the three Bend Labs buses the loopback plants'), plus ``extra`` TOML;
    its path."""
    text = Path(source).read_text()
    text = text.replace('library = ""', f'library = "{lib}"')
    text = text.replace('bus = "/dev/i2c-1"', 'bus = "loopback"')
    text = text.replace("[hardware.rig.devices.board] ",
                        f'[hardware.rig.devices.plant]\nbackend = "loopback"\n'
                        f'library = "{lib}"\n\n[hardware.rig.devices.board] ', 1)
    assert text.count(str(lib)) == 2 and text.count('"loopback"') == 4, \
        "gripper-rig.toml changed"
    out = Path(out_dir) / "gripper-rig-fake.toml"
    out.write_text(text + "\n" + extra)
    return out


def rig_loop_config(path: Path, seed: int = 0) -> dict:
    """The rig file run as ``prc-host simulate valves`` runs its loop (no network, no
    real time, the paper's controller), on the plant of noise seed ``seed``."""
    import copy

    from prc_control.edge.runtime.config import load_config
    from prc_control.host.simulate.valves import loop_config

    cfg = load_config(path)
    base = loop_config("flow_valve", seed)
    for sec in ("controller", "zenoh"):
        cfg[sec] = copy.deepcopy(base[sec])
    cfg["loop"]["realtime"] = cfg["loop"]["prewarm"] = False
    cfg["hardware"]["sim"]["seed"] = seed
    return cfg


def compare(path: Path, seed: int = 0) -> dict[str, tuple[float, float]]:
    """Section 5, PRC+PD: ``{reference: (rig RMSE, simulated flow valves RMSE)}``, deg."""
    from prc_control.host.simulate.experiment import (
        DURATION_S,
        PERIOD_S,
        REFERENCES,
        SKIP_S,
        rmse_after,
    )
    from prc_control.host.simulate.valves import loop_config, run_loop

    n, skip = int(round(DURATION_S / PERIOD_S)), int(round(SKIP_S / PERIOD_S))
    out = {}
    for name, reference in REFERENCES.items():
        ref = reference.make(n)
        rig = run_loop(ref, rig_loop_config(path, seed))["angle_meas_deg"]
        sim = run_loop(ref, loop_config("flow_valve", seed))["angle_meas_deg"]
        out[name] = (rmse_after(rig, ref, skip), rmse_after(sim, ref, skip))
    return out


if __name__ == "__main__":
    where = Path(sys.argv[1] if len(sys.argv) > 1 else ".")
    where.mkdir(parents=True, exist_ok=True)
    fake_lib = build_fake_caio(where)
    rig_file = fake_paper_rig(where, fake_lib)
    print(rig_file)
    print(fake_gripper_rig(where, fake_lib))
    if "--compare" in sys.argv:
        print("reference     rig (fakes)  sim flow_valve  difference   (PRC+PD, seed 0, deg)")
        for name, (rig, sim) in compare(rig_file).items():
            print(f"{name:<12}  {rig:11.4f}  {sim:14.4f}  {rig / sim - 1:+10.2%}")
