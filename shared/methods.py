"""The one table of controller methods: feature maps, readouts, and which go together.

A controller is a *feature map* (none for pd, the reference history for linear, a digital
reservoir for esn and esn2, the physical reservoir's filtered taps for prc) and a
*readout*, the learning rule that maps the features to the feed-forward (``READOUTS``:
RLS, or the O(d) fast transversal filter for delay-line features). ``method`` in the
configuration, on the wire and on the command line names the feature map (the names users
know: ``method = "prc"`` is PRC features, with RLS unless ``readout`` says otherwise).

Everything that names a method derives from ``TABLE``: the configuration schema's choices,
the wire protocol's ``set_method``, the kernel's method codes, the controller's state
layout, the benchmarks' cases, the studies' lists, the figures' colours and labels; every
feature x readout pair from ``PAIRS``. Adding a method is: its branch in the kernel
(``edge/control/kernel.py``), one row here, its numpy oracle (``edge/control/reference.py``)
and its tests. Adding a readout: its module (``edge/control/rls.py``, ``ftf.py``), one row
of ``READOUTS`` (and the feature maps' ``readouts``), its branch in the kernel's step
(``_learn``, ``_learn_ftf``) and in ``edge/control/responses.py: readout_reopen``, and its
tests.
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
    readouts: tuple[str, ...] = ("rls",)  #: the readouts it admits, the default first
    learns: bool = True    #: has features to learn from (pd, the baseline, has none)
    paper_rank: int = 0    #: its place in the paper's tables and figure panels
    paper_simulation: bool = False  #: compared in the paper's simulation study (Section 4)


@dataclass(frozen=True)
class Readout:
    """One learning rule of the feed-forward."""

    name: str          #: the configuration's ``readout``
    code: int          #: the kernel's readout code (``cfg[C_READOUT]``)
    label: str         #: in tables and figure legends
    uncertainty: bool  #: offers an uncertainty ratio (trace(P) / trace(P_0): guard info)
    variable_forgetting: bool  #: lambda may change from step to step (drift forget)
    constant_forgetting_below_one: bool  #: needs lambda < 1 (its stability theory)


READOUTS = (
    Readout("rls", 0, "RLS", True, True, False),
    Readout("ftf", 1, "FTF", False, False, True),
)
READOUT_BY_NAME = {r.name: r for r in READOUTS}
READOUT_NAMES = tuple(r.name for r in sorted(READOUTS, key=lambda r: r.code))


TABLE = (
    Method("pd", 0, "PD", 0, False, "tab:orange", learns=False, paper_rank=4,
           paper_simulation=True),
    Method("linear", 1, "Linear+PD", 0, False, "tab:green", ("rls", "ftf"), paper_rank=3,
           paper_simulation=True),
    Method("esn", 2, "ESN+PD", 1, False, "tab:red", paper_rank=2, paper_simulation=True),
    Method("prc", 3, "PRC+PD", 0, True, "tab:blue", ("rls", "ftf"), paper_rank=0),
    Method("esn2", 4, "2xESN+PD", 2, False, "tab:purple", paper_rank=1),
)
BY_NAME = {m.name: m for m in TABLE}
NAMES = tuple(m.name for m in sorted(TABLE, key=lambda m: m.code))  #: in code order
#: The configuration's method when none is given: the paper's own, PRC.
DEFAULT = "prc"
#: The paper's order of tables and figure panels: the physical reservoir first.
PAPER_ORDER = tuple(m.name for m in sorted(TABLE, key=lambda m: m.paper_rank))
#: The paper's simulation study's methods (Section 4), in the paper's order.
PAPER_SIMULATION = tuple(n for n in PAPER_ORDER if BY_NAME[n].paper_simulation)
#: The methods that learn (every one but the PD baseline).
LEARNING = tuple(n for n in NAMES if BY_NAME[n].learns)
#: The methods with a digital reservoir (their build draws an ESN's weights).
ESN = tuple(n for n in NAMES if BY_NAME[n].esn_count)
#: The order of tables and figures: the baselines first, then the reservoirs.
DISPLAY = ("pd", "linear", "prc", "esn", "esn2")
#: What the paper's simulation study (Section 4) compares: no physical reservoir there.
DIGITAL = tuple(m for m in ("esn", "linear", "pd", "esn2") if not BY_NAME[m].physical)

assert [m.code for m in sorted(TABLE, key=lambda m: m.code)] == list(range(len(TABLE)))
assert sorted(DISPLAY) == sorted(NAMES)
assert [r.code for r in sorted(READOUTS, key=lambda r: r.code)] == list(range(len(READOUTS)))
assert all(r in READOUT_BY_NAME for m in TABLE for r in m.readouts)
assert sorted(m.paper_rank for m in TABLE) == list(range(len(TABLE)))
assert DEFAULT in BY_NAME


def get(name: str) -> Method:
    """The method called ``name``; ``ValueError`` naming the choices otherwise."""
    try:
        return BY_NAME[name]
    except (KeyError, TypeError):
        raise ValueError(f"method {name!r}: choose from {', '.join(NAMES)}") from None


#: Joins a method and a readout other than its default in a pair's name (``prc-ftf``).
PAIR_SEP = "-"


def pair_name(method: str, readout: str) -> str:
    """A feature x readout pair's name: the method's own name with its default readout
    (``prc``), ``METHOD-READOUT`` with another (``prc-ftf``)."""
    m = get(method)
    if readout not in m.readouts:
        raise ValueError(f"method {method!r} admits the readouts {', '.join(m.readouts)}, "
                         f"not {readout!r}")
    return method if readout == m.readouts[0] else f"{method}{PAIR_SEP}{readout}"


#: Every admitted feature x readout pair, ``(method, readout)``, in display order.
PAIRS = tuple((m, r) for m in DISPLAY for r in BY_NAME[m].readouts)
PAIR_NAMES = tuple(pair_name(m, r) for m, r in PAIRS)


def split_pair(name: str) -> tuple[str, str]:
    """``(method, readout)`` of a pair's name; ``ValueError`` naming the choices."""
    method, _, readout = name.partition(PAIR_SEP)
    readout = readout or (get(method).readouts[0] if method in BY_NAME else "")
    if (method, readout) not in PAIRS:
        raise ValueError(f"method {name!r}: choose from {', '.join(PAIR_NAMES)}")
    return method, readout


def pair_label(method: str, readout: str) -> str:
    """A pair's label in tables and legends: ``PRC+PD``, ``PRC(FTF)+PD``."""
    label = get(method).label
    if readout == get(method).readouts[0]:
        return label
    head, plus, tail = label.partition("+")
    return f"{head}({READOUT_BY_NAME[readout].label}){plus}{tail}"


def get_readout(name: str) -> Readout:
    """The readout called ``name``; ``ValueError`` naming the choices otherwise."""
    try:
        return READOUT_BY_NAME[name]
    except (KeyError, TypeError):
        raise ValueError(f"readout {name!r}: choose from {', '.join(READOUT_NAMES)}") from None


def uses_esn(name: str) -> bool:
    return get(name).esn_count > 0
