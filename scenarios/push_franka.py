#!/usr/bin/env python
"""The paper's pushing experiment, as a full-contact MJX scene of a Franka-like arm.

Runs each scenario's method x seed matrix (MALA, RMH, GD, DR; seeds 0-3) at the paper's
budgets, stress-tests every design on prior samples (the initial design too), and writes
the training curves, the stress-test histograms and a markdown report:

    python scenarios/push_franka.py --quick          # tiny sizes: the whole pipeline in a minute or two
    python scenarios/push_franka.py [--jobs 2]       # the paper's sizes (resumable: run it again to continue)

Scenarios: push-franka (see `mjx-robust list`).
"""

import sys

from _common import experiment

if __name__ == "__main__":
    sys.exit(experiment(__doc__, "push-franka".split(",")))
