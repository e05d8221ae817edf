"""The reward posteriors the project knows by name, and the feature functions they need.

Every posterior reward is linear in features, ``r_i(s, a) = phi(s, a) . w_i``. A
``PosteriorSpec`` bundles a feature function with its ``RewardPosterior``; ``POSTERIORS``
names the ones the command line knows (``get_posterior``; ``learned:PATH`` for a B-REX
posterior over learned features). Feature functions are registered by name (``FEATURES``,
``register_features``) so that a run directory can store its posterior as plain data
(``PosteriorSpec.to_record``) and be evaluated again without the code that made the
posterior (``PosteriorSpec.from_record``). ``broil.envs.wrappers.FeatureReward`` puts a
spec's features into an environment's ``info``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from statistics import NormalDist

import numpy as np

from broil.choices import BREX_POINTBOT_FEATURES
from broil.envs import pointbot_geometry as geo
from broil.io import sha256_of
from broil.posterior import RewardPosterior, saved_feature_names

#: phi(obs, action, next_obs, reward, info) -> (k,) features of one step
FeatureFn = Callable[[np.ndarray, np.ndarray, np.ndarray, float, dict], np.ndarray]


#: feature functions by registered name (filled below and by ``register_features``)
FEATURES: dict[str, FeatureFn] = {}


def register_features(name: str, feature_fn: FeatureFn) -> FeatureFn:
    """Register ``feature_fn`` under ``name``, so that runs trained with it can be reopened.

    ``ValueError`` when ``name`` is not a non-empty string, ``feature_fn`` is not callable,
    or another function is already registered under ``name``."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"name must be a non-empty string, got {name!r}")
    if not callable(feature_fn):
        raise ValueError(f"feature_fn must be callable, got {type(feature_fn).__name__}")
    if FEATURES.get(name, feature_fn) is not feature_fn:
        raise ValueError(f"a different feature function is already registered as {name!r}")
    FEATURES[name] = feature_fn
    return feature_fn


def feature_function_name(feature_fn: FeatureFn) -> str | None:
    """The registered name of ``feature_fn``, or None when it is not registered."""
    return next((name for name, fn in FEATURES.items() if fn is feature_fn), None)


@dataclass(frozen=True)
class PosteriorSpec:
    """A named posterior: the features it needs and the weights over them."""

    name: str
    feature_fn: FeatureFn
    posterior: RewardPosterior
    feature_names: tuple[str, ...]
    description: str = ""

    def to_record(self) -> dict:
        """Plain data (JSON-ready) from which ``from_record`` rebuilds this spec: the
        weights, probabilities and the feature function's registered name (None when it is
        not registered; such a record cannot be reopened without the function)."""
        return {"name": self.name, "features": feature_function_name(self.feature_fn),
                "weights": self.posterior.weights.tolist(),
                "probs": self.posterior.probs.tolist(),
                "feature_names": list(self.feature_names), "description": self.description}

    @classmethod
    def from_record(cls, record: dict, where: str = "the record") -> PosteriorSpec:
        """The spec saved by ``to_record``; ``ValueError`` naming ``where`` if it cannot be."""
        missing = {"name", "features", "weights", "probs"} - set(record)
        if missing:
            raise ValueError(f"{where} has no posterior record (missing {sorted(missing)})")
        features = record["features"]
        if features not in FEATURES and str(features).startswith(LEARNED_PREFIX):
            _reopen_learned(features, where)
        if features not in FEATURES:
            raise ValueError(
                f"{where} was trained with a feature function that is not registered "
                f"({features!r}; registered: {sorted(FEATURES)}): register it with "
                "broil.envs.posteriors.register_features, or pass the PosteriorSpec")
        return cls(name=record["name"], feature_fn=FEATURES[features],
                   posterior=RewardPosterior(record["weights"], record["probs"]),
                   feature_names=tuple(record.get("feature_names", ())),
                   description=record.get("description", ""))


# ----------------------------------------------------------------- CartPole (section 6.2)
def cartpole_features(obs, action, next_obs, reward, info) -> np.ndarray:
    """[1{cart x < 0}, 1{cart x >= 0}] at the state the step leads to: shape (2,) from
    CartPole's observation ``next_obs`` (4,); ``reward`` (a float) is not used."""
    left = float(next_obs[0] < 0.0)
    return np.array([left, 1.0 - left])


def info_phi_features(obs, action, next_obs, reward, info) -> np.ndarray:
    """The environment's own features of the step, ``info["phi"]`` (PointBot, the tabular
    MDPs' gymnasium view)."""
    return np.asarray(info["phi"], dtype=float)


CARTPOLE = PosteriorSpec(
    name="cartpole",
    feature_fn=cartpole_features,
    # left of the y-axis: 1 under both hypotheses; right: 2 (p = 0.95) or -2 (p = 0.05)
    posterior=RewardPosterior([[1.0, 2.0], [1.0, -2.0]], [0.95, 0.05]),
    feature_names=("left", "right"),
    description="CartPole: reward 1 left of x = 0; right of it 2 (p 0.95) or -2 (p 0.05)",
)


def env_reward_features(obs, action, next_obs, reward, info) -> np.ndarray:
    """The environment's own reward (a float) as a single feature, shape (1,); ``obs`` is
    not used."""
    return np.array([float(reward)])


#: lam = 1 with this one-sample posterior is plain RL on the environment reward
ENV_REWARD = PosteriorSpec(
    name="env", feature_fn=env_reward_features, posterior=RewardPosterior([[1.0]]),
    feature_names=("env_reward",), description="the environment's own reward (one sample)",
)

# ----------------------------------------------------------------- PointBot (section 6.3)
#: [distance_to_goal, inside, outside] at the state the step leads to (``info["phi"]``)
pointbot_features = info_phi_features


def pointbot_collision_spec(costs=None, probs=None, name: str = "pointbot") -> PosteriorSpec:
    """A posterior over the collision cost c: reward ``-distance + c * inside`` (Eq. 20).

    ``costs`` and ``probs`` have shape (m,) (default: the paper's hand-crafted five); the
    posterior's weights are (m, 3) on the PointBot features (distance, inside, outside)."""
    costs = geo.COLLISION_COSTS if costs is None else costs
    probs = geo.COLLISION_PROBS if probs is None else probs
    weights = np.stack([geo.collision_weights(c) for c in costs])
    return PosteriorSpec(
        name=name, feature_fn=pointbot_features, posterior=RewardPosterior(weights, probs),
        feature_names=geo.FEATURE_NAMES,
        description="PointBot: -distance + c * inside, c in "
                    + " / ".join(f"{c:g}" for c in costs) + " with probabilities "
                    + " / ".join(f"{p:g}" for p in probs))


#: B-REX weights are unit vectors; Eq. 21's costs are this multiple of them (the
#: demonstrations were ranked with a collision cost of -100, so 100 puts them on the
#: scale of the distance term)
BREX_COST_SCALE = 100.0


def pointbot_brex_spec(brex_posterior: RewardPosterior, cost_scale: float = BREX_COST_SCALE,
                       name: str = "pointbot-brex") -> PosteriorSpec:
    """Eq. 21 from a B-REX posterior over (inside, outside) weights:
    ``-distance + cost_scale * (w_in * inside + w_out * outside)``: weights (m, 2) become
    (m, 3). ``ValueError`` when the posterior is not over 2 features or ``cost_scale`` is not
    positive."""
    if brex_posterior.k != 2:
        raise ValueError(f"brex_posterior must be over 2 features (inside, outside), "
                         f"got k={brex_posterior.k}")
    if not cost_scale > 0:
        raise ValueError(f"cost_scale must be positive, got {cost_scale}")
    w = brex_posterior.weights
    weights = np.column_stack([-np.ones(len(w)), cost_scale * w])
    return PosteriorSpec(
        name=name, feature_fn=pointbot_features,
        posterior=RewardPosterior(weights, brex_posterior.probs),
        feature_names=geo.FEATURE_NAMES,
        description=f"PointBot, Eq. 21: -distance + {cost_scale:g} x B-REX (inside, outside)")


POINTBOT = pointbot_collision_spec()


# ----------------------------------------------------------------- MuJoCo (sections 6.4-6.5)
def locomotion_features(obs, action, next_obs, reward, info) -> np.ndarray:
    """``[max(v, 0), min(v, 0), costs]`` from the step's ``info``: v = ``x_velocity``,
    costs = ``reward_ctrl`` (+ ``reward_contact`` + ``reward_survive`` for Ant).

    With weights ``[forward_weight, backward_weight, 1]`` the reward is
    ``forward_weight * v + costs`` when v > 0 and ``backward_weight * v + costs`` otherwise;
    weights ``[1, 1, 1]`` give back the environment's own reward.
    """
    v = float(info["x_velocity"])
    costs = float(info["reward_ctrl"]) + float(info.get("reward_contact", 0.0)) + float(
        info.get("reward_survive", 0.0))
    return np.array([max(v, 0.0), min(v, 0.0), costs])


#: The posterior over (forward_weight, backward_weight) for HalfCheetah and Ant (the
#: paper's tables are lost). Demonstrations ran forward, so every hypothesis rewards
#: forward speed with weight 1; what running backwards is worth was never shown. The
#: return of running backward at unit speed, -backward_weight, is spread as a normal
#: N(3, 2^2), in ``LOCOMOTION_ATOMS`` equally likely atoms at its (j + 0.5) / 100
#: quantiles: mostly better than forwards, in its worst percent heavily penalised (-2.15).
#: With 100 atoms of 0.01 each, every alpha of the Figure 12-13 grid (0, .3, .5, .8, .9,
#: .95, .99) cuts the tail at a different atom, so each is a different objective (three
#: atoms made alpha >= 0.9 one objective). Running forward at speed s: E = CVaR_alpha = s
#: for every alpha; backward: E = 3 s, CVaR_0.3 = 2.01 s, CVaR_0.5 = 1.41 s, CVaR_0.8 =
#: 0.21 s, CVaR_0.9 = -0.49 s, CVaR_0.95 = -1.09 s, CVaR_0.99 = -2.15 s. So the mean and
#: CVaR at alpha <= 0.5 prefer backwards, CVaR at alpha >= 0.8 forwards (docs/mujoco.md).
LOCOMOTION_ATOMS = 100
LOCOMOTION_BACKWARD_RETURN = (3.0, 2.0)  # mean and standard deviation, per unit of speed
LOCOMOTION_WEIGHTS = tuple(
    (1.0, -(LOCOMOTION_BACKWARD_RETURN[0] + LOCOMOTION_BACKWARD_RETURN[1]
            * NormalDist().inv_cdf((j + 0.5) / LOCOMOTION_ATOMS)))
    for j in range(LOCOMOTION_ATOMS))
LOCOMOTION_PROBS = (1.0 / LOCOMOTION_ATOMS,) * LOCOMOTION_ATOMS


def locomotion_spec(name: str, env_label: str) -> PosteriorSpec:
    """The HalfCheetah / Ant posterior (``LOCOMOTION_WEIGHTS``: weights (100, 3) on
    ``locomotion_features``) under ``name``, described for ``env_label``."""
    weights = [[fw, bw, 1.0] for fw, bw in LOCOMOTION_WEIGHTS]
    return PosteriorSpec(
        name=name, feature_fn=locomotion_features,
        posterior=RewardPosterior(weights, LOCOMOTION_PROBS),
        feature_names=("forward_speed", "backward_speed", "costs"),
        description=f"{env_label}: forward weight 1; the return of running backward, "
                    f"-backward_weight per unit of speed, spread N(3, 2^2) over "
                    f"{LOCOMOTION_ATOMS} equally likely atoms (mean and CVaR at alpha <= "
                    "0.5 prefer backwards, CVaR at alpha >= 0.8 forwards)")


CHEETAH = locomotion_spec("cheetah", "HalfCheetah")
ANT = locomotion_spec("ant", "Ant")

register_features("cartpole", cartpole_features)
register_features("env_reward", env_reward_features)
register_features("info_phi", info_phi_features)
register_features("locomotion", locomotion_features)

POSTERIORS = {spec.name: spec for spec in (CARTPOLE, ENV_REWARD, POINTBOT, CHEETAH, ANT)}


# ----------------------------------------------------------------- learned features (B-REX)
LEARNED_PREFIX = "learned:"
#: the files of a learned posterior's folder: the encoder (``broil.learned``) and the
#: B-REX posterior over its k features
LEARNED_ENCODER, LEARNED_POSTERIOR = "encoder.npz", "posterior.npz"


def learned_spec(path) -> PosteriorSpec:
    """The posterior ``learned:PATH``: ``PATH/encoder.npz`` (a ``broil.learned.
    LearnedFeatures`` or ``FeatureEnsemble``, the feature function: phi of the step's next
    observation, (k,)) and
    ``PATH/posterior.npz`` (a ``RewardPosterior`` with weights (m, k)), as ``broil pipeline
    --env HalfCheetah-v5`` writes them. The encoder is registered under
    ``learned:ABSOLUTE_PATH@SHA256`` (its file's hash), so a run trained with it reopens
    only with the same encoder. ``ValueError`` when the folder or a file is missing or
    damaged, or the posterior is not over the encoder's k features."""
    folder = Path(path)
    if not folder.is_dir():
        raise ValueError(f"learned posterior {str(path)!r} is not a folder (it should hold "
                         f"{LEARNED_ENCODER} and {LEARNED_POSTERIOR}, as written by broil "
                         "pipeline --env HalfCheetah-v5)")
    encoder_path = folder / LEARNED_ENCODER
    from broil.learned import load_features  # torch: only a learned posterior needs it

    encoder = load_features(encoder_path)  # a clear error when missing or damaged
    name = f"{LEARNED_PREFIX}{folder.resolve()}@{sha256_of(encoder_path)[:16]}"
    feature_fn = FEATURES.get(name) or register_features(name, encoder)
    posterior = RewardPosterior.load(folder / LEARNED_POSTERIOR)
    if posterior.k != feature_fn.k:
        raise ValueError(f"{folder / LEARNED_POSTERIOR} is over {posterior.k} features, the "
                         f"encoder {encoder_path} gives {feature_fn.k}")
    return PosteriorSpec(
        name=f"{LEARNED_PREFIX}{path}", feature_fn=feature_fn, posterior=posterior,
        feature_names=tuple(f"phi{i}" for i in range(posterior.k)),
        description=f"B-REX over {posterior.k} learned features ({posterior.m} hypotheses) "
                    f"from {folder}")


def _reopen_learned(features: str, where: str) -> None:
    """Register the encoder a record names (``learned:PATH@SHA``) if it is still there."""
    folder, _, digest = features[len(LEARNED_PREFIX):].rpartition("@")
    try:
        spec = learned_spec(folder)
    except ValueError as exc:
        raise ValueError(f"{where} was trained with the learned features of {folder}, which "
                         f"cannot be read now: {exc}") from exc
    if feature_function_name(spec.feature_fn) != features:
        raise ValueError(f"{where} was trained with the encoder {folder}/{LEARNED_ENCODER} "
                         f"of sha256 {digest}...; the file there now is another one")


# ----------------------------------------------------------------- posterior files
def load_posterior_file(path, feature_names, env: str = "the environment") -> RewardPosterior:
    """The posterior of the file ``path`` (``RewardPosterior.save``, as ``broil brex``
    writes it) over the features ``feature_names`` of ``env``: as it is when it is over
    those features; a B-REX posterior over ``BREX_POINTBOT_FEATURES`` on PointBot's three by
    Eq. 21 (``pointbot_brex_spec``). The file's feature names decide where it holds them;
    a file without names (demonstrations of unnamed features) is taken by the number of
    its features. ``ValueError`` naming both the file's features and the environment's
    otherwise, or when the file cannot be read."""
    posterior = RewardPosterior.load(path)
    saved = saved_feature_names(path)
    feature_names = tuple(feature_names)
    if saved is None:
        saved = feature_names if posterior.k == len(feature_names) else None
    if saved == feature_names:
        return posterior
    if feature_names == geo.FEATURE_NAMES and saved in (None, BREX_POINTBOT_FEATURES) \
            and posterior.k == len(BREX_POINTBOT_FEATURES):
        return pointbot_brex_spec(posterior).posterior
    what = (f"{posterior.k} unnamed features" if saved is None
            else f"the features {', '.join(saved)}")
    raise ValueError(f"the posterior {path} is over {what}; {env} has "
                     f"{len(feature_names)}: {', '.join(feature_names)}")


def file_spec(path) -> PosteriorSpec:
    """The posterior of a ``RewardPosterior`` file (``broil brex``'s ``posterior.npz``) for
    the continuous PointBot: a file holds weights (and feature names) only, so its
    features must be PointBot's, all three (distance, inside, outside) or B-REX's two
    (inside, outside; Eq. 21 adds the distance; ``load_posterior_file``). ``ValueError``
    naming the file when it cannot be read or is over other features."""
    try:
        posterior = load_posterior_file(path, geo.FEATURE_NAMES, env="PointBot")
    except ValueError as exc:
        raise ValueError(
            f"{exc}. A posterior file gives weights only, so the policy gradient knows its "
            f"features only for PointBot; for features of your own pass a folder with "
            f"{LEARNED_ENCODER} and {LEARNED_POSTERIOR}, or a PosteriorSpec from "
            "Python") from exc
    return PosteriorSpec(name=str(path), feature_fn=pointbot_features, posterior=posterior,
                         feature_names=geo.FEATURE_NAMES,
                         description=f"PointBot: the {posterior.m} hypotheses of {path}")


def get_posterior(name: str) -> PosteriorSpec:
    """The registered posterior ``name`` (``POSTERIORS``: cartpole, pointbot, cheetah, ...),
    ``learned:PATH`` or the folder PATH itself (``learned_spec``), or a posterior file,
    ``.npz`` (``file_spec``); ``ValueError`` for an unknown name."""
    if isinstance(name, str) and name.startswith(LEARNED_PREFIX):
        return learned_spec(name[len(LEARNED_PREFIX):])
    if name in POSTERIORS:
        return POSTERIORS[name]
    if isinstance(name, str) and name.endswith(".npz"):
        return file_spec(name)
    if isinstance(name, str) and (Path(name) / LEARNED_ENCODER).is_file():
        return learned_spec(name)
    raise ValueError(f"posterior must be one of {sorted(POSTERIORS)}, a posterior file "
                     f"(.npz, as broil brex writes it) or a learned posterior's folder "
                     f"(learned:PATH), got {name!r}")
