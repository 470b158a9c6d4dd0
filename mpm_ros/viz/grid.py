"""The gallery's figure: a grid of labelled panels with the same view, scale and limits.

Headless by construction: a bare matplotlib ``Figure`` on the Agg canvas (no pyplot, no display,
no GPU); a 14-panel gallery takes about 1.5 s. Each panel is :data:`PANEL_WIDTH_PX` x
:data:`PANEL_HEIGHT_PX` pixels (the label in its top :data:`TITLE_PX`, plus
:data:`LABEL_LINE_PX` for each label line beyond two), so a gallery of
``rows x columns`` panels is exactly ``columns * PANEL_WIDTH_PX`` wide and
``rows * PANEL_HEIGHT_PX`` high; unused cells of the last row stay white. Under every robot:
the ground tile with a 0.2 m grid, the robot's shadow, the support polygon of the feet (green)
and the ground projection of the centre of mass (black dot).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
import math
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure
from matplotlib.patches import Polygon, Rectangle
import numpy as np

from mpm_ros.core.obstacles import Obstacle
from mpm_ros.core.problem import PostureProblem
from mpm_ros.core.types import FloatArray
from mpm_ros.viz.camera import Camera
from mpm_ros.viz.scene import Drawing, Scene

PANEL_WIDTH_PX = 320
PANEL_HEIGHT_PX = 400
DPI = 100
TITLE_PX = 44
# Each label line after the first two takes this much more of the panel's top.
LABEL_LINE_PX = 16
SUPPORT_RGBA = (0.20, 0.65, 0.25, 0.45)
OUTLINE_RGB = (0.08, 0.35, 0.12)
GROUND_RGB = (0.90, 0.90, 0.88)
REFERENCE_BACKGROUNDS = ((0.91, 0.95, 1.0), (1.0, 0.93, 0.91))
GROUND_EDGE_RGB = (0.72, 0.72, 0.70)
GRID_RGB = (0.80, 0.80, 0.78)
SHADOW_DARKNESS = 0.8
RULE_RGB = (0.75, 0.75, 0.75)
GROUND_HALF_SIDE_M = 0.55


def _ground_tile(problem: PostureProblem, obstacles: Sequence[Obstacle]) -> FloatArray:
    """The ground square's corners (world, z = 0) around the feet and the obstacles."""
    hull = np.asarray(problem.support_hull, dtype=float)
    centre = 0.5 * (hull.min(axis=0) + hull.max(axis=0))
    reach = GROUND_HALF_SIDE_M
    for obstacle in obstacles:
        offset = np.abs(np.asarray(obstacle.position[:2]) - centre).max()
        reach = max(reach, float(offset) + 0.15)
    reach = min(reach, 3.0)
    low, high = centre - reach, centre + reach
    return np.array([[low[0], low[1], 0.0], [high[0], low[1], 0.0], [high[0], high[1], 0.0],
                     [low[0], high[1], 0.0]])


def _limits(bounds: FloatArray, width_px: float,
            height_px: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """The x and y limits holding ``bounds`` with a margin, one metre the same on both axes."""
    span = bounds[2:] - bounds[:2]
    centre = 0.5 * (bounds[:2] + bounds[2:])
    metres_per_px = max(span[0] / width_px, span[1] / height_px) * 1.06
    half = 0.5 * metres_per_px * np.array([width_px, height_px])
    return ((float(centre[0] - half[0]), float(centre[0] + half[0])),
            (float(centre[1] - half[1]), float(centre[1] + half[1])))


@dataclass(frozen=True)
class _Stage:
    """What every panel shares: the limits, the ground tile and grid, the support polygon."""

    xlim: tuple[float, float]
    ylim: tuple[float, float]
    ground: FloatArray
    grid: list[FloatArray]
    support: FloatArray
    outlines: tuple[FloatArray, ...] = ()


def _draw_panel(figure: Figure, rect: tuple[float, float, float, float], stage: _Stage,
                drawing: Drawing) -> None:
    axes = figure.add_axes(rect)
    axes.set_axis_off()
    axes.set_xlim(*stage.xlim)
    axes.set_ylim(*stage.ylim)
    tile = PolyCollection([stage.ground], facecolors=[GROUND_RGB],
                          edgecolors=[GROUND_EDGE_RGB], linewidths=0.8, zorder=1)
    axes.add_collection(tile)
    axes.add_collection(LineCollection(stage.grid, colors=[GRID_RGB], linewidths=0.5,
                                       zorder=1.1))
    shadow_rgb = tuple(SHADOW_DARKNESS * c for c in GROUND_RGB)
    shadow = PolyCollection(drawing.shadow, facecolors=[shadow_rgb], edgecolors=[shadow_rgb],
                            linewidths=0.5, zorder=1.2)
    axes.add_collection(shadow)
    shadow.set_clip_path(Polygon(stage.ground, closed=True, transform=axes.transData))
    axes.add_collection(PolyCollection([stage.support], facecolors=[SUPPORT_RGBA],
                                       edgecolors=[SUPPORT_RGBA[:3]], linewidths=1.0,
                                       zorder=1.3))
    for outline in stage.outlines:
        axes.add_patch(Polygon(outline, closed=True, fill=False, edgecolor=OUTLINE_RGB,
                               linewidth=1.2, zorder=1.35))
    axes.plot([drawing.com[0]], [drawing.com[1]], marker='o', markersize=4, color='black',
              zorder=1.4)
    axes.add_collection(PolyCollection(
        drawing.polygons, facecolors=drawing.faces, edgecolors=drawing.edges,
        linewidths=drawing.widths, zorder=2))


def render_postures(problem: PostureProblem, postures: Sequence[tuple[str, FloatArray]],
                    path: str | Path, obstacles: Sequence[Obstacle] | None = None,
                    columns: int | None = None, reference_panels: int = 0,
                    ground_outlines: Sequence[FloatArray] = ()) -> Path:
    """Draw configurations to one PNG: a grid of panels, same view and limits in each.

    Args:
        problem: gives the robot (visual geometry), the support polygon and the obstacles.
        postures: (label, q) per panel, in order; q is the full configuration (nq). A label's
            first line is the panel title, further lines a smaller subtitle.
        path: the PNG written (parent directory must exist).
        obstacles: drawn semi-transparent; None: the problem's, () for none.
        columns: panels per row; None picks a grid about 1.5 times wider than high.
        reference_panels: how many leading panels are references (tinted backgrounds).
        ground_outlines: polygons on the ground (k × 3, world, metres) outlined in every panel,
            e.g. the soles.

    Returns:
        ``path`` as a Path. The image is ``columns * PANEL_WIDTH_PX`` wide and
        ``rows * PANEL_HEIGHT_PX`` high, rows = ceil(len(postures) / columns).

    Raises:
        ValueError: no postures, a configuration of the wrong size, or columns < 1.

    """
    if not postures:
        raise ValueError('render_postures: no postures to draw')
    nq = problem.robot.model.nq
    for label, q in postures:
        if np.shape(q) != (nq,) or not np.all(np.isfinite(q)):
            raise ValueError(f'render_postures: {label.splitlines()[0]!r} is not a finite '
                             f'configuration of size {nq}')
    count = len(postures)
    if columns is None:
        columns = default_columns(count)
    if columns < 1:
        raise ValueError(f'render_postures: columns must be >= 1, got {columns}')
    rows = math.ceil(count / columns)
    obstacles = tuple(problem.obstacles if obstacles is None else obstacles)
    camera = Camera.three_quarter()
    scene = Scene(problem, obstacles, camera)
    drawings = [scene.draw(np.asarray(q, dtype=float)) for _, q in postures]

    corners = _ground_tile(problem, obstacles)
    ground = camera.project(corners)
    bounds = np.concatenate([np.min([d.bounds[:2] for d in drawings] + [ground.min(axis=0)],
                                    axis=0),
                             np.max([d.bounds[2:] for d in drawings] + [ground.max(axis=0)],
                                    axis=0)])
    title_px = TITLE_PX + LABEL_LINE_PX * max(0, max(len(label.splitlines())
                                                    for label, _ in postures) - 2)
    xlim, ylim = _limits(bounds, PANEL_WIDTH_PX, PANEL_HEIGHT_PX - title_px)
    hull = np.asarray(problem.support_hull, dtype=float)
    stage = _Stage(xlim, ylim, ground, ground_grid(corners[0, :2], corners[2, :2], camera),
                   camera.project(np.column_stack([hull, np.zeros(len(hull))])),
                   tuple(camera.project(np.asarray(o, dtype=float)) for o in ground_outlines))

    figure = Figure(figsize=(columns * PANEL_WIDTH_PX / DPI, rows * PANEL_HEIGHT_PX / DPI),
                    dpi=DPI, facecolor='white')
    FigureCanvasAgg(figure)
    width, height = 1.0 / columns, 1.0 / rows
    px = 1.0 / (rows * PANEL_HEIGHT_PX)  # one pixel in figure height
    for index, ((label, _), drawing) in enumerate(zip(postures, drawings)):
        row, column = divmod(index, columns)
        left, bottom = column * width, 1.0 - (row + 1) * height
        if index < reference_panels:
            tint = REFERENCE_BACKGROUNDS[min(index, len(REFERENCE_BACKGROUNDS) - 1)]
            figure.patches.append(Rectangle((left, bottom), width, height, facecolor=tint,
                                            edgecolor='none', transform=figure.transFigure,
                                            figure=figure, zorder=-10))
        _draw_panel(figure, (left, bottom, width, height - title_px * px), stage, drawing)
        title, _, subtitle = label.partition('\n')
        top = bottom + height - 7.0 * px
        figure.text(left + 0.5 * width, top, title, ha='center', va='top', fontsize=11.5,
                    fontweight='bold', color='#202020')
        if subtitle:
            figure.text(left + 0.5 * width, top - 19.0 * px, subtitle, ha='center', va='top',
                        fontsize=8.5, color='#555555')
    rules = [np.array([[c * width, 0.0], [c * width, 1.0]]) for c in range(1, columns)]
    rules += [np.array([[0.0, r * height], [1.0, r * height]]) for r in range(1, rows)]
    figure.add_artist(LineCollection(rules, colors=[RULE_RGB], linewidths=1.0,
                                     transform=figure.transFigure))
    out = Path(path)
    figure.savefig(out, dpi=DPI, format='png', facecolor='white')
    return out


def default_columns(count: int) -> int:
    """Panels per row for ``count`` panels when not given: a grid about 1.5 times wider."""
    return min(max(count, 1), max(1, math.ceil(math.sqrt(1.5 * count))))


def ground_grid(low: FloatArray, high: FloatArray, camera: Camera,
                 spacing: float = 0.2) -> list[FloatArray]:
    lines = []
    for x in np.arange(math.ceil(low[0] / spacing) * spacing, high[0], spacing):
        lines.append(camera.project(np.array([[x, low[1], 0.0], [x, high[1], 0.0]])))
    for y in np.arange(math.ceil(low[1] / spacing) * spacing, high[1], spacing):
        lines.append(camera.project(np.array([[low[0], y, 0.0], [high[0], y, 0.0]])))
    return lines
