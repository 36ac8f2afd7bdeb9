"""The world of a scenario as a multi-agent environment, each robot an agent, over the
world and agent cores of the ``nodswarm`` binary (the lab's ``env``; nothing is
reimplemented here).

- :func:`parallel_env`: a PettingZoo ``ParallelEnv``. Agents are ``"robot_0"``,
  ``"robot_1"``, ...; each observes what its agent process receives over the bus.
- :class:`VecEnv`: ``num_envs`` independent worlds stepped in one call in Rust, on every
  core with the GIL released, NumPy arrays shaped ``(num_envs, n_robots, ...)``, with
  Gymnasium's ``NEXT_STEP`` autoreset.

One robot's observation is a ``Box`` of :data:`OBSERVATION_NAMES` (float64):

============== ===================================================== ======================================
name           value                                                 bounds
============== ===================================================== ======================================
``x_m, y_m``   the measured position, m                              the arena
``patch``      the patch it is in: 0 none, 1 or 2                    [0, 2]
``picked``     pieces it picked up in the last step                  [0, pieces placed in the run]
``picked_total`` pieces it picked up since it joined                 [0, pieces placed in the run]
``u_signal``   the attention the environment signals, 0 if none      [0, largest u of the signals]
``q``          its efficiency as its agent core computes it          [0, (pieces + q0) / eps]
``t_s``        the tick's simulated time, s                          [0, duration]
============== ===================================================== ======================================

Under ``control="velocity"`` an action is ``[vx, vy]`` in m/s, a ``Box`` within the
robot's speed limit; the world clips it to the disc of that radius and, if the scenario
enables it, passes it through the safety filter, exactly as an agent's command. Under
``control="patch"`` an action is the patch to work in, ``Discrete(2, start=1)``: the
robot moves with NOD's committed motion toward waypoints drawn in that patch.

The reward is the pieces the robot picked up in the step. Every robot is truncated at
the scenario's duration; a robot killed by the episode's kill (``options={"kill_share":
0.25}`` at reset, removed at ``kill_at_s``) is terminated. When the scenario's lossy links
drop a robot's observation, its ``info["observed"]`` is False, its observation is the last
one it received, and its action is ignored (its process would send no command).
"""

from __future__ import annotations

import functools
from typing import Any, Dict, Optional, Tuple, Union

try:
    import gymnasium
    import numpy as np
    from gymnasium import spaces
    from pettingzoo import ParallelEnv
except ImportError as e:  # pragma: no cover - the message is the point
    raise ImportError(
        f"nodswarm.env needs numpy, gymnasium and pettingzoo ({e.name} is missing): "
        "pip install numpy gymnasium pettingzoo"
    ) from e

from ._core import OBSERVATION_NAMES, Scenario
from ._core import Env as _Env
from ._core import VecEnv as _VecEnv

__all__ = ["OBSERVATION_NAMES", "NodswarmParallelEnv", "VecEnv", "parallel_env"]

ScenarioLike = Union[Scenario, str, Dict[str, Any], None]


def _scenario_of(scenario: ScenarioLike) -> Scenario:
    """A :class:`Scenario` from one, a path to a scenario file, a dict, or None (the
    default)."""
    if scenario is None:
        return Scenario.default()
    if isinstance(scenario, Scenario):
        return scenario
    if isinstance(scenario, dict):
        return Scenario.from_dict(scenario)
    return Scenario.load(scenario)


def _box(space: Dict[str, Any]) -> spaces.Box:
    low = np.asarray(space["low"], dtype=np.float64)
    high = np.asarray(space["high"], dtype=np.float64)
    return spaces.Box(low=low, high=high, dtype=np.float64)


def _action_space(space: Dict[str, Any]) -> spaces.Space:
    if space["kind"] == "discrete":
        choices = [int(c) for c in space["choices"]]
        return spaces.Discrete(len(choices), start=choices[0])
    return _box(space)


def _agent_name(robot: int) -> str:
    return f"robot_{robot}"


def parallel_env(
    scenario: ScenarioLike = None,
    control: str = "velocity",
    kill_at_s: Optional[float] = None,
    render_mode: Optional[str] = None,
) -> "NodswarmParallelEnv":
    """The world of ``scenario`` (a :class:`Scenario`, a scenario file's path, a dict,
    or None for the default) as a PettingZoo ``ParallelEnv``, each robot an agent.

    ``control`` is ``"velocity"`` (an action is the robot's planar velocity) or
    ``"patch"`` (it chooses the patch, NOD's committed motion drives it). Kills asked
    for at reset (``options={"kill_share": s}``) happen at ``kill_at_s`` (half the
    duration without it). A bad value raises ``ValueError`` naming it.
    """
    return NodswarmParallelEnv(_scenario_of(scenario), control, kill_at_s, render_mode)


class NodswarmParallelEnv(ParallelEnv):
    """A nodswarm world as a PettingZoo ``ParallelEnv`` (see :func:`parallel_env`).

    ``infos[agent]`` holds ``observed`` (whether the robot received its observation this
    tick) and ``tick``. :meth:`state` is the world's true positions, and
    :attr:`unwrapped_core` the Rust environment (``nodswarm._core.Env``).
    """

    metadata = {"name": "nodswarm_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(
        self,
        scenario: Scenario,
        control: str = "velocity",
        kill_at_s: Optional[float] = None,
        render_mode: Optional[str] = None,
    ):
        if render_mode is not None:
            raise ValueError(
                f"render_mode {render_mode!r}: this environment does not render "
                "(watch a run with `nodswarm view`, or plot its positions from state())"
            )
        self.render_mode = render_mode
        self.unwrapped_core = _Env(scenario, control, kill_at_s)
        self.control = control
        self.possible_agents = [_agent_name(i) for i in range(self.unwrapped_core.n_robots)]
        self.agents = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._dim = 2 if control == "velocity" else 1
        self._actions = np.zeros((len(self.possible_agents), self._dim))

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent: str) -> spaces.Box:
        """The ``Box`` of every robot's observation (the same object on every call)."""
        self._index_of(agent)
        return _box(self.unwrapped_core.observation_space())

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent: str) -> spaces.Space:
        """Robot ``agent``'s action space (the same object on every call)."""
        return _action_space(self.unwrapped_core.action_space(self._index_of(agent)))

    def _index_of(self, agent: str) -> int:
        try:
            return self._index[agent]
        except KeyError:
            raise KeyError(f"no agent {agent!r}: the agents are robot_0 .. robot_{len(self._index) - 1}") from None

    def reset(
        self, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None
    ) -> Tuple[Dict[str, np.ndarray], Dict[str, Dict[str, Any]]]:
        """Starts an episode with ``seed`` (without one: the scenario's at the first
        reset, then one more than the last), killing ``options["kill_share"]`` of the
        robots if given. Returns the observations and infos of every agent."""
        kill_share = (options or {}).get("kill_share")
        obs, observed = self.unwrapped_core.reset(seed, kill_share)
        if self._dim == 2:
            self._actions[:] = 0.0
        else:
            # Before its first choice, a robot works in the nearer patch (patch 1 lies at
            # x > 0, patch 2 at x < 0).
            self._actions[:, 0] = np.where(obs[:, 0] >= 0.0, 1.0, 2.0)
        self.agents = list(self.possible_agents)
        tick = self.unwrapped_core.tick
        observations = {a: obs[i] for i, a in enumerate(self.agents)}
        infos = {a: {"observed": bool(observed[i]), "tick": tick} for i, a in enumerate(self.agents)}
        return observations, infos

    def step(self, actions: Dict[str, Any]):
        """Applies each live agent's action (a missing one is a zero velocity, or its
        last patch choice: before any, the nearer patch) and steps the world one tick. Returns observations, rewards,
        terminations, truncations and infos of the agents live before the step; those
        terminated or truncated leave :attr:`agents`."""
        if not self.agents:
            raise RuntimeError("every agent is done: reset before stepping")
        self._fill_actions(actions)
        obs, observed, rewards, terminated, truncated = self.unwrapped_core.step(
            self._actions.reshape(-1) if self._dim == 1 else self._actions
        )
        tick = self.unwrapped_core.tick
        live = self.agents
        out = (
            {a: obs[self._index[a]] for a in live},
            {a: float(rewards[self._index[a]]) for a in live},
            {a: bool(terminated[self._index[a]]) for a in live},
            {a: bool(truncated[self._index[a]]) for a in live},
            {a: {"observed": bool(observed[self._index[a]]), "tick": tick} for a in live},
        )
        self.agents = [a for a in live if not (terminated[self._index[a]] or truncated[self._index[a]])]
        return out

    def _fill_actions(self, actions: Dict[str, Any]) -> None:
        if self._dim == 2:
            self._actions[:] = 0.0
        for agent, action in actions.items():
            i = self._index_of(agent)
            if self._dim == 1:
                value = np.asarray(action).reshape(-1)
                if value.size != 1:
                    raise ValueError(f"{agent}'s action {action!r}: one patch number, 1 or 2")
                self._actions[i, 0] = float(value[0])
            else:
                value = np.asarray(action, dtype=np.float64).reshape(-1)
                if value.size != 2:
                    raise ValueError(f"{agent}'s action {action!r}: two values, [vx, vy] in m/s")
                self._actions[i] = value

    def state(self) -> np.ndarray:
        """The world's true robot positions, ``(n_robots, 2)`` in m."""
        return self.unwrapped_core.positions()

    def render(self) -> None:
        """Nothing to render (``render_mode`` is always None)."""
        gymnasium.logger.warn("nodswarm's environment does not render; use state()")

    def close(self) -> None:
        """Nothing to release."""

    @property
    def max_num_agents(self) -> int:
        return len(self.possible_agents)


class VecEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` independent worlds of ``scenario`` stepped in one call in Rust (rayon
    on every core, the GIL released).

    Arrays: observations ``(num_envs, n_robots, 8)`` float64; actions ``(num_envs,
    n_robots, 2)`` (velocity) or ``(num_envs, n_robots)`` (patch); rewards, terminations
    and truncations ``(num_envs, n_robots)``, one per robot (not Gymnasium's one per
    world). Autoreset is ``NEXT_STEP`` (``metadata["autoreset_mode"]``): the step at which
    a world's episode ends (its duration, or every robot killed) returns that episode's
    last values; the next step resets that world instead, ignoring its actions, and
    returns its first observations with rewards 0 and ``infos["autoreset"]`` True for it.
    Episode ``e`` of world ``i`` has a seed hashed from the base seed, ``i`` and ``e``,
    so a run of the vector is a function of its base seed and its actions.
    ``infos`` holds ``observed`` ``(num_envs, n_robots)``, ``autoreset`` ``(num_envs,)``
    and ``episode`` ``(num_envs,)``.
    """

    metadata = {"autoreset_mode": gymnasium.vector.AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        scenario: ScenarioLike,
        num_envs: int,
        control: str = "velocity",
        kill_share: Optional[float] = None,
    ):
        scenario = _scenario_of(scenario)
        self.core = _VecEnv(scenario, num_envs, control, kill_share)
        self.num_envs = num_envs
        self.n_robots = self.core.n_robots
        self.control = control
        one = _Env(scenario, control)
        robot = _box(one.observation_space())
        self.single_observation_space = spaces.Box(
            low=np.broadcast_to(robot.low, (self.n_robots, robot.shape[0])),
            high=np.broadcast_to(robot.high, (self.n_robots, robot.shape[0])),
            dtype=np.float64,
        )
        self.single_action_space = self._robots_action_space(one)
        self.observation_space = gymnasium.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gymnasium.vector.utils.batch_space(self.single_action_space, num_envs)

    def _robots_action_space(self, one: _Env) -> spaces.Space:
        per_robot = [one.action_space(i) for i in range(self.n_robots)]
        if per_robot[0]["kind"] == "discrete":
            start = int(per_robot[0]["choices"][0])
            return spaces.MultiDiscrete([len(r["choices"]) for r in per_robot], start=[start] * self.n_robots)
        return spaces.Box(
            low=np.array([r["low"] for r in per_robot]),
            high=np.array([r["high"] for r in per_robot]),
            dtype=np.float64,
        )

    def reset(self, *, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None):
        """Every world to its first episode of base ``seed`` (the last one without)."""
        if options:
            raise ValueError(f"options {sorted(options)}: a VecEnv takes none (its kill share is set at construction)")
        obs, observed, _, _, _, autoreset = self.core.reset(seed)
        return obs, self._infos(observed, autoreset)

    def step(self, actions):
        """Steps every world on its slice of ``actions``; see the class."""
        a = np.asarray(actions, dtype=np.float64)
        obs, observed, rewards, terminated, truncated, autoreset = self.core.step(a)
        return obs, rewards, terminated, truncated, self._infos(observed, autoreset)

    def _infos(self, observed, autoreset) -> Dict[str, Any]:
        return {"observed": observed, "autoreset": autoreset, "episode": self.core.episodes()}

    def close_extras(self, **kwargs: Any) -> None:
        """Nothing to release."""
