"""Figure 6 of the paper: B-REX on 10 PointBot demonstrations, 5 through the obstacle and 5 around.

    python paper_figures/fig_06_brex.py [--quick]
"""

from brex_figures import run

if __name__ == "__main__":
    run(figure=6, n_through=5, n_around=5)
