"""Figure of a planned trajectory over an ESDF slice (for ``docs/planner.md``).

``python -m jitgym.planning.figures [--out docs/img/planner_esdf.png]`` writes the
figure; :func:`plot_planner_esdf` does the same from Python and returns the replan result.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from jitgym.planning.esdf import LocalMap, LocalMapConfig
from jitgym.planning.kinodynamic_search import KinodynamicSearchConfig
from jitgym.planning.synthetic_scenes import Box, Pillar, SyntheticScene, demo_scene
from jitgym.planning.trajectory import ReplanConfig, ReplanResult, replan

DEFAULT_OUTPUT = Path("docs/img/planner_esdf.png")


def plot_planner_esdf(
    output_path: str | Path = DEFAULT_OUTPUT,
    scene: SyntheticScene | None = None,
    map_center_m: tuple[float, float, float] | None = (0.0, 0.0, 1.5),
    map_config: LocalMapConfig | None = None,
    replan_config: ReplanConfig | None = None,
) -> ReplanResult:
    """Plan once in a scene and plot the result over the distance field at the start height.

    Left: the signed distance at the start's height (colour, m; the static ESDF plus the moving
    obstacles with their safety margin, as the planner queries it), obstacle outlines from the
    true geometry, the kinodynamic search path, the B-spline control points and the optimised
    trajectory coloured by speed (projected onto the slice). Right: speed, acceleration, height
    and true clearance over time against the limits.

    Args:
        output_path: PNG to write (parent folders are created).
        scene: scene to plan in (default:
            :func:`~jitgym.planning.synthetic_scenes.demo_scene`).
        map_center_m: centre of the map window, m (None: the start).
        map_config: map settings (defaults when None).
        replan_config: planner settings (None: the defaults without the search's wall-clock
            budget, so that the drawing is deterministic).

    Returns:
        The replan result that was drawn.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Circle, Rectangle

    if replan_config is None:
        # No wall-clock budget, so the figure does not depend on the machine's load.
        replan_config = ReplanConfig(search=KinodynamicSearchConfig(time_budget_s=None))
    if scene is None:
        scene = demo_scene()
    center = scene.start_m if map_center_m is None else np.asarray(map_center_m, dtype=float)
    local_map = LocalMap.from_points(
        scene.points_m, center, map_config, dynamic_obstacles=scene.people
    )
    result = replan(
        local_map,
        scene.start_m,
        scene.start_velocity_mps,
        np.zeros(3),
        scene.goal_m,
        config=replan_config,
    )

    z_index = int(np.argmin(np.abs(local_map.cell_centers(2) - scene.start_m[2])))
    z_slice = float(local_map.cell_centers(2)[z_index])
    xs, ys = local_map.cell_centers(0), local_map.cell_centers(1)
    res = local_map.resolution_m
    extent = (xs[0] - res / 2, xs[-1] + res / 2, ys[0] - res / 2, ys[-1] + res / 2)
    grid_x, grid_y = np.meshgrid(xs, ys)  # rows y, columns x
    field = local_map.distance(
        np.stack([grid_x.ravel(), grid_y.ravel(), np.full(grid_x.size, z_slice)], axis=1)
    ).reshape(grid_x.shape)

    figure, (ax_map, ax_profile) = plt.subplots(
        1, 2, figsize=(13, 6), gridspec_kw={"width_ratios": [1.25, 1]}
    )
    image = ax_map.imshow(
        field,
        origin="lower",
        extent=extent,
        cmap="RdYlBu",
        vmin=-0.5,
        vmax=2.5,
        interpolation="nearest",
    )
    figure.colorbar(image, ax=ax_map, shrink=0.85, label="signed distance d (m)")
    ax_map.contour(xs, ys, field, levels=[0.0], colors="k", linewidths=1.0)
    ax_map.contour(
        xs,
        ys,
        field,
        levels=[replan_config.search.clearance_m],
        colors="k",
        linewidths=0.6,
        linestyles="--",
    )
    for obstacle in scene.obstacles:
        if isinstance(obstacle, Pillar) and obstacle.height_m >= z_slice:
            ax_map.add_patch(
                Circle(obstacle.center_xy_m, obstacle.radius_m, fill=False, ec="0.3", lw=0.8)
            )
        elif isinstance(obstacle, Box) and obstacle.upper_m[2] >= z_slice:
            lower, upper = obstacle.lower_m, obstacle.upper_m
            ax_map.add_patch(
                Rectangle(
                    lower[:2],
                    upper[0] - lower[0],
                    upper[1] - lower[1],
                    fill=False,
                    ec="0.3",
                    lw=0.8,
                )
            )
    for person in scene.people:
        ax_map.add_patch(
            Circle(
                person.position_m[:2],
                person.radius_m,
                fc="0.4",
                ec="k",
                lw=0.8,
                label="person (moving obstacle)",
            )
        )
    if result.search is not None and result.search.has_path:
        path = result.search.positions_m
        ax_map.plot(path[:, 0], path[:, 1], "--", color="0.15", lw=1.2, label="kinodynamic A* path")
    if result.trajectory is not None:
        spline = result.trajectory.spline
        control = spline.control_points_m
        ax_map.plot(
            control[:, 0],
            control[:, 1],
            "o",
            ms=3.5,
            mfc="white",
            mec="k",
            mew=0.7,
            label="optimised control points",
        )
        times = spline.sample_times(16)
        positions = spline.position(times)
        speed = np.linalg.norm(spline.velocity(times), axis=1)
        segments = np.stack([positions[:-1, :2], positions[1:, :2]], axis=1)
        lines = LineCollection(segments, cmap="viridis", linewidths=2.5)
        lines.set_array(speed[:-1])
        ax_map.add_collection(lines)
        figure.colorbar(lines, ax=ax_map, shrink=0.85, pad=0.01, label="speed (m/s)")
        limits = replan_config.limits
        ax_profile.plot(times, speed, label="speed ‖v‖")
        ax_profile.plot(
            times,
            np.max(np.abs(spline.velocity(times)), axis=1),
            lw=0.8,
            label="max |v_i| (per axis)",
        )
        acceleration = spline.acceleration(times)
        ax_profile.plot(times, np.linalg.norm(acceleration, axis=1), label="‖a‖")
        ax_profile.plot(
            times, np.max(np.abs(acceleration), axis=1), lw=0.8, label="max |a_i| (per axis)"
        )
        ax_profile.axhline(
            limits.max_velocity_mps,
            color="C0",
            ls=":",
            lw=1,
            label=f"v limit {limits.max_velocity_mps:g} m/s ({limits.metric})",
        )
        ax_profile.axhline(
            limits.max_acceleration_mps2,
            color="C2",
            ls=":",
            lw=1,
            label=f"a limit {limits.max_acceleration_mps2:g} m/s² ({limits.metric})",
        )
        ax_profile.plot(times, positions[:, 2], "k--", lw=1, label="height z (m)")
        clearance = scene.signed_distance(positions)
        ax_profile.plot(times, clearance, color="C3", label="true clearance (m)")
        ax_profile.axhline(
            replan_config.optimizer.clearance_m,
            color="C3",
            ls=":",
            lw=1,
            label=f"d0 = {replan_config.optimizer.clearance_m:g} m",
        )
        ax_profile.set_xlabel("time (s)")
        ax_profile.set_ylabel("m/s, m/s², m")
        ax_profile.set_ylim(top=max(3.4, float(np.max(positions[:, 2])) + 0.6))
        ax_profile.set_ylim(bottom=0)
        ax_profile.legend(fontsize=8, loc="upper right")
        ax_profile.grid(alpha=0.3)
    ax_map.plot(*scene.start_m[:2], "s", color="k", ms=7, label="start")
    ax_map.plot(*result.goal_m[:2], "*", color="gold", mec="k", ms=14, label="goal")
    ax_map.set_xlim(extent[0], extent[1])
    ax_map.set_ylim(extent[2], extent[3])
    ax_map.set_aspect("equal")
    ax_map.set_xlabel("x east (m)")
    ax_map.set_ylabel("y north (m)")
    ax_map.legend(fontsize=8, loc="lower left")
    t = result.timings
    ax_map.set_title(
        f"distance at z = {z_slice:.2f} m (start height); {result.status.value}, search "
        f"{result.search.status.value if result.search else '-'}\n"
        f"search {t.search_ms:.0f} ms + fit/optimise/reallocate "
        f"{t.fit_ms + t.optimize_ms + t.reallocate_ms:.0f} ms",
        fontsize=10,
    )
    ax_profile.set_title("trajectory profile against the limits", fontsize=10)
    figure.tight_layout()
    output = Path(output_path)
    output.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(output, dpi=110)
    plt.close(figure)
    return result


def main(argv: list[str] | None = None) -> None:
    """Command-line entry: write the figure."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUTPUT, help="PNG to write")
    args = parser.parse_args(argv)
    plot_planner_esdf(args.out)


if __name__ == "__main__":
    main()
