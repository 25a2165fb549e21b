"""The viewer's layout (a rerun blueprint): a top view of the world beside each run's plots."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import rerun.blueprint as rrb

from marxbot_mj.recording.log import Run
from marxbot_mj.world.stations import BOXES

_MIN_VIEW = 3.0  # m, smallest extent the top view shows


def _top_view(runs: Sequence[Run], compare: Sequence[Run] | None) -> rrb.Spatial3DView:
    """A 3-D view looking straight down, x to the right and y up (not mirrored)."""
    xy = [np.asarray(r["robot_pose"])[:, :2] for r in [*runs, *(compare or [])]]
    boxes = BOXES
    xy.append(np.column_stack([boxes[:, :2].ravel(), boxes[:, 2:].ravel()]))
    xy = np.concatenate(xy)
    lo, hi = xy.min(axis=0) - 0.3, xy.max(axis=0) + 0.3
    centre = (lo + hi) / 2
    # Straight down, with the camera's up along +y: x right, y up. (An up of +z with the eye
    # nudged off the vertical came out rotated by 180 degrees in the 0.41 viewer.) The height
    # fits the extent into the default field of view (about 50 degrees vertically) of a view
    # about 1.4 times wider than tall, tuned by screenshot.
    # At least 3 m across: closer, the 0.40 m tall station looks distorted by perspective.
    width, depth = hi - lo
    height = 1.1 * float(max(depth, width / 1.4, _MIN_VIEW))
    eye = rrb.EyeControls3D(
        kind=rrb.Eye3DKind.Orbital,
        position=[centre[0], centre[1], height],
        look_target=[centre[0], centre[1], 0.0],
        eye_up=[0.0, 1.0, 0.0],
    )
    return rrb.Spatial3DView(
        origin="/world",
        name="top view (x right, y up)",
        eye_controls=eye,
        line_grid=rrb.LineGrid3D(visible=True, spacing=0.5),
    )


def _plots(name: str) -> rrb.Vertical:
    """Wheel speeds, distance and heading error of one run; legends where the curves have
    settled (top right: speeds and errors go to zero at the goal)."""
    views = [
        ("wheels", "wheel speeds (m/s)"),
        ("position_error", "distance to goal (m)"),
        ("heading_error", "heading error (rad)"),
    ]
    return rrb.Vertical(
        *(
            rrb.TimeSeriesView(
                origin=f"/plots/{name}/{key}",
                name=f"{name}: {title}",
                plot_legend=rrb.PlotLegend(corner="RightTop"),
            )
            for key, title in views
        ),
        name=name,
    )


def blueprint(
    names: Sequence[str], runs: Sequence[Run], compare: Sequence[Run] | None
) -> rrb.Blueprint:
    """Top view on the left, the plots of each run on the right (tabs for several runs)."""
    plots = _plots(names[0]) if len(names) == 1 else rrb.Tabs(*(_plots(n) for n in names))
    return rrb.Blueprint(
        rrb.Horizontal(_top_view(runs, compare), plots, column_shares=[3, 2]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline="sim_time"),
    )
