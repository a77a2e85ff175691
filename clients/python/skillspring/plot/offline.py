"""The figures of a plan, what the trainer computed (``Reproduction`` and ``Model``): the paths
in space (demonstrations, reproduction, frames, the GMM in the situation), the attractor's tube,
the frames' relevance and EM's convergence over time, and ``save_all`` writing them all."""

from __future__ import annotations

import math
import pathlib
from typing import TYPE_CHECKING, Sequence

import numpy as np

from ..data import Demos, Frame, Model, Reproduction, rotation_from_quaternion
from ..errors import InvalidInput
from .common import (
    ATTRACTOR_COLOR,
    DEMO_COLOR,
    DPI,
    GMM_COLOR,
    ORIENTATION_COLORS,
    X_COLOR,
    frame_color,
    load_matplotlib,
    new_axes,
    position_label,
)

if TYPE_CHECKING:  # only for the type hints: importing this module must not need matplotlib
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure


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


def _draw_orientation(ax, x, q, dims, scale, samples=6, alpha=1.0, lw=1.2) -> bool:
    """A hand's orientation ``q`` (N, 4) along its path ``x`` (N, D) at ``samples`` steps spread
    evenly: its local x, y, z axes (the columns of its rotation, ``scale`` long) in red, green,
    blue. Only where every drawn dimension is one of the first three (a quaternion turns 3-D
    space; a 2-D path lies in its x-y plane); whether anything was drawn."""
    if q is None or len(q) == 0 or max(dims) > 2:
        return False
    for n in np.unique(np.linspace(0, len(q) - 1, samples).round().astype(int)):
        at = np.zeros(3)
        at[: min(3, x.shape[1])] = x[n, :3]
        R = rotation_from_quaternion(q[n])
        for c, color in enumerate(ORIENTATION_COLORS):
            tip = at + scale * R[:, c]
            ax.plot(*[(at[d], tip[d]) for d in dims], color=color, lw=lw, alpha=alpha, zorder=5.5)
    return True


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
            ax.plot(*demo.x[:, list(dims)].T, color=DEMO_COLOR, lw=1.0, zorder=1)
            for j, f in enumerate(demo.frames):
                A, b = _pose(f)
                _draw_frame(ax, A, b, dims, 0.5 * scale, frame_color(j), 0.45, 1.0)
        handles.append(line([], [], color=DEMO_COLOR, lw=1.0,
                            label=f"demonstrations ({len(demos.demos)})"))  # fmt: skip

    if reproduction is not None:
        comps = _world_output(reproduction)
        if comps is not None:
            for mu, cov in zip(*comps):
                mu, cov = mu[list(dims)], cov[np.ix_(dims, dims)]
                if three_d:
                    _ellipsoid_3d(ax, mu, cov, GMM_COLOR)
                else:
                    _ellipse_2d(ax, mu, cov, GMM_COLOR, mpl)
            what = "1 std" if three_d else "1 and 2 std"
            if three_d and projections:
                what = "1 std; 1 and 2 std in the views"
            handles.append(mpl.patches.Patch(facecolor=GMM_COLOR, alpha=0.5, edgecolor=GMM_COLOR,
                                             label=f"GMM in the situation ({what})"))  # fmt: skip
        for s in reproduction.sample_x:
            ax.plot(*s[:, list(dims)].T, color=X_COLOR, lw=0.6, alpha=0.35, zorder=3)
        if n_samples := len(reproduction.sample_x):
            handles.append(line([], [], color=X_COLOR, lw=0.6, alpha=0.35,
                                label=f"stochastic reproductions ({n_samples})"))  # fmt: skip
        ax.plot(*reproduction.attractor[:, list(dims)].T, "--", color=ATTRACTOR_COLOR, lw=1.5,
                zorder=4)  # fmt: skip
        ax.plot(*reproduction.x[:, list(dims)].T, color=X_COLOR, lw=2.0, zorder=5)
        x0, xn = reproduction.x[0, list(dims)], reproduction.x[-1, list(dims)]
        ax.plot(*[[v] for v in x0], "o", color=X_COLOR, mfc="white", ms=7, mew=1.5, zorder=6)
        ax.plot(*[[v] for v in xn], "s", color=X_COLOR, ms=6, zorder=6)
        handles += [
            line([], [], color=X_COLOR, lw=2.0, label="reproduction x"),
            line([], [], color=ATTRACTOR_COLOR, ls="--", lw=1.5, label="attractor (GMR mean)"),
            line([], [], color=X_COLOR, marker="o", mfc="white", ls="none", label="start"),
            line([], [], color=X_COLOR, marker="s", ls="none", label="end"),
        ]
    elif demos is not None:  # no reproduction: mark where the demonstrations start
        starts = np.array([d.x[0, list(dims)] for d in demos.demos])
        ax.plot(*starts.T, "o", color=DEMO_COLOR, mfc="white", ms=5, ls="none")
    # The hands' orientation, where the data has it: the reproduction's at full size.
    turned = [_draw_orientation(ax, d.x, d.q, dims, 0.5 * scale, alpha=0.5, lw=0.8) for d in demos.demos] if demos else []
    if reproduction is not None:
        turned.append(_draw_orientation(ax, reproduction.x, reproduction.q, dims, scale))
    if any(turned):
        handles += [line([], [], color=c, lw=1.2, label=f"hand's {a} axis (orientation)")
                    for a, c in zip("xyz", ORIENTATION_COLORS)]  # fmt: skip

    for j, f in enumerate(situation):
        A, b = _pose(f)
        if f.moving:  # a moving frame: its path, and its axes where it starts
            ax.plot(*(f.b if f.b.ndim == 2 else f.b[None])[:, list(dims)].T, ":", color=frame_color(j))
        _draw_frame(ax, A, b, dims, scale, frame_color(j), 1.0, 2.0, name(j))
    # One legend entry per frame: the situation's if given, else the demos' (drawn small).
    n_frames = len(situation) or (len(demos.demos[0].frames) if demos is not None else 0)
    for j in range(n_frames):
        handles.append(line([], [], color=frame_color(j), lw=2.5, marker="o", ms=4,
                            label=f"frame: {name(j)}"))  # fmt: skip

    ax.set_xlabel(position_label(dims[0], dim))
    ax.set_ylabel(position_label(dims[1], dim))
    if three_d:
        ax.set_zlabel(position_label(dims[2], dim))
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
    2 std, or 1-std wireframe ellipsoids in 3-D), and the frames as small coordinate axes. With
    orientation (``reproduction.q``, a demo's ``q``) the hand's local x, y, z axes are drawn
    along the path at a few samples as short red, green and blue lines.
    Positions are in metres (the services' unit: pushes in N, stiffness in N/m); the axes are
    named x, y, z.

    ``frames``: the situation's frames (Frame or ``(A, b)``, A (D, D), b (D,)); each demo's own
    frames are drawn small at their first sample. ``dims``: the pair of output dimensions to
    draw (default (0, 1)); for D == 3 and no ``dims``, a 3-D axes (:func:`paths_and_projections`
    adds the top and side views). ``frame_names`` (P) defaults to ``demos.frame_names``.
    ``ax``: draw into this axes (3-D axes for a 3-D view).
    """
    mpl = load_matplotlib()
    dim, dims = _check_paths(demos, reproduction, dims, ax)
    three_d = len(dims) == 3
    fig, ax = new_axes(ax, (9.5, 6.5) if three_d else (9, 6), "3d" if three_d else None)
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
    mpl = load_matplotlib()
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
    mpl = load_matplotlib()
    rep = reproduction
    dim = rep.x.shape[1]
    fig = mpl.figure.Figure(figsize=(7, 1.7 * dim + 0.9), layout="constrained")
    axes = fig.subplots(dim, 1, sharex=True, squeeze=False)[:, 0]
    std = np.sqrt(np.clip(np.diagonal(rep.attractor_cov, axis1=1, axis2=2), 0.0, None))  # (N, D)
    for d, ax in enumerate(axes):
        mean = rep.attractor[:, d]
        ax.fill_between(rep.t, mean - 2 * std[:, d], mean + 2 * std[:, d], color=ATTRACTOR_COLOR,
                        alpha=0.2, lw=0, label="attractor ±2 std")  # fmt: skip
        for k, s in enumerate(rep.sample_x):
            ax.plot(rep.t, s[:, d], color=X_COLOR, lw=0.5, alpha=0.35,
                    label="stochastic x" if k == 0 else None)  # fmt: skip
        ax.plot(rep.t, mean, "--", color=ATTRACTOR_COLOR, lw=1.5, label="attractor")
        ax.plot(rep.t, rep.x[:, d], color=X_COLOR, lw=1.6, label="x")
        ax.set_ylabel(position_label(d, dim))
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
    load_matplotlib()
    r = reproduction.relevance
    p = r.shape[1]
    names = [frame_names[j] if frame_names and j < len(frame_names) else f"frame {j}" for j in range(p)]
    fig, ax = new_axes(ax, (7, 2.8))
    colors = [frame_color(j) for j in range(p)]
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
    load_matplotlib()
    fig, ax = new_axes(ax, (6, 3.5))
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
        fig.savefig(path, dpi=DPI, bbox_inches="tight")
        written.append(path)
    return written
