import sys

from quad_stability_sim.experiment.cli import main

sys.exit(main())
