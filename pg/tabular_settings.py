"""The settings of ``pg.tabular.train``: its methods and configurations, and what it sets
for the sampled methods unless given. Apart from ``pg.tabular`` so that ``broil validate``'s
parser (its choices and help) needs no torch.
"""

#: ``pg.tabular.train``'s methods: the exact natural gradient and the three sampled ones
METHODS = ("exact", "ppo", "vpg", "rtg")
#: the gradient estimators ``pg.tabular.estimate_gradient`` compares (the gradient check)
GRADIENT_ESTIMATORS = ("rtg", "gae", "paper", "all-actions")

#: (policy step, adversary step) pairs tried in turn by ``method="exact"``: the small pair
#: is safe on random MDPs (the large one stalled at gaps of 7e-2 to 9e-2 there), the large
#: one converges 10-100x further on gridworlds and the lava corridor (3e-3 -> 3e-4)
EXACT_STEPS = ((30.0, 0.3), (3.0, 0.1))
#: the same for the entropic risk, which has no adversary (its step is unused): a smaller
#: policy step last, for a beta large against the returns' spread (a tilt that is nearly a
#: minimum, whose kinks make the larger steps circle)
EXACT_ERM_STEPS = ((30.0, 0.0), (3.0, 0.0), (1.0, 0.0))
#: ``method="exact"`` stops once its certified relative gap (an upper bound on the gap to
#: the optimum, ``pg.tabular.certified_gap``) is at most this: a tenth of its target 1e-3
EXACT_TOL = 5e-4
#: iterations between two upper bounds (one policy iteration each) of ``method="exact"``
EXACT_CHECK_EVERY = 10

#: what ``train`` sets for the sampled methods unless given: ``pg.Config`` fields, and the
#: options of their ``CountModel`` estimator (every method takes psi from the count model).
#: Chosen on the agreement table's four environments at training seed 0 and checked at
#: seeds 1-5 (docs/lp-vs-pg.md gives each choice's measurements): a linear softmax and
#: critic on one-hot observations (the tabular policy ``exact_gradient`` differentiates);
#: PPO with annealed rates, a decaying entropy bonus and surrogate weights; VPG and
#: reward-to-go with more, smaller epochs and iterate averaging, their windows long enough
#: to outlast most episodes; VPG and PPO with the all-action gradient, so no critic.
SAMPLED_DEFAULTS = {
    "ppo": {"epochs": 50, "steps_per_epoch": 8000, "hidden": (), "pi_lr": 3e-2,
            "vf_lr": 3e-2, "anneal_lr": True, "ent_coef": 0.01, "n_envs": 16},
    "vpg": {"epochs": 800, "steps_per_epoch": 500, "hidden": (), "pi_lr": 5e-2,
            "vf_lr": 5e-2, "train_v_iters": 10, "n_envs": 4},
    "rtg": {"epochs": 400, "steps_per_epoch": 1000, "hidden": (), "pi_lr": 5e-2,
            "n_envs": 4},
}
ESTIMATOR_DEFAULTS = {
    "ppo": {"all_actions": True, "surrogate_weights": True},
    "vpg": {"all_actions": True, "average_last": 0.2},
    "rtg": {"average_last": 0.2},
}
#: the options of ``train`` that go to its ``CountModel``, not to ``pg.Config``
ESTIMATOR_OPTIONS = ("all_actions", "surrogate_weights", "average_last")
#: the options of ``train`` that the general configuration passes to the general estimator,
#: ``pg.estimators.Estimator`` (they need no count model: they carry over to continuous states)
GENERAL_OPTIONS = ("surrogate_weights", "average_last", "mu_smoothing")
#: ``train``'s configurations of the sampled methods: ``tabular`` (``SAMPLED_DEFAULTS``
#: and the ``CountModel`` plug-in) or ``general`` (``pg.Config``'s own defaults, the
#: figures' configuration, at the tabular one's budget)
CONFIGURATIONS = ("tabular", "general")


def general_budget(method: str) -> dict:
    """The epochs and steps per epoch of ``method``'s general configuration: those of its
    tabular one (``SAMPLED_DEFAULTS``), so the two differ in configuration only."""
    return {name: SAMPLED_DEFAULTS[method][name] for name in ("epochs", "steps_per_epoch")}
