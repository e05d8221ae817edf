"""Every ``python`` code block of the documentation pages and the README runs as written:
each page's blocks in order, in one namespace, in a fresh folder (the tutorial's notebooks
run apart, by nbmake: ``docs/tutorial/conftest.py``)."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted(p for p in [ROOT / "README.md", *(ROOT / "docs").glob("*.md")]
               if "```python" in p.read_text())
BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)


def blocks(page: Path) -> list[str]:
    return BLOCK.findall(page.read_text())


def test_the_pages_with_code_are_found():
    names = {p.name for p in PAGES}
    assert {"python.md", "README.md"} <= names
    assert all(blocks(p) for p in PAGES)


@pytest.mark.parametrize("page", PAGES, ids=[p.name for p in PAGES])
def test_every_python_block_of_a_page_runs_as_written(page, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "__docs__"}
    for i, code in enumerate(blocks(page)):
        exec(compile(code, f"{page.name}, block {i + 1}", "exec"), namespace)  # noqa: S102
    assert "-0.000" not in capsys.readouterr().out
