"""Figure 4 of the paper: B-REX on 8 PointBot demonstrations, 6 through the obstacle and 2 around.

    python paper_figures/fig_04_brex.py [--quick]
"""

from brex_figures import run

if __name__ == "__main__":
    run(figure=4, n_through=6, n_around=2)
