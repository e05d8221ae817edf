"""Figure 5 of the paper: B-REX on 8 PointBot demonstrations, 4 through the obstacle and 4 around.

    python paper_figures/fig_05_brex.py [--quick]
"""

from brex_figures import run

if __name__ == "__main__":
    run(figure=5, n_through=4, n_around=4)
