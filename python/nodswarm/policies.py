"""NOD and the baselines as policies of :func:`nodswarm.env.parallel_env`: each is a
robot's own agent core (the code an agent process runs), fed the observation the
environment returned and answering with the action, so that a learned policy can be
compared with them in the same environment.

>>> from nodswarm import env, policies
>>> e = env.parallel_env()
>>> obs, infos = e.reset(seed=3)
>>> agents = policies.for_env(e, "nod")
>>> actions = policies.act(agents, obs, infos)

An agent core keeps state (its opinion z, its efficiency q), so it must see every
observation its robot receives, once, in order: call it once per step with the
observations the step returned, only for the agents whose ``infos[agent]["observed"]``
is True (:func:`act` does this), and build the policies anew after every reset.

Under ``control="velocity"`` a policy's action is the velocity its agent core commands.
Under ``control="patch"`` it is the patch its opinion favours (z > 0: patch 1, z < 0:
patch 2; the last choice while z = 0).
"""

from __future__ import annotations

from typing import Any, Dict, Optional, Union

import numpy as np

NAMES = ("nod", "threshold", "response-threshold", "fixed", "random")
"""The policies, by the names the scenario's ``model.policy`` takes."""

Action = Union[np.ndarray, int]


class AgentPolicy:
    """One robot's agent core as a callable from its observation to its action."""

    def __init__(self, core: Any, control: str, first_patch: int):
        self._core = core
        self.control = control
        self._patch = first_patch

    def __call__(self, observation: np.ndarray) -> Action:
        """The action for ``observation``, which must be the one the robot received this
        step (the core steps on it)."""
        vx, vy = self._core.act(np.asarray(observation, dtype=np.float64))
        if self.control == "velocity":
            return np.array([vx, vy])
        z = self._core.z
        if z > 0.0:
            self._patch = 1
        elif z < 0.0:
            self._patch = 2
        return self._patch

    @property
    def z(self) -> float:
        """The agent core's opinion now (for a baseline, the sign of its commitment)."""
        return self._core.z


def for_env(env: Any, policy: Optional[str] = None) -> Dict[str, AgentPolicy]:
    """One policy per agent of ``env`` (a :func:`nodswarm.env.parallel_env`) for its
    current episode: ``policy`` by name (one of :data:`NAMES`), or each robot's own in
    the scenario without one. Call after ``reset``."""
    core = env.unwrapped_core
    x = core.positions()[:, 0]
    return {
        agent: AgentPolicy(core.policy_agent(i, policy), env.control, 1 if x[i] >= 0.0 else 2)
        for i, agent in enumerate(env.possible_agents)
    }


def act(
    policies: Dict[str, AgentPolicy],
    observations: Dict[str, np.ndarray],
    infos: Dict[str, Dict[str, Any]],
) -> Dict[str, Action]:
    """The actions of the agents that received an observation this step
    (``infos[agent]["observed"]``); the others send none, as their processes would not."""
    return {
        agent: policies[agent](obs)
        for agent, obs in observations.items()
        if infos.get(agent, {}).get("observed", True)
    }
