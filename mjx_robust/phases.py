"""Where a run's time goes: wall seconds per phase, split into JAX's tracing, lowering, XLA
compilation and the rest (execution and the host's own work).

A :class:`PhaseClock` is a stack of named phases (``with clock.phase("main rounds"): ...``).
JAX reports the time of every trace, lowering and backend compilation through
``jax.monitoring``'s duration events; each is added to the phase open at that moment, with the
name of the function compiled. A persistent-cache hit is reported as a compile too (the time of
reading the executable back), and counted under ``cache_hits``.

``clock.report()`` is what ``summary.json`` (``phases``) and ``stress_test.json`` hold;
``clock.line()`` the one line the command prints at the end. Phases that nest add their time to
their own row only (the outer row's ``wall_s`` includes the inner one's, its compile columns do not).
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator
from typing import Any

import jax.monitoring as monitoring

__all__ = ["PhaseClock", "line", "compile_events", "TRACE_EVENT", "LOWER_EVENT", "COMPILE_EVENT"]

TRACE_EVENT = "/jax/core/compile/jaxpr_trace_duration"
LOWER_EVENT = "/jax/core/compile/jaxpr_to_mlir_module_duration"
COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"
CACHE_HIT_EVENT = "/jax/compilation_cache/cache_hits"
_KIND = {TRACE_EVENT: "trace_s", LOWER_EVENT: "lower_s", COMPILE_EVENT: "compile_s"}

_lock = threading.Lock()
_clocks: list[PhaseClock] = []  # every clock with an open phase receives the events
_listening = False
_recorders: list[list[tuple[str, str, float]]] = []  # compile_events() collectors


def _on_duration(event: str, duration: float, **kwargs: Any) -> None:
    kind = _KIND.get(event)
    if kind is None:
        return
    name = str(kwargs.get("fun_name", "?"))
    with _lock:
        for clock in _clocks:
            clock._add(kind, name, float(duration))
        for rec in _recorders:
            rec.append((kind, name, float(duration)))


def _on_event(event: str, **kwargs: Any) -> None:
    if event != CACHE_HIT_EVENT:
        return
    with _lock:
        for clock in _clocks:
            clock._hit()
        for rec in _recorders:
            rec.append(("cache_hit", "", 0.0))


def _listen() -> None:
    global _listening
    with _lock:
        if _listening:
            return
        monitoring.register_event_duration_secs_listener(_on_duration)
        monitoring.register_event_listener(_on_event)
        _listening = True


def _row() -> dict[str, Any]:
    return {"wall_s": 0.0, "trace_s": 0.0, "lower_s": 0.0, "compile_s": 0.0, "compiles": 0, "cache_hits": 0, "compiled": {}}


class PhaseClock:
    """Wall time and JAX compile time per named phase (see the module docstring)."""

    def __init__(self) -> None:
        self.rows: dict[str, dict[str, Any]] = {}
        self._open: list[str] = []
        _listen()

    @contextlib.contextmanager
    def phase(self, name: str) -> Iterator[None]:
        """Time the block as phase ``name`` (entered again, the times add up)."""
        row = self.rows.setdefault(name, _row())
        with _lock:
            self._open.append(name)
            if len(self._open) == 1:
                _clocks.append(self)
        t0 = time.perf_counter()
        try:
            yield
        finally:
            row["wall_s"] += time.perf_counter() - t0
            with _lock:
                self._open.pop()
                if not self._open:
                    _clocks.remove(self)

    def _add(self, kind: str, name: str, seconds: float) -> None:
        row = self.rows[self._open[-1]]
        row[kind] += seconds
        if kind == "compile_s":
            row["compiles"] += 1
            count, total = row["compiled"].get(name, (0, 0.0))
            row["compiled"][name] = (count + 1, total + seconds)

    def _hit(self) -> None:
        self.rows[self._open[-1]]["cache_hits"] += 1

    def add(self, name: str, wall_s: float) -> None:
        """Add ``wall_s`` seconds of work done elsewhere (an earlier process of a resumed run) to phase ``name``."""
        self.rows.setdefault(name, _row())["wall_s"] += float(wall_s)

    def report(self) -> dict[str, dict[str, Any]]:
        """``{phase: {wall_s, trace_s, lower_s, compile_s, execute_s, compiles, cache_hits, compiled}}``;
        ``execute_s`` is the wall time not spent tracing, lowering or compiling (running, and the host's
        own work: writing files, Python)."""
        out = {}
        for name, row in self.rows.items():
            jax_s = row["trace_s"] + row["lower_s"] + row["compile_s"]
            out[name] = {
                **{k: round(v, 3) if isinstance(v, float) else v for k, v in row.items() if k != "compiled"},
                "execute_s": round(max(row["wall_s"] - jax_s, 0.0), 3),
                "compiled": {name: {"count": c, "compile_s": round(t, 3)} for name, (c, t) in sorted(row["compiled"].items())},
            }
        return out

    def line(self) -> str:
        """One line: each phase's wall seconds and, where it compiled, how much of it was compiling."""
        return line(self.report())


def line(report: dict[str, dict[str, Any]]) -> str:
    """The one line of a phase report (:meth:`PhaseClock.report`, or ``summary.json``'s ``phases``)."""
    parts = []
    for name, row in report.items():
        if not isinstance(row, dict):
            continue
        jax_s = sum(float(row.get(k) or 0.0) for k in ("trace_s", "lower_s", "compile_s"))
        text = f"{name} {float(row.get('wall_s') or 0.0):.1f} s"
        if row.get("compiles") or jax_s >= 0.05:
            hits = f", {row['cache_hits']} from cache" if row.get("cache_hits") else ""
            text += f" (compiling {jax_s:.1f} s: {row.get('compiles', 0)} programs{hits})"
        parts.append(text)
    return "time: " + "; ".join(parts)


@contextlib.contextmanager
def compile_events() -> Iterator[list[tuple[str, str, float]]]:
    """Collect ``(kind, function, seconds)`` for every trace / lowering / compile (and
    ``("cache_hit", "", 0)``) in the block: the compile-count tests read it."""
    _listen()
    rec: list[tuple[str, str, float]] = []
    with _lock:
        _recorders.append(rec)
    try:
        yield rec
    finally:
        with _lock:
            _recorders.remove(rec)
