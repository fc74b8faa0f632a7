"""Scale-out on Ray: the project's independent tasks (follow-benchmark episodes, synthetic
data-set sequences, recorded perception episodes) as Ray tasks, and hyperparameter sweeps of
``train_rl.py`` with Ray Tune (``docs/scaling.md``).

Ray is an optional extra (``pip install -e .[ray]``); nothing here imports it before a
``ray`` backend is asked for, and without it that request raises
:class:`~jitgym.errors.JitGymUserError` naming the install command.
"""

from jitgym.scaling.ray_tasks import (
    BACKENDS,
    add_backend_options,
    check_backend,
    import_ray,
    ray_connection,
    run_folder_tasks,
    run_tasks,
    single_threaded_children,
)

__all__ = [
    "BACKENDS",
    "add_backend_options",
    "check_backend",
    "import_ray",
    "ray_connection",
    "run_folder_tasks",
    "run_tasks",
    "single_threaded_children",
]
