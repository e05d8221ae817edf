"""One agreement-table setting at (0.9, 0.5), seed 0, timed: the side-by-side of
docs/agreement/v12/side-by-side-0.9-0.5.txt. Run it once from a worktree of the old commit
(PYTHONPATH=that worktree) and once from main:

    python docs/agreement/v12/side-by-side.py ENV METHOD LABEL
"""

import sys

from broil.app.agreement import make_env, measure_setting

env, method = sys.argv[1], sys.argv[2]
mdp, post = make_env(env)
row = measure_setting(mdp, post, env, method, 0.9, 0.5)
print(f"{sys.argv[3]} {env} {method} {row['seconds']:.1f} s gap {row['gap']:.2e}", flush=True)
