"""The Prometheus text exposition format (version 0.0.4) for a list of samples."""

from __future__ import annotations

import math
import re
from collections.abc import Iterable

from alice.control import Metric, MetricKind

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"
_METRIC_NAME = re.compile(r"[a-zA-Z_:][a-zA-Z0-9_:]*")
_LABEL_NAME = re.compile(r"[a-zA-Z_][a-zA-Z0-9_]*")
_TYPE_WORD = {MetricKind.COUNTER: "counter", MetricKind.GAUGE: "gauge"}


def _escape_help(text: str) -> str:
    return text.replace("\\", "\\\\").replace("\n", "\\n")


def _escape_label(value: str) -> str:
    return value.replace("\\", "\\\\").replace("\n", "\\n").replace('"', '\\"')


def _number(value: float) -> str:
    if math.isnan(value):
        return "NaN"
    if math.isinf(value):
        return "+Inf" if value > 0 else "-Inf"
    if float(value).is_integer() and abs(value) < 1e15:
        return str(int(value))
    return repr(float(value))


def _sample_line(metric: Metric) -> str:
    for label in metric.labels:
        if not _LABEL_NAME.fullmatch(label) or label.startswith("__"):
            raise ValueError(f"metric {metric.name}: invalid label name {label!r}")
    if not metric.labels:
        return f"{metric.name} {_number(metric.value)}"
    pairs = ",".join(f'{k}="{_escape_label(v)}"' for k, v in sorted(metric.labels.items()))
    return f"{metric.name}{{{pairs}}} {_number(metric.value)}"


def render(metrics: Iterable[Metric]) -> str:
    """Samples grouped by name (first-seen order), one HELP and TYPE line per name."""
    groups: dict[str, list[Metric]] = {}
    for metric in metrics:
        if not _METRIC_NAME.fullmatch(metric.name):
            raise ValueError(f"invalid metric name {metric.name!r}")
        group = groups.setdefault(metric.name, [])
        if group and (group[0].kind != metric.kind or group[0].help != metric.help):
            raise ValueError(f"metric {metric.name}: samples disagree on help or type")
        group.append(metric)
    lines: list[str] = []
    for name, group in groups.items():
        lines.append(f"# HELP {name} {_escape_help(group[0].help)}")
        lines.append(f"# TYPE {name} {_TYPE_WORD[group[0].kind]}")
        lines.extend(_sample_line(metric) for metric in group)
    return "\n".join(lines) + "\n" if lines else ""
