"""``alice monitor``: watch a robot's Zenoh telemetry in a live terminal dashboard.

Joins Zenoh as a peer (or a client of a router) that listens nowhere, asks who is alive
under ``alice/<robot>/alive`` (a liveliness query), then subscribes to ``alice/<id>/*``.
``--fleet`` lists every robot alive instead and opens the one chosen; ``--record`` writes
MCAP (``.mcap``) or JSON lines; ``--foxglove`` re-serves the telemetry to Foxglove; with
``--replay FILE`` it plays a recording instead, without any network.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import signal
import sys
import threading
import time
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.live import Live

from alice.config import validate
from alice.errors import AliceError, ConfigError, InputFileError
from alice.monitor.channels import ReceiveClock
from alice.monitor.dashboard import MonitorView, render_dashboard
from alice.monitor.fleet import FleetView, render_fleet
from alice.monitor.foxglove_live import DEFAULT_PORT as FOXGLOVE_PORT
from alice.monitor.foxglove_live import FoxgloveLive
from alice.monitor.mcap_record import McapRecorder, is_mcap, read_mcap
from alice.monitor.record import FrameSaver, Recorder, read_recording
from alice.monitor.watch import LineReader, Sink, Subscriptions, fleet_until_chosen, replay, watch
from alice.telemetry.schema import RecordKind, is_robot_id, key_for, parse_key
from alice.telemetry.zenoh_config import DEFAULT_LISTEN, ZenohSettings, open_session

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
        help="record every message: FILE.mcap as MCAP (Foxglove), any other name as JSON lines",
    )
    p.add_argument(
        "--replay", type=Path, metavar="FILE", help="play a recording (MCAP or JSON lines)"
    )
    p.add_argument(
        "--speed",
        type=float,
        default=1.0,
        metavar="X",
        help="replay at X times the recorded speed (default 1; 0 = as fast as it reads)",
    )
    p.add_argument(
        "--foxglove",
        type=int,
        nargs="?",
        const=FOXGLOVE_PORT,
        metavar="PORT",
        help=f"serve the telemetry to Foxglove on ws://HOST:PORT (default {FOXGLOVE_PORT})",
    )
    p.add_argument(
        "--foxglove-host",
        default="127.0.0.1",
        metavar="HOST",
        help="address the Foxglove server listens on (default 127.0.0.1)",
    )
    p.add_argument(
        "--fleet", action="store_true", help="list every robot alive; choose one to watch"
    )
    p.add_argument(
        "--foxglove-layout",
        type=Path,
        metavar="FILE",
        help="write the Foxglove layout for --robot (default alice2) to FILE and exit",
    )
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
    if not (math.isfinite(args.speed) and args.speed >= 0):
        raise ConfigError(f"--speed must be 0 (no pacing) or a positive factor, got {args.speed}")
    if args.foxglove is not None and not 0 <= args.foxglove <= 65535:
        raise ConfigError(f"--foxglove port must be 0..65535, got {args.foxglove}")
    if args.replay is not None and args.fleet:
        raise ConfigError("--fleet watches the network; it does not go with --replay")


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


def _recorder(path: Path | None, robot_id: str, endpoint: str) -> McapRecorder | Recorder | None:
    if path is None:
        return None
    if path.suffix.lower() == ".mcap":
        return McapRecorder(path, robot_id, endpoint)
    return Recorder(path)


def _counters(view: MonitorView) -> dict[str, int]:
    counts = {kind.name.lower(): view.counts[kind] for kind in RecordKind}
    counts["unreadable"] = view.unreadable
    return counts


def _summary(view: MonitorView, path: Path) -> str:
    counts = ", ".join(f"{k} {v}" for k, v in _counters(view).items())
    return f"recorded {path}: {counts}"


def _start(stack: ExitStack, args: argparse.Namespace, console: Console) -> FoxgloveLive | None:
    if args.foxglove is None:
        return None
    live = stack.enter_context(FoxgloveLive(args.foxglove, args.foxglove_host))
    if args.foxglove_host not in ("127.0.0.1", "localhost", "::1"):
        console.print(
            f"warning: the Foxglove server on {live.url} has no authentication; anyone who "
            "reaches that address sees the telemetry"
        )
    console.print(f"Foxglove server on {live.url} (Foxglove: Open connection → Foxglove WebSocket)")
    sys.stderr.write(f"foxglove: {live.url}\n")
    sys.stderr.flush()
    return live


def _shown(console: Console, stack: ExitStack, render: Callable[[], Any]) -> Callable[[], None]:
    """A ``show`` callback: a live-updating screen on a terminal, nothing otherwise."""
    if not console.is_terminal:
        return lambda: None
    live = stack.enter_context(Live(console=console, auto_refresh=False, transient=False))
    return lambda: live.update(render(), refresh=True)


def _replay(args: argparse.Namespace, console: Console) -> int:
    path = args.replay
    mcap = path.suffix.lower() == ".mcap" or is_mcap(path)
    messages = list(read_mcap(path) if mcap else read_recording(path))
    ids = sorted({m.robot_id for m in messages if m.robot_id})
    if not ids:
        raise NoRobotError(f"recording {str(path)!r} holds no robot's messages")
    robot_id = _choose_robot(ids, args.robot)
    view = MonitorView(robot_id, f"replay of {path}")
    stop_s = time.monotonic() + (args.duration if args.duration is not None else math.inf)
    with ExitStack() as stack:
        live = _start(stack, args, console)
        sink = Sink(view, live=live)
        mine = [m for m in messages if m.robot_id == robot_id]
        show = _shown(console, stack, lambda: render_dashboard(view, view.last_rx_s or 0.0))
        _interruptible(lambda: replay(mine, sink, args.speed, show, stop_s))
    if not console.is_terminal:
        console.print(render_dashboard(view, view.last_rx_s or time.time()))
    return 0


def _stop_s(args: argparse.Namespace) -> float:
    start_s = time.monotonic()
    if args.once:
        return start_s + args.wait
    return start_s + (args.duration if args.duration is not None else math.inf)


def _fleet(session: Any, args: argparse.Namespace, console: Console, endpoint: str) -> str | None:
    """The fleet list until a robot is chosen (its id) or the time is up (``None``)."""
    fleet = FleetView(endpoint)
    clock = ReceiveClock()
    subs = Subscriptions.declare(session, "*", ("state", "health", "episode"))
    lines = LineReader()
    stop_s = _stop_s(args)
    render = lambda: render_fleet(fleet, clock.now_unix_s(), prompt=True)  # noqa: E731
    try:
        with ExitStack() as stack:
            if console.is_terminal:
                show = _shown(console, stack, render)
            else:  # a pipe: one table a second, each headed by "fleet: N alive ..."
                printed = [0.0]

                def show() -> None:
                    if time.monotonic() - printed[0] >= 1.0:
                        printed[0] = time.monotonic()
                        console.print(render_fleet(fleet, clock.now_unix_s()))

            chosen: list[str | None] = [None]

            def body() -> None:
                chosen[0] = fleet_until_chosen(
                    subs, Sink(fleet), clock, stop_s=stop_s, show=show, lines=lines
                )

            _interruptible(body)
    finally:
        subs.undeclare()
    if chosen[0] is None:
        console.print(render_fleet(fleet, clock.now_unix_s()))
    return chosen[0]


def _dashboard(
    session: Any, args: argparse.Namespace, console: Console, robot_id: str, endpoint: str
) -> int:
    view = MonitorView(robot_id, endpoint)
    clock = ReceiveClock()
    with ExitStack() as stack:
        recorder = _recorder(args.record, robot_id, endpoint)
        if recorder is not None:
            stack.enter_context(recorder)
        saver = FrameSaver(args.save_frames) if args.save_frames else None
        sink = Sink(view, recorder, saver, _start(stack, args, console))
        subs = Subscriptions.declare(session, robot_id, ("*",))
        stack.callback(subs.undeclare)
        done = lambda: args.once and view.state is not None and view.health is not None  # noqa: E731
        with ExitStack() as screen:
            shown = console.is_terminal and not args.once
            show = (
                _shown(console, screen, lambda: render_dashboard(view, time.time()))
                if shown
                else lambda: None
            )
            _interruptible(
                lambda: watch(subs, sink, clock, stop_s=_stop_s(args), show=show, done=done)
            )
        if not shown:
            console.print(render_dashboard(view, time.time()))
        if isinstance(recorder, McapRecorder):
            recorder.close(_counters(view))
        if recorder is not None:
            console.print(_summary(view, args.record), soft_wrap=True, highlight=False)
    if args.once and view.state is None:
        console.print(f"robot {view.robot_id} is alive but sent no state in {args.wait:g} s")
        return 1
    return 0


def run(args: argparse.Namespace) -> int:
    _check_args(args)
    console = Console()
    if not console.is_terminal:
        console = Console(width=DASHBOARD_WIDTH)
    if args.foxglove_layout is not None:
        return _write_layout(args.foxglove_layout, "alice2" if args.robot == "*" else args.robot)
    previous = _sigterm_ends_the_watch()
    try:
        return _replay(args, console) if args.replay is not None else _network(args, console)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _write_layout(path: Path, robot_id: str) -> int:
    from alice.monitor.foxglove_layout import layout_json

    text = json.dumps(json.loads(layout_json(robot_id)), indent=2, ensure_ascii=False) + "\n"
    try:
        path.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise InputFileError(f"cannot write the layout to {str(path)!r}: {exc}") from None
    return 0


def _network(args: argparse.Namespace, console: Console) -> int:
    settings = _settings(args)
    endpoint = ", ".join(settings.connect)
    with ExitStack() as stack:
        session = open_session(settings)
        stack.callback(session.close)
        if args.fleet:
            chosen = _fleet(session, args, console, endpoint)
            if chosen is None:
                return 0
            return _dashboard(session, args, console, chosen, endpoint)
        ids = discover_robots(session, args.robot, args.wait)
        if not ids:
            others = [] if args.robot == "*" else discover_robots(session, "*", 0.5)
            raise _no_robot(session, settings, args, others)
        return _dashboard(session, args, console, _choose_robot(ids, args.robot), endpoint)


def _interruptible(body: Callable[[], Any]) -> None:
    """Ctrl-C ends the watch normally (the recording is closed, the dashboard kept)."""
    try:
        body()
    except KeyboardInterrupt:
        return


def _sigterm_ends_the_watch() -> Any:
    """SIGTERM ends the watch like Ctrl-C, so a recording is finished (MCAP summary).
    Returns the handler it replaced (``None`` off the main thread: nothing replaced)."""

    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    if threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGTERM, interrupt)
