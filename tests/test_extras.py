"""Without the optional extras, every command that needs one says which, before any work."""

from __future__ import annotations

import subprocess
import sys

import pytest

from prc_control.shared.extras import missing, require

# Hides the optional modules from a child interpreter, as an install without [host] would.
BLOCK = """
import importlib.abc, sys
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("scipy", "matplotlib", "mcap", "cryptography",
                                      "foxglove"):
            raise ModuleNotFoundError(f"No module named {{name!r}}")
sys.meta_path.insert(0, Block())
from {mod} import main
sys.exit(main({argv!r}))
"""


@pytest.mark.parametrize("mod,argv,module", [
    ("prc_control.host.cli", ["demo"], "scipy"),
    ("prc_control.host.cli", ["simulate", "paper", "--seeds", "1"], "scipy"),
    ("prc_control.host.cli", ["simulate", "experiment", "--seeds", "1"], "scipy"),
    ("prc_control.host.cli", ["simulate", "characterize", "--out", "x"], "matplotlib"),
    ("prc_control.host.cli", ["experiment", "--connect", "tcp/127.0.0.1:9"], "scipy"),
    ("prc_control.host.cli", ["record", "--out", "x.mcap"], "foxglove"),
    ("prc_control.host.cli", ["export", "x.mcap", "--csv", "x.csv"], "mcap"),
    ("prc_control.host.cli", ["certs", "--out", "x"], "cryptography"),
    ("prc_control.edge.cli", ["bench", "cost", "--quick", "--out", "x"], "matplotlib"),
])
def test_a_command_without_its_extra_names_it_and_how_to_install_it(tmp_path, mod, argv,
                                                                   module):
    proc = subprocess.run([sys.executable, "-c", BLOCK.format(mod=mod, argv=argv)],
                          capture_output=True, text=True, cwd=tmp_path, timeout=120,
                          env=None)
    assert proc.returncode == 1, proc.stderr
    assert f"needs {module}" in proc.stderr and "pip install 'prc-control[host]'" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert list(tmp_path.iterdir()) == []  # nothing was written: it failed first


def test_require_passes_when_everything_is_there_and_names_what_is_not():
    require("x", ("json", "math"))
    assert missing(("json", "no_such_module_here")) == ["no_such_module_here"]
    with pytest.raises(SystemExit, match=r"x needs no_such_module_here, which is not"):
        require("x", ("no_such_module_here",))
