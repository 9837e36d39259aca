"""Counters for ``GET /metrics`` in the Prometheus text exposition format (0.0.4)."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field


def _labels(labels: tuple[tuple[str, str], ...]) -> str:
    if not labels:
        return ""
    inner = ",".join(
        f'{k}="{v.replace(chr(92), chr(92) * 2).replace(chr(34), chr(92) + chr(34))}"'
        for k, v in labels
    )
    return "{" + inner + "}"


@dataclass
class Metrics:
    """Monotonic counters keyed by (name, labels); single-threaded (the event loop)."""

    counters: Counter[tuple[str, tuple[tuple[str, str], ...]]] = field(default_factory=Counter)
    help: dict[str, str] = field(default_factory=dict)

    def inc(self, name: str, value: float = 1, **labels: str) -> None:
        self.counters[(name, tuple(sorted(labels.items())))] += value  # type: ignore[assignment]

    def value(self, name: str, **labels: str) -> float:
        return float(self.counters.get((name, tuple(sorted(labels.items()))), 0))

    def total(self, name: str) -> float:
        return float(sum(v for (n, _), v in self.counters.items() if n == name))

    def render(self, gauges: dict[str, float] | None = None) -> str:
        lines: list[str] = []
        names = sorted({n for n, _ in self.counters})
        for name in names:
            lines.append(f"# HELP {name} {self.help.get(name, name.replace('_', ' '))}")
            lines.append(f"# TYPE {name} counter")
            for (n, labels), v in sorted(self.counters.items()):
                if n == name:
                    lines.append(f"{name}{_labels(labels)} {v:g}")
        for name, g in sorted((gauges or {}).items()):
            lines.append(f"# HELP {name} {name.replace('_', ' ')}")
            lines.append(f"# TYPE {name} gauge")
            lines.append(f"{name} {g:g}")
        return "\n".join(lines) + "\n"


HELP = {
    "nerfhub_requests_total": "HTTP requests by route and status",
    "nerfhub_response_bytes_total": "body bytes sent by route",
    "nerfhub_coded_responses_total": "blob responses sent content-coded, by coding",
    "nerfhub_negotiations_total": "negotiation decisions by chosen width and rule",
    "nerfhub_cache_hits_total": "edge blob cache hits",
    "nerfhub_cache_misses_total": "edge blob cache misses",
    "nerfhub_origin_fetches_total": "blob fetches from the origin",
    "nerfhub_lut_reports_total": "LUT benchmark reports by outcome",
    "nerfhub_stale_catalogs_total": "catalogs served stale because the origin was unreachable",
    "nerfhub_cache_purged_total": "edge cache entries removed by admin purges",
    "nerfhub_streamed_fills_total": "edge responses streamed while their blob was being filled",
}
