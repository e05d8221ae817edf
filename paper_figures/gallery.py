"""Copy the quick figures (``make figures``) into docs/gallery/ and write the gallery page,
docs/gallery.md: one thumbnail per figure, linked to its full-size file, with a caption
that says what it shows and where its full version is. Nested outputs get their folder
names as a prefix.

    python paper_figures/gallery.py [--src results/figures-quick] [--dst docs/gallery]
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

#: the caption of each figure (by the start of its file name) and the page of its full
#: version (None: the gallery's quick one is the only one)
CAPTIONS = {
    "fig01": ("Figure 1: CartPole, the cart's position under BROIL-PPO at three lams",
              "pg.md"),
    "fig02": ("Figure 2: CartPole, BROIL-PPO's returns over alpha x lam", "pg.md"),
    "fig03": ("Figure 3: the B-REX posterior from 2 demonstrations through the obstacle and "
              "6 around", None),
    "fig04": ("Figure 4: the B-REX posterior from 6 through and 2 around", None),
    "fig05": ("Figure 5: the B-REX posterior from 4 through and 4 around", None),
    "fig06": ("Figure 6: the B-REX posterior from 5 through and 5 around", "brex.md"),
    "fig07": ("Figure 7: PointBot, BROIL-PPO on the B-REX posterior", "pointbot.md"),
    "fig08": ("Figure 8: PointBot, BROIL-VPG on the B-REX posterior", "pointbot.md"),
    "fig09": ("Figure 9: PointBot, BROIL-PPO on the hand-crafted collision cost",
              "pg-vs-references.md"),
    "fig10": ("Figure 10: PointBot, BROIL-VPG on the hand-crafted collision cost",
              "pg-vs-references.md"),
    "fig11": ("Figure 11: PointBot with two obstacles, BROIL-VPG", "pointbot.md"),
    "fig12": ("Figure 12: HalfCheetah, BROIL-PPO over alpha x lam", "mujoco.md"),
    "fig13": ("Figure 13: Ant, BROIL-PPO over alpha x lam", "mujoco.md"),
    "lava-exact": ("Lava corridor: the exact natural gradient against the LP", "lp-vs-pg.md"),
    "lava-ppo": ("Lava corridor: PPO against the LP", "lp-vs-pg.md"),
    "random-mdp-exact": ("Random MDP: the exact natural gradient against the LP",
                         "lp-vs-pg.md"),
    "random-mdp-ppo": ("Random MDP: PPO against the LP", "lp-vs-pg.md"),
    "lp_frontier": ("The exact BROIL frontier (broil frontier)", "cli.md"),
    "lp_policy": ("An exact BROIL policy (broil lp)", "cli.md"),
}

HEADER = """# Gallery

Every figure of the project at its quick settings, which check the machinery and are too
short to learn: `make figures` runs every `paper_figures/fig_*.py` with `--quick` into
`results/figures-quick/` (about 2.5 minutes with earlier quick runs reused) and `make
gallery` copies them here and writes this page. Click a thumbnail for the full-size image;
each caption links to the page with the figure at the paper's settings.
"""


def caption(name: str) -> tuple[str, str | None]:
    """The caption and full-version page of the figure file ``name`` (its stem)."""
    for start, (text, page) in sorted(CAPTIONS.items(), key=lambda kv: -len(kv[0])):
        if name.startswith(start):
            return f"{text} ({name})", page
    return name, None


def page(names: list[str], folder: str) -> str:
    """The gallery page for the figure files ``names`` in ``folder`` (relative to docs/)."""
    cells = []
    for name in names:
        text, full = caption(Path(name).stem)
        link = f" [Full version]({full})." if full else ""
        cells.append(f'<figure markdown="span" style="display:inline-block;width:32%;'
                     f'vertical-align:top;margin:0 0 1em 0">\n'
                     f'  [![{Path(name).stem}]({folder}/{name})]({folder}/{name})\n'
                     f'  <figcaption markdown="span">{text}.{link}</figcaption>\n'
                     f'</figure>')
    return HEADER + "\n" + "\n".join(cells) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--src", type=Path, default=Path("results/figures-quick"))
    parser.add_argument("--dst", type=Path, default=Path("docs/gallery"))
    args = parser.parse_args(argv)
    pngs = sorted(args.src.rglob("*.png"))
    if not pngs:
        raise SystemExit(f"no figures under {args.src}: run `make figures` first")
    args.dst.mkdir(parents=True, exist_ok=True)
    for old in args.dst.glob("*.png"):
        old.unlink()
    page_dir = Path("docs").resolve()  # the gallery page's folder: its links start there
    dst = args.dst.resolve()
    prefix = dst.relative_to(page_dir) if dst.is_relative_to(page_dir) else dst
    names = []
    for png in pngs:
        name = "_".join(png.relative_to(args.src).parts)
        shutil.copyfile(png, args.dst / name)
        names.append(name)
    out = page_dir / "gallery.md"
    out.write_text(page(names, prefix.as_posix()))
    print(f"wrote {len(names)} figures to {args.dst} and {out}")


if __name__ == "__main__":
    main()
