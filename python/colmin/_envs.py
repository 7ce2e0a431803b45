"""The PettingZoo, Gymnasium and vector environments over ``colmin.Episode`` and
``colmin.VectorEnv`` (see docs/python.md for the spaces, rewards and ends)."""

from __future__ import annotations

import json
from typing import Any, Dict, List, Optional, Sequence, Union

import gymnasium
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from ._colmin import EGO_SIZE, OBJECT_SIZE, Episode, VectorEnv

#: The ego row's fields, in order.
EGO_FIELDS = (
    "x_m",
    "y_m",
    "cos_heading",
    "sin_heading",
    "speed_mps",
    "length_m",
    "width_m",
    "route_progress",
    "route_left_m",
    "time_left_s",
)
#: An object row's fields, in order (kinds one-hot).
OBJECT_FIELDS = (
    "present",
    "forward_m",
    "left_m",
    "cos_rel_heading",
    "sin_rel_heading",
    "speed_mps",
    "length_m",
    "width_m",
    "is_cav",
    "is_vehicle",
    "is_pedestrian",
    "is_cyclist",
    "is_static",
)
#: The intent actions, by code.
INTENTS = ("STOP", "SLOWER", "KEEP", "FASTER")

assert len(EGO_FIELDS) == EGO_SIZE and len(OBJECT_FIELDS) == OBJECT_SIZE

#: The leaderboard's figures put in the final ``infos`` of every agent.
FIGURES = (
    "ds",
    "rc",
    "is",
    "success",
    "collisions",
    "negotiations",
    "conflict_steps",
    "emergency_brakes",
    "sim_time_s",
)

ModelsArg = Union[None, str, Dict[str, Any]]


def _models_json(models: ModelsArg) -> Optional[str]:
    """The ``models=`` argument as the extension takes it (JSON text)."""
    if models is None:
        return None
    if isinstance(models, (str, dict)):
        return json.dumps(models)
    raise TypeError("models: expected None, a model name (\"builtin:random\", \"local:PATH.gguf\") or a dict")


def _config_arg(config: Any) -> Optional[str]:
    if config is None:
        return None
    return str(config)


def observation_space(max_objects: int) -> spaces.Dict:
    """One agent's observation space: its ``ego`` row and ``max_objects`` object rows."""
    return spaces.Dict(
        {
            "ego": spaces.Box(-np.inf, np.inf, (EGO_SIZE,), np.float32),
            "objects": spaces.Box(-np.inf, np.inf, (max_objects, OBJECT_SIZE), np.float32),
        }
    )


def action_space(action_type: str) -> spaces.Space:
    """One agent's action space: an intent (``Discrete(4)``) or ``[accel, steer]`` in -1..1."""
    if action_type == "intent":
        return spaces.Discrete(4)
    return spaces.Box(-1.0, 1.0, (2,), np.float32)


def _final_infos(result: Dict[str, Any], cav: str) -> Dict[str, Any]:
    info = {k: result[k] for k in FIGURES if k in result}
    for c in result.get("cavs", []):
        if c.get("name") == cav:
            info["route_completion"] = c.get("route_completion")
            info["status"] = c.get("status")
    return info


def _render_mode(render_mode: Optional[str]) -> Optional[str]:
    if render_mode not in (None, "rgb_array"):
        raise ValueError(f"render_mode {render_mode!r}: expected None or 'rgb_array'")
    return render_mode


def _agents_arg(agents: Union[str, Sequence[str]]) -> Union[str, List[str]]:
    """``"all"`` as it is, any other sequence of names as a list."""
    return agents if isinstance(agents, str) else list(agents)


def _render(env) -> Optional[np.ndarray]:
    """The picture of ``env``'s world now (an RGB array), or None with a warning without a
    render mode."""
    if env.render_mode is None:
        gymnasium.logger.warn("render() without render_mode: create the environment with render_mode='rgb_array'")
        return None
    return env._episode.render(env.render_width)


class ColminParallelEnv(ParallelEnv):
    """A PettingZoo ``ParallelEnv`` over one scenario: one agent per CAV it drives (every CAV
    by default), the others left to ``coordinator``. A step is one control period (0.2 s)."""

    metadata = {"name": "colmin_v0", "render_modes": ["rgb_array"], "render_fps": 5, "is_parallelizable": True}

    def __init__(
        self,
        scenario: str,
        traffic: str = "none",
        seed: int = 0,
        coordinator: str = "rule",
        agents: Union[str, Sequence[str]] = "all",
        action_type: str = "intent",
        max_objects: int = 16,
        config: Any = None,
        models: ModelsArg = None,
        render_mode: Optional[str] = None,
        render_width: int = 640,
    ):
        self.render_mode = _render_mode(render_mode)
        self.render_width = render_width
        self._episode = Episode(
            scenario,
            traffic=traffic,
            seed=seed,
            coordinator=coordinator,
            config=_config_arg(config),
            models=_models_json(models),
            agents=_agents_arg(agents),
            action_type=action_type,
            max_objects=max_objects,
            record=render_mode == "rgb_array",
        )
        self.possible_agents: List[str] = list(self._episode.agents)
        self.agents: List[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        obs_space = observation_space(max_objects)
        act_space = action_space(action_type)
        self.observation_spaces = {a: obs_space for a in self.possible_agents}
        self.action_spaces = {a: act_space for a in self.possible_agents}
        self._seed = seed
        self._rng: Optional[np.random.Generator] = None
        self.result: Optional[Dict[str, Any]] = None

    def observation_space(self, agent: str) -> spaces.Space:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self.action_spaces[agent]

    @property
    def episode(self) -> Episode:
        """The world underneath."""
        return self._episode

    def _observations(self, ego: np.ndarray, objects: np.ndarray, agents: Sequence[str]):
        return {a: {"ego": ego[self._index[a]], "objects": objects[self._index[a]]} for a in agents}

    def _next_seed(self, seed: Optional[int]) -> int:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
            return int(seed)
        if self._rng is None:
            self._rng = np.random.default_rng(self._seed)
            return int(self._seed)
        return int(self._rng.integers(0, 2**31 - 1))

    def reset(self, seed: Optional[int] = None, options: Optional[dict] = None):
        ego, objects = self._episode.reset(self._next_seed(seed))
        self.result = None
        self.agents = [a for a in self.possible_agents if self._episode.live(self._index[a])]
        return self._observations(ego, objects, self.agents), {a: {} for a in self.agents}

    def step(self, actions: Dict[str, Any]):
        unknown = [a for a in actions if a not in self._index]
        if unknown:
            raise ValueError(f"actions for unknown agents {unknown}: the agents are {self.possible_agents}")
        live = list(self.agents)
        if not live:
            raise ValueError("step: no agent drives any more; call reset()")
        missing = [a for a in live if a not in actions]
        if missing:
            raise ValueError(f"step: no action for {missing}")
        live_set = set(live)
        ordered = [actions[a] if a in live_set else None for a in self.possible_agents]
        ego, objects, rew, term, trunc = self._episode.step(ordered)
        rewards = {a: float(rew[self._index[a]]) for a in live}
        terminations = {a: bool(term[self._index[a]]) for a in live}
        truncations = {a: bool(trunc[self._index[a]]) for a in live}
        infos: Dict[str, Dict[str, Any]] = {a: {} for a in live}
        if self._episode.done:
            self.result = self._episode.result
            for a in live:
                infos[a] = _final_infos(self.result, a)
        self.agents = [a for a in live if not (terminations[a] or truncations[a])]
        return self._observations(ego, objects, live), rewards, terminations, truncations, infos

    def render(self):
        return _render(self)

    def close(self):
        pass


class ColminGymEnv(gymnasium.Env):
    """A Gymnasium ``Env`` driving one CAV (``agent``) of a scenario, the others left to
    ``coordinator``. A step is one control period (0.2 s)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(
        self,
        scenario: str,
        agent: str = "cav1",
        traffic: str = "none",
        seed: int = 0,
        coordinator: str = "rule",
        action_type: str = "intent",
        max_objects: int = 16,
        config: Any = None,
        models: ModelsArg = None,
        render_mode: Optional[str] = None,
        render_width: int = 640,
    ):
        self.render_mode = _render_mode(render_mode)
        self.render_width = render_width
        self.agent = agent
        self._episode = Episode(
            scenario,
            traffic=traffic,
            seed=seed,
            coordinator=coordinator,
            config=_config_arg(config),
            models=_models_json(models),
            agents=[agent],
            action_type=action_type,
            max_objects=max_objects,
            record=render_mode == "rgb_array",
        )
        self.observation_space = observation_space(max_objects)
        self.action_space = action_space(action_type)
        self._seed = seed
        self._first = True
        self.result: Optional[Dict[str, Any]] = None

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=seed)
        if seed is not None:
            episode_seed = int(seed)
        elif self._first:
            episode_seed = int(self._seed)
        else:
            episode_seed = int(self.np_random.integers(0, 2**31 - 1))
        self._first = False
        ego, objects = self._episode.reset(episode_seed)
        self.result = None
        return {"ego": ego[0], "objects": objects[0]}, {}

    def step(self, action):
        if self._episode.done or not self._episode.live(0):
            raise ValueError("step: the episode has ended; call reset()")
        ego, objects, rew, term, trunc = self._episode.step([action])
        info: Dict[str, Any] = {}
        if self._episode.done:
            self.result = self._episode.result
            info = _final_infos(self.result, self.agent)
        return {"ego": ego[0], "objects": objects[0]}, float(rew[0]), bool(term[0]), bool(trunc[0]), info

    def render(self):
        return _render(self)


class ColminVectorEnv:
    """Many worlds of one scenario stepped in one call on Rust threads (``colmin.VectorEnv``),
    with dict observations: ``{"ego": (num_envs, agents, EGO_SIZE), "objects": (num_envs,
    agents, max_objects, OBJECT_SIZE)}``. A world whose episode ends starts its next at once;
    ``step`` returns the ended episodes' results in ``infos["finished"]`` as ``(world, result)``."""

    def __init__(
        self,
        scenario: str,
        num_envs: int,
        traffic: str = "none",
        seed: int = 0,
        coordinator: str = "rule",
        agents: Union[str, Sequence[str]] = "all",
        action_type: str = "intent",
        max_objects: int = 16,
        config: Any = None,
        models: ModelsArg = None,
        threads: Optional[int] = None,
    ):
        self._vec = VectorEnv(
            scenario,
            num_envs,
            traffic=traffic,
            seed=seed,
            coordinator=coordinator,
            config=_config_arg(config),
            models=_models_json(models),
            agents=_agents_arg(agents),
            action_type=action_type,
            max_objects=max_objects,
            threads=threads,
        )
        self.num_envs = num_envs
        self.agents: List[str] = list(self._vec.agents)
        self.single_observation_space = observation_space(max_objects)
        self.single_action_space = action_space(action_type)

    @property
    def alive(self) -> np.ndarray:
        """Which agents of which worlds still drive, ``(num_envs, agents)``."""
        return self._vec.alive

    @property
    def threads(self) -> int:
        return self._vec.threads

    def reset(self, seed: Optional[int] = None):
        ego, objects = self._vec.reset(seed)
        return {"ego": ego, "objects": objects}, {}

    def step(self, actions):
        ego, objects, rewards, terminated, truncated, finished = self._vec.step(actions)
        return {"ego": ego, "objects": objects}, rewards, terminated, truncated, {"finished": finished}

    def close(self):
        pass


def parallel_env(scenario: str, **kwargs) -> ColminParallelEnv:
    """A PettingZoo ``ParallelEnv`` over ``scenario`` (see ``ColminParallelEnv``)."""
    return ColminParallelEnv(scenario, **kwargs)


def gym_env(scenario: str, **kwargs) -> ColminGymEnv:
    """A Gymnasium ``Env`` driving one CAV of ``scenario`` (see ``ColminGymEnv``)."""
    return ColminGymEnv(scenario, **kwargs)


def vector_env(scenario: str, num_envs: int, **kwargs) -> ColminVectorEnv:
    """``num_envs`` worlds of ``scenario`` stepped together on Rust threads (see ``ColminVectorEnv``)."""
    return ColminVectorEnv(scenario, num_envs, **kwargs)
