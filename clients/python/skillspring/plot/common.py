"""What the figures share: matplotlib loaded only when drawing, one color per role (a frame
keeps its color across figures), the services' units on the axes, and new axes."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # only for the type hints: importing this module must not need matplotlib
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

MISSING = "skillspring.plot needs matplotlib: pip install 'skillspring[plot]'"

# One color per candidate frame, shared by `paths` (frame axes) and `relevance` (its curve), so a
# frame is recognised across figures. Orange and purple are left to the GMM and the attractor.
FRAME_COLORS = ["tab:red", "tab:green", "tab:blue", "tab:brown", "tab:pink", "tab:olive",
                 "tab:cyan", "tab:gray"]  # fmt: skip
DEMO_COLOR = "0.65"
X_COLOR = "black"
ATTRACTOR_COLOR = "tab:purple"
GMM_COLOR = "tab:orange"
# A hand's orientation: its local x, y, z axes (x the first column of its rotation).
ORIENTATION_COLORS = ("red", "green", "blue")
DPI = 120
# The services' units: positions in metres (a push is in N, the stiffness K^P in N/m).
POSITION_UNIT = "m"
STIFFNESS_UNIT = "N/m"


def load_matplotlib():
    """matplotlib (with .figure, .lines, .patches loaded), or ImportError saying how to get it."""
    try:
        import matplotlib.figure
        import matplotlib.lines
        import matplotlib.patches
    except ImportError:
        raise ImportError(MISSING) from None
    return matplotlib


def frame_color(j: int) -> str:
    return FRAME_COLORS[j % len(FRAME_COLORS)]


def new_axes(ax, figsize, projection=None) -> tuple["Figure", "Axes"]:
    mpl = load_matplotlib()
    if ax is not None:
        return ax.figure, ax
    if projection == "3d":
        import mpl_toolkits.mplot3d  # noqa: F401  (registers the 3-D projection)
    fig = mpl.figure.Figure(figsize=figsize, layout="constrained")
    return fig, fig.add_subplot(projection=projection)


def axis_name(d: int, dim: int) -> str:
    """Output dimension d of D as a reader names it: x, y, z (D <= 3), else x1..xD."""
    return "xyz"[d] if dim <= 3 else f"x{d + 1}"


def position_label(d: int, dim: int) -> str:
    return f"{axis_name(d, dim)} ({POSITION_UNIT})"
