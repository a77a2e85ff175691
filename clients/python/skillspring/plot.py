"""Figures for checking a learned skill: what a user of the method looks at.

- ``paths``: the demonstrations, the reproduction in the new situation (motion ``x``, virtual
  attractor, stochastic samples), the situation's frames, and the model's Gaussians projected
  into that situation (ellipses at 1 and 2 standard deviations; ellipsoids in 3-D). Does the
  motion go where the demos went, relative to the frames that matter? ``paths_and_projections``
  draws 3-D data three times: the 3-D view, the top (x-y) and the side (x-z) view.
- ``attractor_tube``: per dimension, the attractor with its +-2 std band over time (Fig. 3d of
  the paper): where the motion must be precise (narrow) and where it may vary (wide).
- ``relevance``: which candidate frame drives the motion when (Fig. 5 of the paper).
- ``log_likelihood``: EM convergence.
- ``live``: a run on the robot (reproducer telemetry) against the plan, over the robot's time:
  how the springs track the attractor and absorb a push (marked), in which lifecycle state
  (shaded).
- ``ticks_3d``: tick labels a 3-D axes can hold, for figures of one's own.
- ``save_all`` writes all but ``live``; ``python -m skillspring.plot --help`` does it from files.

Axes carry their units: positions in m, times in s, stiffness in N/m; relevance has none.
Nothing is recomputed here: the figures draw what the trainer computed (``Reproduction`` and
``Model``). Needs matplotlib (``pip install 'skillspring[plot]'``); no display is used.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
from typing import TYPE_CHECKING, Sequence

import numpy as np

from .data import Demos, Frame, Model, Reproduction, load_demos
from .errors import InvalidInput

if TYPE_CHECKING:  # only for the type hints: importing this module must not need matplotlib
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["paths", "paths_and_projections", "attractor_tube", "relevance", "log_likelihood", "live", "save_all",
           "ticks_3d", "main"]  # fmt: skip

_MISSING = "skillspring.plot needs matplotlib: pip install 'skillspring[plot]'"

# One color per candidate frame, shared by `paths` (frame axes) and `relevance` (its curve), so a
# frame is recognised across figures. Orange and purple are left to the GMM and the attractor.
_FRAME_COLORS = ["tab:red", "tab:green", "tab:blue", "tab:brown", "tab:pink", "tab:olive",
                 "tab:cyan", "tab:gray"]  # fmt: skip
_DEMO_COLOR = "0.65"
_X_COLOR = "black"
_ATTRACTOR_COLOR = "tab:purple"
_GMM_COLOR = "tab:orange"
_DPI = 120
# The services' units: positions in metres (a push is in N, the stiffness K^P in N/m).
_POSITION_UNIT = "m"
_STIFFNESS_UNIT = "N/m"


def _matplotlib():
    """matplotlib (with .figure, .lines, .patches loaded), or ImportError saying how to get it."""
    try:
        import matplotlib.figure
        import matplotlib.lines
        import matplotlib.patches
    except ImportError:
        raise ImportError(_MISSING) from None
    return matplotlib


def _frame_color(j: int) -> str:
    return _FRAME_COLORS[j % len(_FRAME_COLORS)]


def _new_axes(ax, figsize, projection=None) -> tuple["Figure", "Axes"]:
    mpl = _matplotlib()
    if ax is not None:
        return ax.figure, ax
    if projection == "3d":
        import mpl_toolkits.mplot3d  # noqa: F401  (registers the 3-D projection)
    fig = mpl.figure.Figure(figsize=figsize, layout="constrained")
    return fig, fig.add_subplot(projection=projection)


def _pose(frame: Frame) -> tuple[np.ndarray, np.ndarray]:
    """A frame's first pose (A (D, D), b (D,)): moving frames are drawn where they start."""
    A = frame.A[0] if frame.A.ndim == 3 else frame.A
    b = frame.b[0] if frame.b.ndim == 2 else frame.b
    return A, b


def _as_frames(frames, dim: int) -> list[Frame]:
    return [Frame.of(f, dim, f"frame {j}") for j, f in enumerate(frames or [])]


def _draw_frame(ax, A, b, dims, scale, color, alpha=1.0, lw=2.0, label=None):
    """A frame as little coordinate axes: A's columns (scaled) drawn from b, the first column
    (the x axis, e.g. a goal's approach direction) thicker."""
    for c in range(A.shape[1]):
        tip = b + scale * A[:, c]
        seg = [(b[d], tip[d]) for d in dims]
        width = lw * (1.6 if c == 0 else 0.8)
        ax.plot(*seg, color=color, lw=width, alpha=alpha, solid_capstyle="round", zorder=2.5)
    ax.plot(*[[b[d]] for d in dims], "o", color=color, ms=1.75 * lw, alpha=alpha, zorder=2.5)
    if label:
        # Opposite the frame's axes, so the name hides neither them nor (on its box) the paths.
        away = -A[list(dims), :].sum(axis=1)
        away /= np.linalg.norm(away) or 1.0
        pos = b[list(dims)] + 0.5 * scale * away
        box = {"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.7}
        ax.text(*pos, label, color=color, fontsize="small", zorder=7, bbox=box,
                ha="right" if away[0] < 0 else "left", va="top" if away[1] < 0 else "bottom")


def _ellipse_2d(ax, mu, cov, color, mpl):
    """The Gaussian (mu (2,), cov (2, 2)) at 1 std (filled) and 2 std (outline)."""
    vals, vecs = np.linalg.eigh(cov)
    vals = np.clip(vals, 0.0, None)
    angle = math.degrees(math.atan2(vecs[1, 1], vecs[0, 1]))  # eigh sorts ascending: [:, 1] is major
    for n_std, fill in ((1.0, True), (2.0, False)):
        w, h = 2 * n_std * math.sqrt(vals[1]), 2 * n_std * math.sqrt(vals[0])
        ax.add_patch(mpl.patches.Ellipse(
            tuple(mu), w, h, angle=angle, facecolor=color if fill else "none",
            edgecolor=color, alpha=0.35 if fill else 0.8, lw=1.0 if fill else 0.8,
            ls="-" if fill else "--", zorder=1,
        ))  # fmt: skip
    ax.plot(*mu, "+", color=color, ms=5, zorder=2)


def _ellipsoid_3d(ax, mu, cov, color):
    """The Gaussian (mu (3,), cov (3, 3)) as a wireframe ellipsoid at 1 std."""
    vals, vecs = np.linalg.eigh(cov)
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 13), np.linspace(0, np.pi, 7))
    sphere = np.stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)])  # (3, 7, 13)
    pts = np.einsum("ij,jkl->ikl", vecs * np.sqrt(np.clip(vals, 0, None)), sphere)
    pts += mu[:, None, None]
    ax.plot_wireframe(pts[0], pts[1], pts[2], color=color, lw=0.5, alpha=0.4)


def _world_output(rep: Reproduction) -> tuple[np.ndarray, np.ndarray] | None:
    """The world components' output part: mu (K, D), sigma (K, D, D), or None if absent."""
    if rep.world_mu is None or rep.world_sigma is None:
        return None
    d = rep.x.shape[1]
    u = rep.world_mu.shape[1] - d
    if u < 0 or rep.world_sigma.shape[1:] != (u + d, u + d):
        raise InvalidInput(
            f"world_mu {rep.world_mu.shape} / world_sigma {rep.world_sigma.shape} do not fit "
            f"a {d}-D reproduction"
        )
    return rep.world_mu[:, u:], rep.world_sigma[:, u:, u:]


def _axis_name(d: int, dim: int) -> str:
    """Output dimension d of D as a reader names it: x, y, z (D <= 3), else x1..xD."""
    return "xyz"[d] if dim <= 3 else f"x{d + 1}"


def _position_label(d: int, dim: int) -> str:
    return f"{_axis_name(d, dim)} ({_POSITION_UNIT})"


def _check_paths(demos, reproduction, dims, ax) -> tuple[int, tuple[int, ...]]:
    """D, and the dimensions drawn: ``dims``, or (0, 1, 2) for a 3-D view of 3-D data."""
    if demos is None and reproduction is None:
        raise InvalidInput("paths needs demonstrations or a reproduction")
    dim = reproduction.x.shape[1] if reproduction is not None else demos.demos[0].x.shape[1]
    if demos is not None and any(d.x.shape[1] != dim for d in demos.demos):
        raise InvalidInput(f"the demonstrations are not all {dim}-D like the reproduction")
    if dims is None and dim == 3 and (ax is None or getattr(ax, "name", "") == "3d"):
        return dim, (0, 1, 2)
    dims = tuple(dims) if dims is not None else (0, 1)
    if dim < 2 or len(dims) != 2 or not all(0 <= d < dim for d in dims) or dims[0] == dims[1]:
        raise InvalidInput(f"dims must be two different dimensions in 0..{dim - 1}, got {dims}")
    return dim, dims


def _frame_scale(demos, reproduction, situation, dims) -> float:
    """The length of a frame's drawn axes: 8 % of the drawing's extent, so they read at any
    scale."""
    pts = [d.x for d in demos.demos] if demos is not None else []
    if reproduction is not None:
        pts += [reproduction.x, reproduction.attractor]
    pts += [_pose(f)[1][None, :] for f in situation]
    allpts = np.concatenate(pts)[:, list(dims)]
    return 0.08 * (float(np.max(np.ptp(allpts, axis=0))) or 1.0)


def _draw_paths(ax, demos, reproduction, situation, dim, dims, scale, name, mpl, projections=False) -> list:
    """Everything `paths` draws of D = ``dim`` data into ``ax`` (2-D or 3-D after ``dims``);
    the legend handles."""
    three_d = len(dims) == 3
    handles = []
    line = mpl.lines.Line2D
    if demos is not None:
        for demo in demos.demos:
            ax.plot(*demo.x[:, list(dims)].T, color=_DEMO_COLOR, lw=1.0, zorder=1)
            for j, f in enumerate(demo.frames):
                A, b = _pose(f)
                _draw_frame(ax, A, b, dims, 0.5 * scale, _frame_color(j), 0.45, 1.0)
        handles.append(line([], [], color=_DEMO_COLOR, lw=1.0,
                            label=f"demonstrations ({len(demos.demos)})"))  # fmt: skip

    if reproduction is not None:
        comps = _world_output(reproduction)
        if comps is not None:
            for mu, cov in zip(*comps):
                mu, cov = mu[list(dims)], cov[np.ix_(dims, dims)]
                if three_d:
                    _ellipsoid_3d(ax, mu, cov, _GMM_COLOR)
                else:
                    _ellipse_2d(ax, mu, cov, _GMM_COLOR, mpl)
            what = "1 std" if three_d else "1 and 2 std"
            if three_d and projections:
                what = "1 std; 1 and 2 std in the views"
            handles.append(mpl.patches.Patch(facecolor=_GMM_COLOR, alpha=0.5, edgecolor=_GMM_COLOR,
                                             label=f"GMM in the situation ({what})"))  # fmt: skip
        for s in reproduction.sample_x:
            ax.plot(*s[:, list(dims)].T, color=_X_COLOR, lw=0.6, alpha=0.35, zorder=3)
        if n_samples := len(reproduction.sample_x):
            handles.append(line([], [], color=_X_COLOR, lw=0.6, alpha=0.35,
                                label=f"stochastic reproductions ({n_samples})"))  # fmt: skip
        ax.plot(*reproduction.attractor[:, list(dims)].T, "--", color=_ATTRACTOR_COLOR, lw=1.5,
                zorder=4)  # fmt: skip
        ax.plot(*reproduction.x[:, list(dims)].T, color=_X_COLOR, lw=2.0, zorder=5)
        x0, xn = reproduction.x[0, list(dims)], reproduction.x[-1, list(dims)]
        ax.plot(*[[v] for v in x0], "o", color=_X_COLOR, mfc="white", ms=7, mew=1.5, zorder=6)
        ax.plot(*[[v] for v in xn], "s", color=_X_COLOR, ms=6, zorder=6)
        handles += [
            line([], [], color=_X_COLOR, lw=2.0, label="reproduction x"),
            line([], [], color=_ATTRACTOR_COLOR, ls="--", lw=1.5, label="attractor (GMR mean)"),
            line([], [], color=_X_COLOR, marker="o", mfc="white", ls="none", label="start"),
            line([], [], color=_X_COLOR, marker="s", ls="none", label="end"),
        ]
    elif demos is not None:  # no reproduction: mark where the demonstrations start
        starts = np.array([d.x[0, list(dims)] for d in demos.demos])
        ax.plot(*starts.T, "o", color=_DEMO_COLOR, mfc="white", ms=5, ls="none")

    for j, f in enumerate(situation):
        A, b = _pose(f)
        if f.moving:  # a moving frame: its path, and its axes where it starts
            ax.plot(*(f.b if f.b.ndim == 2 else f.b[None])[:, list(dims)].T, ":", color=_frame_color(j))
        _draw_frame(ax, A, b, dims, scale, _frame_color(j), 1.0, 2.0, name(j))
    # One legend entry per frame: the situation's if given, else the demos' (drawn small).
    n_frames = len(situation) or (len(demos.demos[0].frames) if demos is not None else 0)
    for j in range(n_frames):
        handles.append(line([], [], color=_frame_color(j), lw=2.5, marker="o", ms=4,
                            label=f"frame: {name(j)}"))  # fmt: skip

    ax.set_xlabel(_position_label(dims[0], dim))
    ax.set_ylabel(_position_label(dims[1], dim))
    if three_d:
        ax.set_zlabel(_position_label(dims[2], dim))
        ax.set_aspect("equal")  # same scale on the three axes: distances read true
        ticks_3d(ax)
    else:
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, lw=0.4, alpha=0.5)
    return handles


def ticks_3d(ax, bins: int = 4) -> None:
    """Tick labels a 3-D axes can hold (call it once its data and box aspect are set): at most
    ``bins`` intervals on its longest axis, fewer on the shorter ones (by the box aspect), and
    one tick, at a round value, on an axis too short for two labels. matplotlib's default
    crowds the tick labels of a short axis (one the motion barely spans) into one another and
    into the axis's name."""
    from matplotlib.ticker import FixedLocator, MaxNLocator

    box = np.asarray(ax.get_box_aspect(), dtype=float)
    limits = (ax.get_xlim(), ax.get_ylim(), ax.get_zlim())
    for axis, lim, share in zip((ax.xaxis, ax.yaxis, ax.zaxis), limits, box / box.max()):
        if share < 0.25:  # within half a step of the middle: inside the limits
            step = 10.0 ** math.floor(math.log10(float(np.ptp(lim)) or 1.0))
            axis.set_major_locator(FixedLocator([round(float(np.mean(lim)) / step) * step]))
        else:
            axis.set_major_locator(MaxNLocator(max(1, round(bins * share)), steps=[1, 2, 2.5, 5, 10]))


def _namer(frame_names, demos):
    names = frame_names if frame_names is not None else demos.frame_names if demos is not None else None

    def name(j: int) -> str:
        return names[j] if names and j < len(names) else f"frame {j}"

    return name


def _default_title(demos, reproduction) -> str:
    if demos is not None and reproduction is not None:
        return "Demonstrations and reproduction"
    return "Reproduction" if reproduction is not None else "Demonstrations"


def paths(
    demos: Demos | None = None,
    reproduction: Reproduction | None = None,
    frames: Sequence | None = None,
    dims: tuple[int, int] | None = None,
    title: str | None = None,
    frame_names: Sequence[str] | None = None,
    ax: "Axes | None" = None,
) -> "Figure":
    """Demonstrations (thin grey), the reproduction (``x`` solid, attractor dashed, stochastic
    ``sample_x`` thin), the GMM components in the world frame of the situation (from
    ``reproduction.world_mu`` (K, V) / ``world_sigma`` (K, V, V), output part; ellipses at 1 and
    2 std, or 1-std wireframe ellipsoids in 3-D), and the frames as small coordinate axes.
    Positions are in metres (the services' unit: pushes in N, stiffness in N/m); the axes are
    named x, y, z.

    ``frames``: the situation's frames (Frame or ``(A, b)``, A (D, D), b (D,)); each demo's own
    frames are drawn small at their first sample. ``dims``: the pair of output dimensions to
    draw (default (0, 1)); for D == 3 and no ``dims``, a 3-D axes (:func:`paths_and_projections`
    adds the top and side views). ``frame_names`` (P) defaults to ``demos.frame_names``.
    ``ax``: draw into this axes (3-D axes for a 3-D view).
    """
    mpl = _matplotlib()
    dim, dims = _check_paths(demos, reproduction, dims, ax)
    three_d = len(dims) == 3
    fig, ax = _new_axes(ax, (9.5, 6.5) if three_d else (9, 6), "3d" if three_d else None)
    situation = _as_frames(frames, dim)
    scale = _frame_scale(demos, reproduction, situation, dims)
    handles = _draw_paths(ax, demos, reproduction, situation, dim, dims, scale, _namer(frame_names, demos), mpl)
    ax.set_title(title or _default_title(demos, reproduction))
    # Outside the axes: inside, it would hide part of the paths wherever it is put.
    ax.legend(handles=handles, fontsize="small", loc="upper left", bbox_to_anchor=(1.02, 1.0),
              frameon=False)  # fmt: skip
    if not three_d:
        _texts_inside(fig, [ax])
    return fig


def paths_and_projections(
    demos: Demos | None = None,
    reproduction: Reproduction | None = None,
    frames: Sequence | None = None,
    title: str | None = None,
    frame_names: Sequence[str] | None = None,
) -> "Figure":
    """3-D data as :func:`paths` draws it, in three panels: the 3-D view (left), the top view
    (x-y, looking down z) and the side view (x-z, looking along y) on the right, one legend
    for the three. A 3-D view alone hides depth: the projections show where the motion is
    in the horizontal plane and how high, at true scale."""
    mpl = _matplotlib()
    dim, _ = _check_paths(demos, reproduction, None, None)
    if dim != 3:
        raise InvalidInput(f"paths_and_projections draws 3-D data, got {dim}-D: use paths")
    import mpl_toolkits.mplot3d  # noqa: F401  (registers the 3-D projection)

    fig = mpl.figure.Figure(figsize=(15, 7.5), layout="constrained")
    grid = fig.add_gridspec(2, 2, width_ratios=[1.45, 1.0])
    situation = _as_frames(frames, dim)
    scale = _frame_scale(demos, reproduction, situation, (0, 1, 2))
    name = _namer(frame_names, demos)
    view = fig.add_subplot(grid[:, 0], projection="3d")
    handles = _draw_paths(view, demos, reproduction, situation, dim, (0, 1, 2), scale, name, mpl, True)
    view.set_title("3-D view")
    flat = []
    for row, (dims, what) in enumerate((((0, 1), "top view (x-y)"), ((0, 2), "side view (x-z)"))):
        flat.append(ax := fig.add_subplot(grid[row, 1]))
        _draw_paths(ax, demos, reproduction, situation, dim, dims, scale, name, mpl)
        ax.set_title(what)
    fig.suptitle(title or _default_title(demos, reproduction))
    fig.legend(handles=handles, fontsize="small", loc="outside lower center",
               ncols=min(len(handles), 5), frameon=False)  # fmt: skip
    _texts_inside(fig, flat)
    return fig


def _texts_inside(fig: "Figure", axes: Sequence["Axes"]) -> None:
    """Widens each 2-D axes' data limits until its texts (the frames' names) are inside it: a
    name goes beside its frame, which may be at the edge of the data, and would cross the
    axes' edge there. Measured on a layout pass; twice, as a text takes more data units once
    the limits grow (limits the caller fixed stay)."""
    for _ in range(2):
        fig.draw_without_rendering()
        for ax in axes:
            inside, inverse = ax.get_window_extent(), ax.transData.inverted()
            for text in ax.texts:
                box = text.get_window_extent()
                if not (inside.contains(*box.p0) and inside.contains(*box.p1)):
                    ax.update_datalim(inverse.transform(box.get_points()))
                    ax.autoscale_view()


def attractor_tube(reproduction: Reproduction, title: str | None = None) -> "Figure":
    """One subplot per output dimension d against ``t`` (N,): the attractor ``attractor[:, d]``
    with a band of +-2 sqrt(``attractor_cov[:, d, d]``), the motion ``x[:, d]`` and the
    stochastic ``sample_x[:, :, d]`` (S, N) as thin lines."""
    mpl = _matplotlib()
    rep = reproduction
    dim = rep.x.shape[1]
    fig = mpl.figure.Figure(figsize=(7, 1.7 * dim + 0.9), layout="constrained")
    axes = fig.subplots(dim, 1, sharex=True, squeeze=False)[:, 0]
    std = np.sqrt(np.clip(np.diagonal(rep.attractor_cov, axis1=1, axis2=2), 0.0, None))  # (N, D)
    for d, ax in enumerate(axes):
        mean = rep.attractor[:, d]
        ax.fill_between(rep.t, mean - 2 * std[:, d], mean + 2 * std[:, d], color=_ATTRACTOR_COLOR,
                        alpha=0.2, lw=0, label="attractor ±2 std")  # fmt: skip
        for k, s in enumerate(rep.sample_x):
            ax.plot(rep.t, s[:, d], color=_X_COLOR, lw=0.5, alpha=0.35,
                    label="stochastic x" if k == 0 else None)  # fmt: skip
        ax.plot(rep.t, mean, "--", color=_ATTRACTOR_COLOR, lw=1.5, label="attractor")
        ax.plot(rep.t, rep.x[:, d], color=_X_COLOR, lw=1.6, label="x")
        ax.set_ylabel(_position_label(d, dim))
        ax.grid(True, lw=0.4, alpha=0.5)
    # Below the panels: inside one, "best" still lands on a curve.
    fig.legend(*axes[0].get_legend_handles_labels(), fontsize="small", loc="outside lower center",
               ncols=4, frameon=False)  # fmt: skip
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(title or "Attractor and its variability")
    return fig


def relevance(
    reproduction: Reproduction,
    frame_names: Sequence[str] | None = None,
    title: str | None = None,
    stacked: bool = True,
    ax: "Axes | None" = None,
) -> "Figure":
    """The relevance of each frame (``reproduction.relevance`` (N, P)) against ``t`` (N,), one
    color per frame (the same as in :func:`paths`), as stacked areas (they sum to 1) or lines
    (``stacked=False``). ``frame_names`` (P): the model's frame names."""
    _matplotlib()
    r = reproduction.relevance
    p = r.shape[1]
    names = [frame_names[j] if frame_names and j < len(frame_names) else f"frame {j}" for j in range(p)]
    fig, ax = _new_axes(ax, (7, 2.8))
    colors = [_frame_color(j) for j in range(p)]
    if stacked:
        ax.stackplot(reproduction.t, r.T, labels=names, colors=colors, alpha=0.75)
    else:
        for j in range(p):
            ax.plot(reproduction.t, r[:, j], color=colors[j], lw=1.8, label=names[j])
    ax.set_ylim(0.0, 1.0)
    ax.set_xlim(reproduction.t[0], reproduction.t[-1])
    ax.set_xlabel("t (s)")
    ax.set_ylabel("relevance (frames sum to 1)")
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.legend(fontsize="small", loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False)
    ax.set_title(title or "Which frame drives the motion")
    return fig


def log_likelihood(model: Model, title: str | None = None, ax: "Axes | None" = None) -> "Figure":
    """The mean log-likelihood per datapoint at each EM iteration
    (``model.log_likelihood_history`` (I,)), the final value annotated."""
    _matplotlib()
    fig, ax = _new_axes(ax, (6, 3.5))
    hist = np.asarray(model.log_likelihood_history, dtype=float)
    if hist.size == 0:  # an old model file: only the final value is known
        hist = np.array([model.log_likelihood])
    it = np.arange(1, hist.size + 1)
    ax.plot(it, hist, "-o", color="tab:blue", ms=2.5, lw=1.3)
    # EM gains most in its first iterations, which flattens the rest of the curve: then an inset
    # zooms on the later iterations, where convergence is judged.
    zoom = ax
    start = max(1, hist.size // 10)
    tail = hist[start:]
    if tail.size > 3 and np.ptp(hist) > 5 * np.ptp(tail):
        zoom = ax.inset_axes([0.4, 0.12, 0.56, 0.5])
        zoom.plot(it[start:], tail, "-o", color="tab:blue", ms=2, lw=1.0)
        zoom.tick_params(labelsize="x-small")
        zoom.grid(True, lw=0.4, alpha=0.5)
        zoom.set_title(f"iterations {start + 1}-{hist.size}", fontsize="x-small")
    zoom.annotate(f"final {hist[-1]:.6g}", xy=(it[-1], hist[-1]), xytext=(-12, -22),
                  textcoords="offset points", ha="right", fontsize="small",
                  arrowprops={"arrowstyle": "->", "lw": 0.8})  # fmt: skip
    ax.set_xlabel("EM iteration")
    ax.set_ylabel("mean log-likelihood per datapoint")
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.set_title(title or f"EM convergence (K = {model.components}, {model.iterations} iterations)")
    return fig


# Lifecycle states shaded in the live plot, one color each (light: the curves stay readable).
_STATE_COLORS = {
    "Idle": "0.85", "Ready": "#cfe2f3", "WaitingForFrames": "#fff2b3", "Running": "#e3f4e0",
    "HoldingStale": "#ffd8a8", "Stopped": "#f4cccc", "Done": "#e6dcf2",
}  # fmt: skip
_PUSH_COLOR = "tab:red"


def _state_spans(time: np.ndarray, states: Sequence) -> list[tuple[float, float, str]]:
    """The runs of one lifecycle state as (start, end, state name), each run ending where the
    next begins (the last at the last sample)."""
    spans = []
    start = 0
    for i in range(1, len(states) + 1):
        if i == len(states) or states[i] != states[start]:
            end = time[i] if i < len(states) else time[-1]
            spans.append((float(time[start]), float(end), _state_name(states[start])))
            start = i
    return spans


def _state_name(state) -> str:
    return getattr(state, "name", None) or str(state)


def _arm(telemetry: Sequence) -> None:
    """InvalidInput unless every sample is of one arm (one skill and effector): the loop
    telemetry of a two-armed robot's reproducers shares one key."""
    arms = sorted({(s.skill, s.effector) for s in telemetry})
    if len(arms) > 1:
        said = ", ".join(f"{skill} on effector {e}" for skill, e in arms)
        raise InvalidInput(f"live draws one arm, but the telemetry holds {len(arms)} ({said}): "
                           "keep one arm's samples (by .effector)")  # fmt: skip


def live(
    telemetry: Sequence,
    plan: Reproduction | None = None,
    path=None,
    title: str | None = None,
    pushes: Sequence = (),
    period: float = 0.001,
):
    """A live run of one arm, from the reproducer's telemetry (a sequence of
    :class:`~skillspring.Telemetry`, in the order received): per dimension the measured hand
    ``x`` and the loop's attractor (m), with the plan (``plan.x``) where the skill's clock
    was, and below them the skill's clock ``t`` itself, all against the robot's time: the
    joint side's states counted by ``state_seq`` times its ``period`` (s; joint-sim's 1 ms),
    from the first sample. That time advances in every state, where the skill's clock stops
    while holding and at the end (so the plan is flat there). When the stiffness K^P changes
    over the run (variable stiffness), a row draws its diagonal (N/m).

    The lifecycle state of each sample (``state``, a :class:`~skillspring.ReproducerState`)
    is shaded in bands named in the legend. ``pushes``: each a time on the skill's clock
    (s) at which the arm was pushed, or ``(t, label)`` (label e.g. ``"push 10 N up"``),
    marked by a vertical line at the first sample from that skill time on, or
    ``(t, label, duration)``, its span (robot time, s) shaded from there too.

    Returns the Figure, or writes it to ``path`` and returns the path. InvalidInput when the
    telemetry is empty, of several arms, of models of several dimensions, or its
    ``state_seq`` goes back (the joint side restarted: give one run)."""
    mpl = _matplotlib()
    if len(telemetry) == 0:
        raise InvalidInput("live needs at least one telemetry sample")
    if not period > 0:
        raise InvalidInput(f"period must be positive, got {period}")
    _arm(telemetry)
    dim = max(s.x.size for s in telemetry)
    if dim == 0 or any(0 < s.x.size != dim for s in telemetry):
        sizes = sorted({s.x.size for s in telemetry})
        raise InvalidInput(f"live needs the telemetry of one model with D > 0, got D in {sizes}")
    seq = np.array([s.state_seq for s in telemetry], dtype=np.int64)
    if np.any(np.diff(seq) < 0):
        i = int(np.argmax(np.diff(seq) < 0)) + 1
        raise InvalidInput(f"state_seq goes back at sample {i} ({seq[i - 1]} -> {seq[i]}): the joint "
                           "side restarted; give the telemetry of one run")  # fmt: skip
    time = (seq - seq[0]) * period
    t = np.array([s.t for s in telemetry])
    nan = np.full(dim, np.nan)  # samples without a model (Idle) leave gaps
    x = np.array([s.x if s.x.size else nan for s in telemetry])  # (N, D)
    attractor = np.array([s.attractor if s.x.size else nan for s in telemetry])
    stiffness = np.array([np.diagonal(s.stiffness) if s.x.size else nan for s in telemetry])
    first = stiffness[np.isfinite(stiffness[:, 0])][0]
    variable = bool(np.nanmax(np.abs(stiffness - first)) > 1e-9 * max(1.0, float(np.abs(first).max())))
    rows = dim + 1 + int(variable)
    fig = mpl.figure.Figure(figsize=(8, 1.55 * rows + 1.3), layout="constrained")
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    spans = _state_spans(time, [s.state for s in telemetry])
    marks = []
    for push in pushes:
        at, label, lasts = (push, "push", 0.0) if np.isscalar(push) else (*push[:2], push[2] if len(push) > 2 else 0.0)
        later = np.nonzero(t >= float(at))[0]
        if later.size:  # a push after the last sample is not drawn
            marks.append((float(time[later[0]]), str(label), float(lasts)))
    for ax in axes:
        for t0, t1, state in spans:
            ax.axvspan(t0, t1, color=_STATE_COLORS.get(state, "0.9"), lw=0, zorder=0)
        for at, _, lasts in marks:
            ax.axvline(at, color=_PUSH_COLOR, ls=":", lw=1.4, zorder=1)
            if lasts > 0:
                ax.axvspan(at, at + lasts, color=_PUSH_COLOR, alpha=0.2, lw=0, zorder=1)
        ax.grid(True, lw=0.4, alpha=0.5)
    for d, ax in enumerate(axes[:dim]):
        if plan is not None:  # where the plan is at the skill's clock of each sample
            ax.plot(time, np.interp(t, plan.t, plan.x[:, d]), color=_DEMO_COLOR, lw=3,
                    label="plan x at the skill's clock")  # fmt: skip
        ax.plot(time, attractor[:, d], "--", color=_ATTRACTOR_COLOR, lw=1.3, label="attractor (loop)")
        ax.plot(time, x[:, d], color=_X_COLOR, lw=1.4, label="x (robot)")
        ax.set_ylabel(_position_label(d, dim))
    clock = axes[dim]
    clock.plot(time, t, color="tab:blue", lw=1.4)
    if plan is not None:
        clock.axhline(plan.t[-1], color=_DEMO_COLOR, ls="--", lw=1.0, label="the plan's end")
    clock.set_ylabel("skill's clock t (s)")
    if variable:
        for d in range(dim):
            axes[-1].plot(time, stiffness[:, d], lw=1.3, label=f"K^P {_axis_name(d, dim)}")
        axes[-1].set_ylabel(f"stiffness ({_STIFFNESS_UNIT})")
    axes[-1].set_xlabel(f"robot time (s): state_seq x {period * 1000:g} ms from the first sample")
    handles, labels = [], []
    for ax in (axes[0], clock, axes[-1]) if variable else (axes[0], clock):
        more = ax.get_legend_handles_labels()
        handles, labels = handles + more[0], labels + more[1]
    line = mpl.lines.Line2D
    for label in dict.fromkeys(label for _, label, _ in marks):
        handles.append(line([], [], color=_PUSH_COLOR, ls=":", lw=1.4))
        labels.append(label)
    for state in dict.fromkeys(state for _, _, state in spans):
        handles.append(mpl.patches.Patch(color=_STATE_COLORS.get(state, "0.9")))
        labels.append(f"state: {state}")
    fig.legend(handles, labels, fontsize="small", loc="outside lower center", ncols=4, frameon=False)
    fig.suptitle(title or f"Live run of {telemetry[0].skill or 'the skill'} on {telemetry[0].robot}")
    if path is None:
        return fig
    fig.savefig(path, dpi=_DPI, bbox_inches="tight")
    return pathlib.Path(path)


def save_all(
    out_dir,
    reproduction: Reproduction | None = None,
    model: Model | None = None,
    demos: Demos | None = None,
    frames: Sequence | None = None,
    prefix: str = "",
    fmt: str = "png",
    dims: tuple[int, int] | None = None,
) -> list[pathlib.Path]:
    """Writes every figure the inputs allow into ``out_dir`` (created), as ``.{fmt}``, and
    returns the paths written:

    - ``{prefix}paths`` (demos or reproduction): :func:`paths`; for 3-D data without ``dims``
      :func:`paths_and_projections`, the 3-D view with the top (x-y) and side (x-z) views
      beside it in the same file;
    - ``{prefix}attractor`` and ``{prefix}relevance`` (reproduction): :func:`attractor_tube`,
      :func:`relevance`;
    - ``{prefix}loglik`` (model): :func:`log_likelihood`.

    The live run is not among them (it needs telemetry): :func:`live` writes it."""
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    names = model.frame_names if model is not None else demos.frame_names if demos is not None else None
    figures = []
    if demos is not None or reproduction is not None:
        dim = reproduction.x.shape[1] if reproduction is not None else demos.demos[0].x.shape[1]
        if dim == 3 and dims is None:
            figure = paths_and_projections(demos, reproduction, frames, frame_names=names)
        else:
            figure = paths(demos, reproduction, frames, dims, frame_names=names)
        figures.append(("paths", figure))
    if reproduction is not None:
        figures.append(("attractor", attractor_tube(reproduction)))
        figures.append(("relevance", relevance(reproduction, names)))
    if model is not None:
        figures.append(("loglik", log_likelihood(model)))
    written = []
    for stem, fig in figures:
        path = out / f"{prefix}{stem}.{fmt}"
        fig.savefig(path, dpi=_DPI, bbox_inches="tight")
        written.append(path)
    return written


def load_frames(path) -> list[Frame]:
    """The frames of a ``*.frames.json`` situation (docs/formats.md)."""
    with open(path, encoding="utf-8") as f:
        d = json.load(f)
    if not isinstance(d, dict) or "frames" not in d or set(d) - {"frames", "input"}:
        raise InvalidInput("a frames file is an object with `frames` (and optionally `input`)")
    out = []
    for j, f in enumerate(d["frames"]):
        if not isinstance(f, dict) or set(f) != {"A", "b"}:
            raise InvalidInput(f"frame {j} must be an object with exactly `A` and `b`")
        out.append(Frame.of((f["A"], f["b"]), np.shape(f["A"])[-1], f"frame {j}"))
    return out


_EPILOG = """\
figures written (those the given files allow):
  {prefix}paths.FMT      demonstrations (grey), reproduction x (black), attractor (dashed), stochastic
                         reproductions (thin), the situation's frames as small axes, and the GMM
                         components in the situation (ellipses at 1 and 2 std; ellipsoids in 3-D) when
                         the reproduction carries them (a .npz from Reproduction.save_npz); 3-D data
                         without --dims: the 3-D view beside its top (x-y) and side (x-z) views
  {prefix}attractor.FMT  per dimension vs t: attractor with its +-2 std band, x, samples
  {prefix}relevance.FMT  relevance of each candidate frame vs t (Fig. 5 of the paper)
  {prefix}loglik.FMT     mean log-likelihood per EM iteration
example:
  skill train reach.demos.json --components 5 -o reach.model.json
  skill reproduce reach.model.json --frames new.frames.json --x0=0,0,0 --samples 3 -o new.repro.json
  python -m skillspring.plot --model reach.model.json --repro new.repro.json \\
      --demos reach.demos.json --frames new.frames.json --out figs"""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m skillspring.plot",
        description="Draw a trained skill and its reproduction (what `skill train` and "
        "`skill reproduce` wrote) and print the path of each figure written.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--model", metavar="M.model.json", help="model from `skill train -o`")
    p.add_argument("--repro", metavar="R.repro.json",
                   help="reproduction from `skill reproduce -o`, or a .npz of Reproduction.save_npz")
    p.add_argument("--demos", metavar="D.demos.json",
                   help="demonstrations to draw under the reproduction")
    p.add_argument("--frames", metavar="F.frames.json",
                   help="the situation reproduced in (its frames are drawn)")
    p.add_argument("--out", default=".", metavar="DIR",
                   help="folder for the figures (created; default .)")
    p.add_argument("--prefix", default="", help="prepended to every file name")
    p.add_argument("--format", default="png", choices=["png", "pdf", "svg"], help="default png")
    p.add_argument("--dims", metavar="I,J",
                   help="the two dimensions drawn in paths (default 0,1; 3-D data without --dims "
                   "gets a 3-D view)")  # fmt: skip
    return p


def _load(what: str, path: str, loader):
    """loader(path), or a _CliError naming the file and what is wrong with it."""
    try:
        return loader(path)
    except Exception as e:  # whatever a parser raises on a bad file, the user gets one line
        if isinstance(e, OSError) and e.strerror:
            reason = e.strerror
        elif isinstance(e, KeyError):
            reason = f"missing key {e}"
        else:
            reason = str(e) or type(e).__name__
        if reason.startswith(f"{path}: "):  # load_demos already names the file
            reason = reason[len(path) + 2 :]
        raise _CliError(f"cannot read {what} {path}: {reason}") from None


class _CliError(Exception):
    """A one-line error for the command line (exit code 2)."""


def _load_demos(path) -> Demos:
    demos = load_demos(path)
    if not demos.demos:
        raise InvalidInput("holds no demonstrations")
    return demos


def _check_fit(args, model, rep, demos, frames) -> None:
    """Files that load but belong to different skills: say which, rather than draw nonsense."""
    shapes = {}  # file -> (D, P)
    if model is not None:
        shapes[args.model] = (model.dim, len(model.frame_names))
    if rep is not None:
        shapes[args.repro] = (rep.x.shape[1], rep.relevance.shape[1])
    if demos is not None:
        shapes[args.demos] = (demos.demos[0].x.shape[1], len(demos.frame_names))
    if frames is not None:
        shapes[args.frames] = (frames[0].A.shape[-1] if frames else None, len(frames))
    (first, (d0, p0)), *rest = shapes.items()
    for path, (d, p) in rest:
        if d is not None and d0 is not None and d != d0:
            raise _CliError(f"{path} is {d}-D but {first} is {d0}-D")
        if p != p0:
            raise _CliError(f"{path} has {p} frames but {first} has {p0}")


def main(argv: Sequence[str] | None = None) -> int:
    """The command line (see ``python -m skillspring.plot --help``); returns the exit code:
    0, or 2 for a bad or missing file (one line on stderr)."""
    args = _parser().parse_args(argv)
    try:
        if not (args.model or args.repro or args.demos):
            raise _CliError("nothing to draw: give --model, --repro and/or --demos")
        dims = None
        if args.dims:
            try:
                dims = tuple(int(v) for v in args.dims.split(","))
            except ValueError:
                raise _CliError(f"--dims must be two integers like 0,2, got {args.dims!r}") from None
        model = _load("model", args.model, Model.load) if args.model else None
        rep = _load("reproduction", args.repro, Reproduction.load) if args.repro else None
        demos = _load("demonstrations", args.demos, _load_demos) if args.demos else None
        frames = _load("frames", args.frames, load_frames) if args.frames else None
        _check_fit(args, model, rep, demos, frames)
        written = save_all(args.out, rep, model, demos, frames, args.prefix, args.format, dims)
    except (_CliError, ValueError) as e:  # ValueError: files that load but cannot be drawn
        print(f"skillspring.plot: error: {e}".replace("\n", " "), file=sys.stderr)
        return 2
    except ImportError as e:
        print(f"skillspring.plot: {e}", file=sys.stderr)
        return 1
    if rep is not None and rep.world_mu is None:
        print(f"note: {args.repro} holds no world-frame GMM components, so paths has no ellipses; "
              "save the trainer's reproduction with Reproduction.save_npz to draw the GMM",
              file=sys.stderr)  # fmt: skip
    for path in written:
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
