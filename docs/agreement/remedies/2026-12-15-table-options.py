"""The agreement table (``broil.app.agreement.agreement_table``, resumable, 2 processes)
with ``pg.Config`` options over ``pg.tabular.SAMPLED_DEFAULTS``: the probes of
2026-12-15-scaling.txt.

    python docs/agreement/remedies/2026-12-15-table-options.py \
        OUT METHODS ENVS [seeds=0,1] NAME=VALUE ...

e.g. ``... results/probe vpg gridworld,random-mdp advantage_scaling=none anneal_lr=true``
(values are read as JSON, else kept as strings; ``seeds``, default 0, are the training
seeds, not an option; ``epochs`` goes to agreement_table's own argument).
"""

import json
import sys

from broil.app.agreement import agreement_table, markdown_summary


def value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


if __name__ == "__main__":
    out, methods, envs, *pairs = sys.argv[1:]
    options = {name: value(v) for name, v in (pair.split("=", 1) for pair in pairs)}
    seeds = [int(s) for s in str(options.pop("seeds", 0)).split(",")]
    epochs = options.pop("epochs", None)  # agreement_table's own argument, not an option
    folders = agreement_table(out, envs.split(","), methods.split(","), seeds=seeds,
                              epochs=epochs, workers=2,
                              log=lambda line: print(line, flush=True), options=options)
    print(markdown_summary(folders))
