"""pytest configuration: hypothesis draws the same examples on every machine and run.

Random examples made CI fail by chance (a solver's round-off on one drawn instance in
test_lp, 3.7e-13 of probability mass in test_risk); derandomized, a failure shows up on
every run or on none, and is fixed once. `HYPOTHESIS_PROFILE=explore` draws fresh
examples (and more of them) for a local search.
"""

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
settings.register_profile("explore", max_examples=500)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
