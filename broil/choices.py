"""The names the command line and the configs offer, in a module that imports nothing heavy.

A command's parser is built from these (its choices and defaults), so ``broil CMD --help``
and every argument error need none of scipy, gymnasium, MuJoCo, torch or cvxpy. Each name
has its home here; the modules that build what a name stands for key their tables by it
(``broil.envs.tabular.TABULAR_ENVS``, ``broil.envs.direct_mujoco.BATCHES``,
``broil.envs.continuous.MODELS``).
"""

#: the tabular environments of ``broil.envs.make_tabular`` (``broil lp``, ``frontier``)
TABULAR_ENV_NAMES = ("lava", "gridworld", "pointbot-grid")
#: the names ``broil.envs.mdp_and_posterior`` takes: the registered environments and a
#: random MDP (``broil validate``)
MDP_NAMES = ("lava", "gridworld", "pointbot-grid", "random-mdp")
#: the continuous tasks with an exact reference (``broil.envs.continuous.MODELS``)
CONTINUOUS_ENVS = ("PointBot-v0", "PointBotTwoObstacles-v0", "CartPole-v1")
#: the MuJoCo tasks ``pg``'s ``direct-mujoco`` backend steps without gymnasium's wrappers
DIRECT_MUJOCO_ENVS = ("HalfCheetah-v5", "Ant-v5")
#: B-REX's PointBot features (Figure 6's demonstrations): time in and out of the obstacle
BREX_POINTBOT_FEATURES = ("inside_obstacle", "outside_obstacle")
#: epsilon-greedy noise levels of noise-injected demonstrations (noisier = ranked worse)
NOISE_LEVELS = (1.0, 0.75, 0.5, 0.25, 0.02)
#: lam values of an exact frontier (``lp.frontier``): 0 to 1 in steps of 0.05
DEFAULT_LAMS = tuple(round(i / 20, 4) for i in range(21))
#: a dense frontier's lam values: 0 to 1 in steps of 0.01
DENSE_LAMS = tuple(round(i / 100, 4) for i in range(101))
