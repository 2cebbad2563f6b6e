"""Wall-clock bounds in tests, and the one margin they share.

Two kinds of timing claims appear in the tests:

- **The bound is the behaviour** (the PIC's watchdog trips after its configured time, the
  link reconnects within its configured backoff, a stale camera is detected after its
  configured staleness): the test derives the bound from the configured value and adds
  ``SCHEDULING_MARGIN_S`` — what a loaded machine may add between the moment something is
  due and the moment a process gets to do it and another process gets to see it.
- **The bound is a speed** (publishes per second, steps per second against a baseline,
  frame gaps): the test asserts the behaviour (it happened, in order, counted) and the
  figure is measured by a benchmark (``benchmarks/``, reported in docs/BENCHMARKS.md).

``SCHEDULING_MARGIN_S`` is sized for the machine the suite must pass on: 2 vCPUs shared
with other engineers' test runs and two busy loops (load average 6–13). There a runnable
process can wait several scheduler slices for a CPU, and a test observes an event only
through another process (a trace sample written every 10 ms, an HTTP answer, a datagram
read by a thread). Half a second still fails a watchdog that never trips or counts from
the wrong moment, a backoff that grows past its maximum, a detector that waits for a
timeout of its own; it does not pretend to measure the latency (the benchmarks do).
"""

from __future__ import annotations

SCHEDULING_MARGIN_S = 0.5


def bound_s(configured_s: float) -> float:
    """The latest time (s) a test accepts for something configured to take ``configured_s``."""
    return configured_s + SCHEDULING_MARGIN_S
