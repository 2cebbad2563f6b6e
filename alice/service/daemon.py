"""The onboard daemon: every stage as one task of one ``asyncio.TaskGroup``.

    camera thread ─tap─▶ locate thread ─one callback─▶ control step ─setpoints─▶ servo (20 ms)
                               │ frames ≤ 10 Hz          (on the loop)  │ episode end
                               ▼                                        ▼
       telemetry (Zenoh) ◀─ state, episode, health             coverage worker ─ν̄─▶ control
       control API (uvicorn, own process) ─ calls over a socket pair to this loop ─▶ Robot

A camera that can be tapped (``SimCamera``, ``OpenCvCamera``) hands each frame to the locate
thread from its own thread; the event loop first hears of a frame when it has been located,
as one callback that runs the control step. (A camera without a tap is polled by a capture
task.) Everything is stamped with the frame's capture time: the control step never acts on
a target older than ``loop.max_target_age_ms`` and the servo scheduler holds a channel whose
setpoint is older than ``servo.stale_after_ms``. Locating runs in a worker thread (OpenCV
releases the GIL), ν̄ in a worker process, table saves in a thread: nothing slow sits on
the loop. The HTTP server parses requests in its own process
(``alice.api.process``; or, with ``[api] isolation = "thread"``, on its own thread and event
loop): each robot call it makes is answered on this loop, one bounded call at a time.
systemd gets READY once the devices are up, the coverage worker runs (started alongside the
devices) and the API's socket listens (its process may still be importing: a request sent
at READY waits in the backlog and is answered), and WATCHDOG pings only from servo cycles
that kept their deadline.

:class:`TaskGraph` wires the stages and runs them; each is a module of its own:
``frame_intake`` (camera → locate thread → loop), ``control_step`` (the step on each located
frame; what each servo cycle sent), ``episode_ends`` (ν̄, the episode record, the save
request), ``table_saver``, ``api_hosting`` (the API in its process or on a thread) and
``shutdown`` (the park and the report).

SIGTERM or SIGINT: stop acting, stop the API, park the servos, save the tables of every
controller that ran (or was loaded at start), close Zenoh and the devices. The last line
printed says what happened — whether the PIC confirmed the park, which tables were saved,
which were not and why — and the exit status says it too (:class:`ExitStatus`,
docs/OPERATIONS.md "systemd"): 0 only when the servos were parked and every table was saved.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import signal
import sys
from collections.abc import Callable
from typing import TextIO

import cv2

from alice.clock import MonotonicClock
from alice.devices import Devices, open_devices
from alice.latest import Latest
from alice.messages import Frame
from alice.service.api_hosting import ApiHost, start_api
from alice.service.control_step import ControlStep, ServoFeedback, servo_speeds
from alice.service.controller_bank import ControllerBank
from alice.service.coverage import CoveragePool, coverage_pool
from alice.service.episode_ends import EpisodeEnds
from alice.service.fault_log import StageWarnings
from alice.service.frame_intake import FrameIntake
from alice.service.gc_pauses import GcPauses, freeze_start_up_objects
from alice.service.health_report import HealthReport
from alice.service.notify import SystemdNotifier, WatchdogPinger, watchdog_interval_s
from alice.service.pose_history import PoseHistory
from alice.service.records import StepTiming
from alice.service.robot import LoopState, Robot, RobotParts
from alice.service.settings import AliceSettings
from alice.service.shutdown import ExitStatus, ShutdownReport, park_servos
from alice.service.store import NpzTableStore
from alice.service.table_saver import TableSaver
from alice.service.target_stage import TargetStage
from alice.servo.scheduler import CycleReport, ServoScheduler
from alice.telemetry.publisher import TelemetrySink, telemetry_sink
from alice.telemetry.settings import monitor_command

__all__ = ["ExitStatus", "ShutdownReport", "TaskGraph", "describe", "run_daemon"]

log = logging.getLogger(__name__)


class _StopRequestedError(Exception):
    """Raised inside the task group to end it (a signal arrived)."""


class TaskGraph:
    """The stages of one run, wired together; ``run`` is the task group."""

    def __init__(
        self,
        settings: AliceSettings,
        devices: Devices,
        telemetry: TelemetrySink,
        pool: CoveragePool,
        notifier: SystemdNotifier,
        *,
        stop: asyncio.Event | None = None,
    ) -> None:
        self.settings = settings
        self.clock = MonotonicClock()
        self.devices = devices
        self.telemetry = telemetry
        self.notifier = notifier
        self.frames: Latest[Frame] = Latest(self.clock)
        self.loop_state = LoopState()
        self.timing = StepTiming()
        self.poses = PoseHistory(speed_steps_per_s=servo_speeds(settings.servo.limits))
        self.bank = ControllerBank(settings.learning, settings.loop.seed, settings.loop.controller)
        self.target = TargetStage(settings.vision)
        self.saver = TableSaver(
            self.bank,
            NpzTableStore(settings.store.directory),
            self.loop_state,
            self.clock,
            self.running,
        )
        self.scheduler = ServoScheduler(
            devices.link,
            settings.servo.limits,
            self.clock,
            period_s=settings.servo.period_ms / 1e3,
            stale_after_s=settings.servo.stale_after_ms / 1e3,
            on_cycle=self._on_cycle,
        )
        self.gc = GcPauses()
        self.pinger = WatchdogPinger(notifier, watchdog_interval_s(os.environ))
        limits = settings.servo.limits
        self.feedback = ServoFeedback(limits, self.poses, self.loop_state, self.timing)
        self.episodes = EpisodeEnds(
            self.bank,
            pool,
            settings.coverage,
            telemetry=telemetry,
            loop_state=self.loop_state,
            clock=self.clock,
            want_save=self.saver.want,
        )
        self.updater = self.episodes.updater
        self.robot = Robot(
            RobotParts(
                self.bank,
                self.target,
                self.scheduler,
                devices.camera,
                devices.link,
                telemetry,
                pool,
                self.updater,
                self.frames,
                self.loop_state,
                self.clock,
                self.clock.now_s(),
                self.gc,
            )
        )
        warnings = StageWarnings(log, self.clock)
        self.step = ControlStep(
            settings,
            self.clock,
            bank=self.bank,
            target=self.target,
            scheduler=self.scheduler,
            poses=self.poses,
            loop_state=self.loop_state,
            timing=self.timing,
            telemetry=telemetry,
            state_fields=self.robot.state_fields,
            episodes=self.episodes,
            warnings=warnings,
            running=self.running,
        )
        self.intake = FrameIntake(
            devices.camera,
            self.target.locate,
            self.step.on_target,
            frames=self.frames,
            loop_state=self.loop_state,
            timing=self.timing,
            warnings=warnings,
            running=self.running,
        )
        self.api: ApiHost | None = None
        self.report: ShutdownReport | None = None  # set by the shutdown
        self._stop = stop if stop is not None else asyncio.Event()
        # The stage loops also end on this flag: on Python 3.11 ``asyncio.wait_for`` (inside
        # a camera's ``wait_frame``) can swallow the task group's one cancellation when a value
        # arrives at the same moment, and the loop would then run on for ever.
        self._running = True

    def running(self) -> bool:
        """True until a stop was requested and the stages were told to end."""
        return self._running

    # ------------------------------------------------------------------ start-up
    async def prepare(self) -> None:
        """Load saved tables, take the first frame, lock on, start the API."""
        if self.settings.store.load_at_start:
            await self.saver.load_all()
        first = await self.devices.camera.wait_frame(timeout_ms=5000)
        w_px, h_px = first.size_px
        self.loop_state.frame_size_px = (w_px, h_px)
        self.bank.set_image_size(*self.target.processed_size(w_px, h_px))
        self.intake.start_up_frame(first)
        if not self.target.has_template:
            self.target.lock_on_frame(first, None)
        if self.settings.api.enabled:
            self.api = await start_api(self.robot, self.settings.api)
            self.robot.extra_components["api"] = self.api.component

    # ------------------------------------------------------------------ the task group
    async def run(self) -> None:
        """All stages until a stop is requested; then park, save and return."""
        try:
            async with asyncio.TaskGroup() as tg:
                if self.intake.needs_capture_task:
                    tg.create_task(self.intake.capture(), name="capture")
                tg.create_task(self.intake.locate(), name="locate")
                tg.create_task(self.scheduler.run(), name="servo")
                tg.create_task(self._health(), name="health")
                tg.create_task(self.saver.run(), name="saver")
                serving = None
                if self.api is not None:
                    serving = tg.create_task(self.api.serve(), name="api")
                tg.create_task(self._stopper(serving), name="stopper")
        except* _StopRequestedError:
            pass
        finally:
            await self._shutdown()

    async def _stopper(self, serving: asyncio.Task[None] | None) -> None:
        await self._stop.wait()
        self._running = False
        self.notifier.stopping("parking the servos and saving the tables")
        self.loop_state.paused = True
        if self.api is not None and serving is not None:
            await self.api.stop(serving, self.settings.api.graceful_shutdown_s + 1)
        raise _StopRequestedError

    async def _shutdown(self) -> None:
        park_error = await park_servos(self.devices.link, self.settings.loop.park_timeout_s)
        log.info("shutdown: finishing the coverage updates")
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self.updater.drain(), 1.0)
        await self.updater.aclose()
        log.info("shutdown: saving %s", ", ".join(self.bank.known()))
        saved, failed = await self.saver.save_all(self.bank.known())
        self.report = ShutdownReport(park_error, tuple(saved), tuple(failed))
        self.step.faults.flush(now=True)  # the count of control-step faults not yet told
        self.intake.worker.stop()
        log.info("shutdown: closing telemetry and devices")

    # ------------------------------------------------------------------ stages
    def _on_cycle(self, report: CycleReport) -> None:
        """Each servo cycle: the watchdog (kept deadlines only), the pose, the latency."""
        self.pinger.tick(report.deadline_s + report.lateness_s, report.kept_deadline)
        self.feedback.record(report)

    async def _health(self) -> None:
        report = HealthReport(self.robot)
        while self._running:
            self.telemetry.publish_health(report.record())
            self.notifier.status(
                f"{self.bank.active}: {self.bank.steps_total} steps, "
                f"{self.loop_state.episodes_finished} episodes"
            )
            self.step.faults.flush()  # a burst of control-step faults that ended: its count
            await asyncio.sleep(self.settings.loop.health_period_s)


def _say(text: str, out: TextIO) -> None:
    """Print for the operator; a closed stdout (the terminal went away) is not a failure."""
    with contextlib.suppress(OSError, ValueError):
        print(text, file=out, flush=True)


def describe(graph: TaskGraph, settings: AliceSettings) -> str:
    """What an operator reads when the daemon is up: where to watch it and steer it."""
    lines = [f"alice: running ({graph.devices.description})"]
    if graph.api is not None:
        url = f"http://{settings.api.host}:{graph.api.port}"
        lines.append(f"  control API   {url}  (docs: {url}/docs, live view: {url}/view)")
        generated = graph.api.token.generated  # made for this run: printed once, here
        token = graph.api.token.value if generated else "$ALICE_API_TOKEN"
        if generated:
            lines.append(f"  API token     {token} (for this run only)")
        lines.append(
            f"  switch it     curl -X PUT -H 'Authorization: Bearer {token}' -H 'Content-Type: "
            f'application/json\' -d \'{{"name": "sarsa"}}\' {url}/controller'
        )
    tele = settings.telemetry
    if tele.enabled:
        lines.append(f"  telemetry     Zenoh keys alice/{tele.robot_id}/**")
        lines.append(f"  watch it      {monitor_command(tele)}")
    lines.append(
        "  stop it       Ctrl-C (or SIGTERM): parks the servos and saves the tables; the last"
        " line and the exit status say whether both happened"
    )
    return "\n".join(lines)


async def _cancelled(task: asyncio.Task[None]) -> None:
    """Cancel ``task`` if it still runs and wait for it to end (an error it raised was
    already the caller's to report: this only tidies up after a failed start)."""
    if not task.done():
        task.cancel()
    with contextlib.suppress(asyncio.CancelledError, Exception):
        await task


async def run_daemon(
    settings: AliceSettings, out: TextIO = sys.stdout, on_ready: Callable[[], None] | None = None
) -> int:
    """The whole service: devices up, READY, stages until SIGTERM/SIGINT, shutdown.

    Returns the :class:`ExitStatus` of the shutdown; its last line says the same in words.
    """
    loop = asyncio.get_running_loop()
    notifier = SystemdNotifier.from_environ()
    stop_requested = asyncio.Event()  # a signal during start-up stops right after it

    def stop(signame: str) -> None:
        log.info("%s received: shutting down", signame)
        stop_requested.set()

    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop, sig.name)
    pool = coverage_pool(settings.coverage)
    graph: TaskGraph | None = None
    report: ShutdownReport | None = None
    cv2.setNumThreads(settings.vision.opencv_threads)
    # The coverage worker is another interpreter: it starts while the devices open (on two
    # cores the two overlap) and is up before READY. The default worker (and the fork server
    # of start_method = "forkserver") is started by fork + exec, so the threads Zenoh and
    # OpenCV start meanwhile are not copied into it (with
    # [coverage] start_method = "fork" the worker is a bare fork of this process, unsafe
    # once threads run: alice/service/coverage.py says so and keeps it off by default).
    pool_started = asyncio.create_task(pool.start(), name="coverage-start")
    try:
        async with (
            open_devices(settings) as devices,
            telemetry_sink(settings.telemetry) as telemetry,
        ):
            graph = TaskGraph(settings, devices, telemetry, pool, notifier, stop=stop_requested)
            await graph.prepare()
            await pool_started
            if settings.loop.gc_freeze:
                took_ms, frozen = freeze_start_up_objects()
                graph.gc.frozen_objects = frozen  # gc.get_freeze_count() walks them: ~24 ms
                log.info("GC: %d start-up objects frozen (%.1f ms)", frozen, took_ms)
            graph.gc.install()  # after the freeze: it counts the pauses of tracking only
            run = asyncio.create_task(graph.run(), name="task-graph")
            await asyncio.sleep(0)
            notifier.ready(f"tracking with {graph.bank.active}")
            _say(describe(graph, settings), out)
            if on_ready is not None:
                on_ready()
            await run
    finally:
        await _cancelled(pool_started)  # the devices failed to open: no worker is waited for
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.remove_signal_handler(sig)
        if graph is not None:
            graph.gc.uninstall()
        log.info("shutdown: stopping the coverage worker")
        await pool.aclose()
        report = graph.report if graph is not None else None
        if report is not None:
            notifier.status(report.line())
        notifier.close()
    if report is None:  # a signal before the stages ran: nothing was moved or learned
        _say("alice: stopped before tracking started: nothing to park or save", out)
        return int(ExitStatus.OK)
    _say(report.line(), out)
    return int(report.exit_status)
