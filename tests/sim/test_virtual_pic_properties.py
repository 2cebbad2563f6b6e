"""Property test of the PIC model: any sequence of valid host frames (random types and
field values, CRC-valid so they reach message handling) and time steps never raises, and
the outputs never leave the channel's limits."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from alice.servo.codec import encode
from alice.servo.protocol import (
    ClearFault,
    Heartbeat,
    Hello,
    Message,
    Park,
    SetLimits,
    SetTargets,
    SetWatchdog,
)
from alice.sim.virtual_pic_model import PicModel

u8, u16 = st.integers(0, 255), st.integers(0, 65535)
pulse = st.one_of(u16, st.integers(400, 2600))  # mostly plausible, sometimes absurd
messages: st.SearchStrategy[Message] = st.one_of(
    st.builds(Hello, u8),
    st.builds(SetTargets, st.tuples(pulse, pulse, pulse, pulse, pulse)),
    st.builds(SetLimits, st.integers(0, 6), pulse, pulse, pulse, st.integers(0, 2100)),
    st.integers(500, 2400).flatmap(  # valid limits, so they really change
        lambda lo: st.builds(
            SetLimits,
            st.integers(0, 4),
            st.just(lo),
            st.integers(lo + 1, 2500),
            st.just(lo),
            st.integers(1, 2000),
        )
    ),
    st.builds(Heartbeat, u16),
    st.builds(Park, st.integers(0, 3)),
    st.just(ClearFault()),
    st.builds(SetWatchdog, st.one_of(u16, st.integers(10, 400))),
)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(messages, st.floats(0.0, 0.3)), max_size=40))
def test_any_valid_frames_keep_outputs_inside_limits(steps: list[tuple[Message, float]]) -> None:
    model = PicModel(0.0)
    now_s = 0.0
    for seq, (message, dt_s) in enumerate(steps):
        now_s += dt_s
        model.receive(encode(message, seq), now_s)
        model.advance(now_s)
        for ch, position_us in zip(model.channels, model.servo_positions_us, strict=True):
            assert 500 <= ch.min_pulse_us < ch.max_pulse_us <= 2500
            assert ch.min_pulse_us <= ch.output_us <= ch.max_pulse_us
            assert ch.min_pulse_us <= ch.target_us <= ch.max_pulse_us
            assert 500 <= position_us <= 2500
