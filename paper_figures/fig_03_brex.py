"""Figure 3 of the paper: B-REX on 8 PointBot demonstrations, 2 through the obstacle and 6 around.

    python paper_figures/fig_03_brex.py [--quick]
"""

from brex_figures import run

if __name__ == "__main__":
    run(figure=3, n_through=2, n_around=6)
