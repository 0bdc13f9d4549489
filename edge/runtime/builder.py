"""Controllers built off the control loop's thread, and admitted only if they fit the period.

Building a controller can take seconds (an ESN of N units draws an N x N matrix and its
eigenvalues) and allocates its RLS covariance, d x d values. The loop must never wait for
that: a ``Builder`` thread builds one controller at a time and hands it back through a
deque that the loop's thread reads between cycles (``done()``); the swap itself is one
assignment at a cycle boundary.

A controller is *admitted* only if it can run at the loop's rate: its memory is checked
before anything is allocated (``MAX_CONTROLLER_BYTES``) and its step is timed on a
scratch copy after it is built; a median step above ``BUDGET_FRACTION`` of the wall
period refuses it, with the figures, instead of letting the loop overrun.
"""

from __future__ import annotations

import collections
import os
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

from prc_control.edge.control.controller import Controller, ControllerConfig, readout_shape
from prc_control.shared import methods as M
from prc_control.shared.seeds import esn_rng

#: RLS covariance plus ESN matrix of one controller, at most (the build needs about twice).
MAX_CONTROLLER_BYTES = 64 * 2 ** 20
#: A controller's median step may take at most this fraction of the wall period: the rest
#: is the cycle's own work, the bridge and the cache-warming shadow cycle.
BUDGET_FRACTION = 0.4
PROBE_STEPS = 40
#: From this many ESN units the weights are drawn in a child process: numpy's eigenvalue
#: routine holds the GIL while it copies its input, which at N = 1500 stalls every other
#: thread of the process, the control loop's included, for milliseconds.
CHILD_ESN_SIZE = 256


class BuildRefused(Exception):
    """The controller would not fit: the message gives the figures and what to change."""


def footprint_bytes(config: ControllerConfig) -> int:
    """Bytes of the two large blocks of a controller: the readout's (RLS: P, d x d) and
    the ESN's W_r."""
    d = config.state_size + config.lookahead
    n = config.esn_size if M.uses_esn(config.method) else 0
    rows, cols = readout_shape(config.readout, d)
    return 8 * (rows * cols + n * n)


def check_footprint(config: ControllerConfig) -> None:
    need = footprint_bytes(config)
    if need > MAX_CONTROLLER_BYTES:
        raise BuildRefused(f"a {config.method} controller of {_size_text(config)} needs "
                           f"{need / 2 ** 20:.0f} MiB, more than the edge's "
                           f"{MAX_CONTROLLER_BYTES / 2 ** 20:.0f} MiB for one controller")


def probe_step_s(controller: Controller, steps: int = PROBE_STEPS) -> float:
    """Median seconds of one learning step of a scratch twin of ``controller``."""
    cfg = controller.config
    twin = Controller(cfg, controller.arrays["w_r_t"], controller.arrays["w_in"])
    window = np.full(cfg.lookahead + 1, 20.0)
    times = np.empty(steps)
    for i in range(-5, steps):
        t0 = time.perf_counter()
        twin.step(window, 20.0 + 0.01 * i, 100.0)
        if i >= 0:
            times[i] = time.perf_counter() - t0
    return float(np.median(times))


def admit(controller: Controller, wall_period_s: float) -> float:
    """The step time of ``controller``, or ``BuildRefused`` if it exceeds the budget."""
    step_s = probe_step_s(controller)
    budget_s = BUDGET_FRACTION * wall_period_s
    if step_s > budget_s:
        cfg = controller.config
        raise BuildRefused(f"a step of this {cfg.method} controller ({_size_text(cfg)}) "
                           f"takes {step_s * 1e3:.3g} ms, more than the "
                           f"{budget_s * 1e3:.3g} ms budget of a {wall_period_s * 1e3:.3g} ms "
                           f"period; use a smaller esn_size or a lower loop.rate_hz")
    return step_s


def _size_text(cfg: ControllerConfig) -> str:
    d = cfg.state_size + cfg.lookahead
    if M.uses_esn(cfg.method):
        return f"esn_size {cfg.esn_size}, {d} regressor values"
    return f"{d} regressor values"


class Builder:
    """One worker thread; ``submit`` a job, read finished ones with ``done()``.

    A job is ``(tag, config, reuse)``: the controller of ``config``, sharing the ESN
    weights of ``reuse`` when its reservoir is the same (arm of an unchanged method then
    takes microseconds, not an eigenvalue problem). The result is ``(tag, controller,
    None)`` or ``(tag, None, message)``.
    """

    def __init__(self, wall_period_s: float) -> None:
        self.wall_period_s = wall_period_s
        self._jobs: collections.deque = collections.deque()
        self._done: collections.deque = collections.deque()
        self._wake = threading.Event()
        self._halt = False
        self.busy = False
        self._thread: threading.Thread | None = None

    def submit(self, tag, config: ControllerConfig, reuse: Controller | None = None) -> None:
        if self.busy:
            raise RuntimeError("builder busy")  # callers check ``busy`` first
        self.busy = True
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="controller-builder",
                                            daemon=True)
            self._thread.start()
        self._jobs.append((tag, config, reuse))
        self._wake.set()

    def done(self) -> list:
        out = []
        while self._done:
            out.append(self._done.popleft())
        if out:
            self.busy = bool(self._jobs)
        return out

    def close(self) -> None:
        self._halt = True
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=30.0)

    def _run(self) -> None:
        while not self._halt:
            self._wake.wait()
            self._wake.clear()
            while self._jobs and not self._halt:
                # Taken off the queue before its result is posted: done() reads the queue
                # to know whether the builder is still busy.
                tag, config, reuse = self._jobs.popleft()
                if isinstance(config, list):  # one controller per channel, or none
                    result = self._build_all(config, reuse)
                else:
                    result = self._build(config, reuse)
                del reuse  # the replaced controller must not outlive its swap here
                self._done.append((tag, *result))

    def _build_all(self, configs: list[ControllerConfig], reuse: list):
        built = []
        for i, (config, old) in enumerate(zip(configs, reuse, strict=True)):
            ctrl, error = self._build(config, old)
            if error:
                where = f"channel {i + 1} of {len(configs)}: " if len(configs) > 1 else ""
                return None, where + error
            built.append(ctrl)
        return built, None

    def _build(self, config: ControllerConfig, reuse: Controller | None):
        try:
            check_footprint(config)
            weights = _shared_weights(config, reuse) or _child_weights(config)
            ctrl = Controller(config, *weights) if weights else Controller(config)
            admit(ctrl, self.wall_period_s)
            return ctrl, None
        except BuildRefused as exc:
            return None, str(exc)
        except (ValueError, MemoryError) as exc:
            return None, f"cannot build the controller: {exc}"


def _shared_weights(config: ControllerConfig, reuse: Controller | None):
    """``(w_r_t, w_in)`` of ``reuse`` when ``config`` draws the same reservoir."""
    if reuse is None or not M.uses_esn(config.method):
        return None
    old = reuse.config
    same = (M.uses_esn(old.method) and old.esn_size == config.esn_size
            and old.esn_seed == config.esn_seed
            and old.esn_spectral_radius == config.esn_spectral_radius
            and old.esn_input_scaling == config.esn_input_scaling)
    return (reuse.arrays["w_r_t"], reuse.arrays["w_in"]) if same else None


def _child_weights(config: ControllerConfig):
    """``(w_r_t, w_in)`` of a large ESN, drawn by ``python -m edge.runtime.builder``."""
    if not M.uses_esn(config.method) or config.esn_size < CHILD_ESN_SIZE:
        return None
    fd, path = tempfile.mkstemp(suffix=".npz")
    os.close(fd)
    try:
        args = [sys.executable, "-m", "prc_control.edge.runtime.builder", str(config.esn_size),
                repr(config.esn_spectral_radius), repr(config.esn_input_scaling),
                str(config.esn_seed), path]
        proc = subprocess.run(args, capture_output=True, text=True, timeout=600)
        if proc.returncode != 0:
            raise ValueError(f"drawing the ESN weights failed: {proc.stderr[-300:]}")
        with np.load(path) as data:
            return data["w_r_t"], data["w_in"]
    finally:
        os.unlink(path)


def _draw(size: int, spectral_radius: float, input_scaling: float, seed: int,
          path: str) -> None:
    from prc_control.edge.control.esn import esn_weights

    rng = esn_rng(seed)  # as controller.allocate_arena
    w_r_t, w_in = esn_weights(size, spectral_radius, input_scaling, rng)
    np.savez(path, w_r_t=w_r_t, w_in=w_in)


if __name__ == "__main__":
    _draw(int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]),
          sys.argv[5])
