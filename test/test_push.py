"""Push recovery (quad-stability-experiment push): single pushes at mid-stance on a fresh
in-process stack, and the CLI on a tiny campaign. The requirement: at least 3 N s lateral
in the trot survived."""
import json
import os
import subprocess
import sys

import pytest

import domains

from quad_stability_sim import experiment

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TOO_LARGE_NS = 40.0  # N s, 3.4x the most the trot survived laterally (11.75; it fell over from 12, tuned.yaml)
TRIAL_KEYS = {"impulse_Ns", "force_N", "push_time_s", "survived", "fell_at_s", "max_tilt_rad",
              "max_lateral_displacement_m", "max_longitudinal_displacement_m"}


def test_the_push_starts_so_that_its_middle_is_mid_stance():
    from quad_stability.gait import GaitPattern, GaitSchedule
    trot = GaitPattern.trot(0.25, 0.5)
    t = experiment.push_start_s(trot, 0.3, 0.1, 2.0, 0.002)
    assert t >= 2.0 and t == pytest.approx(2.188, abs=1e-9)  # on the 2 ms tick grid
    state = GaitSchedule(trot, 0.3).state(t + 0.05)
    assert list(state.contact) == [True, False, True, False]  # LF and RH stand ...
    assert state.phase[0] == pytest.approx(0.5 + 0.25, abs=0.01)  # ... half through their stance
    walk = GaitPattern.walk(1.0, 0.75)
    t = experiment.push_start_s(walk, 0.3, 0.1, 2.0, 0.002)
    state = GaitSchedule(walk, 0.3).state(t + 0.05)
    assert list(state.contact) == [False, True, True, True]  # LF swings, the other three support
    assert state.swing_progress[0] == pytest.approx(0.5, abs=0.01)


@pytest.fixture(scope="module")
def trot_lateral_3Ns():
    return experiment.push_trial("trot", "lateral", 3.0)


def test_a_3Ns_lateral_push_at_mid_stance_in_the_trot_is_survived(trot_lateral_3Ns):
    r = trot_lateral_3Ns
    assert TRIAL_KEYS <= set(r)
    assert r["survived"] and r["fell_at_s"] is None, r
    assert r["force_N"] == pytest.approx(30.0) and r["push_duration_s"] == pytest.approx(0.1)
    assert r["stance_legs_during_push"] == ["LF", "RH"]  # one diagonal stands through the whole push
    assert r["push_time_s"] >= experiment.PUSH_SETTLE_S
    assert r["sim_time_s"] == pytest.approx(r["push_time_s"] + 0.1 + experiment.PUSH_AFTER_S, abs=0.01)
    # it was pushed: it moves sideways and tilts more than while trotting undisturbed
    assert r["velocity_change_along_push_m_s"] > 0.05
    assert r["max_lateral_displacement_m"] > 0.02
    assert r["max_tilt_before_push_rad"] < r["max_tilt_rad"] < 0.6


def test_a_far_too_large_push_is_not_survived(trot_lateral_3Ns):
    r = experiment.push_trial("trot", "lateral", TOO_LARGE_NS)
    assert not r["survived"], r
    assert r["fell_at_s"] > r["push_time_s"]
    assert r["max_tilt_rad"] > trot_lateral_3Ns["max_tilt_rad"]


def _cli(*args, timeout=240):
    env = dict(os.environ, PYTHONPATH=ROOT, MPLBACKEND="Agg")
    return subprocess.run([sys.executable, "-m", "quad_stability_sim.experiment", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


def test_the_cli_writes_push_json_and_the_plot(tmp_path):
    proc = _cli("push", "--gait", "trot", "--direction", "lateral", "--step", "1", "--max-impulse", "2",
                "--out", str(tmp_path), "--domain-base", str(domains.domain("push_cli")))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "[1/2] push trot lateral 1 N s" in proc.stderr and "[2/2] push trot lateral 2 N s" in proc.stderr
    result = json.loads((tmp_path / "push.json").read_text())
    assert (result["gait"], result["direction"]) == ("trot", "lateral")
    assert [t["impulse_Ns"] for t in result["trials"]] == [1.0, 2.0]
    for t in result["trials"]:
        assert TRIAL_KEYS <= set(t)
    assert result["max_survived_impulse_Ns"] == 2.0 and result["capped"] is True  # both survived
    assert (tmp_path / "push.png").stat().st_size > 0
    assert "max survived impulse 2 N s" in proc.stdout


@pytest.mark.parametrize("args", [
    ["push"],                                                   # no gait, no direction
    ["push", "--gait", "gallop", "--direction", "lateral"],
    ["push", "--gait", "trot", "--direction", "vertical"],
    ["push", "--gait", "trot", "--direction", "lateral", "--step", "0"],
    ["push", "--gait", "trot", "--direction", "lateral", "--step", "2", "--max-impulse", "1"],
    ["push", "--gait", "trot", "--direction", "lateral", "--refine", "-1"],
    ["push", "--gait", "trot", "--direction", "lateral", "--step", "nan"],
    ["eco", "--gait", "trot"],                                  # push's options elsewhere
])
def test_bad_arguments_exit_2(args, capsys):
    with pytest.raises(SystemExit) as exit_:
        experiment.main(args)
    assert exit_.value.code == 2
    assert "error:" in capsys.readouterr().err


def test_bad_arguments_exit_2_from_the_command_line():
    proc = _cli("push", "--gait", "trot", timeout=60)
    assert proc.returncode == 2
    assert "error: push needs --gait walk|trot and --direction lateral|longitudinal" in proc.stderr
