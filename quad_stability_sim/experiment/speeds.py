"""speeds: Sec. 4.3, walk at 0.1 and 0.2 m/s, trot at 0.2 and 0.4 m/s along x."""
from quad_stability_sim.experiment.condition import Condition
from quad_stability_sim.experiment.plots import orientation_comparison


def conditions() -> list:
    return [Condition("walk-0.1", "walk", 0.1), Condition("walk-0.2", "walk", 0.2),
            Condition("trot-0.2", "trot", 0.2), Condition("trot-0.4", "trot", 0.4)]


def plots(out_dir, conds, metrics) -> list:
    return orientation_comparison(out_dir, conds, metrics)
