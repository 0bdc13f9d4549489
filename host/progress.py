"""Progress on the terminal and a small thread pool for compiled, GIL-free runs."""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable


def run_parallel(work: Callable[..., None], jobs: list[tuple], workers: int,
                 bar: Progress | None) -> None:
    """Run ``work(*job)`` for every job on ``workers`` threads; show progress.

    Plain threads pull jobs from a shared iterator; the main thread only polls the count
    every 0.1 s. (A ``ThreadPoolExecutor.map`` whose main thread wakes on every result
    slows the study: each wake-up competes for the GIL with the workers' returns from
    the compiled, GIL-free runs.) The first error stops every worker and
    is raised here.
    """
    todo = iter(jobs)
    lock = threading.Lock()
    done: list[tuple] = []
    errors: list[BaseException] = []

    def worker() -> None:
        while not errors:
            with lock:
                job = next(todo, None)
            if job is None:
                return
            try:
                work(*job)
            except BaseException as exc:  # noqa: BLE001 - re-raised in the caller
                errors.append(exc)
                return
            done.append(job)

    threads = [threading.Thread(target=worker, daemon=True) for _ in range(workers)]
    for t in threads:
        t.start()
    shown = 0
    while any(t.is_alive() for t in threads):
        time.sleep(0.1)
        if bar:
            while shown < len(done):
                c, m, _ = done[shown][:3]
                bar.advance(f"{c}/{m}")
                shown += 1
    for t in threads:
        t.join()
    if errors:
        raise errors[0]
    if bar:
        for job in done[shown:]:
            bar.advance(f"{job[0]}/{job[1]}")


class Progress:
    """One status line on stderr, rewritten in place on a terminal, every 10 % otherwise."""

    def __init__(self, total: int, label: str, stream=sys.stderr) -> None:
        self.total, self.label, self.stream = total, label, stream
        self.done = 0
        self.start = time.perf_counter()
        self.tty = hasattr(stream, "isatty") and stream.isatty()
        self._next_pct = 10

    def advance(self, what: str) -> None:
        self.done += 1
        pct = 100 * self.done // self.total
        line = (f"[{self.label}] {self.done}/{self.total} runs ({pct}%) "
                f"{time.perf_counter() - self.start:5.1f} s  {what}")
        if self.tty:
            self.stream.write("\r" + line.ljust(78))
            if self.done == self.total:
                self.stream.write("\n")
        elif pct >= self._next_pct or self.done == self.total:
            self.stream.write(line + "\n")
            self._next_pct = pct - pct % 10 + 10
        self.stream.flush()
