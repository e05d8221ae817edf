"""The stage mechanism of the pipelines: staged, resumable runs under one output folder.

A pipeline (``broil.app.pipeline``, ``broil.app.learned_pipeline``) is a sequence of
stages, each a function of the ``Stages`` object (its output folder ``stages.out``, settings
``stages.config``, ``stages.log``, ``stages.progress``) and of what earlier stages made; it
writes its outputs under ``out``. The pipeline runs each one through ``Stages.run``, and its
report, written afresh every time, through ``Stages.run_always``::

    stages = Stages(out, config, log, outputs)
    stages.run("demos", demos_stage)           # demos_stage(stages)
    stages.run("brex", brex_stage, demos)      # brex_stage(stages, demos)
    stages.run_always("report", report_stage, summary)

A stage's marker ``out/stages/STAGE.json`` records the settings it ran with
(``config.stage_settings(stage)``, see ``settings_through``), its compute time and the size
and sha256 of each of its outputs (``file_record``). A later run reuses the stage when the
settings are the same, every output is still the file recorded and no earlier stage ran in
this run; otherwise it runs the stage again, and so every stage after it. A stage that
trains into a run directory of its own keeps that directory (to reuse or resume it) only
if the same settings made it (``Stages.keep_run_directory``).
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable, Mapping
from pathlib import Path

from broil.io import read_json, sha256_of, write_json

#: the file in a stage's run directory that records the settings it was made with
SETTINGS_RECORD = "pipeline_settings.json"


def file_record(path: Path) -> dict | None:
    """``{"size", "sha256"}`` of a file, None when there is none."""
    if not path.is_file():
        return None
    return {"size": path.stat().st_size, "sha256": sha256_of(path)}


def as_json(data):
    """``data`` as it reads back from JSON (tuples become lists): what a marker compares."""
    return json.loads(json.dumps(data))


def settings_through(config, stage_fields: Mapping[str, tuple[str, ...]], stage: str) -> dict:
    """The settings ``stage``'s output depends on: the ``config`` fields that
    ``stage_fields`` names for it and for every stage before it (``stage_fields`` in stage
    order)."""
    order = list(stage_fields)
    settings = {}
    for name in order[: order.index(stage) + 1]:
        settings |= {field: getattr(config, field) for field in stage_fields[name]}
    return settings


class Stages:
    """One run of a staged pipeline writing under ``out``: its settings ``config`` (with a
    ``stage_settings(stage)`` method), its ``log`` (a function of one line), whether to
    show ``progress``, and the bookkeeping of its stages. ``outputs`` maps each stage, in
    order, to the files (relative to ``out``) it writes. ``ran`` holds the compute seconds
    of each stage this run ran, ``reused`` the stages it took from an earlier run,
    ``damaged`` the outputs found damaged or missing."""

    def __init__(self, out: Path, config, log, outputs: Mapping[str, tuple[str, ...]],
                 progress: bool = True):
        self.out, self.config, self.log, self.progress = Path(out), config, log, progress
        self.outputs = dict(outputs)
        self.ran: dict[str, float] = {}
        self.reused: list[str] = []
        self.damaged: set[str] = set()
        self.started = time.perf_counter()
        self._wrote_a_marker = False  # a stage that ran makes every later one run

    def marker(self, stage: str) -> Path:
        """The marker file of ``stage``: ``OUT/stages/STAGE.json``."""
        return self.out / "stages" / f"{stage}.json"

    def done(self, stage: str) -> bool:
        """Whether ``stage``'s saved output can be reused: no stage ran before it in this
        run, and its marker records this run's settings and each output as it is now (an
        output found damaged or missing is added to ``damaged``)."""
        path = self.marker(stage)
        if self._wrote_a_marker or not path.exists():
            return False
        try:
            saved = read_json(path, "pipeline stage marker")
        except ValueError:
            self.log(f"[{stage}] {path} is damaged: running the stage again")
            return False
        recorded = saved.get("outputs", {})
        if (saved.get("settings") != as_json(self.config.stage_settings(stage))
                or set(recorded) != set(self.outputs[stage])):  # a marker of an older broil
            return False
        for name in self.outputs[stage]:
            if recorded[name] is None or file_record(self.out / name) != recorded[name]:
                self.damaged.add(name)
                self.log(f"[{stage}] {self.out / name} is damaged or missing: running the "
                         "stage again")
                return False
        return True

    def run(self, stage: str, body: Callable[..., None], *inputs,
            reusable: Callable[[], bool] | None = None) -> None:
        """Run ``body(self, *inputs)`` as ``stage`` and write its marker, or reuse the
        stage's saved output when it is ``done`` (and ``reusable()``, if given, says the
        output is still of a kind this code reads)."""
        start = time.perf_counter()
        if self.done(stage) and (reusable is None or reusable()):
            self.reused.append(stage)
            self.log(f"[{stage}] reused")
            return
        body(self, *inputs)
        self.ran[stage] = time.perf_counter() - start
        self.finish(stage, self.ran[stage])

    def run_always(self, stage: str, body: Callable[..., None], *inputs) -> None:
        """Run ``body(self, *inputs)`` as ``stage`` in every run, never reused (the report
        of the other stages); its marker records 0 s, so that ``seconds`` counts the stages
        that compute results."""
        body(self, *inputs)
        self.finish(stage, 0.0)

    def finish(self, stage: str, seconds: float) -> None:
        """Write ``stage``'s marker: its settings, compute ``seconds`` and outputs."""
        self._wrote_a_marker = True
        write_json(self.marker(stage), {
            "settings": self.config.stage_settings(stage), "seconds": seconds,
            "outputs": {name: file_record(self.out / name) for name in self.outputs[stage]}})
        self.log(f"[{stage}] done in {seconds:.1f} s")

    def seconds(self) -> float:
        """Compute time of every stage, whenever it ran (from the markers)."""
        return sum(json.loads(self.marker(s).read_text()).get("seconds", 0.0)
                   for s in self.outputs if self.marker(s).exists())

    def timing(self) -> dict:
        """The report's numbers on time: ``seconds``, the wall time of this run so far;
        ``ran`` and ``reused`` (as the attributes); ``compute_seconds``, of every stage
        whenever it ran. ``timing_text`` words them."""
        return {"seconds": time.perf_counter() - self.started, "ran": dict(self.ran),
                "reused": list(self.reused), "compute_seconds": self.seconds()}

    def keep_run_directory(self, run_dir: Path, settings: dict,
                           extendable: tuple[str, ...] = ()) -> None:
        """Prepare the run directory a stage trains into: keep what it holds (a finished or
        killed run, to reuse or resume) only if it was made with ``settings`` and none of
        this pipeline's outputs in it was found damaged (a damaged policy would be reused,
        not retrained), else remove it; then record ``settings`` in it. A setting named
        in ``extendable`` (a budget, such as the number of queries) may have grown since:
        the run continues from where it stopped."""
        made_with = run_dir / SETTINGS_RECORD
        settings = as_json(settings)
        prefix = run_dir.relative_to(self.out).as_posix() + "/"
        damaged = any(name.startswith(prefix) for name in self.damaged)
        if run_dir.exists() and (damaged or not made_with.exists() or not _continues(
                read_json(made_with, "settings record"), settings, extendable)):
            shutil.rmtree(run_dir)
        write_json(made_with, settings)


def _continues(before, now: dict, extendable) -> bool:
    """Whether a run made with the settings ``before`` continues into one with ``now``:
    the same, but for the ``extendable`` budgets, which may only have grown."""
    if not isinstance(before, dict) or set(before) != set(now):
        return False
    return all(before[key] == value or (key in extendable and isinstance(value, int | float)
                                        and isinstance(before[key], int | float)
                                        and value > before[key])
               for key, value in now.items())


def timing_text(summary: dict) -> str:
    """The report's sentence on time, from ``Stages.timing``'s keys in ``summary``: this
    run's wall time, the compute time of the stages it ran, and which stages it reused
    (with their compute time when they ran)."""
    ran = {k: v for k, v in summary.get("ran", {}).items() if k != "report"}
    reused = [k for k in summary.get("reused", []) if k != "report"]
    ran_s = sum(ran.values())
    text = (f"Wall time of this run: {summary['seconds']:.1f} s, of which {ran_s:.1f} s "
            f"computing the stages it ran ({', '.join(ran) or 'none'}).")
    if not reused:
        return text + " No stage was reused from an earlier run."
    earlier = max(0.0, summary["compute_seconds"] - ran_s)
    return text + (f" Reused from an earlier run: {', '.join(reused)} ({earlier:.1f} s of "
                   f"computing when they ran); all stages together: "
                   f"{summary['compute_seconds']:.1f} s of computing.")
