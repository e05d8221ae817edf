"""Active B-REX: ask which of two trajectories is better where the posterior is unsure.

A query is a pair of trajectories (a, b), given by their feature sums (k,). Under reward
weights w, B-REX's Boltzmann model (Eq. 18) answers "b is better" with probability
``sigmoid(beta * w . (f_b - f_a))``. With posterior draws W (n, k), an acquisition scores
each candidate pair by how much its answer would tell:

* ``random``: a uniform random score (the baseline);
* ``disagreement``: the variance over the posterior of that probability;
* ``information_gain``: the mutual information between the answer and w,
  ``H(mean_w P) - mean_w H(P)`` in bits (Houlsby et al. 2011's BALD);
* ``volume_removal``: ``min(E P, 1 - E P)``, the posterior mass the less likely answer
  removes (Sadigh et al. 2017).

``choose_queries`` takes the best-scored pairs, skipping pairs too alike (the angle between
their feature differences) so that a batch does not ask one question several times. An
oracle answers: ``SyntheticOracle`` by a true return (optionally Boltzmann-rational, with a
mistake rate, as B-Pref), ``FileOracle`` from a file a person fills in. ``ActiveBrex`` keeps
the trajectories, the preferences and the chains, and adds a round at a time: score, choose,
ask, append, resample warm-started from the last chains; its state is saved after every
round, so a killed run resumes without asking a query twice.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from broil._validation import as_finite_array, check_int, check_positive
from broil.brex import BrexResult, sample_posterior
from broil.io import read_json, write_json

ACQUISITIONS = ("random", "disagreement", "information_gain", "volume_removal")
#: a round scores the candidates over at most this many posterior draws (evenly thinned)
#: and this many candidate pairs at a time, so its memory stays bounded (draws x pairs
#: probabilities: 1,000 x 20,000 is 160 MB) however many trajectories the run holds
ACQUISITION_DRAWS, PAIRS_PER_CHUNK = 1_000, 20_000


def preference_probabilities(weights, first, second, beta: float = 1.0) -> np.ndarray:
    """P(second is better than first | w) for every draw and pair: shape (n, q).

    ``weights`` (n, k) posterior draws, ``first`` and ``second`` (q, k) the pairs'
    feature sums, ``beta`` > 0 the answerer's confidence (B-REX's). ``ValueError`` for
    arrays that do not fit or are not finite, or beta not > 0."""
    w = as_finite_array(weights, "weights", ndim=2)
    a, b = (as_finite_array(x, name, ndim=2) for x, name in ((first, "first"),
                                                             (second, "second")))
    if a.shape != b.shape or a.shape[1] != w.shape[1]:
        raise ValueError(f"first and second must both be (q, k) with k = {w.shape[1]} "
                         f"(the weights'), got {a.shape} and {b.shape}")
    beta = check_positive(beta, "beta (the answerer's confidence)")
    margins = beta * (w @ (b - a).T)
    return 0.5 * (1.0 + np.tanh(0.5 * margins))  # the logistic, without overflow


def _entropy_bits(p: np.ndarray) -> np.ndarray:
    p = np.clip(p, 1e-15, 1.0 - 1e-15)
    return -(p * np.log2(p) + (1.0 - p) * np.log2(1.0 - p))


def acquisition_scores(acquisition: str, probabilities, rng=None) -> np.ndarray:
    """The score (q,) of each candidate pair from ``preference_probabilities``' (n, q):
    higher is asked first. ``rng`` (a numpy Generator or seed) is used by ``random`` only.
    ``ValueError`` for an acquisition not in ``ACQUISITIONS``."""
    p = as_finite_array(probabilities, "probabilities", ndim=2)
    if acquisition == "random":
        return np.random.default_rng(rng).random(p.shape[1])
    if acquisition == "disagreement":
        return p.var(axis=0)
    if acquisition == "information_gain":
        return _entropy_bits(p.mean(axis=0)) - _entropy_bits(p).mean(axis=0)
    if acquisition == "volume_removal":
        mean = p.mean(axis=0)
        return np.minimum(mean, 1.0 - mean)
    raise ValueError(f"acquisition must be one of {ACQUISITIONS}, got {acquisition!r}")


def choose_queries(scores, differences, batch: int, max_cosine: float = 0.95) -> list[int]:
    """Indices of up to ``batch`` pairs, best score first, each one's feature difference
    (a row of ``differences`` (q, k)) at a cosine of at most ``max_cosine`` to those
    already chosen (a pair and its reverse count as alike). ``ValueError`` for shapes that
    do not fit or a batch < 1."""
    scores = as_finite_array(scores, "scores", ndim=1)
    diff = as_finite_array(differences, "differences", ndim=2)
    if diff.shape[0] != scores.shape[0]:
        raise ValueError(f"differences must have one row per score ({scores.shape[0]}), "
                         f"got {diff.shape[0]}")
    batch = check_int(batch, "batch", minimum=1)
    unit = diff / np.maximum(np.linalg.norm(diff, axis=1, keepdims=True), 1e-300)
    chosen: list[int] = []
    for i in np.argsort(-scores, kind="stable"):
        if len(chosen) == batch:
            break
        if not np.linalg.norm(diff[i]) > 0:
            continue  # a pair of equal feature sums tells nothing
        if chosen and np.max(np.abs(unit[chosen] @ unit[i])) > max_cosine:
            continue
        chosen.append(int(i))
    return chosen


# ----------------------------------------------------------------- oracles
@dataclass
class SyntheticOracle:
    """Answers by a true return: ``true_return(features (k,)) -> float``. ``rationality``
    None answers the better one always, a number > 0 Boltzmann-rationally with that
    confidence; then each answer is flipped with probability ``mistake_rate`` (B-Pref's
    model). ``answer(first, second)`` -> 1 when the second is better, else 0."""

    true_return: object
    rationality: float | None = None
    mistake_rate: float = 0.0
    seed: int = 0
    _rng: np.random.Generator = field(init=False, repr=False)

    def __post_init__(self):
        if self.rationality is not None:
            self.rationality = check_positive(self.rationality, "rationality")
        if not 0.0 <= float(self.mistake_rate) <= 0.5:
            raise ValueError(f"mistake_rate must be in [0, 0.5], got {self.mistake_rate}")
        self._rng = np.random.default_rng(self.seed)

    def answer(self, first, second) -> int:
        """1 when the trajectory of feature sums ``second`` (k,) is judged better than
        ``first`` (k,), else 0, by the noise model above."""
        gain = float(self.true_return(np.asarray(second))) - float(
            self.true_return(np.asarray(first)))
        if self.rationality is None:
            better = int(gain > 0) if gain != 0 else int(self._rng.random() < 0.5)
        else:
            better = int(self._rng.random() < 0.5 * (1.0 + np.tanh(0.5 * self.rationality
                                                                   * gain)))
        return 1 - better if self._rng.random() < self.mistake_rate else better


@dataclass
class FileOracle:
    """Answers a person wrote: ``path`` holds a JSON object ``{"QUERY_ID": 0 or 1}`` (1:
    the second is better). ``answer`` raises ``LookupError`` naming the query and the file
    when it is not answered yet, so an active run stops there and resumes once it is."""

    path: Path

    def answer_query(self, query_id: str) -> int:
        """The answer written for ``query_id``; ``LookupError`` while there is none,
        ``ValueError`` for an answer other than 0 or 1."""
        answers = read_json(self.path, "answers file") if Path(self.path).exists() else {}
        if query_id not in answers:
            raise LookupError(f"query {query_id} is not answered in {self.path}: add "
                              f'"{query_id}": 1 (the second is better) or 0')
        if answers[query_id] not in (0, 1):
            raise ValueError(f"{self.path}: the answer to {query_id} must be 0 or 1, got "
                             f"{answers[query_id]!r}")
        return int(answers[query_id])


# ----------------------------------------------------------------- the loop
STATE = "active.json"


@dataclass
class ActiveBrex:
    """The state of an active B-REX run in ``folder``: the trajectories' feature sums
    (``features`` (n, k)), the preferences so far ((i, j): i worse than j), the queries
    asked (their ids) and the last chains (``folder/chains.npz``). ``sampler`` holds
    ``sample_posterior``'s settings (beta, n_steps, burn_in, thin, chains, ...).
    ``shown`` (n, k') is what a synthetic oracle is shown of each trajectory (``None``:
    its features; a true return may read more than B-REX's features do, such as PointBot's
    distance to the goal), ``labels`` (n,) where each trajectory came from."""

    folder: Path
    features: np.ndarray
    preferences: list = field(default_factory=list)
    asked: list = field(default_factory=list)
    sampler: dict = field(default_factory=dict)
    rounds: int = 0
    shown: np.ndarray | None = None
    labels: list = field(default_factory=list)

    def __post_init__(self):
        # a state saved before labels were kept names its trajectories by their index
        self.labels = list(self.labels) + [str(i) for i in range(len(self.labels),
                                                                 len(self.features))]

    def save(self) -> None:
        """Write the state to ``folder/active.json``, atomically."""
        write_json(Path(self.folder) / STATE, {
            "features": np.asarray(self.features).tolist(), "preferences": self.preferences,
            "asked": self.asked, "sampler": self.sampler, "rounds": self.rounds,
            "shown": None if self.shown is None else np.asarray(self.shown).tolist(),
            "labels": self.labels})

    @classmethod
    def open(cls, folder, features=None, preferences=(), sampler=None, shown=None,
             labels=None) -> ActiveBrex:
        """The run in ``folder`` as it was saved, or a new one from ``features`` (n, k)
        and the initial ``preferences`` when there is none (``shown`` and ``labels`` as the
        class says; labels default to "0", "1", ...). ``ValueError`` when there is none
        and no features, or the features (or ``shown``) are not a finite array of n
        rows."""
        path = Path(folder) / STATE
        if path.exists():
            saved = read_json(path, "active B-REX state")
            shown = saved.get("shown")
            return cls(Path(folder), np.asarray(saved["features"], float),
                       [tuple(p) for p in saved["preferences"]], list(saved["asked"]),
                       dict(saved["sampler"]), int(saved["rounds"]),
                       None if shown is None else np.asarray(shown, float),
                       list(saved.get("labels", [])))
        if features is None:
            raise ValueError(f"{folder} holds no active run: give the features to start one")
        features = as_finite_array(features, "features", ndim=2)
        n = len(features)
        labels = [str(i) for i in range(n)] if labels is None else [str(x) for x in labels]
        if len(labels) != n:
            raise ValueError(f"labels must name each of the {n} trajectories, got {len(labels)}")
        run = cls(Path(folder), features, [tuple(map(int, p)) for p in preferences], [],
                  dict(sampler or {}), shown=_check_shown(shown, n), labels=labels)
        run.save()
        return run

    def posterior(self, seed: int = 0) -> BrexResult:
        """B-REX on the preferences so far, warm-started from the last chains' ends (a
        fresh start the first time); the chains are saved as ``chains.npz``."""
        chains_path = Path(self.folder) / "chains.npz"
        init = BrexResult.load(chains_path).chains[:, -1] if chains_path.exists() else None
        result = sample_posterior(self.features, self.preferences, init=init,
                                  seed=seed + self.rounds, **self.sampler)
        result.save(chains_path)
        return result

    def add_trajectories(self, features, shown=None, label: str = "") -> range:
        """Append trajectories (m, k) (the learner's new roll-outs), what the oracle is
        shown of them (m, k') when the run keeps that, and their ``label``; returns their
        indices. ``ValueError`` when they are not a finite (m, k) array of the run's k (or
        ``shown`` is missing or does not fit)."""
        new = as_finite_array(features, "features", ndim=2)
        if new.shape[1] != self.features.shape[1]:
            raise ValueError(f"features must have the run's k = {self.features.shape[1]} "
                             f"columns, got {new.shape[1]}")
        if (shown is None) != (self.shown is None):
            raise ValueError("shown must be given exactly when the run keeps what the oracle "
                             "is shown")
        if shown is not None:
            shown = _check_shown(shown, len(new))
            if shown.shape[1] != self.shown.shape[1]:
                raise ValueError(f"shown must have {self.shown.shape[1]} columns, got "
                                 f"{shown.shape[1]}")
            self.shown = np.vstack([self.shown, shown])
        start = len(self.features)
        self.features = np.vstack([self.features, new])
        self.labels += [label or str(i) for i in range(start, start + len(new))]
        self.save()
        return range(start, start + len(new))

    def set_features(self, features) -> None:
        """Replace every trajectory's features (an encoder refitted on the new ones): a
        finite (n, k) array of the run's n rows. The last chains are dropped (their draws
        are weights over the old features), so the next ``posterior`` starts afresh.
        ``ValueError`` when the array does not fit."""
        features = as_finite_array(features, "features", ndim=2)
        if len(features) != len(self.features):
            raise ValueError(f"features must have one row per trajectory "
                             f"({len(self.features)}), got {len(features)}")
        self.features = features
        self.save()
        (Path(self.folder) / "chains.npz").unlink(missing_ok=True)

    def round(self, oracle, acquisition: str = "information_gain", batch: int = 10,
              candidates=None, seed: int = 0, beta: float | None = None,
              draws=None) -> list[dict]:
        """One round: sample the posterior (or take its ``draws`` (n, k) when given; at
        most ``ACQUISITION_DRAWS`` of them, evenly thinned, score), score every candidate
        pair (``candidates``, pairs of trajectory indices; default every pair not asked
        yet), choose ``batch`` of them (``choose_queries``), ask
        ``oracle`` (``answer(first, second)`` with what it is shown of each, or
        ``answer_query(id)``), append the answers and save. Returns the asked queries
        (their id, indices, labels, answer and score)."""
        draws = self.posterior(seed).samples if draws is None else draws
        n = len(self.features)
        pairs = [(i, j) for i in range(n) for j in range(i + 1, n)] if candidates is None \
            else [tuple(map(int, c)) for c in candidates]
        done = set(self.asked)
        pairs = [p for p in pairs if query_id(*p) not in done]
        if not pairs:
            return []
        first = self.features[[i for i, _ in pairs]]
        second = self.features[[j for _, j in pairs]]
        draws = np.asarray(draws)
        draws = draws[np.linspace(0, len(draws) - 1, min(len(draws), ACQUISITION_DRAWS))
                      .round().astype(int)]
        beta = beta or self.sampler.get("beta", 1.0)
        # each pair's score reads its own column of probabilities only: scored in chunks
        scores = np.concatenate([acquisition_scores(
            acquisition, preference_probabilities(draws, first[c:c + PAIRS_PER_CHUNK],
                                                  second[c:c + PAIRS_PER_CHUNK], beta),
            rng=[seed + self.rounds, c]) for c in range(0, len(pairs), PAIRS_PER_CHUNK)])
        shown = self.features if self.shown is None else self.shown
        asked = []
        for index in choose_queries(scores, second - first, batch):
            i, j = pairs[index]
            qid = query_id(i, j)
            answer = (oracle.answer_query(qid) if hasattr(oracle, "answer_query")
                      else oracle.answer(shown[i], shown[j]))
            self.preferences.append((i, j) if answer == 1 else (j, i))
            self.asked.append(qid)
            asked.append({"query": qid, "first": i, "second": j, "answer": answer,
                          "score": float(scores[index]), "first_label": self.labels[i],
                          "second_label": self.labels[j]})
            self.save()  # each answer kept at once: a killed run does not ask it again
        self.rounds += 1
        self.save()
        return asked


    def ask_synthetic(self, true_return, acquisition: str, batch: int, candidates=None,
                      seed: int = 0, draws=None, rationality: float | None = None,
                      mistake_rate: float = 0.0) -> list[dict]:
        """``round`` with a ``SyntheticOracle`` of ``true_return`` (of what the oracle is
        shown), ``rationality`` and ``mistake_rate``, seeded by ``seed`` and the answers so
        far (a resumed run draws its noise afresh from where it stopped)."""
        oracle = SyntheticOracle(true_return, rationality=rationality,
                                 mistake_rate=mistake_rate,
                                 seed=seed * 100_003 + len(self.asked))
        return self.round(oracle, acquisition, batch=batch, candidates=candidates,
                          seed=seed, draws=draws)


def _check_shown(shown, n: int) -> np.ndarray | None:
    if shown is None:
        return None
    shown = as_finite_array(shown, "shown", ndim=2)
    if len(shown) != n:
        raise ValueError(f"shown must have one row per trajectory ({n}), got {len(shown)}")
    return shown


def query_id(first: int, second: int) -> str:
    """The id of the query comparing trajectories ``first`` and ``second`` (either order)."""
    i, j = sorted((int(first), int(second)))
    return f"{i}-{j}"
