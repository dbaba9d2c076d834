#!/usr/bin/env python
"""The paper's drone-formation experiment: a connected formation that reaches its goal in wind.

Runs each scenario's method x seed matrix (MALA, RMH, GD, DR; seeds 0-3) at the paper's
budgets, stress-tests every design on prior samples (the initial design too), and writes
the training curves, the stress-test histograms and a markdown report:

    python scenarios/drone_formation.py --quick          # tiny sizes: the whole pipeline in a minute or two
    python scenarios/drone_formation.py [--jobs 2]       # the paper's sizes (resumable: run it again to continue)

Scenarios: formation-5,formation-10 (see `mjx-robust list`).
"""

import sys

from _common import experiment

if __name__ == "__main__":
    sys.exit(experiment(__doc__, "formation-5,formation-10".split(",")))
