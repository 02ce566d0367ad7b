"""resdock: the KUKA KR210 large-component docking task as Gymnasium environments.

The physics, the MDP and the vector env are Rust (``resdock._resdock``); the classes here are
thin Gymnasium subclasses over them:

- :class:`DockingEnv` (``gymnasium.make("resdock/KR210Docking-v0")``): one env, a
  ``gymnasium.Env``.
- :class:`DockingVectorEnv` (``gymnasium.make_vec("resdock/KR210Docking-v0", num_envs=64)``):
  N envs stepped in parallel with the GIL released, same-step autoreset by default.
- :func:`load_policy`: a trained policy of a ``resdock`` run directory (``"dp"``, ``"resi"``,
  ``"c-resi"``, ``"scratch"``), batched ``act(obs, done) -> actions``.

The task config is the embedded default, a task TOML file (``config="my.toml"``, the layout of
``assets/tasks/docking.toml``), keyword arguments with one table per section
(``episode={"time_limit": 50}``) or a run directory's task (``run_dir=...``); unknown keys raise
``ValueError`` with the CLI's message.
"""

from gymnasium.envs.registration import register, registry

from resdock._resdock import ACTION_DIM, DEFAULT_TASK_TOML, INFO_KEYS, OBS_DIM
from resdock.envs import DockingEnv, DockingVectorEnv
from resdock.policy import Policy, load_policy

ENV_ID = "resdock/KR210Docking-v0"

if ENV_ID not in registry:
    register(
        id=ENV_ID,
        entry_point="resdock.envs:DockingEnv",
        vector_entry_point="resdock.envs:DockingVectorEnv",
    )

__all__ = [
    "ACTION_DIM",
    "DEFAULT_TASK_TOML",
    "ENV_ID",
    "INFO_KEYS",
    "OBS_DIM",
    "DockingEnv",
    "DockingVectorEnv",
    "Policy",
    "load_policy",
]
