"""Hardware backends as plug-ins: the entry-point group ``prc_control.hardware``.

A lab's own package adds a backend without editing this project by declaring, in its
``pyproject.toml``::

    [project.entry-points."prc_control.hardware"]
    mydaq = "mydaq_backend:MyDaqHardware"

The class (a subclass of ``prc_control.edge.hardware.base.Hardware``) carries
``CONFIG_SCHEMA`` (the keys of its section ``hardware.mydaq``, as
``prc_control.edge.runtime.config.Key``), ``check_config(section) -> list[str]`` and
``from_config(cfg, period_s)``. The configuration loader asks it to validate its section;
the edge builds it through ``from_config``. ``sim`` and ``iio`` are built in and cannot
be replaced by a plug-in. Loading is lazy: only the backend a configuration names is
imported.
"""

from __future__ import annotations

from importlib import metadata

GROUP = "prc_control.hardware"
BUILTIN = ("sim", "iio")
REQUIRED = ("CONFIG_SCHEMA", "check_config", "from_config")


class BackendError(ValueError):
    """A backend name that resolves to nothing usable; the message says why."""


def installed() -> dict[str, list[metadata.EntryPoint]]:
    """Every entry point of the group, by name (a name two packages claim has two)."""
    found: dict[str, list[metadata.EntryPoint]] = {}
    for ep in metadata.entry_points(group=GROUP):
        if not any(e.value == ep.value for e in found.get(ep.name, [])):
            found.setdefault(ep.name, []).append(ep)
    return found


def _origin(ep: metadata.EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    name = f"{dist.metadata['Name']} {dist.version}" if dist is not None else "unknown package"
    return f"{ep.value!r} of {name}"


def available() -> str:
    """One phrase naming every backend this environment offers."""
    plugins = sorted(n for n in installed() if n not in BUILTIN)
    return (f"built in: {', '.join(BUILTIN)}; installed plug-ins: "
            f"{', '.join(plugins) or 'none'}")


def find_backend(name: str, where: str = "hardware.backend") -> type:
    """Load the plug-in backend class registered as ``name``.

    Raises
    ------
    BackendError
        No such entry point, two packages claim the name, the import fails, or the object
        lacks the backend protocol; the message starts with ``where``.
    """
    eps = installed().get(name, [])
    if not eps:
        raise BackendError(f"{where}: {name!r} is not a hardware backend ({available()}; a "
                           f"package adds one in the entry-point group {GROUP})")
    if len(eps) > 1:
        raise BackendError(f"{where}: {name!r} is claimed by several packages: "
                           f"{', '.join(_origin(e) for e in eps)}; uninstall all but one")
    ep = eps[0]
    try:
        obj = ep.load()
    except Exception as exc:  # a plug-in's import can fail in any way
        raise BackendError(f"{where}: plug-in {name!r} ({_origin(ep)}) failed to load: "
                           f"{type(exc).__name__}: {exc}") from None
    missing = [attr for attr in REQUIRED if not hasattr(obj, attr)]
    if not isinstance(obj, type) or missing:
        raise BackendError(f"{where}: plug-in {name!r} ({_origin(ep)}) is not a hardware "
                           f"backend class: it lacks {', '.join(missing) or 'a class'} (see "
                           f"prc_control.edge.hardware.base.Hardware)")
    if not isinstance(obj.CONFIG_SCHEMA, dict):
        raise BackendError(f"{where}: plug-in {name!r} ({_origin(ep)}): CONFIG_SCHEMA must be "
                           f"a dict of prc_control.edge.runtime.config.Key")
    return obj
