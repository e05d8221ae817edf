"""Copy the quick figures (``make figures``) into docs/gallery/ for the gallery page
(docs/gallery.md) and print the HTML for its grid of thumbnails, each path relative to
docs/ (where the page is). Nested outputs get their folder names as a prefix.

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
    page_dir = Path("docs").resolve()  # the gallery page's folder: its links start there
    dst = args.dst.resolve()
    prefix = dst.relative_to(page_dir) if dst.is_relative_to(page_dir) else dst
    lines = []
    for png in pngs:
        name = "_".join(png.relative_to(args.src).parts)
        shutil.copyfile(png, args.dst / name)
        lines.append(f'<img src="{prefix.as_posix()}/{name}" width="32%" '
                     f'alt="{name[:-4]}" title="{name[:-4]}">')
    print("\n".join(lines))


if __name__ == "__main__":
    main()
