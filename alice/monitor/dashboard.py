"""The monitor's model of a robot: decode telemetry, fold it into a view, render the view.

Three pure steps, so the dashboard can be tested from recorded messages without a network:

* :func:`decode_sample` turns one Zenoh sample (key, payload, attachment) into a
  :class:`MonitorMessage`, parsed with the same schema models the robot publishes with;
  anything unreadable becomes a message that says why, never an exception;
* :meth:`MonitorView.apply` folds messages into bounded state (recent errors and timings,
  the last few episodes, the newest health and frame info);
* :func:`render_dashboard` draws a view as ``rich`` renderables, given the current time.
"""

from __future__ import annotations

import json
import math
import statistics
from collections import Counter, deque
from collections.abc import Sequence
from dataclasses import dataclass, field

from pydantic import BaseModel, ValidationError
from rich.console import Group, RenderableType
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from alice.telemetry.schema import (
    EpisodeRecord,
    FrameInfo,
    HealthRecord,
    RecordKind,
    StateRecord,
    check_schema,
    parse_key,
)

Record = StateRecord | EpisodeRecord | HealthRecord | FrameInfo
_MODELS: dict[RecordKind, type[BaseModel]] = {
    RecordKind.STATE: StateRecord,
    RecordKind.EPISODE: EpisodeRecord,
    RecordKind.HEALTH: HealthRecord,
}
RMS_WINDOW_STEPS = 50
MAX_JSON_BYTES = 1024 * 1024  # a record is < 2 KiB; refuse to parse anything huge
HISTORY_STEPS = 250
EPISODE_ROWS = 8
_SPARK = "▁▂▃▄▅▆▇█"


@dataclass(frozen=True, slots=True)
class MonitorMessage:
    """One received telemetry message; ``error`` says why it could not be read, if so."""

    kind: RecordKind | None
    key: str
    robot_id: str
    rx_unix_s: float
    payload: bytes = b""
    attachment: bytes | None = None
    record: Record | None = None
    alive: bool | None = None
    error: str | None = None


def _parse_json(data: bytes, what: str) -> dict[str, object]:
    if len(data) > MAX_JSON_BYTES:
        raise ValueError(f"{what} is {len(data)} bytes, more than any record ({MAX_JSON_BYTES})")
    try:
        obj = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{what} is not JSON: {exc}") from None
    except RecursionError:  # hostile nesting: json's C scanner recurses per level
        raise ValueError(f"{what} is JSON nested too deeply to be a record") from None
    if not isinstance(obj, dict):
        raise ValueError(f"{what} is JSON but not an object")
    check_schema(obj)
    return obj


def _parse_record(kind: RecordKind, payload: bytes, attachment: bytes | None) -> Record:
    if kind is RecordKind.FRAME:
        if attachment is None:
            raise ValueError("frame has no attachment (the FrameInfo JSON)")
        if not payload.startswith(b"\xff\xd8"):
            raise ValueError("frame payload is not a JPEG (no FF D8 start marker)")
        return FrameInfo.model_validate(_parse_json(attachment, "frame attachment"))
    model = _MODELS[kind]
    record = model.model_validate(_parse_json(payload, f"{kind.name.lower()} payload"))
    assert isinstance(record, StateRecord | EpisodeRecord | HealthRecord)
    return record


def decode_sample(
    key: str,
    payload: bytes,
    attachment: bytes | None,
    rx_unix_s: float,
    alive: bool | None = None,
) -> MonitorMessage:
    """Parse one sample; liveliness samples pass ``alive`` (True = put, False = delete)."""
    parsed = parse_key(key)
    if parsed is None:
        return MonitorMessage(None, key, "", rx_unix_s, payload, attachment, error="unknown key")
    robot_id, kind = parsed
    if kind is RecordKind.ALIVE:
        if alive is None:  # a put on the key, not the robot's liveliness token
            reason = "a sample put on the liveliness key (the robot only declares a token there)"
            return MonitorMessage(kind, key, robot_id, rx_unix_s, payload, attachment, error=reason)
        return MonitorMessage(kind, key, robot_id, rx_unix_s, alive=alive)
    try:
        record = _parse_record(kind, payload, attachment)
    except (ValueError, ValidationError) as exc:
        # (ValidationError is a ValueError too: check it first for a one-line reason)
        reason = _first_error(exc) if isinstance(exc, ValidationError) else str(exc)
        return MonitorMessage(kind, key, robot_id, rx_unix_s, payload, attachment, error=reason)
    return MonitorMessage(kind, key, robot_id, rx_unix_s, payload, attachment, record=record)


def _first_error(exc: ValidationError) -> str:
    err = exc.errors()[0]
    where = ".".join(str(p) for p in err["loc"]) or "(top level)"
    return f"{exc.title}: {where}: {err['msg']} ({exc.error_count()} problem(s))"


@dataclass
class MonitorView:
    """What the monitor knows about one robot, bounded in size whatever the run length."""

    robot_id: str
    endpoint: str
    alive: bool | None = None
    state: StateRecord | None = None
    errors_px: deque[float] = field(default_factory=lambda: deque(maxlen=HISTORY_STEPS))
    lateness_ms: deque[float] = field(default_factory=lambda: deque(maxlen=HISTORY_STEPS))
    state_rx_s: deque[float] = field(default_factory=lambda: deque(maxlen=100))
    frame_rx_s: deque[float] = field(default_factory=lambda: deque(maxlen=30))
    episodes: deque[EpisodeRecord] = field(default_factory=lambda: deque(maxlen=EPISODE_ROWS))
    health: HealthRecord | None = None
    frame: FrameInfo | None = None
    frame_bytes: int = 0
    frames_saved: int = 0
    counts: Counter[RecordKind] = field(default_factory=Counter)
    unreadable: int = 0
    last_unreadable: str | None = None
    last_rx_s: float | None = None

    def apply(self, msg: MonitorMessage) -> None:
        """Fold one message in (messages for other robots are ignored)."""
        if msg.robot_id != self.robot_id:
            return
        self.last_rx_s = msg.rx_unix_s
        if msg.error is not None or msg.kind is None:
            self.unreadable += 1
            self.last_unreadable = f"{msg.key}: {msg.error}"
            return
        self.counts[msg.kind] += 1
        rec = msg.record
        if msg.kind is RecordKind.ALIVE:
            self.alive = msg.alive
        elif isinstance(rec, StateRecord):
            self._apply_state(rec, msg.rx_unix_s)
        elif isinstance(rec, EpisodeRecord):
            self.episodes.append(rec)
        elif isinstance(rec, HealthRecord):
            self.health = rec
        elif isinstance(rec, FrameInfo):
            self.frame, self.frame_bytes = rec, len(msg.payload)
            self.frame_rx_s.append(msg.rx_unix_s)

    def _apply_state(self, rec: StateRecord, rx_unix_s: float) -> None:
        self.state = rec
        self.alive = True if self.alive is None else self.alive
        self.state_rx_s.append(rx_unix_s)
        if rec.offset_x_px is not None and rec.offset_y_px is not None and not rec.target_lost:
            self.errors_px.append(math.hypot(rec.offset_x_px, rec.offset_y_px))
        if rec.timing.cycle_lateness_ms is not None:
            self.lateness_ms.append(rec.timing.cycle_lateness_ms)


# -- rendering ---------------------------------------------------------------------------


def rms(values: Sequence[float]) -> float | None:
    """Root mean square, or ``None`` for no values."""
    if not values:
        return None
    return math.sqrt(sum(v * v for v in values) / len(values))


def rate_hz(times_s: Sequence[float]) -> float | None:
    """Mean arrival rate over the timestamps, or ``None`` with fewer than two."""
    if len(times_s) < 2 or times_s[-1] <= times_s[0]:
        return None
    return (len(times_s) - 1) / (times_s[-1] - times_s[0])


def sparkline(values: Sequence[float], width: int = 24) -> str:
    """The last ``width`` values as block characters scaled from 0 to their maximum."""
    tail = list(values)[-width:]
    top = max(tail, default=0.0)
    if top <= 0:
        return _SPARK[0] * len(tail)
    return "".join(_SPARK[min(7, int(v / top * 7.999))] for v in tail)


def _num(value: float | None, fmt: str = ".2f", unit: str = "") -> str:
    return "—" if value is None else f"{value:{fmt}}{unit}"


def _kv(rows: Sequence[tuple[str, str]]) -> Table:
    table = Table.grid(padding=(0, 1))
    table.add_column(style="bold cyan", no_wrap=True)
    table.add_column()
    for k, v in rows:
        table.add_row(k, v)
    return table


def _header(view: MonitorView, now_s: float) -> Text:
    if view.alive is None:
        alive = ("UNKNOWN", "yellow")
    else:
        alive = ("ALIVE", "bold green") if view.alive else ("GONE", "bold red")
    ago = "never" if view.last_rx_s is None else f"{max(0.0, now_s - view.last_rx_s):.1f} s ago"
    text = Text.assemble(
        ("ALiCE II monitor ", "bold"),
        f"robot {view.robot_id} via {view.endpoint}  ",
        (alive[0], alive[1]),
        f"  last message {ago}  state {_num(rate_hz(view.state_rx_s), '.1f', ' Hz')}",
        f"  frames {_num(rate_hz(view.frame_rx_s), '.1f', ' Hz')}",
    )
    if view.unreadable:
        text.append(f"  unreadable {view.unreadable}: {view.last_unreadable}", style="red")
    return text


def _controller_panel(s: StateRecord | None) -> Panel:
    if s is None:
        return Panel("waiting for state…", title="Controller")
    rows = [
        ("controller", s.controller),
        ("episode", f"{s.episode}  step {s.episode_steps}"),
        ("state", "—" if s.state is None else f"S{s.state}"),
        ("action", _num(s.action, "d", " steps")),
        ("reward", _num(s.reward, ".3f")),
        ("α_eff", _num(s.alpha_eff, ".4f")),
        ("ν̄", _num(s.nu_bar, ".4f")),
        ("servos", f"pan {_num(s.pan_steps, 'd')}  tilt {_num(s.tilt_steps, 'd')}"),
    ]
    return Panel(_kv(rows), title="Controller")


def _tracking_panel(view: MonitorView) -> Panel:
    s = view.state
    recent = list(view.errors_px)
    now = "—"
    if s is not None and s.offset_x_px is not None and s.offset_y_px is not None:
        now = f"({s.offset_x_px:+.1f}, {s.offset_y_px:+.1f}) px"
    rows = [
        ("offset", "LOST" if s is not None and s.target_lost else now),
        (f"RMS |e| last {RMS_WINDOW_STEPS}", _num(rms(recent[-RMS_WINDOW_STEPS:]), ".2f", " px")),
        (f"max |e| last {len(recent)}", _num(max(recent, default=None), ".2f", " px")),
        ("|e|", sparkline(recent)),
    ]
    return Panel(_kv(rows), title="Tracking error")


def _timing_panel(view: MonitorView) -> Panel:
    t = view.state.timing if view.state is not None else None
    late = list(view.lateness_ms)
    rows = [
        ("lateness now", _num(t.cycle_lateness_ms if t else None, ".2f", " ms")),
        (
            f"lateness p50/max ({len(late)})",
            f"{_num(statistics.median(late) if late else None, '.2f')} / "
            f"{_num(max(late, default=None), '.2f')} ms",
        ),
        ("locate", _num(t.locate_ms if t else None, ".2f", " ms")),
        ("decide", _num(t.decide_ms if t else None, ".2f", " ms")),
        ("frame age", _num(t.frame_age_ms if t else None, ".1f", " ms")),
        ("frame→command", _num(t.frame_to_command_ms if t else None, ".1f", " ms")),
    ]
    return Panel(_kv(rows), title="Loop timing")


def _episodes_panel(episodes: Sequence[EpisodeRecord]) -> Panel:
    table = Table(expand=True, box=None, header_style="bold cyan")
    for name in ("#", "controller", "steps", "mean r", "ν̄", "α_eff", "RMS px", "end"):
        table.add_column(name, justify="right" if name not in ("controller", "end") else "left")
    for e in reversed(episodes):
        table.add_row(
            str(e.episode),
            e.controller,
            str(e.length_steps),
            f"{e.mean_reward:.3f}",
            f"{e.nu_bar:.4f}",
            f"{e.alpha_eff:.4f}",
            _num(e.rms_error_px, ".2f"),
            e.reason,
        )
    return Panel(table if episodes else Text("no episode finished yet"), title="Episodes")


def _health_panel(h: HealthRecord | None) -> Panel:
    if h is None:
        return Panel("no health record yet", title="Health")
    table = Table(expand=True, box=None, header_style="bold cyan")
    for name in ("part", "ok", "age", "detail"):
        table.add_column(name)
    for name, c in sorted(h.components.items()):
        counters = "  ".join(f"{k}={v:.4g}" for k, v in sorted(c.counters.items()))
        detail = "  ".join(x for x in (c.detail, counters) if x)
        ok = Text("ok", "green") if c.ok else Text("FAULT", "bold red")
        table.add_row(name, ok, _num(c.age_s, ".2f", " s"), detail)
    t = h.telemetry
    if t is not None:
        dropped = t.frames_dropped_busy + t.offline_drops
        line = f"sent {t.state_sent} state, {t.frames_sent} frames; dropped {dropped}"
        table.add_row(
            "telemetry",
            Text("ok", "green") if t.put_errors == 0 else Text(f"{t.put_errors} errors", "red"),
            "",
            line,
        )
    title = f"Health {'ok' if h.ok else 'DEGRADED'} — up {h.uptime_s:.0f} s"
    return Panel(table, title=title, border_style="green" if h.ok else "red")


def _frames_panel(view: MonitorView) -> Panel:
    f = view.frame
    if f is None:
        return Panel("no frame yet", title="Camera frames")
    box = "—" if f.target is None else f"{f.target.width_px:.0f}×{f.target.height_px:.0f} px"
    quality = "camera JPEG" if f.jpeg_quality is None else f"q{f.jpeg_quality}"
    encoded = "forwarded" if f.jpeg_quality is None else f"encode {f.encode_ms:.2f} ms"
    rows = [
        ("received", str(view.counts[RecordKind.FRAME])),
        ("last", f"#{f.seq}  {f.width_px}×{f.height_px} {quality}"),
        ("size", f"{view.frame_bytes / 1024:.1f} KiB  {encoded}"),
        ("target", ("LOST " if f.target_lost else "") + box),
        ("saved", str(view.frames_saved)),
    ]
    return Panel(_kv(rows), title="Camera frames")


def render_dashboard(view: MonitorView, now_unix_s: float) -> RenderableType:
    """The whole dashboard for ``view`` as of ``now_unix_s`` (a pure function)."""
    top = Table.grid(expand=True)
    for _ in range(3):
        top.add_column(ratio=1)
    top.add_row(_controller_panel(view.state), _tracking_panel(view), _timing_panel(view))
    bottom = Table.grid(expand=True)
    bottom.add_column(ratio=3)
    bottom.add_column(ratio=2)
    bottom.add_row(_health_panel(view.health), _frames_panel(view))
    return Group(_header(view, now_unix_s), top, _episodes_panel(view.episodes), bottom)
