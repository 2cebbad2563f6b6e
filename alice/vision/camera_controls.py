"""Exposure, white balance and gain: set them on an open capture and report what it took.

The paper's classical tracker lost the target as the daylight changed; a camera left on
automatic exposure and white balance also changes the grey levels the template was cut
at. Each control is either locked to a value, set to automatic, or left as the camera
has it (``None``). UVC cameras often reset their controls when reopened, so they are
applied on every open, then read back: drivers clamp values to their range or ignore
controls they lack, and ``CameraControls`` says what the camera actually has.

Values are in V4L2's terms as OpenCV passes them through (Linux, ``CAP_V4L2``, OpenCV's
default of unnormalised ranges): ``CAP_PROP_AUTO_EXPOSURE`` is the V4L2 menu (1 manual,
3 aperture priority = automatic), ``CAP_PROP_EXPOSURE`` is in units of 100 µs (here:
``exposure_ms``), ``CAP_PROP_WB_TEMPERATURE`` in kelvin, ``CAP_PROP_GAIN`` in the
device's own units (``v4l2-ctl -d /dev/video0 --list-ctrls`` shows ranges). A backend
that lacks a control answers -1, reported as ``None``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Literal, Protocol

import cv2

AUTO = "auto"
Lock = float | Literal["auto"] | None  # a value, automatic, or leave as is

V4L2_EXPOSURE_MANUAL = 1
V4L2_EXPOSURE_AUTO = 3  # aperture priority: automatic exposure time, the UVC default
V4L2_EXPOSURE_AUTO_FULL = 0  # some cameras offer only this automatic mode
EXPOSURE_UNIT_MS = 0.1  # V4L2 exposure_time_absolute counts 100 µs steps
_EXP_TOL_MS = 0.1
_WB_TOL_K = 50.0
_GAIN_TOL = 0.5


class Settable(Protocol):
    """The part of ``cv2.VideoCapture`` that sets and reads controls."""

    def set(self, prop_id: int, value: float) -> bool: ...

    def get(self, prop_id: int) -> float: ...


@dataclass(frozen=True, slots=True)
class ControlRequest:
    """What the configuration asks of each control (see the module docstring)."""

    exposure_ms: Lock = None
    white_balance_k: Lock = None
    gain: float | None = None


@dataclass(frozen=True, slots=True)
class CameraControls:
    """What an opened camera delivers and which control values it has, read back.

    ``None`` means the backend does not report that control. ``refused`` lists requests
    the camera did not take as asked (unsupported, clamped or ignored), one sentence each.
    """

    fourcc: str  # what the camera sends: "MJPG", "YUYV", … ("?" when not reported)
    raw: bool  # frames are decoded by alice (True) or converted to BGR by OpenCV
    auto_exposure: bool | None
    exposure_ms: float | None
    auto_white_balance: bool | None
    white_balance_k: float | None
    gain: float | None
    refused: tuple[str, ...] = ()

    def summary(self) -> str:
        """One log line: format, decoder, and each control's value."""

        def show(auto: bool | None, value: float | None, unit: str) -> str:
            if auto:
                return "auto"
            return "?" if value is None else f"{value:g}{unit}"

        text = (
            f"{self.fourcc} ({'decoded by alice' if self.raw else 'converted by OpenCV'}), "
            f"exposure {show(self.auto_exposure, self.exposure_ms, ' ms')}, "
            f"white balance {show(self.auto_white_balance, self.white_balance_k, ' K')}, "
            f"gain {show(None, self.gain, '')}"
        )
        if self.refused:
            text += "; not as asked: " + "; ".join(self.refused)
        return text

    def as_record(self) -> dict[str, object]:
        """A JSON-ready dict for a health record."""
        record = asdict(self)
        record["refused"] = list(self.refused)
        return record


def apply_controls(cap: Settable, request: ControlRequest) -> list[str]:
    """Set the requested controls (``None``: leave alone); returns the ones set() refused.

    Read the result back with ``read_controls``: a driver may accept a value and clamp it.
    """
    refused: list[str] = []
    exposure_ms, white_balance_k, gain = request.exposure_ms, request.white_balance_k, request.gain
    if exposure_ms == AUTO:
        if not (
            cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, V4L2_EXPOSURE_AUTO)
            or cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, V4L2_EXPOSURE_AUTO_FULL)
        ):
            refused.append("automatic exposure: the camera refused it")
    elif exposure_ms is not None:
        if not cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, V4L2_EXPOSURE_MANUAL):
            refused.append("manual exposure: the camera refused it")
        if not cap.set(cv2.CAP_PROP_EXPOSURE, round(float(exposure_ms) / EXPOSURE_UNIT_MS)):
            refused.append(f"exposure_ms {exposure_ms:g}: the camera refused it")
    if white_balance_k == AUTO:
        if not cap.set(cv2.CAP_PROP_AUTO_WB, 1):
            refused.append("automatic white balance: the camera refused it")
    elif white_balance_k is not None:
        if not cap.set(cv2.CAP_PROP_AUTO_WB, 0):
            refused.append("manual white balance: the camera refused it")
        if not cap.set(cv2.CAP_PROP_WB_TEMPERATURE, float(white_balance_k)):
            refused.append(f"white_balance_k {white_balance_k:g}: the camera refused it")
    if gain is not None and not cap.set(cv2.CAP_PROP_GAIN, float(gain)):
        refused.append(f"gain {gain:g}: the camera refused it")
    return refused


def read_controls(
    cap: Settable,
    request: ControlRequest,
    *,
    fourcc: str,
    raw: bool,
    refused: list[str] | None = None,
) -> CameraControls:
    """Read the controls back and compare them with ``request`` (after ``apply_controls``)."""
    notes = list(refused or [])
    auto_exp_raw = _value(cap, cv2.CAP_PROP_AUTO_EXPOSURE)
    auto_exp = None if auto_exp_raw is None else round(auto_exp_raw) != V4L2_EXPOSURE_MANUAL
    exposure_units = _value(cap, cv2.CAP_PROP_EXPOSURE)
    exp_ms = None if exposure_units is None else exposure_units * EXPOSURE_UNIT_MS
    auto_wb_raw = _value(cap, cv2.CAP_PROP_AUTO_WB)
    auto_wb = None if auto_wb_raw is None else bool(round(auto_wb_raw))
    wb_k = _value(cap, cv2.CAP_PROP_WB_TEMPERATURE)
    got_gain = _value(cap, cv2.CAP_PROP_GAIN)
    exposure, wb = (auto_exp, exp_ms), (auto_wb, wb_k)
    _compare(notes, "exposure", request.exposure_ms, exposure, unit=" ms", tolerance=_EXP_TOL_MS)
    _compare(notes, "white balance", request.white_balance_k, wb, unit=" K", tolerance=_WB_TOL_K)
    _compare(notes, "gain", request.gain, (None, got_gain), unit="", tolerance=_GAIN_TOL)
    return CameraControls(
        fourcc=fourcc,
        raw=raw,
        auto_exposure=auto_exp,
        exposure_ms=None if exp_ms is None else round(exp_ms, 3),
        auto_white_balance=auto_wb,
        white_balance_k=wb_k,
        gain=got_gain,
        refused=tuple(dict.fromkeys(notes)),  # in order, without repeats
    )


def _value(cap: Settable, prop_id: int) -> float | None:
    value = float(cap.get(prop_id))
    return None if value < 0 else value


def _compare(
    notes: list[str],
    name: str,
    asked: Lock,
    got: tuple[bool | None, float | None],
    *,
    unit: str,
    tolerance: float,
) -> None:
    """Add a note when the camera's read-back (automatic?, value) differs from ``asked``."""
    auto, value = got
    if asked is None:
        return
    if asked == AUTO:
        if auto is False:
            notes.append(f"{name}: asked automatic, the camera stays manual")
        return
    if auto:
        notes.append(f"{name}: asked {asked:g}{unit}, the camera stays automatic")
    elif value is None:
        notes.append(f"{name}: asked {asked:g}{unit}, the camera does not report it")
    elif abs(value - float(asked)) > tolerance:
        notes.append(f"{name}: asked {asked:g}{unit}, the camera has {value:g}{unit}")
