"""One table of controller methods: everything that names a method agrees with it."""

from __future__ import annotations

import numpy as np
import pytest

from prc_control.edge.control import kernel as K
from prc_control.edge.control.controller import Controller, ControllerConfig
from prc_control.edge.runtime.config import SCHEMA
from prc_control.shared import methods as M
from prc_control.shared import protocol as P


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


def test_each_controller_parameter_has_one_name_and_one_default():
    """The configuration's [controller] keys are ControllerConfig's fields: same names,
    same defaults; an edge on the default configuration runs ControllerConfig()."""
    from dataclasses import fields

    from prc_control.edge.runtime.commands import controller_config
    from prc_control.edge.runtime.config import defaults

    own = {f.name: f.default for f in fields(ControllerConfig) if f.metadata["config"]}
    schema = {k: key.default for k, key in SCHEMA["controller"].items()}
    assert schema == own and "u_min_kpa" in schema and "u_min" not in schema
    assert controller_config(defaults()) == ControllerConfig()
    changed = defaults()
    changed["controller"]["esn_input_scaling"] = 0.5
    assert controller_config(changed).esn_input_scaling == 0.5
