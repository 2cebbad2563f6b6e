"""``alice monitor``: watch a robot's Zenoh telemetry in a live terminal dashboard.

Joins Zenoh as a peer (or a client of a router) that listens nowhere, asks who is alive
under ``alice/<robot>/alive`` (a liveliness query), then subscribes to ``alice/<id>/*``.
With ``--replay FILE`` it renders a recording instead, without any network.
"""

from __future__ import annotations

import argparse
import math
import shlex
import time
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.live import Live

from alice.config import validate
from alice.errors import AliceError, ConfigError
from alice.monitor.dashboard import MonitorMessage, MonitorView, decode_sample, render_dashboard
from alice.monitor.record import FrameSaver, Recorder, read_recording
from alice.telemetry.schema import RecordKind, is_robot_id, key_for, parse_key
from alice.telemetry.zenoh_config import DEFAULT_LISTEN, ZenohSettings, open_session

DRAIN_PERIOD_S = 0.02
REFRESH_HZ = 4.0
DASHBOARD_WIDTH = 120  # when printing to a file or pipe


class NoRobotError(AliceError):
    """No robot's liveliness token answered within the wait."""


def build_parser(prog: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog,
        description="Watch a robot's Zenoh telemetry in a live terminal dashboard.",
        epilog="Exit status: 0 done; 1 --once saw no state; 2 bad options or no robot found. "
        "See docs/OPERATIONS.md, 'Monitoring (Zenoh)'.",
    )
    p.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"Zenoh endpoint of the robot or router (repeatable; default {DEFAULT_LISTEN})",
    )
    p.add_argument(
        "--mode",
        choices=["peer", "client"],
        default="peer",
        help="Zenoh role (client: via a router)",
    )
    p.add_argument(
        "--robot", default="*", metavar="ID", help="robot id to watch (default: the one alive)"
    )
    p.add_argument(
        "--wait", type=float, default=5.0, metavar="S", help="seconds to find it (default 5)"
    )
    p.add_argument(
        "--tls-root-ca", type=Path, metavar="PEM", help="CA certificate (PEM) for tls/ endpoints"
    )
    p.add_argument(
        "--tls-cert", type=Path, metavar="PEM", help="client certificate (PEM) for mutual TLS"
    )
    p.add_argument(
        "--tls-key", type=Path, metavar="PEM", help="client private key (PEM) for mutual TLS"
    )
    p.add_argument("--user", help="Zenoh user name (router with user/password auth)")
    p.add_argument(
        "--password-file", type=Path, metavar="FILE", help="file holding the Zenoh password"
    )
    p.add_argument("--save-frames", type=Path, metavar="DIR", help="write each JPEG frame here")
    p.add_argument(
        "--record",
        type=Path,
        metavar="FILE",
        help="append every message as JSON lines (frames inline, base64)",
    )
    p.add_argument("--replay", type=Path, metavar="FILE", help="render a recording and exit")
    stop = p.add_mutually_exclusive_group()
    stop.add_argument(
        "--once", action="store_true", help="print one dashboard once state arrives, then exit"
    )
    stop.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    return p


def _settings(args: argparse.Namespace) -> ZenohSettings:
    data: dict[str, Any] = {
        "mode": args.mode,
        "listen": [],
        "connect": args.connect or [DEFAULT_LISTEN],
        "tls_root_ca_path": args.tls_root_ca,
        "tls_cert_path": args.tls_cert,
        "tls_key_path": args.tls_key,
        "username": args.user,
        "password_file": args.password_file,
    }
    return validate(ZenohSettings, data, source="alice monitor options")


def _check_args(args: argparse.Namespace) -> None:
    if args.robot != "*" and not is_robot_id(args.robot):
        raise ConfigError(f"--robot {args.robot!r} is not a robot id (letters, digits, _ . -)")
    if not (math.isfinite(args.wait) and args.wait > 0):
        raise ConfigError(f"--wait must be a positive number of seconds, got {args.wait}")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise ConfigError(f"--duration must be a positive number of seconds, got {args.duration}")


def discover_robots(session: Any, robot: str, wait_s: float) -> list[str]:
    """Ids of robots whose liveliness token answers, polling until ``wait_s`` has passed."""
    deadline_s = time.monotonic() + wait_s
    while True:
        remaining_s = max(0.05, min(1.0, deadline_s - time.monotonic()))
        replies = session.liveliness().get(key_for(robot, RecordKind.ALIVE), timeout=remaining_s)
        ids = set()
        for reply in replies:
            if reply.ok is not None and (parsed := parse_key(str(reply.ok.key_expr))):
                ids.add(parsed[0])
        if ids:
            return sorted(ids)
        if time.monotonic() >= deadline_s:
            return []
        time.sleep(0.2)


def command_for(args: argparse.Namespace, robot: str) -> str:
    """The ``alice monitor`` command line of ``args`` with ``--robot`` set to ``robot``."""
    line = ["alice", "monitor", "--robot", robot]
    if args.mode != "peer":
        line += ["--mode", args.mode]
    for endpoint in args.connect or []:
        line += ["--connect", endpoint]
    options = (
        ("--tls-root-ca", args.tls_root_ca),
        ("--tls-cert", args.tls_cert),
        ("--tls-key", args.tls_key),
        ("--user", args.user),
        ("--password-file", args.password_file),
    )
    for flag, value in options:
        if value is not None:
            line += [flag, str(value)]
    return shlex.join(line)


def _no_robot(
    session: Any, settings: ZenohSettings, args: argparse.Namespace, others: list[str]
) -> NoRobotError:
    robot, wait_s = args.robot, args.wait
    key = key_for(robot, RecordKind.ALIVE)
    where = ", ".join(settings.connect)
    info = session.info
    linked = len(info.peers_zid()) + len(info.routers_zid())
    if linked == 0:
        hint = (
            f"nothing answered at {where}: is `alice run` running there, and does --connect "
            "match its [telemetry.zenoh] listen endpoint? (`alice run` prints the exact "
            "`alice monitor` command for its settings at start, as 'watch it')"
        )
    elif others:
        hint = f"alive there: {', '.join(others)}; watch one with `{command_for(args, others[0])}`"
    else:
        hint = (
            f"connected to {linked} Zenoh node(s) at {where}, but none holds {key}; "
            "check --robot and that the robot's telemetry is enabled"
        )
    return NoRobotError(f"no robot answered on {key} within {wait_s:g} s; {hint}")


def _choose_robot(ids: list[str], robot: str) -> str:
    if robot != "*":
        return robot
    if len(ids) > 1:
        raise NoRobotError(f"several robots are alive ({', '.join(ids)}); choose one with --robot")
    return ids[0]


class _Sink:
    """Everything a received message goes to: the view, the recorder, the frame saver."""

    def __init__(self, view: MonitorView, recorder: Recorder | None, saver: FrameSaver | None):
        self.view, self.recorder, self.saver = view, recorder, saver

    def take(self, msg: MonitorMessage) -> None:
        if self.recorder is not None:
            self.recorder.write(msg)
        if self.saver is not None and self.saver.save(msg) is not None:
            self.view.frames_saved = self.saver.saved
        self.view.apply(msg)


def _drain(handler: Any, alive_handler: Any, sink: _Sink) -> None:
    import zenoh

    while (sample := alive_handler.try_recv()) is not None:
        alive = sample.kind == zenoh.SampleKind.PUT
        sink.take(decode_sample(str(sample.key_expr), b"", None, time.time(), alive=alive))
    while (sample := handler.try_recv()) is not None:
        attachment = sample.attachment.to_bytes() if sample.attachment is not None else None
        payload = sample.payload.to_bytes()
        sink.take(decode_sample(str(sample.key_expr), payload, attachment, time.time()))


def _watch(session: Any, sink: _Sink, args: argparse.Namespace, show: Callable[[], None]) -> None:
    import zenoh

    rid = sink.view.robot_id
    handler = session.declare_subscriber(f"alice/{rid}/*", zenoh.handlers.RingChannel(1024))
    alive = session.liveliness().declare_subscriber(
        key_for(rid, RecordKind.ALIVE), zenoh.handlers.RingChannel(16), history=True
    )
    start_s = time.monotonic()
    stop_s = start_s + (args.duration if args.duration is not None else math.inf)
    if args.once:
        stop_s = start_s + args.wait
    next_show_s = start_s
    try:
        while time.monotonic() < stop_s:
            _drain(handler, alive, sink)
            if args.once and sink.view.state is not None and sink.view.health is not None:
                break
            if time.monotonic() >= next_show_s:
                show()
                next_show_s += 1.0 / REFRESH_HZ
            time.sleep(DRAIN_PERIOD_S)
        _drain(handler, alive, sink)
    finally:
        handler.undeclare()
        alive.undeclare()


def _replay(args: argparse.Namespace, console: Console) -> int:
    messages = list(read_recording(args.replay))
    ids = sorted({m.robot_id for m in messages if m.robot_id})
    if not ids:
        raise NoRobotError(f"recording {str(args.replay)!r} holds no robot's messages")
    view = MonitorView(_choose_robot(ids, args.robot), f"replay of {args.replay}")
    for msg in messages:
        view.apply(msg)
    console.print(render_dashboard(view, view.last_rx_s or time.time()))
    return 0


def run(args: argparse.Namespace) -> int:
    _check_args(args)
    console = Console()
    if not console.is_terminal:
        console = Console(width=DASHBOARD_WIDTH)
    if args.replay is not None:
        return _replay(args, console)
    settings = _settings(args)
    with ExitStack() as stack:
        recorder = stack.enter_context(Recorder(args.record)) if args.record else None
        saver = FrameSaver(args.save_frames) if args.save_frames else None
        session = open_session(settings)
        stack.callback(session.close)
        ids = discover_robots(session, args.robot, args.wait)
        if not ids:
            others = [] if args.robot == "*" else discover_robots(session, "*", 0.5)
            raise _no_robot(session, settings, args, others)
        view = MonitorView(_choose_robot(ids, args.robot), ", ".join(settings.connect))
        sink = _Sink(view, recorder, saver)
        if console.is_terminal and not args.once:
            with Live(console=console, auto_refresh=False, transient=False) as live:
                show = lambda: live.update(render_dashboard(view, time.time()), refresh=True)  # noqa: E731
                _interruptible(lambda: _watch(session, sink, args, show))
        else:
            _interruptible(lambda: _watch(session, sink, args, lambda: None))
            console.print(render_dashboard(view, time.time()))
        if args.once and view.state is None:
            console.print(f"robot {view.robot_id} is alive but sent no state in {args.wait:g} s")
            return 1
    return 0


def _interruptible(body: Callable[[], None]) -> None:
    """Ctrl-C ends the watch normally (the recording is closed, the dashboard kept)."""
    try:
        body()
    except KeyboardInterrupt:
        return
