"""One table of controller methods: everything that names a method agrees with it."""

from __future__ import annotations

import numpy as np
import pytest

from prc_control.edge.control import kernel as K
from prc_control.edge.control.controller import Controller, ControllerConfig
from prc_control.shared import methods as M
from prc_control.shared import protocol as P
from prc_control.shared.config import SCHEMA


def test_every_list_of_methods_is_the_table():
    assert K.METHOD_NAMES == P.METHODS == SCHEMA["controller"]["method"].choices == M.NAMES
    assert [M.get(n).code for n in M.NAMES] == list(range(len(M.NAMES)))
    assert (K.PD, K.LINEAR, K.ESN, K.PRC, K.ESN2) == tuple(
        M.get(n).code for n in ("pd", "linear", "esn", "prc", "esn2"))
    with pytest.raises(ValueError, match="choose from pd, linear"):
        M.get("rnn")


@pytest.mark.parametrize("name", M.NAMES)
def test_every_method_of_the_table_steps_and_has_the_state_its_row_says(name):
    method = M.get(name)
    cfg = ControllerConfig(method=name, lookahead=5, esn_size=8, taps=3)
    ctrl = Controller(cfg)
    u = ctrl.step(np.full(6, 20.0), 10.0, 50.0)
    assert np.isfinite(u)
    expected_r = 8 if method.esn_count else (3 if method.physical else 0)
    assert cfg.state_size == expected_r
    assert ctrl.arrays["x2"].size == (expected_r if method.esn_count == 2 else 0)
