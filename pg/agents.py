"""K policy-gradient agents as one set of stacked tensors, and Adam over them.

The training loop (``pg.trainer``) always has an agent axis: K agents that share the
environment, the networks' shapes and every hyper-parameter but (alpha, lam, seed) are
trained together, and one plain run is K = 1.

* ``StackedMLP``: K copies of one ``pg.core.mlp`` as leaf tensors, layer l's weights
  (K, out, in) and biases (K, 1, out); a forward pass is one ``torch.baddbmm`` per layer for
  all agents, and for one agent ``F.linear``, the very operation of ``nn.Linear``, so that a
  single run computes what the modules themselves would, bit for bit.
* ``StackedAgents``: the K actors and critics over those stacks; observations are
  (K, N, obs_dim), row n of slice i agent i's.
* ``StackedAdam``: ``torch.optim.Adam`` operation for operation, one step count per agent;
  ``step(active)`` leaves the agents that stopped (PPO's KL early stopping) as they are.

Agent i's numbers depend on its own slice only: every call has the same shape whatever
the other agents do.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.distributions import Categorical, Normal

from pg.core import CategoricalActor, distribution_entropy


class StackedMLP:
    """K copies of one ``pg.core.mlp`` (tanh hidden layers, linear output) as stacked
    leaf tensors: layer l's weights and biases (K, 1, out).

    ``self(x)`` maps x (K, N, in) to (K, N, out), slice i computed from agent i's weights
    and rows only: for K > 1 one ``torch.baddbmm`` per layer on weights stored (K, in,
    out), contiguous for it (``torch.func.stack_module_state`` + ``vmap`` computes the same
    and is slower on CPU: benchmarks/batched_speed.py); for K = 1 ``F.linear`` on weights
    stored (1, out, in), ``nn.Linear``'s own operation and layout. ``nets`` are the K
    agents' networks (copied, not shared); ``ValueError`` when one is not such an mlp.
    """

    def __init__(self, nets: list[nn.Sequential]):
        for net in nets:
            activations = [type(m) for m in net if not isinstance(m, nn.Linear)]
            if activations != [nn.Tanh] * (len(activations) - 1) + [nn.Identity]:
                raise ValueError(f"StackedMLP stacks pg.core.mlp networks (tanh, linear "
                                 f"output), got {net}")
        layers = [[m for m in net if isinstance(m, nn.Linear)] for net in nets]
        self.transposed = len(nets) > 1  # weights (K, in, out) for baddbmm
        self.weights = [torch.stack([self._stored(agent[i].weight.detach())
                                     for agent in layers])
                        .requires_grad_() for i in range(len(layers[0]))]
        self.biases = [torch.stack([agent[i].bias.detach()[None] for agent in layers])
                       .requires_grad_() for i in range(len(layers[0]))]

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        if len(self.weights[0]) > 1:
            return self._stacked(x)
        # one agent: its layers as views (no copy in the backward pass)
        last = len(self.weights) - 1
        x = x[0]
        for layer, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = F.linear(x, w.view(w.shape[1:]), b.view(-1))
            if layer < last:
                x = torch.tanh(x)
        return x[None]

    def _stored(self, weight: torch.Tensor) -> torch.Tensor:
        """An ``nn.Linear`` weight (out, in) in the stack's layout."""
        return weight.T if self.transposed else weight

    def _stacked(self, x):
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = torch.baddbmm(b, x, w)
            if i < last:
                x = torch.tanh(x)
        return x

    def agent(self, x: torch.Tensor, i: int) -> torch.Tensor:
        """Agent i's network on its own rows x (N, in): (N, out)."""
        last = len(self.weights) - 1
        for layer, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = F.linear(x, self._stored(w[i]), b[i, 0])
            if layer < last:
                x = torch.tanh(x)
        return x

    def parameters(self) -> list[torch.Tensor]:
        """The stacked leaf tensors: every layer's weights, then every layer's biases (the
        order ``slots`` indexes)."""
        return [*self.weights, *self.biases]

    def slots(self, net: nn.Sequential, offset: int = 0) -> dict[int, tuple[int, str]]:
        """Where each parameter of one agent's ``net`` lives: ``id(param)`` -> (index in
        ``parameters()`` + ``offset``, "weight" | "weight_t" (stored transposed) | "bias"),
        to move optimiser state between an agent's module and the stacks."""
        linears = [m for m in net if isinstance(m, nn.Linear)]
        out = {}
        for layer, lin in enumerate(linears):
            out[id(lin.weight)] = (offset + layer, "weight_t" if self.transposed else "weight")
            out[id(lin.bias)] = (offset + len(linears) + layer, "bias")
        return out

    def write_to(self, nets: list[nn.Sequential]) -> None:
        """Copy agent i's weights into ``nets[i]``."""
        for agent, net in enumerate(nets):
            linears = [m for m in net if isinstance(m, nn.Linear)]
            with torch.no_grad():
                for lin, w, b in zip(linears, self.weights, self.biases, strict=True):
                    lin.weight.copy_(self._stored(w[agent]))
                    lin.bias.copy_(b[agent, 0])


class StackedAgents:
    """The K actors (``CategoricalActor`` or ``GaussianActor``) and critics
    (``SuccessorCritic``; None: no learned critic) of a run, stacked. Observations are
    (K, N, obs_dim). The per-agent modules keep their ``ObservationNormalizer`` (updated by
    ``refresh_normalizers``) and get the stacked weights by ``write_back``."""

    def __init__(self, actors: list[nn.Module], critics: list[nn.Module] | None):
        self.actors, self.critics = actors, critics
        self.discrete = isinstance(actors[0], CategoricalActor)
        self.pi = StackedMLP([a.logits if self.discrete else a.mu for a in actors])
        self.log_std = None if self.discrete else torch.stack(
            [a.log_std.detach() for a in actors]).requires_grad_()  # (K, act_dim)
        self.vf = None if critics is None else StackedMLP([c.net for c in critics])
        self.normalize = not isinstance(actors[0].obs_norm, nn.Identity)
        self._stack_normalizers()

    def __len__(self) -> int:
        return len(self.actors)

    def _stack_normalizers(self) -> None:
        if self.normalize:
            self.mean = torch.stack([a.obs_norm.mean for a in self.actors])
            self.var = torch.stack([a.obs_norm.var for a in self.actors])
            self.clip = self.actors[0].obs_norm.clip

    def pi_parameters(self) -> list[torch.Tensor]:
        """The stacked policy parameters: ``pi.parameters()``, then for Gaussian actors
        ``log_std`` (K, act_dim)."""
        return self.pi.parameters() + ([] if self.log_std is None else [self.log_std])

    def observations(self, obs: torch.Tensor) -> torch.Tensor:
        """``ObservationNormalizer.forward`` of each agent on its slice of ``obs``
        (K, N, obs_dim), the same shape back (identity when not normalised)."""
        if not self.normalize:
            return obs
        if len(self) == 1:  # the module's own operation
            return self.actors[0].obs_norm(obs)
        mean, var = self.mean.to(obs.dtype)[:, None], self.var.to(obs.dtype)[:, None]
        return torch.clamp((obs - mean) / torch.sqrt(var + 1e-8), -self.clip, self.clip)

    def _distribution(self, out: torch.Tensor, log_std):
        if self.discrete:
            return Categorical(logits=out, validate_args=False)
        return Normal(out, torch.exp(log_std), validate_args=False)

    def distribution(self, obs: torch.Tensor):
        """The action distribution of every row of ``obs`` (K, N, obs_dim): batch shape
        (K, N)."""
        return self._distribution(self.pi(self.observations(obs)),
                                  None if self.discrete else self.log_std[:, None, :])

    def agent_distribution(self, i: int, obs: torch.Tensor):
        """Agent i's action distribution at its own rows ``obs`` (N, obs_dim): batch shape
        (N,) (for per-agent row sets of different sizes)."""
        x = obs if not self.normalize else self.actors[i].obs_norm(obs)
        return self._distribution(self.pi.agent(x, i),
                                  None if self.discrete else self.log_std[i])

    def log_prob(self, dist, act: torch.Tensor) -> torch.Tensor:
        """log pi(act | obs), the shape of the distribution's batch, as the actors'."""
        logp = dist.log_prob(act)
        return logp if self.discrete else logp.sum(-1)

    def entropy(self, dist, weights=None) -> torch.Tensor:
        """The mean entropy over the last batch axis (a Gaussian's: summed over its
        dimensions); ``weights`` (..., N), summing to 1 along N, make it a weighted sum."""
        per_row = distribution_entropy(dist)
        per_row = per_row if self.discrete else per_row.sum(-1)
        return per_row.mean(-1) if weights is None else (weights * per_row).sum(-1)

    def values(self, obs: torch.Tensor) -> torch.Tensor:
        """The critic's successor features of every row, (K, N, k)."""
        return self.vf(self.observations(obs))

    def sample(self, obs: torch.Tensor, generators: list[torch.Generator]):
        """One action per row of ``obs`` (K, N, obs_dim) and its log-probability (K, N),
        agent i's drawn from ``generators[i]`` exactly as ``distribution(obs).sample()``
        draws them (the same calls, so the same random numbers): actions (K, N) for
        discrete actions, (K, N, act_dim) for continuous ones. A categorical draw skips
        the distribution object, whose Python overhead is much of a roll-out step."""
        if self.discrete:
            logits = self.pi(self.observations(obs))
            logits = logits - logits.logsumexp(dim=-1, keepdim=True)  # as Categorical's
            probs = torch.softmax(logits, dim=-1)
            act = stack([torch.multinomial(p, 1, True, generator=g).T.reshape(-1)
                         for p, g in zip(probs, generators, strict=True)])
            return act, logits.gather(-1, act[..., None])[..., 0]
        dist = self.distribution(obs)
        loc, scale = dist.loc, dist.scale.expand_as(dist.loc)  # Normal.sample, per agent
        act = stack([torch.normal(m, s, generator=g)
                     for m, s, g in zip(loc, scale, generators, strict=True)])
        return act, self.log_prob(dist, act)

    def refresh_normalizers(self, batch: dict) -> None:
        """Fold each agent's slice of the batch's observations (T, K, E, obs_dim) into its
        statistics, then recompute the batch's log-probabilities under them so PPO's ratio
        starts at 1."""
        for i, actor in enumerate(self.actors):
            actor.obs_norm.update(batch["obs"][:, i])
        self._stack_normalizers()
        obs, act = agent_major(batch["obs"]), agent_major(batch["act"])
        with torch.no_grad():
            logp = self.log_prob(self.distribution(torch.as_tensor(obs, dtype=torch.float32)),
                                 torch.as_tensor(act))
        T, K, E = batch["done"].shape
        batch["logp"] = logp.numpy().reshape(K, T, E).transpose(1, 0, 2)

    def pi_layout(self, i: int) -> list[tuple[int, str]]:
        """(index in ``pi_parameters()``, kind) of each of ``actors[i].parameters()``."""
        actor = self.actors[i]
        slots = self.pi.slots(actor.logits if self.discrete else actor.mu)
        if self.log_std is not None:
            slots[id(actor.log_std)] = (len(self.pi.parameters()), "vector")
        return [slots[id(p)] for p in actor.parameters()]

    def vf_layout(self, i: int) -> list[tuple[int, str]]:
        """(index in ``vf.parameters()``, kind) of each of ``critics[i].parameters()``."""
        slots = self.vf.slots(self.critics[i].net)
        return [slots[id(p)] for p in self.critics[i].parameters()]

    def write_back(self) -> None:
        """Copy the stacked weights into the per-agent modules (the normalisers are
        theirs already)."""
        self.pi.write_to([a.logits if self.discrete else a.mu for a in self.actors])
        if self.log_std is not None:
            with torch.no_grad():
                for actor, log_std in zip(self.actors, self.log_std, strict=True):
                    actor.log_std.copy_(log_std)
        if self.vf is not None:
            self.vf.write_to([c.net for c in self.critics])


class StackedAdam:
    """``torch.optim.Adam`` (betas (0.9, 0.999), eps 1e-8, no weight decay) over
    parameters whose first axis is the agent, one step count per agent.

    ``step(active)`` updates only the agents where ``active`` (K,) is True: the others
    keep their weights, moments and step count, as if their optimiser had not been
    called. The arithmetic is torch's single-tensor Adam, operation for operation.
    """

    def __init__(self, params: list[torch.Tensor], lr: float, betas=(0.9, 0.999),
                 eps: float = 1e-8):
        self.params, self.lr, self.betas, self.eps = params, lr, betas, eps
        self.exp_avg = [torch.zeros_like(p) for p in params]
        self.exp_avg_sq = [torch.zeros_like(p) for p in params]
        self.steps = np.zeros(len(params[0]), dtype=int)  # (K,)

    def zero_grad(self) -> None:
        """Drop every parameter's gradient (``grad = None``), as ``torch.optim.Adam``."""
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self, active: np.ndarray) -> None:
        """One Adam step, from the parameters' ``grad``, of the agents where ``active``
        (K,) bool is True; the others keep their weights, moments and step count."""
        beta1, beta2 = self.betas
        self.steps += active
        steps = np.maximum(self.steps, 1)  # an agent that never stepped is masked anyway
        # torch computes these per step in Python floats; the tensor ops then use them
        # as float32 scalars, as here
        step_size = torch.tensor(self.lr / (1 - beta1 ** steps), dtype=torch.float32)
        bias2_sqrt = torch.tensor((1 - beta2 ** steps) ** 0.5, dtype=torch.float32)
        mask = torch.as_tensor(active)
        everyone = bool(active.all())  # the same arithmetic in place, without the masks
        for p, m, v in zip(self.params, self.exp_avg, self.exp_avg_sq, strict=True):
            shape = (-1,) + (1,) * (p.dim() - 1)  # broadcast (K,) over an agent's slice
            if everyone:
                m.lerp_(p.grad, 1 - beta1)
                v.mul_(beta2).addcmul_(p.grad, p.grad, value=1 - beta2)
            else:
                keep = mask.view(shape)
                m.copy_(torch.where(keep, m.lerp(p.grad, 1 - beta1), m))
                v.copy_(torch.where(keep, (v * beta2).addcmul_(p.grad, p.grad,
                                                               value=1 - beta2), v))
            denom = (v.sqrt() / bias2_sqrt.view(shape)).add_(self.eps)
            # addcdiv_(m, denom, value=-step_size) computes p + (value * m) / denom
            step = (-step_size.view(shape) * m) / denom
            if everyone:
                p.add_(step)
            else:
                p.copy_(torch.where(keep, p + step, p))

    def set_lr(self, lr: float) -> None:
        """The learning rate of the following steps, one for every agent (``anneal_lr``)."""
        self.lr = lr

    def agent_state(self, i: int, module_params: list[torch.Tensor],
                    layout: list[tuple[int, str]]) -> dict:
        """Agent i's optimiser state as the ``state_dict()`` of a ``torch.optim.Adam`` over
        its module's parameters (``layout``: where each lives in the stacks): the format of
        every checkpoint, whatever K trained it."""
        state = torch.optim.Adam(module_params, lr=self.lr, betas=self.betas,
                                 eps=self.eps).state_dict()
        if self.steps[i]:  # torch keeps no state for a parameter that never stepped
            state["state"] = {
                index: {"step": torch.tensor(float(self.steps[i])),
                        "exp_avg": to_module(self.exp_avg[j][i], kind),
                        "exp_avg_sq": to_module(self.exp_avg_sq[j][i], kind)}
                for index, (j, kind) in enumerate(layout)}
        return state

    @torch.no_grad()
    def load_agent_state(self, i: int, state: dict, layout: list[tuple[int, str]]) -> None:
        """Agent i's moments and step count from ``agent_state``'s format;
        ``ValueError`` if it does not fit the stacks."""
        try:
            per_param = state["state"]
            if not per_param:
                self.steps[i] = 0
                for j in range(len(self.params)):
                    self.exp_avg[j][i].zero_()
                    self.exp_avg_sq[j][i].zero_()
                return
            steps = {float(per_param[index]["step"]) for index in range(len(layout))}
            if len(steps) != 1:
                raise ValueError(f"the parameters' step counts differ: {sorted(steps)}")
            for index, (j, kind) in enumerate(layout):
                self.exp_avg[j][i].copy_(from_module(per_param[index]["exp_avg"], kind))
                self.exp_avg_sq[j][i].copy_(from_module(per_param[index]["exp_avg_sq"], kind))
            self.steps[i] = int(steps.pop())
        except (KeyError, TypeError, RuntimeError, IndexError) as exc:
            raise ValueError(f"optimiser state does not fit the networks: "
                             f"{exc!r}") from exc


def stack(tensors: list[torch.Tensor]) -> torch.Tensor:
    """``torch.stack``, a view for one tensor."""
    return tensors[0][None] if len(tensors) == 1 else torch.stack(tensors)


def to_module(x: torch.Tensor, kind: str) -> torch.Tensor:
    """One agent's slice of a stacked tensor in its module's layout (``kind`` as
    ``StackedMLP.slots`` gives it)."""
    if kind == "weight_t":
        return x.T.clone()
    return (x[0] if kind == "bias" else x).clone()


def from_module(y: torch.Tensor, kind: str) -> torch.Tensor:
    """``to_module``'s inverse."""
    if kind == "weight_t":
        return y.T
    return y[None] if kind == "bias" else y


def agent_major(x: np.ndarray) -> np.ndarray:
    """(T, K, E, ...) to (K, T * E, ...): agent i's steps in time-major order."""
    x = np.moveaxis(x, 1, 0)
    return x.reshape(x.shape[0], -1, *x.shape[3:])
