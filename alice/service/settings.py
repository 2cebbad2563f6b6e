"""The daemon's settings: one pydantic-settings model composing every stage's own settings.

Sources, later ones winning: the defaults below, a TOML file (``alice run --config FILE``),
then ``ALICE_<SECTION>__<KEY>=value`` environment variables (``ALICE_API__PORT=8081``,
``ALICE_TELEMETRY__ZENOH__LISTEN='["tcp/127.0.0.1:7447"]'``: lists and tables as JSON).
pydantic-settings reads the variables (its environment source: prefix, ``__`` nesting, JSON
for lists and tables, names in any case; ``alice.service.setting_variables``, imported only
when there are any); the file is read by :func:`alice.config.read_toml`,
whose errors name the file and line; every validation error names the field
(:func:`alice.config.validate`).

``AliceSettings`` itself stays a plain pydantic model, not a ``BaseSettings``: a
``BaseSettings`` validates through its ``__init__``, which reads ``os.environ`` every time —
with ``ALICE_API__PORT=1234`` set, ``model_validate({"api": {"port": 5}})`` gave port 1234 —
so no caller could validate settings from data alone (tests, ``load_settings(environ=…)``).
Variables without a ``__`` section separator (``ALICE_API_TOKEN``) are not settings and are
left to the stage that reads them; one naming no section is an error, not ignored.

With nothing configured the daemon runs on the embedded simulation: ``[devices] camera =
"sim"`` and ``pic = "sim"`` (a ``SimCamera`` and a ``VirtualPic`` behind a pseudo-terminal).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from alice.api.models import ApiSettings
from alice.config import deep_merge, read_toml, validate
from alice.control import ControllerName
from alice.errors import ConfigError
from alice.learning.params import LearningParams
from alice.service.coverage import CoverageSettings
from alice.servo.settings import ServoSettings
from alice.sim.sim_camera import SimCameraSettings
from alice.sim.trajectories import TrajectoryKind
from alice.telemetry.settings import TelemetrySettings
from alice.vision.opencv_camera import OpenCvCameraSettings

_FROZEN = ConfigDict(extra="forbid", frozen=True)


class DevicesSettings(BaseModel):
    """Which hardware is real. ``sim`` (the default) for both runs without any."""

    model_config = _FROZEN

    camera: Literal["sim", "opencv"] = Field(default="sim", description="simulated or real camera")
    camera_source: str = Field(
        default="/dev/alice-camera", description="OpenCV source: index, /dev path, file or URL"
    )
    opencv: OpenCvCameraSettings = OpenCvCameraSettings()
    pic: Literal["sim", "serial"] = Field(
        default="sim", description="VirtualPic on a pty, or the PIC at [servo] device"
    )


class SimSettings(BaseModel):
    """The embedded simulation: how the scene is rendered and how the insulator moves.

    Target motion follows SPEC §6: positions in processed pixels (x right, y up), one move
    every 50 ms of ``speed_px``; ``still`` keeps the target at the centre.
    """

    model_config = _FROZEN

    camera: SimCameraSettings = SimCameraSettings()
    trajectory: TrajectoryKind | Literal["still"] = "circle"
    speed_px: tuple[float, float] = (6.0, 6.0)
    radius_px: float = Field(default=50.0, gt=0.0, le=1000.0)
    seed: int = 0
    servo_speed_us_per_s: float = Field(default=6000.0, gt=0.0, description="physical servo")
    adapter_latency_ms: float = Field(
        default=0.0,
        ge=0.0,
        le=255.0,
        description="the virtual PIC's USB-serial adapter latency timer (FTDI default 16)",
    )
    adapter_packet_bytes: int = Field(default=62, ge=1, le=4096, description="FTDI: 62")
    path_minutes: float = Field(default=20.0, gt=0.0, le=600.0, description="then it repeats")
    camera_fault_file: Path | None = Field(
        default=None,
        description="fault switch (alice/sim/sim_capture.py): frames then go through the real"
        " camera supervision ([devices.opencv] limits) and the file's word injects a fault",
    )
    # For `alice experiment rig` (alice/sim/truth.py): only the sim devices read these.
    truth_file: Path | None = Field(
        default=None, description="write the true target offset every 20 ms to this CSV"
    )
    noise_px: float = Field(
        default=0.0,
        ge=0.0,
        le=50.0,
        description="Table I Noise column: draw the target"
        " displaced by round(noise_px·u) processed px per axis, u ~ U[-1, 1], in a frame",
    )
    noise_probability: float = Field(default=0.5, ge=0.0, le=1.0, description="per frame")


class VisionSettings(BaseModel):
    """How frames become a target: decimation, locator, template and lost thresholds."""

    model_config = _FROZEN

    decimation: Literal[1, 2, 4, 8] = 4
    locator: Literal["ssd", "grey"] = "ssd"
    template_file: Path | None = Field(
        default=None, description="template image; none = lock on to the first frame's centre"
    )
    template_w_px: int = Field(default=32, ge=8, le=640, description="lock-on region width")
    template_h_px: int = Field(default=40, ge=8, le=480, description="lock-on region height")
    search_radius_px: int | None = Field(default=12, ge=1, description="processed px; none = all")
    # The locator's calibrated thresholds at ×4 (alice/vision/locator.py explains them; at ×2
    # 0.5 / 0.6 separate the tower lattice from a target at its worst sampling phase).
    lose_below: float = Field(default=0.25, ge=0.0, le=1.0)
    regain_above: float = Field(default=0.4, ge=0.0, le=1.0)
    # OpenCV's own thread pool buys nothing on a 160×120 search, and its workers can
    # spin-wait after a call (seen once at 3.6 % of a core; docs/BENCHMARKS.md).
    opencv_threads: int = Field(
        default=1, ge=0, le=64, description="cv2.setNumThreads for the process (0 = OpenCV's)"
    )


class LoopSettings(BaseModel):
    """The control loop around the learner."""

    model_config = _FROZEN

    controller: ControllerName = Field(default="rf_actor_critic", description="at start")
    seed: int = Field(default=0, description="each controller's random stream")
    max_target_age_ms: float = Field(
        default=100.0, gt=0.0, description="an older target is not acted on (the servos hold)"
    )
    full_px_per_servo_step: float = Field(
        default=4.0, gt=0.0, description="camera pixels one servo step moves the view by"
    )
    health_period_s: float = Field(default=1.0, gt=0.0, le=60.0)
    park_timeout_s: float = Field(default=1.0, ge=0.0, le=10.0, description="at shutdown")
    uvloop: bool = Field(default=True, description="run on uvloop (lower timer jitter)")
    gc_freeze: bool = Field(
        default=True,
        description="freeze start-up objects out of the GC's reach (a full collection of them "
        "stops the loop ~24 ms, longer than a servo window)",
    )


def _default_state_dir() -> Path:
    """systemd's StateDirectory= itself (/var/lib/alice: it is already alice's own; the first
    of a colon-separated list), else $XDG_STATE_HOME/alice, else ~/.local/state/alice."""
    state = os.environ.get("STATE_DIRECTORY", "").split(":")[0]
    if state:
        return Path(state)
    base = os.environ.get("XDG_STATE_HOME")
    return Path(base) / "alice" if base else Path.home() / ".local" / "state" / "alice"


class StoreSettings(BaseModel):
    """Where each controller's learned tables are saved (``<directory>/<algorithm>.npz``)."""

    model_config = _FROZEN

    directory: Path = Field(default_factory=_default_state_dir)
    load_at_start: bool = True


ENV_PREFIX, ENV_NESTING = "ALICE_", "__"


class AliceSettings(BaseModel):
    """Everything ``alice run`` can be told, one table per stage."""

    model_config = _FROZEN

    devices: DevicesSettings = DevicesSettings()
    sim: SimSettings = SimSettings()
    vision: VisionSettings = VisionSettings()
    loop: LoopSettings = LoopSettings()
    learning: LearningParams = LearningParams()
    servo: ServoSettings = ServoSettings()
    telemetry: TelemetrySettings = TelemetrySettings()
    api: ApiSettings = Field(default_factory=lambda: ApiSettings.model_validate({}))
    coverage: CoverageSettings = CoverageSettings()
    store: StoreSettings = StoreSettings()

    @model_validator(mode="after")
    def _sizes_fit(self) -> AliceSettings:
        if self.devices.camera == "sim":
            cam, k = self.sim.camera, self.vision.decimation
            if cam.width_px % k or cam.height_px % k:
                raise ValueError(
                    f"vision.decimation {k} must divide the simulated camera's"
                    f" {cam.width_px}×{cam.height_px} frame; choose 1, 2, 4 or 8 that does"
                )
        return self

    def simulated(self) -> AliceSettings:
        """These settings with every device simulated (``alice run --sim``)."""
        devices = self.devices.model_copy(update={"camera": "sim", "pic": "sim"})
        return self.model_copy(update={"devices": devices})


def setting_variables(environ: Mapping[str, str]) -> dict[str, str]:
    """The ``ALICE_<SECTION>__…`` variables of ``environ``; ``ConfigError`` for one whose
    section is not a table of the settings (a typo would otherwise be ignored), or for two
    where one would be a table and a value at once."""
    out: dict[str, str] = {}
    sections = AliceSettings.model_fields
    for name, value in environ.items():
        if not name.upper().startswith(ENV_PREFIX) or ENV_NESTING not in name[len(ENV_PREFIX) :]:
            continue
        section = name[len(ENV_PREFIX) :].split(ENV_NESTING, 1)[0].lower()
        if section not in sections:
            raise ConfigError(
                f"environment variable {name}: {section!r} is not a settings table; "
                f"choose one of {', '.join(sections)}"
            )
        out[name] = value
    paths = {name.upper(): name for name in out}
    for upper, name in paths.items():
        inner = next((o for u, o in paths.items() if u.startswith(upper + ENV_NESTING)), None)
        if inner is not None:
            raise ConfigError(
                f"environment variables {name} and {inner} conflict: {name} is a value, "
                f"{inner} a key inside it; unset one"
            )
    return out


def load_settings(
    config_file: str | Path | None = None,
    environ: Mapping[str, str] | None = None,
    *,
    sim: bool = False,
) -> AliceSettings:
    """Defaults ← TOML file ← environment (``os.environ`` unless given); ``ConfigError``
    names every bad field."""
    data: dict[str, Any] = read_toml(config_file) if config_file is not None else {}
    source = str(config_file) if config_file is not None else "settings"
    environ = os.environ if environ is None else environ
    variables: dict[str, Any] = {}
    if setting_variables(environ):  # pydantic-settings (~60 ms of imports) only for some
        from alice.service.setting_variables import read_setting_variables

        variables = read_setting_variables(environ, source)
    settings = validate(AliceSettings, deep_merge(data, variables), source)
    return settings.simulated() if sim else settings
