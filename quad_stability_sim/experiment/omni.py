"""omni: Eq. 27's omnidirectional command, walk (0.2, 0.1, 0.1) and trot (0.4, 0.2, 0.2)
(vx m/s, vy m/s, wz rad/s)."""
from quad_stability_sim.experiment.condition import Condition
from quad_stability_sim.experiment.plots import orientation_comparison


def conditions() -> list:
    return [Condition("walk-omni", "walk", 0.2, 0.1, 0.1), Condition("trot-omni", "trot", 0.4, 0.2, 0.2)]


def plots(out_dir, conds, metrics) -> list:
    return orientation_comparison(out_dir, conds, metrics)
