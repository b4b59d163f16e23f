"""quad-stability-experiment: the paper's comparisons (Sec. 4.1-4.4) and push recovery.

    condition.py     Condition (a gait, a command, the parameters it changes), the sensor NOISE and
                     the INITIAL_POSE_SPREAD of the seeds
    omni.py, speeds.py, com_planning.py, eco.py
                     one experiment each: its conditions, the paper's numbers, its figures
    catalog.py       the experiments by name; conditions(name)
    runner.py        every condition x seed as a Ray task, in a child process of its own ROS domain; one run
    sweep.py         the sweep: conditions from a --grid on the command line, sweep.{json,md}, its figures
    results.py       reading the runs back: metrics, series, statistics
    comparison.py    summary.{json,md} and comparison.{json,md}
    plots.py         what the figures share, Fig. 12
    push.py          the push-recovery campaign (one process)
    cli.py           the command line: main(argv); `python -m quad_stability_sim.experiment`
"""
from quad_stability_sim.experiment.catalog import EXPERIMENTS, conditions
from quad_stability_sim.experiment.cli import main, parse_args
from quad_stability_sim.experiment.comparison import COMPARED
from quad_stability_sim.experiment.condition import INITIAL_POSE_SPREAD, NOISE, Condition
from quad_stability_sim.experiment.push import (PUSH_AFTER_S, PUSH_DIRECTION_IN_WORLD, PUSH_SETTLE_S,
                                                PUSH_SPEED_M_S, LockstepBroken, push_campaign, push_impulses,
                                                push_start_s, push_trial)

__all__ = ["COMPARED", "EXPERIMENTS", "INITIAL_POSE_SPREAD", "NOISE", "PUSH_AFTER_S", "PUSH_DIRECTION_IN_WORLD", "PUSH_SETTLE_S",
           "PUSH_SPEED_M_S", "Condition", "LockstepBroken", "conditions", "main", "parse_args", "push_campaign",
           "push_impulses", "push_start_s", "push_trial"]
