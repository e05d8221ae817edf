"""Copy the quick figures (``make figures``) into docs/gallery/ for README.md's gallery and
print the HTML for its grid of thumbnails. Nested outputs get their folder names as a prefix.

    python paper_figures/gallery.py [--src results/figures-quick] [--dst docs/gallery]
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path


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
    lines = []
    for png in pngs:
        name = "_".join(png.relative_to(args.src).parts)
        shutil.copyfile(png, args.dst / name)
        lines.append(f'<img src="{args.dst.as_posix()}/{name}" width="32%" '
                     f'alt="{name[:-4]}" title="{name[:-4]}">')
    print("\n".join(lines))


if __name__ == "__main__":
    main()
