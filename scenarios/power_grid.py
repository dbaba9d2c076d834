#!/usr/bin/env python
"""The paper's power-grid experiment: an AC dispatch that stays within limits when lines fail.

Runs each scenario's method x seed matrix (MALA, RMH, GD, DR; seeds 0-3) at the paper's
budgets, stress-tests every design on prior samples (the initial design too), and writes
the training curves, the stress-test histograms and a markdown report:

    python scenarios/power_grid.py --quick          # tiny sizes: the whole pipeline in a minute or two
    python scenarios/power_grid.py [--jobs 2]       # the paper's sizes (resumable: run it again to continue)

Scenarios: grid-14,grid-57 (see `mjx-robust list`).
"""

import sys

from _common import experiment

if __name__ == "__main__":
    sys.exit(experiment(__doc__, "grid-14,grid-57".split(",")))
