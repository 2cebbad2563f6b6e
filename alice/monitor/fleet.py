"""``alice monitor --fleet``: every robot alive on the Zenoh network, one line each.

Pure like the dashboard: :class:`FleetView` folds messages of any robot into one bounded
:class:`~alice.monitor.dashboard.MonitorView` per robot id; :func:`render_fleet` draws the
robots whose liveliness token is present (a robot whose token went away leaves the list),
numbered so the operator can choose one (:meth:`FleetView.choose`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rich.console import Group, RenderableType
from rich.table import Table
from rich.text import Text

from alice.monitor.dashboard import RMS_WINDOW_STEPS, MonitorMessage, MonitorView, rms


@dataclass
class FleetView:
    """One ``MonitorView`` per robot id seen (liveliness or data), bounded per robot."""

    endpoint: str
    robots: dict[str, MonitorView] = field(default_factory=dict)

    def apply(self, msg: MonitorMessage) -> None:
        if not msg.robot_id:
            return
        view = self.robots.get(msg.robot_id)
        if view is None:
            view = self.robots[msg.robot_id] = MonitorView(msg.robot_id, self.endpoint)
        view.apply(msg)

    def alive_ids(self) -> list[str]:
        """Robots whose token is present, or that send data and whose token was never seen
        to go; sorted, so the numbers stay put while the fleet does."""
        return sorted(rid for rid, v in self.robots.items() if v.alive is not False)

    def choose(self, text: str) -> str | None:
        """The robot an operator's answer names: its number in the list or its id."""
        ids = self.alive_ids()
        text = text.strip()
        if text.isdigit() and 1 <= int(text) <= len(ids):
            return ids[int(text) - 1]
        return text if text in ids else None


def _age(view: MonitorView, now_s: float) -> str:
    if view.last_rx_s is None:
        return "—"
    return f"{max(0.0, now_s - view.last_rx_s):.1f} s"


def _health(view: MonitorView) -> Text:
    h = view.health
    if h is None:
        return Text("—")
    if h.ok:
        return Text("ok", "green")
    bad = sorted(name for name, c in h.components.items() if not c.ok)
    return Text("DEGRADED " + ",".join(bad), "bold red")


def fleet_line(view: MonitorView) -> tuple[str, str, str]:
    """Controller, tracking error and ν̄ of one robot, as shown in its row."""
    s = view.state
    if s is None:
        return "—", "—", "—"
    recent = list(view.errors_px)[-RMS_WINDOW_STEPS:]
    err = "LOST" if s.target_lost else ("—" if not recent else f"{rms(recent):.2f} px")
    nu = "—" if s.nu_bar is None else f"{s.nu_bar:.4f}"
    return s.controller, err, nu


def render_fleet(fleet: FleetView, now_unix_s: float, prompt: bool = False) -> RenderableType:
    """The fleet table as of ``now_unix_s``; its first line names the robots listed."""
    ids = fleet.alive_ids()
    header = Text.assemble(
        ("fleet: ", "bold"),
        f"{len(ids)} alive via {fleet.endpoint}",
        (" — " + " ".join(ids)) if ids else "",
    )
    table = Table(expand=False, header_style="bold cyan")
    for name in ("#", "robot", "controller", f"RMS |e| {RMS_WINDOW_STEPS}", "ν̄", "health"):
        table.add_column(name)
    table.add_column("last message", justify="right")
    for number, rid in enumerate(ids, start=1):
        view = fleet.robots[rid]
        controller, err, nu = fleet_line(view)
        table.add_row(str(number), rid, controller, err, nu, _health(view), _age(view, now_unix_s))
    parts: list[RenderableType] = [header, table]
    if prompt and ids:
        parts.append(Text("type a robot's number (or id) and Enter to open its dashboard"))
    return Group(*parts)
