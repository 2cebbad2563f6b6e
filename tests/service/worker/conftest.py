"""The coverage worker's own tests run on asyncio's event loop and on uvloop (the daemon's,
``[loop] uvloop = true``): their pipe transports fail in different ways (a write to a dead
worker's closed pipe raises RuntimeError on uvloop, and is dropped on asyncio)."""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Mapping

import pytest
import uvloop


def pytest_asyncio_loop_factories(
    config: pytest.Config, item: pytest.Item
) -> Mapping[str, Callable[[], asyncio.AbstractEventLoop]]:
    return {"asyncio": asyncio.new_event_loop, "uvloop": uvloop.new_event_loop}
