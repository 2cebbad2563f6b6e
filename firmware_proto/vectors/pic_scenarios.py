"""The PIC behaviour scenarios of firmware_proto/SPEC.md §5 (written by generate.py).

Like generate.py this shares no code with either implementation: the frames come from
generate.py's layouts typed in from §4, and every expected reply below was worked out by
hand from §5 (each step's note says how). A scenario is a list of steps, each at a time on
the PIC's microsecond clock: a boot (``boot_measured_us``: the servos' measured positions),
or a tick at ``t_us`` (the watchdog check, then every 20 ms refresh due at or before
``t_us``) followed by the bytes ``rx`` received at ``t_us``. ``tx`` is every byte the PIC
sends in that step, in order.
"""

from __future__ import annotations

from typing import Any

from generate import frame, raw_frame

NONE, WATCHDOG, RESET = 0, 1, 2
DISARMED, ARMED, TRIPPED = 0, 1, 2
FF = 0xFF
SET_TARGETS, SET_LIMITS, PARK, CLEAR_FAULT = 0x02, 0x03, 0x05, 0x06
UNKNOWN_TYPE, BAD_LENGTH, BAD_VERSION, BAD_CHANNEL = 1, 2, 3, 4
OUT_OF_RANGE, FAULT_LATCHED, BAD_VALUE = 5, 6, 7
PARKED = [1500] * 5


def boot(t_us: int, measured: list[int], fault_seq: int = 0, note: str = "") -> dict[str, Any]:
    tx = frame("FAULT", fault_seq, {"fault": RESET, "detail": FF})
    return {"t_us": t_us, "note": note or "boot: FAULT(RESET), SEQ 0", "boot_measured_us":
            measured, "rx": "", "tx": tx.hex()}


def step(t_us: int, note: str, rx: list[bytes], tx: list[bytes]) -> dict[str, Any]:
    return {"t_us": t_us, "note": note, "rx": b"".join(rx).hex(), "tx": b"".join(tx).hex()}


def limits(seq: int, channel: int, lo: int, hi: int, park: int, slew: int) -> bytes:
    return frame("SET_LIMITS", seq, {"channel": channel, "min_pulse_us": lo, "max_pulse_us": hi,
                                     "park_pulse_us": park, "max_slew_us": slew})


def targets(seq: int, pulses: list[int]) -> bytes:
    return frame("SET_TARGETS", seq, {"pulse_us": pulses})


def heartbeat(seq: int, host_cycle: int) -> bytes:
    return frame("HEARTBEAT", seq, {"host_cycle": host_cycle})


def clear(seq: int) -> bytes:
    return frame("CLEAR_FAULT", seq, {})


def ack(seq: int, type_code: int) -> bytes:
    return frame("ACK", seq, {"type": type_code})


def nack(seq: int, type_code: int, error: int, detail: int) -> bytes:
    return frame("NACK", seq, {"type": type_code, "error": error, "detail": detail})


def fault(seq: int, code: int) -> bytes:
    return frame("FAULT", seq, {"fault": code, "detail": FF})


def status(seq: int, host_cycle: int, pulses: list[int], moving: int, fault_code: int,
           watchdog: int, crc: int = 0, resyncs: int = 0, gaps: int = 0) -> bytes:
    return frame("STATUS", seq, {
        "host_cycle": host_cycle, "pulse_us": pulses, "moving": moving, "fault": fault_code,
        "watchdog": watchdog, "crc_errors": crc, "resyncs": resyncs, "seq_gaps": gaps})


def scenario(name: str, description: str, steps: list[dict[str, Any]]) -> dict[str, Any]:
    return {"name": name, "description": description, "steps": steps}


def boot_handshake() -> dict[str, Any]:
    return scenario("boot_handshake", "first power-up: FAULT(RESET) with SEQ 0 (the PIC's own "
                    "counter starts at 0 at every boot); HELLO_REPLY and STATUS show RESET "
                    "latched; the first valid frame arms the watchdog", [
        boot(0, PARKED),
        step(1000, "HELLO v1 -> HELLO_REPLY (watchdog 250 ms, fault RESET)",
             [frame("HELLO", 1, {"version": 1})],
             [frame("HELLO_REPLY", 1, {"version": 1, "channels": 5, "watchdog_ms": 250,
                                       "fault": RESET})]),
        step(2000, "STATUS: outputs at the measured 1500, watchdog ARMED, counters 0",
             [heartbeat(2, 0)], [status(2, 0, PARKED, 0, RESET, ARMED)]),
    ])


def limit_clamps_output() -> dict[str, Any]:
    return scenario("limit_clamps_output_at_once", "SET_LIMITS narrower than the output "
                    "clamps target and output at once: the STATUS right after the ACK reports "
                    "the clamped pulse, not a walk into range", [
        boot(0, PARKED),
        step(1000, "clear RESET; pan limits 500..2500 slew 2000; pan target 2400",
             [clear(1), limits(2, 0, 500, 2500, 1500, 2000), targets(3, [2400] + [1500] * 4)],
             [ack(1, CLEAR_FAULT), ack(2, SET_LIMITS)]),
        step(20000, "refresh 1 at 20 ms: pan output 1500 -> 2400 (900 <= slew 2000)",
             [heartbeat(4, 1)], [status(4, 1, [2400] + [1500] * 4, 0, NONE, ARMED)]),
        step(21000, "pan limits 1000..2000: output and target clamped to 2000 now",
             [limits(5, 0, 1000, 2000, 1500, 50), heartbeat(6, 2)],
             [ack(5, SET_LIMITS), status(6, 2, [2000] + [1500] * 4, 0, NONE, ARMED)]),
        step(40000, "refresh 2: nothing left to move", [heartbeat(7, 3)],
             [status(7, 3, [2000] + [1500] * 4, 0, NONE, ARMED)]),
    ])


def _armed_at_1800() -> list[dict[str, Any]]:
    """Pan at 1800 µs, park 1200, slew 150 µs per cycle; last valid frame at 21 ms."""
    return [
        boot(0, PARKED),
        step(1000, "clear RESET; pan limits 1000..2000 park 1200 slew 2000; pan target 1800",
             [clear(1), limits(2, 0, 1000, 2000, 1200, 2000), targets(3, [1800] + [1500] * 4)],
             [ack(1, CLEAR_FAULT), ack(2, SET_LIMITS)]),
        step(20000, "refresh 1: pan output 1800", [], []),
        step(21000, "pan slew now 150 us per cycle (output 1800 stays): the last valid "
             "frame before the trip", [limits(4, 0, 1000, 2000, 1200, 150)],
             [ack(4, SET_LIMITS)]),
        step(271000, "exactly 250 ms after the last frame: not yet (the trip needs more than "
             "watchdog_ms); refreshes 2..13 ran, nothing moved", [], []),
        step(271001, "250 ms + 1 us: trip, one FAULT(WATCHDOG) with the PIC's SEQ 1 (the "
             "boot's was 0); every target becomes its park pulse", [],
             [fault(1, WATCHDOG)]),
    ]


def watchdog_park_ramp() -> dict[str, Any]:
    pan = [1650, 1500, 1350, 1200]
    steps = _armed_at_1800()
    for k, pulse in enumerate(pan):
        t_us = 280000 + 20000 * k
        steps.append(step(t_us, f"refresh {14 + k} at {t_us // 1000} ms: pan {pulse} (one "
                          "max_slew_us of 150 per cycle; the servo's own speed plays no part)",
                          [heartbeat(5 + k, 7 + k)],
                          [status(5 + k, 7 + k, [pulse] + [1500] * 4,
                                  0 if pulse == 1200 else 1, WATCHDOG, TRIPPED)]))
    return scenario("watchdog_park_ramp", "the watchdog trips 250 ms + 1 us after the last "
                    "valid frame and ramps to park at max_slew_us per 20 ms refresh: 600 us "
                    "at 150 us per cycle is 4 refreshes, parked 319 ms after the last frame; "
                    "frames after the trip restart the timer but the state stays TRIPPED",
                    steps)


def clear_fault_mid_ramp() -> dict[str, Any]:
    steps = _armed_at_1800() + [
        step(280000, "refresh 14: the ramp has begun, pan 1650, moving", [heartbeat(5, 7)],
             [status(5, 7, [1650] + [1500] * 4, 1, WATCHDOG, TRIPPED)]),
        step(281000, "CLEAR_FAULT mid-ramp: fault NONE, ARMED, every target := its output, "
             "so the ramp stops at 1650", [clear(6), heartbeat(7, 8)],
             [ack(6, CLEAR_FAULT), status(7, 8, [1650] + [1500] * 4, 0, NONE, ARMED)]),
        step(300000, "refresh 15: pan stays at 1650 until the next SET_TARGETS",
             [heartbeat(8, 9)], [status(8, 9, [1650] + [1500] * 4, 0, NONE, ARMED)]),
    ]
    return scenario("clear_fault_mid_ramp_stops_it", "CLEAR_FAULT while the watchdog's ramp "
                    "to park is moving stops it where it is: the host resumes from the pulse "
                    "the next STATUS reports", steps)


def late_tick_in_time_order() -> dict[str, Any]:
    steps = _armed_at_1800()[:4] + [
        step(340000, "one late tick at 340 ms: refreshes 2..13 (40..260 ms) first, each after "
             "a watchdog check at its instant that does not trip; the check at 280 ms trips "
             "(259 ms > 250) before refresh 14, then 14..17 ramp 1650, 1500, 1350, 1200",
             [heartbeat(5, 7)],
             [fault(1, WATCHDOG), status(5, 7, [1200] + [1500] * 4, 0, WATCHDOG, TRIPPED)]),
    ]
    return scenario("late_tick_in_time_order", "a tick that comes late (a simulator's thread, "
                    "not a PIC ticking every millisecond) does what an on-time PIC would have "
                    "done, in time order: refreshes before the trip do not park", steps)


def nack_precedence() -> dict[str, Any]:
    bad_pan_tilt = [1500, 2100, 900, 1500, 1500]  # tilt and grip_left outside 1000..2000
    return scenario("nack_precedence", "one reply per frame; the first failing check wins: "
                    "UNKNOWN_TYPE before BAD_LENGTH, FAULT_LATCHED before OUT_OF_RANGE, "
                    "BAD_CHANNEL before BAD_VALUE; OUT_OF_RANGE names the lowest bad channel; "
                    "BAD_CHANNEL's detail is the channel byte as received", [
        boot(0, PARKED),
        step(1000, "RESET latched: SET_TARGETS with out-of-range values -> FAULT_LATCHED",
             [targets(1, bad_pan_tilt)], [nack(1, SET_TARGETS, FAULT_LATCHED, FF)]),
        step(2000, "channel 7 with invalid values (min > max) -> BAD_CHANNEL, detail 7",
             [limits(2, 7, 2100, 900, 1500, 0)], [nack(2, SET_LIMITS, BAD_CHANNEL, 7)]),
        step(3000, "channel 255 -> BAD_CHANNEL, detail 255", [limits(3, 255, 900, 2100, 1500,
                                                                      50)],
             [nack(3, SET_LIMITS, BAD_CHANNEL, 255)]),
        step(4000, "TYPE 0x83 (ACK, a PIC -> host type) with LEN 0 instead of 1 -> "
             "UNKNOWN_TYPE, not BAD_LENGTH", [raw_frame(4, 0x83, b"")],
             [nack(4, 0x83, UNKNOWN_TYPE, FF)]),
        step(5000, "HEARTBEAT with LEN 3 -> BAD_LENGTH", [raw_frame(5, 0x04, b"\x01\x02\x03")],
             [nack(5, 0x04, BAD_LENGTH, FF)]),
        step(6000, "HELLO v2 -> BAD_VERSION", [frame("HELLO", 6, {"version": 2})],
             [nack(6, 0x01, BAD_VERSION, FF)]),
        step(7000, "after CLEAR_FAULT the same targets -> OUT_OF_RANGE, detail 1 (tilt, the "
             "lower of the two bad channels); nothing applied", [clear(7), targets(8,
                                                                              bad_pan_tilt)],
             [ack(7, CLEAR_FAULT), nack(8, SET_TARGETS, OUT_OF_RANGE, 1)]),
        step(8000, "STATUS: targets unchanged (moving 0)", [heartbeat(9, 1)],
             [status(9, 1, PARKED, 0, NONE, ARMED)]),
    ])


def reboot_counters() -> dict[str, Any]:
    hb11 = heartbeat(11, 0)
    bad = hb11[:-1] + bytes([hb11[-1] ^ 0x01])  # last CRC byte flipped
    assert 0xA5 not in bad[1:], bad.hex()
    return scenario("reboot_restarts_counters", "a reboot sends FAULT(RESET) with SEQ 0 and "
                    "restarts crc_errors, resyncs, seq_gaps and the SEQ memory; a repeated "
                    "SEQ counts as a duplicate, 0 lost frames (not 255)", [
        boot(0, PARKED),
        step(1000, "SEQ 10: the first frame since boot, no gap counted", [heartbeat(10, 0)],
             [status(10, 0, PARKED, 0, RESET, ARMED)]),
        step(2000, "SEQ 11 with a bad CRC (1 CRC error, 1 resync, never answered), then SEQ "
             "13: 11 and 12 are lost, seq_gaps 2", [bad, heartbeat(13, 1)],
             [status(13, 1, PARKED, 0, RESET, ARMED, crc=1, resyncs=1, gaps=2)]),
        step(3000, "SEQ 13 again: a duplicate, seq_gaps stays 2", [heartbeat(13, 2)],
             [status(13, 2, PARKED, 0, RESET, ARMED, crc=1, resyncs=1, gaps=2)]),
        step(253001, "250 ms + 1 us after the last valid frame (at 3 ms): "
             "FAULT(WATCHDOG), SEQ 1", [], [fault(1, WATCHDOG)]),
        boot(260000, PARKED, note="reboot: FAULT(RESET) again with SEQ 0"),
        step(261000, "SEQ 14 after the reboot: counters 0, no gap (SEQ memory cleared), "
             "RESET latched, watchdog armed by this frame", [heartbeat(14, 3)],
             [status(14, 3, PARKED, 0, RESET, ARMED)]),
        step(262000, "SEQ 16: one lost", [heartbeat(16, 4)],
             [status(16, 4, PARKED, 0, RESET, ARMED, gaps=1)]),
    ])


def reboot_outside_limits() -> dict[str, Any]:
    measured = [2300, 700, 2600, 400, 1500]
    held = [2300, 700, 2500, 500, 1500]
    return scenario("reboot_outside_default_limits", "the boot hold: targets and outputs "
                    "start at the measured positions clamped to the hardware range "
                    "500..2500 only, even outside the default 1000..2000 limits (a reboot "
                    "never moves a servo); the host's SET_LIMITS then clamps as usual", [
        boot(0, measured, note="reboot with pan 2300, tilt 700, grips 2600 and 400 measured"),
        step(1000, "outputs 2300/700 outside the defaults, 2600 -> 2500, 400 -> 500",
             [heartbeat(1, 0)], [status(1, 0, held, 0, RESET, ARMED)]),
        step(20000, "refresh 1: output = target, nothing moves", [heartbeat(2, 1)],
             [status(2, 1, held, 0, RESET, ARMED)]),
        step(21000, "pan 600..2400: 2300 inside, unchanged; tilt 900..2100: 700 -> 900 now",
             [limits(3, 0, 600, 2400, 1500, 100), limits(4, 1, 900, 2100, 1500, 100),
              heartbeat(5, 2)],
             [ack(3, SET_LIMITS), ack(4, SET_LIMITS),
              status(5, 2, [2300, 900, 2500, 500, 1500], 0, RESET, ARMED)]),
    ])


def park_centre_rounding() -> dict[str, Any]:
    return scenario("park_centre_rounds_down", "PARK centre is (min + max) / 2 rounded down: "
                    "1001..2002 gives 1501 (not 1502), 1000..2001 gives 1500 (not 1501)", [
        boot(0, PARKED),
        step(1000, "pan 1001..2002, tilt 1000..2001, slew 2000; PARK centre",
             [clear(1), limits(2, 0, 1001, 2002, 1500, 2000),
              limits(3, 1, 1000, 2001, 1500, 2000), frame("PARK", 4, {"mode": 1})],
             [ack(1, CLEAR_FAULT), ack(2, SET_LIMITS), ack(3, SET_LIMITS), ack(4, PARK)]),
        step(1500, "before refresh 1: pan moving toward 1501, the others already there",
             [heartbeat(5, 0)], [status(5, 0, PARKED, 0b00001, NONE, ARMED)]),
        step(20000, "refresh 1: pan 1501, tilt 1500, grips and drive (1000..2000) 1500",
             [heartbeat(6, 1)], [status(6, 1, [1501] + [1500] * 4, 0, NONE, ARMED)]),
    ])


def scenario_vectors() -> list[dict[str, Any]]:
    return [
        boot_handshake(),
        limit_clamps_output(),
        watchdog_park_ramp(),
        clear_fault_mid_ramp(),
        late_tick_in_time_order(),
        nack_precedence(),
        reboot_counters(),
        reboot_outside_limits(),
        park_centre_rounding(),
    ]
