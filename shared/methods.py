"""The one table of controller methods.

Everything that names a method derives from ``TABLE``: the configuration schema's choices,
the wire protocol's ``set_method``, the kernel's method codes, the controller's state
layout, the benchmarks' cases, the studies' lists, the figures' colours and labels.
Adding a method is: its branch in the kernel (``edge/control/kernel.py``), one row here,
its numpy oracle (``edge/control/reference.py``) and its tests.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Method:
    """One controller method."""

    name: str          #: in the configuration, on the wire, on the command line
    code: int          #: the kernel's method code (``cfg[C_METHOD]``)
    label: str         #: in tables and figure legends
    esn_count: int     #: digital reservoirs of ``esn_size`` units (0, 1 or 2)
    physical: bool     #: uses the physical reservoir: drives P_in, reads P_out
    color: str         #: matplotlib colour of its curves


TABLE = (
    Method("pd", 0, "PD", 0, False, "tab:orange"),
    Method("linear", 1, "Linear+PD", 0, False, "tab:green"),
    Method("esn", 2, "ESN+PD", 1, False, "tab:red"),
    Method("prc", 3, "PRC+PD", 0, True, "tab:blue"),
    Method("esn2", 4, "2xESN+PD", 2, False, "tab:purple"),
)
BY_NAME = {m.name: m for m in TABLE}
NAMES = tuple(m.name for m in sorted(TABLE, key=lambda m: m.code))  #: in code order
#: The order of tables and figures: the baselines first, then the reservoirs.
DISPLAY = ("pd", "linear", "prc", "esn", "esn2")
#: What the paper's simulation study (Section 4) compares: no physical reservoir there.
DIGITAL = tuple(m for m in ("esn", "linear", "pd", "esn2") if not BY_NAME[m].physical)

assert [m.code for m in sorted(TABLE, key=lambda m: m.code)] == list(range(len(TABLE)))
assert sorted(DISPLAY) == sorted(NAMES)


def get(name: str) -> Method:
    """The method called ``name``; ``ValueError`` naming the choices otherwise."""
    try:
        return BY_NAME[name]
    except (KeyError, TypeError):
        raise ValueError(f"method {name!r}: choose from {', '.join(NAMES)}") from None


def uses_esn(name: str) -> bool:
    return get(name).esn_count > 0
