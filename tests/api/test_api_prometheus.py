"""The Prometheus text format, checked against text written out by hand."""

from __future__ import annotations

import math
import re

import pytest

from alice.api.prometheus import render
from alice.control import Metric, MetricKind


def test_groups_samples_under_one_help_and_type() -> None:
    metrics = [
        Metric("alice_steps_total", "controller steps", MetricKind.COUNTER, 1017),
        Metric("alice_nu_bar", "average rough coverage", MetricKind.GAUGE, 0.25, {"c": "sarsa"}),
        Metric("alice_nu_bar", "average rough coverage", MetricKind.GAUGE, 0.5, {"c": "q"}),
    ]
    assert render(metrics) == (
        "# HELP alice_steps_total controller steps\n"
        "# TYPE alice_steps_total counter\n"
        "alice_steps_total 1017\n"
        "# HELP alice_nu_bar average rough coverage\n"
        "# TYPE alice_nu_bar gauge\n"
        'alice_nu_bar{c="sarsa"} 0.25\n'
        'alice_nu_bar{c="q"} 0.5\n'
    )


def test_escaping_and_special_values() -> None:
    metrics = [
        Metric("m", 'help with \\ and\nnewline "quoted"', MetricKind.GAUGE, math.nan),
        Metric("m", 'help with \\ and\nnewline "quoted"', MetricKind.GAUGE, math.inf, {"b": "x"}),
        Metric(
            "m",
            'help with \\ and\nnewline "quoted"',
            MetricKind.GAUGE,
            -math.inf,
            {"b": 'a"b\\c\nd', "a": "1"},
        ),
    ]
    assert render(metrics).splitlines() == [
        '# HELP m help with \\\\ and\\nnewline "quoted"',
        "# TYPE m gauge",
        "m NaN",
        'm{b="x"} +Inf',
        'm{a="1",b="a\\"b\\\\c\\nd"} -Inf',
    ]


def test_number_formatting() -> None:
    samples = [Metric(f"n{i}", "h", MetricKind.GAUGE, v) for i, v in enumerate([3.0, 0.1, 1e20])]
    values = [line.split(" ")[1] for line in render(samples).splitlines() if line[0] == "n"]
    assert values == ["3", "0.1", "1e+20"]


def test_nothing_renders_as_empty_text() -> None:
    assert render([]) == ""


@pytest.mark.parametrize(
    ("bad", "why"),
    [
        ([Metric("bad-name", "h", MetricKind.GAUGE, 1)], "invalid metric name 'bad-name'"),
        (
            [Metric("ok", "h", MetricKind.GAUGE, 1, {"bad-label": "x"})],
            "metric ok: invalid label name 'bad-label'",
        ),
        (
            [Metric("ok", "h", MetricKind.GAUGE, 1, {"__reserved": "x"})],
            "metric ok: invalid label name '__reserved'",
        ),
        (
            [Metric("ok", "h", MetricKind.GAUGE, 1), Metric("ok", "h", MetricKind.COUNTER, 1)],
            "metric ok: samples disagree on help or type",
        ),
    ],
)
def test_invalid_input_is_refused(bad: list[Metric], why: str) -> None:
    with pytest.raises(ValueError, match=re.escape(why)):
        render(bad)
