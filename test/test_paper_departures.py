"""config/paper.yaml (Table 2 as printed) with only the departures measured as forced
(docs/paper-notes.md, "Tuning"; scripts/paper_departures.py) walks and trots the Eq. 27
command without falling; without one of them it falls. The ROS-free closed loop, 8 s
(the script's 20 s runs: the walk went 20 s with a tilt of 0.096 rad, the trot 0.162 rad;
without delta = 1 the walk fell at 1.24 s, the trot at a 0.5 s period at 1.35 s).
"""
import importlib.util
import os

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_spec = importlib.util.spec_from_file_location("paper_departures", os.path.join(ROOT, "scripts", "paper_departures.py"))
paper_departures = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(paper_departures)

S_ANGULAR = [5.0, 5.0, 10.0, 200.0, 200.0, 20.0]
FORCED = {
    "walk": {"com_target_rule": "nearest", "stability_margin_m": 0.01, "qp_S": S_ANGULAR, "qp_delta": 1.0},
    # trot_period_s: the paper gives none (paper.yaml's 0.5 s is a choice), so 0.25 s departs from no
    # printed value; with 0.5 s the trot needs foothold_update every_tick instead (docs/paper-notes.md)
    "trot": {"trot_period_s": 0.25, "stability_margin_m": 0.01, "qp_S": S_ANGULAR},
}
DURATION_S = 8.0
TILT_LIMIT_RAD = 0.3


@pytest.mark.parametrize("gait", ("walk", "trot"))
def test_paper_yaml_with_the_forced_departures_does_the_eq27_command(gait):
    r = paper_departures.run(gait, paper_departures.COMMANDS[gait]["eq27"], FORCED[gait], DURATION_S)
    assert not r["fell"], r
    assert r["max_tilt_rad"] < TILT_LIMIT_RAD, r
    cmd, v = r["cmd"], r["v_mean"]
    for c, m in zip(cmd, v):  # each component of the command within 10 % (measured 20 s: within 2.5 %)
        assert abs(m - c) < 0.1 * abs(c), r


@pytest.mark.parametrize("gait,name,command", [("walk", "qp_delta", "eq27"), ("trot", "trot_period_s", "fwd0.2")])
def test_without_one_forced_departure_it_falls(gait, name, command):
    """Table 2's delta = 10 in the walk (20 s run: fell at 1.24 s at Eq. 27); the trot at
    paper.yaml's 0.5 s period with its footholds fixed at lift-off (fell at 1.35 s, 0.2 m/s)."""
    departures = {k: v for k, v in FORCED[gait].items() if k != name}
    r = paper_departures.run(gait, paper_departures.COMMANDS[gait][command], departures, DURATION_S)
    assert r["fell"], r
