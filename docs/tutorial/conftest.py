"""pytest runs every tutorial notebook here (``NN_*.md``) with nbmake.

The notebooks are kept as Jupytext markdown (plain files that Jupytext opens as
notebooks); nbmake executes ``.ipynb`` files. So collection converts each one with
Jupytext into pytest's cache folder (``.pytest_cache/d/tutorial``) and hands it to
nbmake's own test item, which starts a kernel, runs every cell in order and reports the
failing cell with its traceback. The cell timeout is nbmake's ``--nbmake-timeout``
(300 s).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import jupytext
from nbmake.pytest_items import NotebookFile, NotebookItem


class JupytextNotebook(NotebookFile):
    """A Jupytext markdown notebook, run by nbmake as its ``.ipynb`` conversion."""

    def collect(self):
        cache = getattr(self.config, "cache", None)  # None under -p no:cacheprovider
        folder = (cache.mkdir("tutorial") if cache is not None
                  else Path(tempfile.mkdtemp(prefix="broil-tutorial-")))
        converted = folder / f"{self.path.stem}.ipynb"
        jupytext.write(jupytext.read(self.path), converted)
        yield NotebookItem.from_parent(self, filename=str(converted))


def pytest_collect_file(file_path, parent):
    if file_path.suffix == ".md" and file_path.name[:2].isdigit():
        return JupytextNotebook.from_parent(parent, path=file_path)
    return None
