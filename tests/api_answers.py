"""Waiting for a started daemon's control API to answer.

The daemon prints its API URL at READY, and READY does not wait for the API process to
serve (issue 24): a request sent then waits in the socket's backlog until the process
accepts it. Tests that go on to use the API with short client timeouts wait for one
answer first.
"""

from __future__ import annotations

import httpx

START_TIMEOUT_S = 120.0  # a new API process imports FastAPI and uvicorn on a busy VM


def api_answers(port: int, timeout_s: float = START_TIMEOUT_S) -> httpx.Response:
    """The answer (any HTTP status) of the control API on ``port`` to ``GET /health``."""
    return httpx.get(f"http://127.0.0.1:{port}/health", timeout=timeout_s)
