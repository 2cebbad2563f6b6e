"""``alice experiment rig``: the metric, the flags, the sim's truth pieces, and one real run.

The last test runs the real ``alice run --sim`` daemon for 20 s (classical, the circle) and
checks that the rig's true-offset error agrees with the same metric computed from the
daemon's own telemetry (its Zenoh state stream of perceived offsets) of that run.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from alice.experiments import provenance
from alice.experiments.rig import merge, plan, plot, report, run, score
from alice.learning.params import Algorithm
from alice.sim.sim_camera import SimCamera, SimCameraSettings
from alice.sim.tracking_error import windowed_rms
from alice.sim.truth import TRUTH_PERIOD_S, NoisyTarget
from alice.telemetry.schema import ComponentStatus, HealthRecord, StateRecord


def test_windowed_metric_is_table_one_metric_on_a_regular_grid() -> None:
    rng = np.random.default_rng(1)
    offsets = rng.normal(0.0, 3.0, (500, 2))
    t = 100.0 + 0.02 * np.arange(500)
    rms, euclid, windows = score.windowed_metric(t, offsets, 100.0, 10.0)
    expected = windowed_rms(offsets[None], 50)[0]
    np.testing.assert_allclose(windows, expected, rtol=1e-9)
    assert rms == pytest.approx(expected.mean())
    assert euclid == pytest.approx(np.sqrt((offsets**2).sum(axis=1).mean()))


def test_windowed_metric_ignores_samples_outside_the_run() -> None:
    t = np.array([9.99, 10.0, 10.5, 11.2, 20.0])
    offsets = np.array([[100.0, 0.0], [2.0, 0.0], [2.0, 0.0], [4.0, 0.0], [100.0, 0.0]])
    rms, _, windows = score.windowed_metric(t, offsets, 10.0, 2.0)
    np.testing.assert_allclose(windows, [np.sqrt(2.0), np.sqrt(8.0)])
    assert rms == pytest.approx((np.sqrt(2.0) + np.sqrt(8.0)) / 2)


def _health(t_s: float, missed: int) -> HealthRecord:
    servo = ComponentStatus(ok=True, counters={"missed_windows": missed})
    return HealthRecord(t_s=t_s, ok=True, components={"servo": servo})


def test_missed_windows_during_the_run_flag_it_and_start_up_ones_do_not() -> None:
    spec = plan.RigSpec(Algorithm.CLASSICAL, "1min", 0, duration_s=4.0)
    t = 50.0 + 0.02 * np.arange(200)
    truth = np.zeros((200, 7))
    truth[:, 0] = t
    truth[:, 1] = 1.0
    states = [
        StateRecord(t_s=float(x), controller="classical", offset_x_px=1.0, offset_y_px=0.0)
        for x in t[::2]
    ]
    clean = score.summarise(
        spec, truth, states=states, healths=[_health(49.5, 3), _health(54.0, 3)], episodes=[]
    )
    assert not clean.flagged
    assert clean.timing.missed_windows == 0 and clean.timing.missed_windows_total == 3
    assert clean.record.rms_px == pytest.approx(np.sqrt(0.5))
    assert clean.telemetry_rms_px == pytest.approx(np.sqrt(0.5))
    missed = score.summarise(
        spec, truth, states=states, healths=[_health(49.5, 3), _health(54.0, 5)], episodes=[]
    )
    assert missed.flagged and missed.timing.missed_windows == 2
    assert "2 servo windows missed" in missed.flags[0]


def _grid_health(origin_s: float | None) -> HealthRecord:
    counters = {"missed_windows": 0} | ({} if origin_s is None else {"grid_origin_s": origin_s})
    return HealthRecord(
        t_s=1.0, ok=True, components={"servo": ComponentStatus(ok=True, counters=counters)}
    )


def test_run_phases_place_the_first_frame_and_the_pic_refresh_in_the_servo_cycle() -> None:
    clocks = {
        "first_frame_s": 100.047,  # 2 cycles + 7 ms after the grid's origin
        "start": {"pic_next_refresh_s": 99.9853},  # 14.7 ms into the cycle before it
        "end": {"pic_next_refresh_s": 160.0031},
    }
    phases = score.run_phases(clocks, [_grid_health(90.003), _grid_health(100.0)])
    assert phases.frame_ms == pytest.approx(7.0, abs=1e-6)  # the newest grid counts
    assert phases.pic_ms == pytest.approx(5.3, abs=1e-6)
    assert phases.pic_end_ms == pytest.approx(3.1, abs=1e-6)
    assert score.run_phases(clocks, [_grid_health(None)]) == score.Phases()
    assert score.run_phases({}, [_grid_health(100.0)]) == score.Phases()


def test_one_knob_at_a_time_varies_each_knob_around_the_base() -> None:
    base = plan.Knobs()
    knobs = plan.one_at_a_time(base, {"fps": [15, 30], "delay_frames": [2]})
    assert knobs == [base, plan.Knobs(fps=15.0), plan.Knobs(delay_frames=2)]
    assert [k.label(base) for k in knobs] == ["", "fps=15", "delay_frames=2"]
    with pytest.raises(plan.RigError):
        plan.one_at_a_time(base, {"exposure": [1]})


def test_daemon_env_sets_the_column_the_knobs_and_a_fresh_store(tmp_path) -> None:
    spec = plan.RigSpec(Algorithm.Q_LEARNING, "noise", 3, plan.Knobs(50.0, 1, 3000.0))
    env = run.daemon_env(spec, tmp_path, 7500, "rig-x", {"ALICE_LOOP__SEED": "9", "HOME": "/h"})
    assert env["ALICE_SIM__NOISE_PX"] == "5.0" and env["ALICE_LOOP__SEED"] == "3"
    assert env["ALICE_LOOP__CONTROLLER"] == "q_learning"
    assert env["ALICE_SIM__CAMERA__FPS"] == "50" and env["ALICE_SIM__CAMERA__DELAY_FRAMES"] == "1"
    assert env["ALICE_STORE__LOAD_AT_START"] == "false" and env["HOME"] == "/h"
    assert json.loads(env["ALICE_TELEMETRY__ZENOH__LISTEN"]) == ["tcp/127.0.0.1:7500"]
    circle = run.daemon_env(plan.RigSpec(Algorithm.CLASSICAL, "5min", 0), tmp_path, 1, "r", {})
    assert circle["ALICE_SIM__NOISE_PX"] == "0.0"


def test_noisy_target_displaces_half_the_frames_by_whole_pixels_not_the_first() -> None:
    noisy = NoisyTarget(lambda: (40.0, -8.0), 5.0, 0.5, 4.0, seed=2)
    first = noisy()
    shifts = np.array([noisy() for _ in range(4000)]) - (40.0, -8.0)
    assert first == (40.0, -8.0)
    processed = shifts / 4.0
    np.testing.assert_allclose(processed, np.rint(processed))
    assert np.abs(processed).max() == 5.0
    moved = np.any(processed != 0, axis=1).mean()
    assert 0.4 < moved < 0.55  # p = 0.5, less the draws that round to (0, 0)


def test_camera_delay_frames_shows_the_view_of_n_reads_earlier() -> None:
    where = [0.0]
    settings = SimCameraSettings(width_px=160, height_px=120, scene_margin_px=64)
    late = SimCamera(
        lambda: (0.0, 0.0), lambda: (where[0], 0.0), settings.model_copy(update={"delay_frames": 2})
    )
    prompt = SimCamera(lambda: (0.0, 0.0), lambda: (where[0], 0.0), settings)
    seen, rendered = [], []
    for x in (0.0, 10.0, 20.0, 30.0):
        where[0] = x
        seen.append(late.read().image)
        rendered.append(prompt.read().image)
    np.testing.assert_array_equal(seen[0], rendered[0])
    np.testing.assert_array_equal(seen[1], rendered[0])
    np.testing.assert_array_equal(seen[3], rendered[1])
    assert not np.array_equal(seen[3], rendered[3])


def test_a_short_rig_run_agrees_with_the_daemons_own_telemetry(tmp_path) -> None:
    spec = plan.RigSpec(Algorithm.CLASSICAL, "1min", 0, duration_s=20.0)
    result = run.run_one(spec, tmp_path, save_dir=tmp_path / "runs")
    timing = result.timing
    assert timing.exit_code == 0
    assert timing.health_records >= 10 and timing.state_records > 100
    # The truth is sampled every 20 ms from the first frame for the whole run.
    assert timing.truth_samples + timing.truth_late >= 0.9 * 20.0 / TRUTH_PERIOD_S
    assert result.record.window_rms_px.shape == (20,)
    assert np.isfinite(result.record.rms_px) and result.record.rms_px > 0.5
    # The same metric on the daemon's perceived offsets: the two views of one run agree
    # (a scale, a sign or a clock wrong in the truth stream would not: a truth 2× too large
    # or too small fails this, the decimation's scale is 4×). The perceived RMS is biased
    # low and noisy in 20 s runs: 0.66–1.02 of the truth's in 14 runs on 2026-12-18, before
    # and after the camera tap (the truth samples every 20 ms, the perceived offsets only at
    # frames); a 25 % tolerance failed 3 of them.
    assert result.telemetry_rms_px == pytest.approx(result.record.rms_px, rel=0.5)
    assert timing.steps_per_s > 5.0
    document = report.write_rig(tmp_path / "out", [result], {}, "test", 1.0)
    written = json.loads((tmp_path / "out" / "results.json").read_text())
    assert document.name == "report.md"
    assert written["runs"][0]["rms_px"] == pytest.approx(result.record.rms_px)
    assert written["runs"][0]["flagged"] == result.flagged
    saved = tmp_path / "runs" / "1min-20s_classical_0"
    truth = score.read_truth(saved / "truth.csv")
    assert truth.shape[0] == timing.truth_samples
    lines = (saved / "telemetry.jsonl").read_text().splitlines()
    assert sum('/state"' in line for line in lines) == timing.state_records
    # The run's clock phases (issue 22): the truth's sidecar and the servo grid were read.
    assert timing.frame_phase_ms is not None and 0.0 <= timing.frame_phase_ms < 20.0
    assert timing.pic_phase_ms is not None and 0.0 <= timing.pic_phase_ms < 20.0
    assert json.loads((saved / "truth.clocks.json").read_text())["first_frame_s"] > 0
    assert written["runs"][0]["timing"]["pic_phase_ms"] == pytest.approx(timing.pic_phase_ms)


def test_the_rig_command_rejects_an_unknown_knob_before_running_anything(tmp_path) -> None:
    from alice.errors import ConfigError
    from alice.experiments import cli

    args = cli.build_parser("alice experiment").parse_args(
        ["rig", "--knob", "exposure=1,2", "--out", str(tmp_path)]
    )
    with pytest.raises(ConfigError, match="unknown knob"):
        cli.run(args)
    assert not (tmp_path / "results.json").exists()


def test_results_written_load_back_and_plot(tmp_path) -> None:
    truth = np.zeros((300, 7))
    truth[:, 0] = 0.02 * np.arange(300)
    results = []
    for knobs, ex in ((plan.Knobs(), 1.0), (plan.Knobs(fps=15.0), 3.0)):
        truth[:, 1] = ex
        spec = plan.RigSpec(Algorithm.CLASSICAL, "noise", 0, knobs, 6.0, knobs.label())
        health = [_health(0.0, 0), _health(5.9, 1 if knobs.fps == 15.0 else 0)]
        results.append(score.summarise(spec, truth, states=[], healths=health, episodes=[]))
    report.write_rig(tmp_path, results, {"seeds": [0]}, "cmd", 2.0)
    loaded = report.load_results(tmp_path / "results.json")
    assert [r.record.column for r in loaded] == ["noise/6s", "noise/6s@fps=15"]
    assert [r.record.rms_px for r in loaded] == pytest.approx([np.sqrt(0.5), np.sqrt(4.5)])
    assert [r.flagged for r in loaded] == [False, True]
    assert loaded[1].spec.knobs == plan.Knobs(fps=15.0)
    assert plot.plot_sweep(loaded, tmp_path / "sweep.png").stat().st_size > 1000


def test_rig_results_carry_their_provenance_and_a_merge_keeps_each(tmp_path) -> None:
    truth = np.zeros((300, 7))
    truth[:, 0] = 0.02 * np.arange(300)
    spec = plan.RigSpec(Algorithm.CLASSICAL, "noise", 0, duration_s=6.0)
    result = score.summarise(spec, truth, states=[], healths=[_health(0.0, 0)], episodes=[])
    recorder = provenance.Recorder(command=["alice", "experiment", "rig"])
    with recorder:
        pass
    made = recorder.result()  # this checkout's commit; clean or dirty as the test finds it
    dirty = dataclasses.replace(made, dirty=True, changed_files=["alice/x.py"])
    clean = dataclasses.replace(made, dirty=False, changed_files=[])
    report.write_rig(
        tmp_path / "a", [result], {"seeds": [0]}, "a", 1.0, provenance=[dirty.as_dict()]
    )
    written = json.loads((tmp_path / "a" / "results.json").read_text())
    assert written["provenance"][0]["commit"] == made.commit
    text = (tmp_path / "a" / "report.md").read_text()
    assert (
        "Provenance: commit" in text
        and "## Clean runs (the results: mean ± sd over seeds) — DIRTY TREE" in text
    )
    spec1 = dataclasses.replace(spec, seed=1)
    result1 = score.summarise(spec1, truth, states=[], healths=[_health(0.0, 0)], episodes=[])
    report.write_rig(
        tmp_path / "b", [result1], {"seeds": [1]}, "b", 1.0, provenance=[clean.as_dict()]
    )
    merge.merge(tmp_path / "m", [tmp_path / "a" / "results.json", tmp_path / "b" / "results.json"])
    merged = json.loads((tmp_path / "m" / "results.json").read_text())
    assert [p["dirty"] for p in merged["provenance"]] == [True, False]
    assert "DIRTY TREE" in (tmp_path / "m" / "report.md").read_text()


def test_claims_are_checked_on_the_comparisons_whose_cells_ran() -> None:
    cells = {
        (Algorithm.CLASSICAL, "noise"): np.array([5.0, 5.1, 5.2]),
        (Algorithm.ACTOR_CRITIC, "noise"): np.array([4.0, 4.2, 4.1]),
        (Algorithm.Q_LEARNING, "noise"): np.array([6.0, 6.5, 6.2]),
    }
    claims = {c.claim.key: c for c in report.check_claims_run(cells)}
    worst = claims["noise-classical-worst"]
    assert len(worst.results) == 2 and "[2 of 6 comparisons" in worst.claim.text
    assert worst.verdict == "does not hold"  # Q-learning is above classical here
    assert claims["noise-ac-best"].verdict == "holds"
    assert "5min-rfq-best" not in claims


def test_a_flagged_run_is_run_again_until_clean_and_every_attempt_is_kept(
    tmp_path, monkeypatch
) -> None:
    truth = np.zeros((300, 7))
    truth[:, 0] = 0.02 * np.arange(300)
    missed = iter([5, 9, 0])  # two flagged attempts, then a clean one
    nonlocal_missed = [missed]
    saved: list[object] = []

    def fake_run_one(spec, work_dir, save_dir=None):  # the daemon's run: its outcome only
        saved.append(save_dir)
        healths = [_health(0.0, 0), _health(5.9, next(nonlocal_missed[0]))]
        return score.summarise(spec, truth, states=[], healths=healths, episodes=[])

    monkeypatch.setattr(run, "run_one", fake_run_one)
    spec = plan.RigSpec(Algorithm.CLASSICAL, "noise", 0, duration_s=6.0)
    results = run.run_all([spec], save_dir=tmp_path, rerun_flagged=3)
    assert [r.flagged for r in results] == [True, True, False]
    assert saved == [tmp_path, tmp_path / "rerun1", tmp_path / "rerun2"]
    nonlocal_missed[0] = iter([5, 0])
    assert [r.flagged for r in run.run_all([spec], rerun_flagged=0)] == [True]  # no rerun


def test_reruns_count_once_in_every_table_and_claim(tmp_path, monkeypatch) -> None:
    truth = np.zeros((300, 7))
    truth[:, 0] = 0.02 * np.arange(300)
    truth[:, 1] = 2.0
    misses = {("classical", 0): iter([4, 3, 0])}  # classical seed 0: flagged twice, then clean

    def fake_run_one(spec, work_dir, save_dir=None):
        missed = next(misses.get((spec.algorithm.canonical, spec.seed), iter([0])))
        healths = [_health(0.0, 0), _health(5.9, missed)]
        return score.summarise(spec, truth, states=[], healths=healths, episodes=[])

    monkeypatch.setattr(run, "run_one", fake_run_one)
    specs = plan.plan(
        [Algorithm.CLASSICAL, Algorithm.ACTOR_CRITIC], ["noise"], [0, 1, 2], duration_s=6.0
    )
    results = run.run_all(specs, rerun_flagged=2)
    assert len(results) == 8  # 6 specs, two extra attempts
    report.write_rig(tmp_path, results, {"seeds": [0, 1, 2]}, "cmd", 1.0)  # (crashed: 3 vs 2)
    written = json.loads((tmp_path / "results.json").read_text())
    assert len(written["runs"]) == 8
    assert {c["algorithm"]: c["n"] for c in written["cells_clean"]} == {
        "classical": 3,
        "actor_critic": 3,
    }
    assert {c["algorithm"]: c["n"] for c in written["cells"]} == {"classical": 3, "actor_critic": 3}
    [contrast_row] = [c for c in written["contrasts_clean"] if c["other"] == "actor_critic"]
    assert contrast_row["n"] == 3


def test_a_failing_report_does_not_stop_the_campaign(monkeypatch) -> None:
    truth = np.zeros((300, 7))
    truth[:, 0] = 0.02 * np.arange(300)
    monkeypatch.setattr(
        run,
        "run_one",
        lambda spec, work_dir, save_dir=None: score.summarise(
            spec, truth, states=[], healths=[_health(0.0, 0)], episodes=[]
        ),
    )

    def broken(result: score.RigResult) -> None:
        raise ValueError("a report bug")

    specs = plan.plan([Algorithm.CLASSICAL], ["noise"], [0, 1], duration_s=6.0)
    assert len(run.run_all(specs, on_result=broken)) == 2
