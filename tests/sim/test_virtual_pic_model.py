"""The PIC's behaviour (SPEC §5), driven directly through bytes and time."""

from __future__ import annotations

from alice.servo.codec import FrameDecoder, encode, encode_raw, parse
from alice.servo.protocol import (
    Ack,
    ClearFault,
    FaultCode,
    FaultReport,
    Heartbeat,
    Hello,
    HelloReply,
    Message,
    MsgType,
    Nack,
    NackCode,
    Park,
    SetLimits,
    SetTargets,
    SetWatchdog,
    Status,
    WatchdogState,
)
from alice.sim.virtual_pic_model import PicModel


class Host:
    """Sends frames to a model and decodes what comes back."""

    def __init__(self, model: PicModel) -> None:
        self.model = model
        self.seq = 0
        self.decoder = FrameDecoder()

    def _decode(self, frames: list[bytes]) -> list[tuple[int, Message]]:
        out = []
        for raw in self.decoder.feed(b"".join(frames)):
            message = parse(raw)
            assert isinstance(message, Message)
            out.append((raw.seq, message))
        return out

    def send(self, message: Message, now_s: float) -> list[tuple[int, Message]]:
        self.seq = (self.seq + 1) & 0xFF
        return self._decode(self.model.receive(encode(message, self.seq), now_s))

    def one(self, message: Message, now_s: float = 0.0) -> Message:
        replies = self.send(message, now_s)
        assert len(replies) == 1
        seq, reply = replies[0]
        assert seq == self.seq  # replies echo the request's SEQ
        return reply

    def advance(self, now_s: float) -> list[tuple[int, Message]]:
        return self._decode(self.model.advance(now_s))


def _ready(now_s: float = 0.0, speed: float = 1e6) -> Host:
    host = Host(PicModel(now_s, servo_speed_us_per_s=speed))
    assert host.one(ClearFault(), now_s) == Ack(MsgType.CLEAR_FAULT)
    return host


def test_boot_state_and_handshake() -> None:
    host = Host(PicModel(0.0))
    snap = host.model.snapshot()
    assert snap.fault == FaultCode.RESET and snap.watchdog == WatchdogState.DISARMED
    assert snap.positions_us == (1500.0,) * 5
    assert host.one(Hello(1)) == HelloReply(1, 5, 250, FaultCode.RESET)
    assert host.one(Hello(2)) == Nack(MsgType.HELLO, NackCode.BAD_VERSION, 0xFF)
    assert host.model.snapshot().watchdog == WatchdogState.ARMED


def test_targets_refused_while_a_fault_is_latched() -> None:
    host = Host(PicModel(0.0))
    nack = host.one(SetTargets((1600, 1500, 1500, 1500, 1500)))
    assert nack == Nack(MsgType.SET_TARGETS, NackCode.FAULT_LATCHED, 0xFF)
    assert host.model.snapshot().targets_us == (1500.0,) * 5
    assert host.one(ClearFault()) == Ack(MsgType.CLEAR_FAULT)
    assert host.send(SetTargets((1600, 1500, 1500, 1500, 1500)), 0.0) == []  # no reply
    assert host.model.snapshot().targets_us[0] == 1600.0


def test_out_of_range_target_applies_nothing() -> None:
    host = _ready()
    nack = host.one(SetTargets((1600, 1500, 1500, 2001, 1500)))
    assert nack == Nack(MsgType.SET_TARGETS, NackCode.OUT_OF_RANGE, 3)
    assert host.model.snapshot().targets_us == (1500.0,) * 5
    assert host.model.frames_applied == 0


def test_limit_validation() -> None:
    host = _ready()
    assert host.one(SetLimits(0, 900, 2100, 1500, 50)) == Ack(MsgType.SET_LIMITS)
    assert host.one(SetLimits(5, 900, 2100, 1500, 50)) == Nack(
        MsgType.SET_LIMITS, NackCode.BAD_CHANNEL, 5
    )
    for bad in (
        SetLimits(1, 400, 2100, 1500, 50),  # below hardware range
        SetLimits(1, 2100, 900, 1500, 50),  # min > max
        SetLimits(1, 900, 2100, 2200, 50),  # park outside
        SetLimits(1, 900, 2100, 1500, 0),  # no slew
    ):
        assert host.one(bad) == Nack(MsgType.SET_LIMITS, NackCode.BAD_VALUE, 1)
    assert host.one(SetWatchdog(10)) == Nack(MsgType.SET_WATCHDOG, NackCode.BAD_VALUE, 0xFF)
    assert host.one(Park(7)) == Nack(MsgType.PARK, NackCode.BAD_VALUE, 0xFF)


def test_outputs_slew_per_refresh_and_servo_lags_at_its_speed() -> None:
    host = _ready(speed=1000.0)  # 20 µs per 20 ms refresh
    host.one(SetLimits(0, 900, 2100, 1500, 50))
    host.send(SetTargets((1700, 1500, 1500, 1500, 1500)), 0.0)
    host.advance(0.0201)
    ch = host.model.channels[0]
    assert (ch.output_us, host.model.servo_positions_us[0]) == (1550, 1520.0)
    host.advance(0.0801)  # three more refreshes
    assert (ch.output_us, host.model.servo_positions_us[0]) == (1700, 1580.0)
    status = host.one(Heartbeat(77), 0.09)
    assert isinstance(status, Status)
    # STATUS reports the pulse the PIC drives, which it knows; not the servo, which it does not
    assert status.host_cycle == 77 and status.pulse_us[0] == 1700 and status.moving == 0
    assert host.model.snapshot().positions_us[0] == 1580.0  # the simulated camera's view


def _status(host: Host, cycle: int, now_s: float) -> Status:
    status = host.one(Heartbeat(cycle), now_s)
    assert isinstance(status, Status)
    return status


def test_a_new_limit_clamps_the_output_in_the_next_status() -> None:
    host = _ready()
    host.one(SetLimits(0, 500, 2500, 1500, 2000))
    host.one(SetLimits(1, 500, 2500, 1500, 2000))
    host.send(SetTargets((2000, 1100, 1500, 1500, 1500)), 0.0)
    host.advance(0.0201)
    assert _status(host, 1, 0.021).pulse_us[:2] == (2000, 1100)
    assert host.model.servo_positions_us[:2] == [2000.0, 1100.0]
    host.model.servo_speed_us_per_s = 1000.0  # from now a slow servo: 20 µs per cycle
    assert host.one(SetLimits(0, 1000, 1800, 1500, 10), 0.022) == Ack(MsgType.SET_LIMITS)
    assert host.one(SetLimits(1, 1200, 2000, 1500, 10), 0.022) == Ack(MsgType.SET_LIMITS)
    status = _status(host, 2, 0.023)  # no refresh in between: the clamp is immediate
    assert status.pulse_us[:2] == (1800, 1200) and status.moving == 0
    assert host.model.snapshot().targets_us[:2] == (1800, 1200)
    host.advance(0.0401)  # the servos themselves walk at their own speed into range
    assert host.model.servo_positions_us[:2] == [1980.0, 1120.0]
    assert _status(host, 3, 0.041).pulse_us[:2] == (1800, 1200)


def test_the_park_ramp_moves_max_slew_per_cycle_not_at_the_servo_speed() -> None:
    host = _ready(speed=500.0)  # 10 µs per refresh: a ramp at this speed would take 100 cycles
    host.one(SetLimits(0, 500, 2500, 1000, 2000))
    host.send(SetTargets((2000, 1500, 1500, 1500, 1500)), 0.0)
    host.advance(0.0201)
    host.one(SetLimits(0, 500, 2500, 1000, 120))  # park 1000, 120 µs per cycle
    trip_s = 0.0 + 0.250 + 1e-6  # the last valid frame was at t = 0
    assert [m for _, m in host.advance(trip_s)] == [FaultReport(FaultCode.WATCHDOG, 0xFF)]
    pans, t_s = [], 0.25
    while not pans or pans[-1] != 1000:
        t_s += 0.020  # one refresh each (the grid is at multiples of 20 ms from boot)
        host.advance(t_s)
        pans.append(_status(host, len(pans), t_s).pulse_us[0])
    steps = [a - b for a, b in zip([2000, *pans], pans, strict=False)]
    assert steps == [120] * 8 + [40]  # 1000 µs at max_slew_us 120: 9 cycles, the last short
    assert host.model.servo_positions_us[0] > 1500.0  # the slow servo lags far behind


def test_a_repeated_seq_counts_no_lost_frames() -> None:
    model = PicModel(0.0)
    for seq in (10, 11, 11, 12, 14):  # a duplicate, then one lost
        model.receive(encode(Heartbeat(0), seq), 0.0)
    assert model.snapshot().seq_gaps == 1


def test_a_reboot_outside_the_default_limits_holds_the_measured_pulse() -> None:
    model = PicModel(0.0)
    model.servo_positions_us = [2300.0, 700.0, 2600.0, 1500.0, 1500.0]
    model.reset(1.0)
    model.advance(2.0)  # 50 refreshes: nothing may move
    assert model.snapshot().outputs_us == (2300, 700, 2500, 1500, 1500)
    assert model.servo_positions_us[:2] == [2300.0, 700.0]


def test_park_centre_rounds_an_odd_sum_down() -> None:
    host = _ready()
    host.one(SetLimits(0, 1001, 2002, 1500, 2000))
    assert host.one(Park(1)) == Ack(MsgType.PARK)
    assert host.model.snapshot().targets_us[0] == 1501


def test_watchdog_parks_and_latches_until_cleared() -> None:
    host = _ready()
    host.one(SetLimits(0, 900, 2100, 1200, 2000))
    host.send(SetTargets((1800, 1500, 1500, 1500, 1500)), 0.0)
    assert host.advance(0.250) == []  # exactly the timeout: not yet
    replies = host.advance(0.2501)
    assert [m for _, m in replies] == [FaultReport(FaultCode.WATCHDOG, 0xFF)]
    snap = host.model.snapshot()
    assert snap.fault == FaultCode.WATCHDOG and snap.watchdog == WatchdogState.TRIPPED
    assert snap.targets_us[0] == 1200.0  # park pulse
    host.advance(0.40)
    assert host.model.snapshot().positions_us[0] == 1200.0
    status = host.one(Heartbeat(1), 0.41)  # a live host again: still latched
    assert isinstance(status, Status)
    assert (status.fault, status.watchdog) == (FaultCode.WATCHDOG, WatchdogState.TRIPPED)
    nack = host.one(SetTargets((1800, 1500, 1500, 1500, 1500)), 0.42)
    assert nack == Nack(MsgType.SET_TARGETS, NackCode.FAULT_LATCHED, 0xFF)
    assert host.one(ClearFault(), 0.43) == Ack(MsgType.CLEAR_FAULT)
    assert host.model.snapshot().watchdog == WatchdogState.ARMED


def test_every_valid_frame_feeds_the_watchdog() -> None:
    host = _ready()
    for k in range(1, 20):
        host.one(Heartbeat(k), now_s=k * 0.2)  # 200 ms apart < 250 ms
        assert host.advance(k * 0.2 + 0.1) == []
    assert host.model.snapshot().fault == FaultCode.NONE


def test_sequence_gaps_are_counted() -> None:
    model = PicModel(0.0)
    for seq in (10, 11, 14, 15, 2):  # 2 missing, then a wrap past 255 … 1: 242 missing
        model.receive(encode(Heartbeat(0), seq), 0.0)
    assert model.snapshot().seq_gaps == 2 + 242


def test_malformed_and_wrong_direction_frames_are_nacked() -> None:
    model = PicModel(0.0)
    decoder = FrameDecoder()
    replies = model.receive(encode_raw(3, 0x42, b""), 0.0)
    replies += model.receive(encode_raw(4, MsgType.HEARTBEAT, b"\x01"), 0.0)
    replies += model.receive(encode(Ack(1), 5), 0.0)
    got = [parse(f) for f in decoder.feed(b"".join(replies))]
    assert got == [
        Nack(0x42, NackCode.UNKNOWN_TYPE, 0xFF),
        Nack(MsgType.HEARTBEAT, NackCode.BAD_LENGTH, 0xFF),
        Nack(MsgType.ACK, NackCode.UNKNOWN_TYPE, 0xFF),
    ]
    # a PIC -> host TYPE with a wrong LEN is UNKNOWN_TYPE too: the type is checked first
    late = model.receive(encode_raw(6, MsgType.ACK, b""), 0.0)
    assert [parse(f) for f in decoder.feed(b"".join(late))] == [
        Nack(MsgType.ACK, NackCode.UNKNOWN_TYPE, 0xFF)
    ]


def test_corrupted_bytes_are_counted_not_acted_on() -> None:
    host = _ready()
    frame = bytearray(encode(SetTargets((1600, 1500, 1500, 1500, 1500)), 9))
    frame[5] ^= 0x04
    assert host.model.receive(bytes(frame), 0.0) == []
    snap = host.model.snapshot()
    assert snap.crc_errors == 1 and snap.targets_us[0] == 1500.0


def test_reset_mid_run_holds_the_measured_position() -> None:
    host = _ready()
    host.one(SetLimits(0, 900, 2100, 1500, 2000))
    host.send(SetTargets((2000, 1500, 1500, 1500, 1500)), 0.0)
    host.advance(0.1)
    assert host.model.snapshot().positions_us[0] == 2000.0
    frames = host.model.reset(0.1)
    assert [parse(f) for f in FrameDecoder().feed(b"".join(frames))] == [
        FaultReport(FaultCode.RESET, 0xFF)
    ]
    host.advance(0.3)
    snap = host.model.snapshot()
    assert snap.fault == FaultCode.RESET and snap.watchdog == WatchdogState.DISARMED
    assert snap.positions_us[0] == 2000.0 and snap.targets_us[0] == 2000.0  # no jump
    assert host.model.channels[0].max_slew_us == 10  # default limits are back
    assert snap.resets == 1


def test_next_event_is_the_refresh_or_the_watchdog_deadline() -> None:
    model = PicModel(0.0)
    assert model.next_event_s() == 0.020  # disarmed: only the refresh
    model.receive(encode(SetWatchdog(30), 1), 0.0)  # arms it, times out 30 ms after t = 0
    assert model.next_event_s() == 0.020
    model.advance(0.021)  # refresh done, the next one is due at 0.040
    assert abs(model.next_event_s() - 0.0301) < 1e-9  # the watchdog comes first (+0.1 ms)
    model.advance(0.0301)
    assert model.snapshot().watchdog == WatchdogState.TRIPPED
    assert abs(model.next_event_s() - 0.040) < 1e-9
