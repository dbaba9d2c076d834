#!/usr/bin/env python
"""The paper's search-evasion experiment: seekers' search patterns against evading hiders.

Runs each scenario's method x seed matrix (MALA, RMH, GD, DR; seeds 0-3) at the paper's
budgets, stress-tests every design on prior samples (the initial design too), and writes
the training curves, the stress-test histograms and a markdown report:

    python scenarios/search_evasion.py --quick          # tiny sizes: the whole pipeline in a minute or two
    python scenarios/search_evasion.py [--jobs 2]       # the paper's sizes (resumable: run it again to continue)

Scenarios: search-6v10,search-12v20 (see `mjx-robust list`).
"""

import sys

from _common import experiment

if __name__ == "__main__":
    sys.exit(experiment(__doc__, "search-6v10,search-12v20".split(",")))
