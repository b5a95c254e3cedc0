"""Simulated Franka tasks (MuJoCo, gymnasium API), their OOD variants and scripted demonstrators.

``make_env(task, variant)`` builds an env; ``TASKS`` and ``VARIANTS`` list what exists::

    from flora.sim import make_env, make_policy
    env = make_env("box_open", "view1")
    policy = make_policy("scripted", env, seed=0)
    obs, info = env.reset(seed=0)
    while True:
        obs, reward, terminated, truncated, info = env.step(policy.act(obs, info))
        if terminated or truncated:
            break

Rendering needs an OpenGL back end; headless machines set ``MUJOCO_GL=egl`` before mujoco is
imported (the env does not set it, so a caller's choice always wins).
"""

from __future__ import annotations

from flora.sim.box_open import BoxOpen
from flora.sim.bulb_unscrew import BulbUnscrew
from flora.sim.env import FrankaTaskEnv, SimConfig
from flora.sim.peg_insert import PegInsert
from flora.sim.scripted import RandomPolicy, ScriptedPolicy, make_policy, rollout
from flora.sim.task import Task
from flora.sim.variants import VARIANTS, Variant, get_variant

TASKS: dict[str, type[Task]] = {cls.name: cls for cls in (BoxOpen, PegInsert, BulbUnscrew)}


def get_task(name: str) -> type[Task]:
    """The task class called ``name``; a ValueError lists the known names otherwise."""
    try:
        return TASKS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown task {name!r}; known tasks: {', '.join(TASKS)}") from None


def episode_time_limit(task: str, default: int = 100) -> int:
    """The sim task's time limit in control steps (box_open 100, peg_insert 150, bulb_unscrew 300);
    ``default`` for a name that is not a sim task (a real robot's task is whatever its config says)."""
    return TASKS[task].max_episode_steps if task in TASKS else default


def make_env(
    task: str, variant: str = "default", image_size: int | tuple[int, int] = 224, config: SimConfig | None = None
) -> FrankaTaskEnv:
    """An env for ``task`` in ``variant``; ``image_size`` is a side or ``(height, width)``."""
    task_cls = get_task(task)
    get_variant(variant)  # fail on a bad name before compiling anything
    return FrankaTaskEnv(task_cls, variant, image_size, config)


__all__ = [
    "TASKS",
    "VARIANTS",
    "FrankaTaskEnv",
    "RandomPolicy",
    "ScriptedPolicy",
    "SimConfig",
    "Task",
    "Variant",
    "get_task",
    "get_variant",
    "make_env",
    "make_policy",
    "rollout",
]
