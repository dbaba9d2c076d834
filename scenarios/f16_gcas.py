#!/usr/bin/env python
"""The paper's F-16 experiment: a neural residual on the ground-collision avoidance autopilot.

Runs each scenario's method x seed matrix (MALA, RMH, GD, DR; seeds 0-3) at the paper's
budgets, stress-tests every design on prior samples (the initial design too), and writes
the training curves, the stress-test histograms and a markdown report:

    python scenarios/f16_gcas.py --quick          # tiny sizes: the whole pipeline in a minute or two
    python scenarios/f16_gcas.py [--jobs 2]       # the paper's sizes (resumable: run it again to continue)

Scenarios: f16-gcas (see `mjx-robust list`).
"""

import sys

from _common import experiment

if __name__ == "__main__":
    sys.exit(experiment(__doc__, "f16-gcas".split(",")))
