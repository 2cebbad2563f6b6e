"""``alice track`` end to end: footage written with cv2.VideoWriter / cv2.imwrite, read back
by the real command, positions checked against the known trajectory; and bad inputs."""

from __future__ import annotations

import csv
import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from alice.cli import main
from alice.sim.sim_camera import SimCamera
from alice.vision.template import Template, save_template

HEADER = ["frame", "t_s", "x_px", "y_px", "score", "lost", "ms"]


def targets(n: int) -> list[tuple[float, float]]:
    return [(120.0 * math.cos(i / 6.0), 80.0 * math.sin(i / 6.0)) for i in range(n)]


def expected_positions(cam: SimCamera, n: int) -> np.ndarray:
    return np.array([cam.image_position((0.0, 0.0), t) for t in targets(n)])


def read_rows(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
        return list(reader.fieldnames or []), rows


@pytest.fixture
def template_file(tmp_path: Path, template: Template) -> Path:
    return save_template(template, tmp_path / "insulator.png")


def test_video_written_by_videowriter_is_tracked_by_the_command(
    tmp_path: Path, sim_camera: SimCamera, template_file: Path
) -> None:
    n = 30
    video = tmp_path / "flight.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (640, 480))
    for t in targets(n):
        writer.write(sim_camera.render((0.0, 0.0), t, 0.0))
    writer.release()
    out = tmp_path / "track.csv"
    proc = subprocess.run(
        [sys.executable, "-m", "alice", "track", str(video), "--template", str(template_file),
         "--csv", str(out)],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert f"{n} frames, 0 lost" in proc.stderr and "median" in proc.stderr
    header, rows = read_rows(out)
    assert header == HEADER
    assert [int(r["frame"]) for r in rows] == list(range(n))
    got = np.array([(float(r["x_px"]), float(r["y_px"])) for r in rows])
    # ×4 decimation: ±0.5 processed px = ±2 full-resolution px, JPEG artefacts included
    assert np.abs(got - expected_positions(sim_camera, n)).max() <= 2.0
    assert all(r["lost"] == "0" for r in rows)
    assert float(rows[1]["t_s"]) == pytest.approx(1 / 30.0, abs=1e-4)


@pytest.mark.parametrize("method", ["ssd", "zssd"])
def test_image_folder_at_full_resolution(
    tmp_path: Path, sim_camera: SimCamera, template_file: Path, method: str
) -> None:
    n = 6
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, t in enumerate(targets(n)):
        cv2.imwrite(str(folder / f"{i:04d}.png"), sim_camera.render((0.0, 0.0), t, 0.0))
    out = tmp_path / "track.csv"
    args = [str(folder), "--template", str(template_file), "--decimate", "1", "--csv", str(out)]
    args += ["--method", method]
    assert main(["track", *args]) == 0
    _, rows = read_rows(out)
    got = np.array([(float(r["x_px"]), float(r["y_px"])) for r in rows])
    assert np.abs(got - expected_positions(sim_camera, n)).max() <= 0.5


def test_lock_on_and_save_template_then_grey_method(tmp_path: Path, sim_camera: SimCamera) -> None:
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, t in enumerate(targets(4)):
        cv2.imwrite(str(folder / f"{i}.png"), sim_camera.render((0.0, 0.0), t, 0.0))
    saved = tmp_path / "cut.png"
    x0 = round(sim_camera.image_position((0.0, 0.0), targets(1)[0])[0] - 19.5)
    args = ["track", str(folder), "--lock-on", f"{x0},220,40,40", "--save-template", str(saved),
            "--method", "grey", "--csv", str(tmp_path / "t.csv")]  # fmt: skip
    assert main(args) == 0
    assert cv2.imread(str(saved), cv2.IMREAD_GRAYSCALE).shape == (40, 40)
    _, rows = read_rows(tmp_path / "t.csv")
    assert len(rows) == 4 and all(r["lost"] == "0" for r in rows)


def run_track(capsys, *args: str) -> tuple[int, str]:  # type: ignore[no-untyped-def]
    code = main(["track", *args])
    return code, capsys.readouterr().err


def test_missing_video(capsys, tmp_path: Path, template_file: Path) -> None:  # type: ignore[no-untyped-def]
    code, err = run_track(capsys, str(tmp_path / "none.avi"), "--template", str(template_file))
    assert code == 2 and "none.avi' does not exist" in err


def test_unreadable_video(capsys, tmp_path: Path, template_file: Path) -> None:  # type: ignore[no-untyped-def]
    bad = tmp_path / "garbage.avi"
    bad.write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    code, err = run_track(capsys, str(bad), "--template", str(template_file))
    assert code == 2 and "garbage.avi' cannot be decoded" in err


def test_template_larger_than_the_frame(capsys, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    folder = tmp_path / "frames"
    folder.mkdir()
    cv2.imwrite(str(folder / "0.png"), np.zeros((120, 160, 3), np.uint8))
    big = tmp_path / "big.png"
    cv2.imwrite(str(big), np.zeros((200, 200), np.uint8))
    code, err = run_track(capsys, str(folder), "--template", str(big))
    assert code == 2 and "template 200×200 px is larger than the 160×120 px frame" in err


@pytest.mark.parametrize(("content", "message"), [(b"", "is empty"), (b"hello", "not an image")])
def test_empty_or_non_image_template(  # type: ignore[no-untyped-def]
    capsys, tmp_path: Path, content: bytes, message: str
) -> None:
    folder = tmp_path / "frames"
    folder.mkdir()
    cv2.imwrite(str(folder / "0.png"), np.zeros((120, 160, 3), np.uint8))
    tpl = tmp_path / "tpl.png"
    tpl.write_bytes(content)
    code, err = run_track(capsys, str(folder), "--template", str(tpl))
    assert code == 2 and "tpl.png" in err and message in err


def test_decimation_that_does_not_divide_the_frame(  # type: ignore[no-untyped-def]
    capsys, tmp_path: Path, template_file: Path
) -> None:
    folder = tmp_path / "frames"
    folder.mkdir()
    cv2.imwrite(str(folder / "0.png"), np.zeros((484, 644, 3), np.uint8))
    code, err = run_track(capsys, str(folder), "--template", str(template_file), "--decimate", "8")
    assert code == 2 and "8 does not divide the 644×484 frame; use one of 1, 2, 4" in err


def test_decimation_outside_the_allowed_set(capsys, template_file: Path, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    args = [str(tmp_path / "none.avi"), "--template", str(template_file), "--decimate", "3"]
    code, err = run_track(capsys, *args)
    assert code == 2 and "--decimate must be one of 1, 2, 4, 8; got 3" in err


def test_user_errors_print_no_traceback(tmp_path: Path, template_file: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "alice", "track", str(tmp_path / "x.avi"), "--template",
         str(template_file)],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and "does not exist" in proc.stderr


def test_a_camera_that_never_delivers_is_a_clear_error(  # type: ignore[no-untyped-def]
    capsys, template_file: Path
) -> None:
    args = ["/dev/video-alice-missing", "--template", str(template_file), "--wait-ms", "300"]
    code, err = run_track(capsys, *args)
    assert code == 2
    assert "no frame after #0" in err and "state VANISHED" in err and "cannot be opened" in err
