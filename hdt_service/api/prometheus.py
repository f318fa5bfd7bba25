"""A small Prometheus registry: counters, gauges and histograms with labels, rendered as the text format.

Written here (about a hundred lines) rather than pulling in ``prometheus_client``: ``/metrics``
needs only these three kinds. Thread-safe: bus handlers, FastAPI's worker threads and the event
loop all count.

Usage::

    reg = Registry()
    req = reg.counter("hdt_api_requests_total", "HTTP requests", ("method", "route", "status"))
    req.inc(method="GET", route="/healthz", status="200")
    reg.render()  # '# HELP hdt_api_requests_total HTTP requests\\n# TYPE ... counter\\n...'
"""

from __future__ import annotations

import bisect
import math
import threading
from collections.abc import Callable, Sequence

LATENCY_BUCKETS_S = (0.0005, 0.001, 0.0025, 0.005, 0.01, 0.02, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5)


def _escape(v: str) -> str:
    return str(v).replace("\\", "\\\\").replace("\n", "\\n").replace('"', '\\"')


def _labels(names: Sequence[str], values: Sequence[str], extra: str = "") -> str:
    parts = [f'{n}="{_escape(v)}"' for n, v in zip(names, values, strict=True)]
    if extra:
        parts.append(extra)
    return "{" + ",".join(parts) + "}" if parts else ""


def _num(v: float) -> str:
    if math.isinf(v):
        return "+Inf" if v > 0 else "-Inf"
    return repr(float(v)) if not float(v).is_integer() else str(int(v))


class _Metric:
    kind = "untyped"

    def __init__(self, name: str, help_text: str, labels: Sequence[str]) -> None:
        self.name, self.help, self.label_names = name, help_text, tuple(labels)
        self._lock = threading.Lock()

    def _key(self, labels: dict[str, str]) -> tuple[str, ...]:
        if set(labels) != set(self.label_names):
            raise ValueError(f"{self.name} takes labels {self.label_names}, got {sorted(labels)}")
        return tuple(str(labels[n]) for n in self.label_names)

    def header(self) -> list[str]:
        return [f"# HELP {self.name} {self.help}", f"# TYPE {self.name} {self.kind}"]


class Counter(_Metric):
    """A value that only goes up (``inc``)."""

    kind = "counter"

    def __init__(self, name: str, help_text: str, labels: Sequence[str] = ()) -> None:
        super().__init__(name, help_text, labels)
        self._values: dict[tuple[str, ...], float] = {}

    def inc(self, amount: float = 1.0, **labels: str) -> None:
        k = self._key(labels)
        with self._lock:
            self._values[k] = self._values.get(k, 0.0) + amount

    def value(self, **labels: str) -> float:
        with self._lock:
            return self._values.get(self._key(labels), 0.0)

    def lines(self) -> list[str]:
        with self._lock:
            items = sorted(self._values.items())
        return [f"{self.name}{_labels(self.label_names, k)} {_num(v)}" for k, v in items]


class Gauge(_Metric):
    """A value read when rendered: ``fn()`` returns ``{label values: value}`` (or a number without labels).

    ``kind="counter"`` for a count kept elsewhere that only goes up (the bus subscription's drops).
    """

    def __init__(self, name: str, help_text: str, fn: Callable[[], dict[tuple[str, ...], float] | float],
                 labels: Sequence[str] = (), kind: str = "gauge") -> None:  # fmt: skip
        super().__init__(name, help_text, labels)
        self.fn = fn
        self.kind = kind

    def lines(self) -> list[str]:
        got = self.fn()
        items = sorted(got.items()) if isinstance(got, dict) else [((), got)]
        return [f"{self.name}{_labels(self.label_names, k)} {_num(v)}" for k, v in items]


class Histogram(_Metric):
    """Observations in cumulative buckets (seconds), with their sum and count."""

    kind = "histogram"

    def __init__(self, name: str, help_text: str, labels: Sequence[str] = (),
                 buckets: Sequence[float] = LATENCY_BUCKETS_S) -> None:  # fmt: skip
        super().__init__(name, help_text, labels)
        self.buckets = tuple(sorted(buckets))
        self._data: dict[tuple[str, ...], list[float]] = {}  # bucket counts..., sum, count

    def observe(self, value: float, **labels: str) -> None:
        k = self._key(labels)
        i = bisect.bisect_left(self.buckets, value)
        with self._lock:
            d = self._data.setdefault(k, [0.0] * (len(self.buckets) + 2))
            if i < len(self.buckets):
                d[i] += 1
            d[-2] += value
            d[-1] += 1

    def lines(self) -> list[str]:
        with self._lock:
            items = sorted((k, list(v)) for k, v in self._data.items())
        out = []
        for k, d in items:
            running = 0.0
            for b, c in zip(self.buckets, d, strict=False):
                running += c
                le = 'le="' + _num(b) + '"'
                out.append(f"{self.name}_bucket{_labels(self.label_names, k, le)} {_num(running)}")
            inf = 'le="+Inf"'
            out.append(f"{self.name}_bucket{_labels(self.label_names, k, inf)} {_num(d[-1])}")
            out.append(f"{self.name}_sum{_labels(self.label_names, k)} {_num(d[-2])}")
            out.append(f"{self.name}_count{_labels(self.label_names, k)} {_num(d[-1])}")
        return out


class Registry:
    """The metrics of one API app, in registration order."""

    def __init__(self) -> None:
        self._metrics: list[_Metric] = []

    def _add(self, metric: _Metric) -> _Metric:
        self._metrics.append(metric)
        return metric

    def counter(self, name: str, help_text: str, labels: Sequence[str] = ()) -> Counter:
        return self._add(Counter(name, help_text, labels))  # type: ignore[return-value]

    def gauge(self, name: str, help_text: str, fn: Callable[[], dict[tuple[str, ...], float] | float],
              labels: Sequence[str] = (), kind: str = "gauge") -> Gauge:  # fmt: skip
        return self._add(Gauge(name, help_text, fn, labels, kind))  # type: ignore[return-value]

    def histogram(self, name: str, help_text: str, labels: Sequence[str] = (),
                  buckets: Sequence[float] = LATENCY_BUCKETS_S) -> Histogram:  # fmt: skip
        return self._add(Histogram(name, help_text, labels, buckets))  # type: ignore[return-value]

    def render(self) -> str:
        """Prometheus text exposition format 0.0.4."""
        lines: list[str] = []
        for metric in self._metrics:
            lines += metric.header() + metric.lines()  # type: ignore[attr-defined]
        return "\n".join(lines) + "\n"
