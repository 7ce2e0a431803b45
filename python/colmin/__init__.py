"""colmin from Python: CoLMIN's world, the InterDrive suite and the negotiation.

- ``colmin.parallel_env(scenario, ...)``: a PettingZoo ``ParallelEnv``, one agent per CAV.
- ``colmin.gym_env(scenario, agent="cav1", ...)``: a Gymnasium ``Env`` driving one CAV.
- ``colmin.vector_env(scenario, num_envs, ...)``: many worlds stepped in one call on Rust
  threads, numpy arrays in and out.
- ``colmin.Episode``: one world, stepped decision point by decision point (what the
  environments wrap); ``Episode(...).run()`` runs an episode as ``colmin run`` does.
- ``colmin.negotiate(group, method=..., models=...)``: the negotiation of one conflict group,
  in-process, with the request and answer of ``colmin serve``.

The spaces, rewards and ends are documented in docs/python.md.
"""

from ._colmin import EGO_SIZE, OBJECT_SIZE, VERSION, Episode, VectorEnv, scenarios
from ._envs import (
    EGO_FIELDS,
    INTENTS,
    OBJECT_FIELDS,
    ColminGymEnv,
    ColminParallelEnv,
    ColminVectorEnv,
    gym_env,
    parallel_env,
    vector_env,
)
from ._negotiate import RequestError, negotiate

__version__ = VERSION

__all__ = [
    "EGO_FIELDS",
    "EGO_SIZE",
    "INTENTS",
    "OBJECT_FIELDS",
    "OBJECT_SIZE",
    "RequestError",
    "ColminGymEnv",
    "ColminParallelEnv",
    "ColminVectorEnv",
    "Episode",
    "VectorEnv",
    "gym_env",
    "negotiate",
    "parallel_env",
    "scenarios",
    "vector_env",
]
