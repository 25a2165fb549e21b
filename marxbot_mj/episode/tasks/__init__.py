"""The tasks, one file each, registered by name: `get(name)`, `names()`, `register(task)`.

A new task is a file here with a `Task` subclass (its goal sampler and check) and one
`register(...)` call, imported below; a test may register one from its own module.
"""

from marxbot_mj.episode.tasks import fixed_goal, ring_goal  # noqa: F401  (they register)
from marxbot_mj.episode.tasks.base import (
    Task,
    by_gym_id,
    get,
    goal_bound,
    names,
    register,
    unregister,
)

__all__ = ["Task", "by_gym_id", "get", "goal_bound", "names", "register", "unregister"]
