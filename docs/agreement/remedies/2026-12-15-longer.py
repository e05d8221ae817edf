"""The gridworld's (0.5, 0.5), seed 0, trained 4x longer than the default (VPG 3,200
epochs, PPO 400): does the run leave the plateau slowly, or stay (2026-12-15-scaling.txt,
part 11)? Prints the gap at every tenth of the run.

    python docs/agreement/remedies/2026-12-15-longer.py METHOD EPOCHS
"""

import sys

from broil.app.agreement import make_env, measure_setting

if __name__ == "__main__":
    method, epochs = sys.argv[1], int(sys.argv[2])
    mdp, post = make_env("gridworld", 0)
    row = measure_setting(mdp, post, "gridworld", method, 0.5, 0.5, 0, epochs)
    h = row["gap_history"]
    marks = [h[max(0, round(len(h) * f / 10) - 1)] for f in range(1, 11)]
    print(f"{method} {epochs} epochs: final gap {row['gap']:.4f}; at each tenth: "
          + " ".join(f"{g:.3f}" for g in marks), flush=True)
