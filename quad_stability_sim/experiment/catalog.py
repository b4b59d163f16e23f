"""Every experiment but push, by its command-line name. An experiment's module has
conditions() and plots(out_dir, conds, metrics) -> the figures' paths; one that compares a
treatment with a baseline (its conditions' role) also has TITLE, PAPER ({(gait, metric): the
paper's change}), why(row, metrics, params) and sections(out_dir, conds, metrics, seeds) for
comparison.md (see comparison.py)."""
from quad_stability_sim.experiment import com_planning, eco, omni, speeds

EXPERIMENTS = {"omni": omni, "speeds": speeds, "com-planning": com_planning, "eco": eco}


def conditions(experiment: str) -> list:
    if experiment not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {experiment!r}")
    return EXPERIMENTS[experiment].conditions()


def compares(experiment: str) -> bool:
    """Whether the experiment writes comparison.{json,md}."""
    return hasattr(EXPERIMENTS[experiment], "PAPER")
