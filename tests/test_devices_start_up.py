"""Start-up work that would block the event loop once the PIC link is up runs off it."""

from __future__ import annotations

import asyncio
import threading
from typing import Any

import pytest

import alice.devices
from alice.devices import open_devices
from alice.service.settings import load_settings
from alice.sim.sim_camera import SimCamera


async def test_the_sim_camera_is_built_off_the_event_loop_after_the_link_is_up(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # The first SimCamera renders its scene (~0.2 s on this machine). With the link already
    # heartbeating, a loop blocked that long trips the PIC's 250 ms watchdog.
    built_on: list[int] = []

    class Recording(SimCamera):
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            built_on.append(threading.get_ident())
            super().__init__(*args, **kwargs)

    monkeypatch.setattr(alice.devices, "SimCamera", Recording)
    settings = load_settings(environ={}, sim=True)
    async with open_devices(settings) as devices:
        frame = await devices.camera.wait_frame(timeout_ms=5000)
        assert frame.image.shape == (480, 640, 3)
    assert len(built_on) == 1
    assert built_on[0] != threading.get_ident()  # built on a worker thread, not the loop's


async def test_the_configured_adapter_latency_reaches_the_virtual_pic() -> None:
    # [sim] adapter_latency_ms = 16 (as ALICE_SIM__ADAPTER_LATENCY_MS would set it): the
    # PIC's replies leave through the modelled FTDI buffer, held until its timer expires.
    settings = load_settings(environ={"ALICE_SIM__ADAPTER_LATENCY_MS": "16"}, sim=True)
    assert settings.sim.adapter_latency_ms == 16.0
    async with open_devices(settings) as devices:
        assert devices.pic is not None
        await devices.camera.wait_frame(timeout_ms=5000)
        while devices.link.status() is None:  # the first STATUS came through the adapter
            await asyncio.sleep(0.01)
        stats = devices.pic.adapter_stats()
    assert stats.packets > 0 and stats.bytes_out > 0
    assert stats.max_hold_s > 0.004  # a byte waited: with 0 ms nothing is ever held
