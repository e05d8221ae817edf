"""Policy-gradient BROIL on gymnasium environments: RTG, VPG and PPO.

``train(config)`` trains one agent, ``train_batch(configs)`` K of them together (one loop:
``pg.trainer``); ``evaluate`` and ``run_policy`` reopen a run; ``sweep`` trains a grid of
(alpha, lam, seed); ``pg.tabular`` trains on tabular MDPs against the exact LP.
"""

__all__ = ["Config", "train", "train_batch", "TrainResult", "Estimator", "evaluate",
           "load_policy", "load_run", "run_policy", "run_episodes", "TabularPolicy",
           "SweepSpec", "sweep"]

#: every public name, from the module that defines it, loaded on first use: ``pg.Config``
#: (which the command line's parsers read) then needs no torch
_LAZY = {
    "Config": "pg.config", "Estimator": "pg.estimators",
    "TabularPolicy": "pg.evaluation", "evaluate": "pg.evaluation",
    "run_episodes": "pg.evaluation", "run_policy": "pg.evaluation",
    "SweepSpec": "pg.sweep", "sweep": "pg.sweep",
    "TrainResult": "pg.trainer", "load_policy": "pg.trainer", "load_run": "pg.trainer",
    "train": "pg.trainer", "train_batch": "pg.trainer",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name]), name)
        # kept, so that the function ``sweep`` stays ``pg.sweep`` after its module
        # ``pg.sweep`` is imported (which binds the module to that attribute)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'pg' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
