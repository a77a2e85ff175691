"""Every figure the package and the examples write, rendered on data made here (no service,
no binary), and read as a reader would: no two pieces of text on top of each other, and the
axes named with their units.

How the text is found: every ``Text.draw`` of the saved rendering is recorded with its window
extent, taken by matplotlib's renderer at that moment (``get_window_extent(renderer)``). So it
is what the file shows: titles, axis and tick labels (3-D ones too: their place is computed
during the draw, which is when they are recorded), legends, annotations; ticks outside the
view, which are not drawn, are not counted. A rotated text (a 3-D axis label) is its rotated
rectangle, not the larger upright box around it. Two texts overlap when their rectangles share
more than ``TOUCH`` pixels in depth: touching is allowed."""

from __future__ import annotations

import contextlib
import dataclasses
import math
import pathlib
import sys

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
import matplotlib.figure  # noqa: E402
import matplotlib.text  # noqa: E402

import skillspring as ss  # noqa: E402
from skillspring import plot  # noqa: E402
from skillspring.data import Model, Reproduction, Telemetry  # noqa: E402
from skillspring.wire import ReproducerState  # noqa: E402

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"
for folder in (EXAMPLES, EXAMPLES / "paper"):
    if str(folder) not in sys.path:
        sys.path.insert(0, str(folder))
import clap  # noqa: E402
import common  # noqa: E402
import reach  # noqa: E402
import track  # noqa: E402

# Pixels two text rectangles may share in depth and still count as touching (rounding).
TOUCH = 0.5


# ---- the detector -------------------------------------------------------------------------


@dataclasses.dataclass
class Drawn:
    """A text as drawn: its string, its rectangle's corners (4, 2) in pixels, and what it is."""

    text: str
    corners: np.ndarray
    what: str

    def __str__(self) -> str:
        lo, hi = self.corners.min(axis=0), self.corners.max(axis=0)
        return f"{self.what} {self.text!r} at x {lo[0]:.0f}-{hi[0]:.0f}, y {lo[1]:.0f}-{hi[1]:.0f} px"


def _rectangle(text: matplotlib.text.Text, renderer) -> np.ndarray:
    """The corners of the text's own rectangle. ``get_window_extent`` is the upright box around
    the rotated text; the rotated rectangle has the same centre, and its sides are the extent
    of the same text upright (measured with a copy of its font properties)."""
    box = text.get_window_extent(renderer)
    angle = text.get_rotation() % 180
    if min(angle, 180 - angle) < 1e-6:
        return np.array([[box.x0, box.y0], [box.x1, box.y0], [box.x1, box.y1], [box.x0, box.y1]])
    upright = matplotlib.text.Text(0, 0, text.get_text(), fontproperties=text.get_fontproperties(),
                                   linespacing=text.get_linespacing())  # fmt: skip
    upright.set_figure(text.get_figure(root=True))
    w, h = upright.get_window_extent(renderer).size
    c, s = math.cos(math.radians(angle)), math.sin(math.radians(angle))
    half = np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2
    return np.array([(box.x0 + box.x1) / 2, (box.y0 + box.y1) / 2]) + half @ np.array([[c, s], [-s, c]])


@contextlib.contextmanager
def recording():
    """Within it every saved figure is recorded: ``saved`` gets (path, figure, [Drawn], (width,
    height) px) per ``savefig``, of its last rendering (a tight bounding box renders twice)."""
    saved = []
    current: list[Drawn] = []
    canvas = [(0, 0)]
    text_draw, figure_draw, savefig = matplotlib.text.Text.draw, matplotlib.figure.Figure.draw, matplotlib.figure.Figure.savefig

    def draw_text(self, renderer):
        text_draw(self, renderer)
        # Inside the draw: a 3-D text or tick label is at its projected place only now.
        if self.get_visible() and self.get_text().strip() and renderer is not None:
            current.append(Drawn(self.get_text(), _rectangle(self, renderer), type(self).__name__))

    def draw_figure(self, renderer):
        current.clear()
        canvas[0] = (renderer.width, renderer.height)
        figure_draw(self, renderer)

    def save(self, fname, *args, **kwargs):
        savefig(self, fname, *args, **kwargs)
        saved.append((fname, self, list(current), canvas[0]))

    matplotlib.text.Text.draw, matplotlib.figure.Figure.draw = draw_text, draw_figure
    matplotlib.figure.Figure.savefig = save
    try:
        yield saved
    finally:
        matplotlib.text.Text.draw, matplotlib.figure.Figure.draw = text_draw, figure_draw
        matplotlib.figure.Figure.savefig = savefig


def _depth(a: np.ndarray, b: np.ndarray) -> float:
    """How deep two convex polygons (corners (4, 2)) overlap, in pixels: the smallest overlap
    of their projections on the sides' normals (separating axes); <= 0 when apart or touching."""
    depth = math.inf
    for poly in (a, b):
        for i in range(len(poly)):
            edge = poly[(i + 1) % len(poly)] - poly[i]
            normal = np.array([-edge[1], edge[0]]) / (np.linalg.norm(edge) or 1.0)
            pa, pb = a @ normal, b @ normal
            depth = min(depth, min(pa.max(), pb.max()) - max(pa.min(), pb.min()))
    return depth


def overlaps(texts: list[Drawn]) -> list[str]:
    """Every pair of texts overlapping by more than TOUCH pixels, said."""
    out = []
    for i, a in enumerate(texts):
        for b in texts[i + 1 :]:
            if (d := _depth(a.corners, b.corners)) > TOUCH:
                out.append(f"{a} overlaps {b} by {d:.1f} px")
    return out


def render(make) -> list[tuple]:
    """Runs ``make`` (which saves figures) while recording; what ``recording`` gives."""
    with recording() as saved:
        make()
    assert saved, "nothing was saved"
    return saved


def check_readable(saved: list[tuple]) -> None:
    """No text overlaps another in any saved figure, and no axis label says ``x[0]``; the
    count of texts checked per figure is printed."""
    problems = []
    for path, fig, texts, _ in saved:
        name = pathlib.Path(str(path)).name
        print(f"{name}: {len(texts)} texts in {len(fig.axes)} axes checked")
        problems += [f"{name}: {p}" for p in overlaps(texts)]
        for ax in fig.axes:
            labels = [ax.get_xlabel(), ax.get_ylabel(), getattr(ax, "get_zlabel", str)()]
            problems += [f"{name}: axis label {label!r} names an index" for label in labels if "[" in label]
    assert not problems, "\n".join(problems)


# ---- synthetic data (what the trainer and the robot would give) ---------------------------


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _situation(dim: int) -> list:
    start = np.array([-0.05, 0.12, 0.04])[:dim]
    return [(np.eye(dim), start), (_rot_z(0.55)[:dim, :dim], np.array([0.66, -0.2, 0.18])[:dim])]


def _demos(dim: int) -> ss.Demos:
    """reach.py's demonstrations (its own numpy generator), cut to ``dim`` dimensions."""
    d = reach.make_demos(np.random.default_rng(4), count=6, n=120)
    return ss.Demos(d.dt, d.frame_names, [
        ss.Demo.checked(x.x[:, :dim], [(f.A[:dim, :dim], f.b[:dim]) for f in x.frames]) for x in d.demos
    ])  # fmt: skip


def reproduction(dim: int = 3, n: int = 200, k: int = 4, samples: int = 3, seed: int = 1) -> Reproduction:
    """A plan of reach.py's kind in the situation: x, an attractor ahead of it with a tube that
    widens mid-way, relevance passing from the start frame to the goal, samples, and K world
    components along the attractor."""
    rng = np.random.default_rng(seed)
    (_, start), (A, b) = _situation(3)
    x = reach.reach_demo(start, A, b, n)[:, :dim]
    t = np.linspace(0.0, 2.0, n)
    bump = np.sin(np.linspace(0.0, np.pi, n))
    attractor = x + 0.02 * bump[:, None]
    cov = np.einsum("n,ij->nij", (0.01 + 0.03 * bump**2) ** 2, np.eye(dim))
    w = 1 / (1 + np.exp(-(t - 1.0) * 6))
    relevance = np.stack([1 - w, w], axis=1)
    sample_x = np.stack([x + 0.01 * rng.normal() * bump[:, None] for _ in range(samples)])
    idx = np.linspace(0, n - 1, k).astype(int)
    sigma = np.array([B @ B.T + 1e-3 * np.eye(dim + 1) for B in rng.normal(size=(k, dim + 1, dim + 1)) * 0.04])
    rep = Reproduction(
        skill="reach", model_version=1, t=t, input=t[:, None], attractor=attractor, attractor_cov=cov,
        x=x, dx=np.gradient(x, t, axis=0), ddx=np.zeros_like(x), relevance=relevance,
        relevance_axes=np.repeat(relevance[:, :, None], dim, axis=2), activations=np.full((n, k), 1 / k),
        stiffness_mode="constant", stiffness=None, sample_attractor=sample_x, sample_x=sample_x,
    )  # fmt: skip
    rep.world_mu = np.concatenate([t[idx, None], attractor[idx]], axis=1)
    rep.world_sigma = sigma
    return rep


def model(iterations: int = 60, k: int = 4) -> Model:
    """A model as the log-likelihood figure reads it: EM's history, steep then flat."""
    it = np.arange(1, iterations + 1)
    hist = 5.0 - 40 * np.exp(-it / 3)
    m = Model(**{f.name: None for f in dataclasses.fields(Model)})
    m.priors, m.log_likelihood_history = np.full(k, 1 / k), hist
    m.log_likelihood, m.iterations, m.frame_names = float(hist[-1]), iterations, ["start", "goal"]
    return m


def telemetry(plan: Reproduction, stiffness=None, every: int = 10) -> list[Telemetry]:
    """The loop's telemetry of a run of ``plan`` at 1 kHz, every ``every`` states: Running, a
    push at t = 1 s (the hand bumped up), a frame stale from 1.2 s for 0.2 s (HoldingStale:
    the clock stops), Running to the end, then Done for 0.5 s. ``stiffness(t)``: K^P (D, D)."""
    dim, dt = plan.x.shape[1], plan.t[1] - plan.t[0]
    out, clock, seq = [], 0.0, 4000
    while seq < 4000 + (plan.t[-1] + 0.7) * 1000:
        robot = (seq - 4000) / 1000
        state = ReproducerState.HoldingStale if 1.2 <= robot < 1.4 else ReproducerState.Running
        if state == ReproducerState.Running:
            clock = min(clock + every / 1000, plan.t[-1])
        if clock >= plan.t[-1]:
            state = ReproducerState.Done
        i = min(int(round(clock / dt)), len(plan.t) - 1)
        x = plan.x[i].copy()
        if 1.0 <= clock < 1.3:
            x[-1] += 0.03 * math.sin((clock - 1.0) / 0.3 * math.pi)
        kp = np.eye(dim) * 100 if stiffness is None else stiffness(clock)
        out.append(Telemetry("arm", "reach", 0, state, 1, seq, float(clock), plan.input[i], plan.attractor[i],
                             plan.attractor_cov[i], kp, x, plan.relevance[i], plan.relevance_axes[i], 0))  # fmt: skip
        seq += every
    return out


def paper_arms(z_span: float = 0.02, n: int = 300) -> dict:
    """``common.learn_and_plan``'s result for both arms: each hand circling in front of the
    torso, the box drifting, the other hand's frame the other hand turned by pi. The hands'
    heights vary by ``z_span`` only (m): clapping is nearly flat, which crowds the 3-D
    panel's short z axis."""
    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 6.0, n)
    # The box on an S path across the front, as `skill synth --task clap` moves it.
    box = (np.repeat(np.eye(3)[None], n, 0), np.stack([0.4 + 0.2 * np.sin(t / 3), 0.3 * np.sin(t / 2), 0.3 + 0.001 * t], 1))
    torso = (np.eye(3), np.array([0.0, 0.0, 0.4]))
    hands = {arm: np.stack([0.4 + 0.1 * np.sin(2 * t), side * (0.15 + 0.1 * np.cos(2 * t)),
                            0.3 + z_span / 2 * np.sin(t)], 1)
             for side, arm in ((-1, "right"), (1, "left"))}  # fmt: skip
    arms = {}
    for arm in common.ARMS:
        other = hands[common.ARMS[1 - common.ARMS.index(arm)]]
        situation = ss.Demo.checked(hands[arm], [box, torso, (np.repeat(_rot_z(np.pi)[None], n, 0), other)])
        r = np.abs(rng.normal(0.0, 0.05, size=(n, 3))) + [[0.02, 0.1, 0.8]]
        r /= r.sum(axis=1, keepdims=True)
        plan = dataclasses.replace(reproduction(3, n), t=t + 0.01, x=hands[arm] + 0.005, relevance=r,
                                   relevance_axes=np.repeat(r[:, :, None], 3, axis=2))  # fmt: skip
        arms[arm] = {"skill": f"paper-clap-{arm}", "plan": plan, "situation": situation, "names": list(common.FRAMES)}
    return arms


def live_run(arms: dict, push=None) -> common.Live:
    """``common.run_live``'s result: each hand 5 mm off its plan at joint-sim's 200 Hz, pushed
    10 cm along y during ``push`` (t0, t1)."""
    t, x = {}, {}
    for arm in common.ARMS:
        plan = arms[arm]["plan"]
        t[arm] = np.arange(0.0, plan.t[-1] - plan.t[0] + 1.0, 1 / common.POSE_RATE)
        x[arm] = common.at(t[arm], plan.t - plan.t[0], plan.x) + 0.005
        if push:
            x[arm][:, 1] += 0.1 * ((t[arm] > push[0]) & (t[arm] < push[1]))
    return common.Live(t, x, push)


# ---- the figures --------------------------------------------------------------------------


def test_the_detector_catches_overlapping_text(tmp_path):
    """The check can fail: text put on text, and crowded 3-D tick labels, are caught; rotated
    texts whose upright boxes cross but whose letters do not are not."""
    fig = matplotlib.figure.Figure(figsize=(4, 3))
    ax = fig.add_subplot()
    ax.set_title("a title")
    ax.text(0.5, 0.5, "one text", transform=ax.transAxes)
    ax.text(0.52, 0.51, "another text", transform=ax.transAxes)
    ((_, _, texts, _),) = render(lambda: fig.savefig(tmp_path / "overlap.png"))
    found = overlaps(texts)
    assert len(found) == 1 and "'one text'" in found[0] and "'another text'" in found[0], found
    with pytest.raises(AssertionError, match="overlaps"):
        check_readable([(tmp_path / "overlap.png", fig, texts, (0, 0))])

    # A 3-D axis a motion barely spans, with matplotlib's default ticks: its labels crowd.
    import mpl_toolkits.mplot3d  # noqa: F401

    fig = matplotlib.figure.Figure(figsize=(4, 4))
    ax = fig.add_subplot(projection="3d")
    ax.plot([0, 1], [0, 1], [0.30, 0.36])
    ax.set_box_aspect((1, 1, 0.08))
    ax.set_zlabel("z (m)")
    ((_, _, texts, _),) = render(lambda: fig.savefig(tmp_path / "crowded3d.png"))
    z_ticks = [t for t in texts if t.text.startswith("0.3")]
    assert len(z_ticks) >= 4, [t.text for t in texts]  # the 3-D tick labels were recorded
    assert any("0.3" in p for p in overlaps(texts)), overlaps(texts)

    # Two long texts at 45 degrees side by side: their upright boxes cross, their letters do not.
    fig = matplotlib.figure.Figure(figsize=(4, 4))
    for x0 in (0.3, 0.45):
        fig.text(x0, 0.5, "a long diagonal label", rotation=45, ha="center", va="center")
    ((_, _, texts, _),) = render(lambda: fig.savefig(tmp_path / "diagonal.png"))
    a, b = (t.corners for t in texts)
    upright = [np.r_[c.min(axis=0), c.max(axis=0)] for c in (a, b)]
    assert upright[0][2] > upright[1][0] and upright[0][3] > upright[1][1]  # the boxes cross
    assert overlaps(texts) == []
    fig.text(0.31, 0.5, "a long diagonal label", rotation=45, ha="center", va="center")
    ((_, _, texts, _),) = render(lambda: fig.savefig(tmp_path / "diagonal2.png"))
    assert len(overlaps(texts)) >= 1


def _flat(rep: Reproduction, demos: ss.Demos, by: float = 0.03) -> tuple[Reproduction, ss.Demos]:
    """The same motion with heights (z) scaled by ``by``: nearly flat, a short 3-D z axis."""
    z = np.array([1.0, 1.0, by])
    rep = dataclasses.replace(rep, x=rep.x * z, attractor=rep.attractor * z, sample_x=rep.sample_x * z)
    rep.world_mu, rep.world_sigma = None, None
    flat = [ss.Demo.checked(d.x * z, [(f.A, f.b * z) for f in d.frames]) for d in demos.demos]
    return rep, ss.Demos(demos.dt, demos.frame_names, flat)


@pytest.mark.parametrize("dim", [2, 3, "flat"])
def test_save_all_figures_are_readable(tmp_path, dim):
    rep, demos = (_flat(reproduction(3), _demos(3)) if dim == "flat" else (reproduction(dim), _demos(dim)))
    flat, dim = dim == "flat", 3 if dim == "flat" else dim
    frames = [(A, b * [1.0, 1.0, 0.03][:dim]) for A, b in _situation(dim)] if rep.world_mu is None else _situation(dim)
    saved = render(lambda: plot.save_all(tmp_path, rep, model(), demos, frames))
    assert sorted(pathlib.Path(p).name for p, *_ in saved) == ["attractor.png", "loglik.png", "paths.png",
                                                                  "relevance.png"]  # fmt: skip
    check_readable(saved)
    fig = {pathlib.Path(p).stem: f for p, f, *_ in saved}
    paths = fig["paths"]
    if dim == 3:  # the 3-D view, the top view and the side view
        assert [ax.name for ax in paths.axes] == ["3d", "rectilinear", "rectilinear"]
        view, top, side = paths.axes
        assert (view.get_xlabel(), view.get_ylabel(), view.get_zlabel()) == ("x (m)", "y (m)", "z (m)")
        assert (top.get_xlabel(), top.get_ylabel()) == ("x (m)", "y (m)")
        assert (side.get_xlabel(), side.get_ylabel()) == ("x (m)", "z (m)")
        if flat:  # too short for two tick labels: one, inside the axis's limits
            (z,) = view.zaxis.get_majorticklocs()
            assert view.get_zlim()[0] <= z <= view.get_zlim()[1]
        else:
            assert len(view.zaxis.get_majorticklocs()) > 1
        # The side view draws x against z: the reproduction's own points.
        assert any(line.get_xydata().shape == (200, 2) and np.allclose(line.get_xydata(), rep.x[:, [0, 2]])
                   for line in side.lines)  # fmt: skip
    else:
        assert [(ax.get_xlabel(), ax.get_ylabel()) for ax in paths.axes] == [("x (m)", "y (m)")]
    assert [ax.get_ylabel() for ax in fig["attractor"].axes] == ["x (m)", "y (m)", "z (m)"][:dim]
    assert fig["attractor"].axes[-1].get_xlabel() == "t (s)"
    assert fig["relevance"].axes[0].get_xlabel() == "t (s)"


def test_paths_2d_of_3d_data_and_command_line_figures(tmp_path):
    """``paths`` with explicit dims (the command line's --dims) and a model alone."""
    saved = render(lambda: [
        plot.save_all(tmp_path / "xz", reproduction(3), demos=_demos(3), frames=_situation(3), dims=(0, 2)),
        plot.save_all(tmp_path / "m", model=model(300)),
    ])  # fmt: skip
    check_readable(saved)
    (_, xz, *_), *_ = saved
    assert (xz.axes[0].get_xlabel(), xz.axes[0].get_ylabel()) == ("x (m)", "z (m)")


@pytest.mark.parametrize("variable", [False, True])
def test_live_marks_pushes_and_lifecycle_states(tmp_path, variable):
    plan = reproduction(3)
    stiffness = (lambda t: np.diag([100.0 + 50 * t, 100.0, 200.0 - 30 * t])) if variable else None
    samples = telemetry(plan, stiffness)
    saved = render(lambda: plot.live(samples, plan, tmp_path / "live.png", pushes=[(1.0, "push: 10 N up")]))
    check_readable(saved)
    ((_, fig, *_),) = saved
    axes = fig.axes
    assert len(axes) == 3 + 1 + int(variable)  # x, y, z, the skill's clock (and K^P)
    assert [ax.get_ylabel() for ax in axes[:3]] == ["x (m)", "y (m)", "z (m)"]
    assert axes[3].get_ylabel() == "skill's clock t (s)"
    assert axes[-1].get_xlabel().startswith("robot time (s)")
    if variable:
        assert axes[-1].get_ylabel() == "stiffness (N/m)"
    # The states' bands: Running, HoldingStale 0.2 s at 1.2 s of robot time, Running, Done.
    bands = [p for p in axes[0].patches if type(p).__name__ == "Rectangle"]
    spans = [(round(b.get_x(), 3), round(b.get_x() + b.get_width(), 3)) for b in bands]
    assert len(spans) == 4 and spans[1] == (1.2, 1.4), spans
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert [s for s in legend if s.startswith("state: ")] == ["state: Running", "state: HoldingStale", "state: Done"]
    # The push: a vertical line where the skill's clock passed 1 s, named in the legend.
    first = next(s for s in samples if s.t >= 1.0)
    at = (first.state_seq - samples[0].state_seq) / 1000
    verticals = [ln for ln in axes[0].lines if np.ptp(ln.get_xdata()) == 0 and len(ln.get_xdata()) == 2]
    assert [float(ln.get_xdata()[0]) for ln in verticals] == [pytest.approx(at)]
    assert "push: 10 N up" in legend
    # While holding, the plan stays where the clock stopped.
    plan_line = next(ln for ln in axes[0].lines if ln.get_label().startswith("plan x"))
    held = (plan_line.get_xdata() >= 1.2) & (plan_line.get_xdata() < 1.4)
    assert held.sum() > 5 and np.ptp(plan_line.get_ydata()[held]) == 0


def test_live_refuses_what_it_cannot_draw():
    plan = reproduction(3)
    samples = telemetry(plan)
    other_arm = dataclasses.replace(samples[1], effector=1, skill="other")
    with pytest.raises(ss.InvalidInput, match="keep one arm's samples"):
        plot.live([samples[0], other_arm], plan)
    restarted = dataclasses.replace(samples[1], state_seq=3)
    with pytest.raises(ss.InvalidInput, match="state_seq goes back at sample 1"):
        plot.live([samples[0], restarted], plan)


def test_reach_example_figures_are_readable(tmp_path):
    """reach.py's figures function on its own kind of data: save_all's and the live run."""
    plan = reproduction(3)
    demos = _demos(3)
    saved = render(lambda: reach.figures(tmp_path, plan, model(), demos, _situation(3), telemetry(plan), 1.0))
    assert sorted(pathlib.Path(p).name for p, *_ in saved) == ["attractor.png", "live.png", "loglik.png",
                                                                  "paths.png", "relevance.png"]  # fmt: skip
    check_readable(saved)
    live = next(f for p, f, *_ in saved if pathlib.Path(p).name == "live.png")
    assert any(t.get_text().startswith("push: 10 N up for 0.1 s") for t in live.legends[0].get_texts())


@pytest.mark.parametrize("z_span", [0.02, 0.3])
def test_paper_figures_are_readable(tmp_path, z_span):
    """The Fig. 5 panels (clap.png, track.png with its shaded sides, sweep.png per axis), the
    live figures (with and without a push) and clap's Fig. 6 push figure; a nearly flat and a
    tall motion (the 3-D panel's z axis short or long)."""
    arms = paper_arms(z_span)
    t = arms["right"]["plan"].t - arms["right"]["plan"].t[0]
    free, pushed = live_run(arms), live_run(arms, (0.5, 1.5))
    saved = render(lambda: [
        common.figure("clap", arms, tmp_path),
        common.figure("track", arms, tmp_path, **track.shading(arms)),
        common.figure("sweep", arms, tmp_path, per_axis=True),
        common.live_figure(tmp_path / "clap-live.png", arms, free),
        common.live_figure(tmp_path / "clap-pushed-live.png", arms, pushed),
        common.live_figure(tmp_path / "track-live.png", arms, free, **track.shading(arms, t)),
        clap.push_figure(tmp_path / "clap-push.png", free, pushed, "left"),
    ])  # fmt: skip
    check_readable(saved)
    for path, _, texts, (w, h) in saved:
        # Saved without a tight box: a text outside the canvas would be cut off.
        for t in texts:
            lo, hi = t.corners.min(axis=0), t.corners.max(axis=0)
            assert lo[0] >= -TOUCH and lo[1] >= -TOUCH and hi[0] <= w + TOUCH and hi[1] <= h + TOUCH, f"{path}: {t} is cut off"
    panel = next(f for p, f, *_ in saved if pathlib.Path(p).name == "clap.png")
    view = next(ax for ax in panel.axes if ax.name == "3d")
    assert (view.get_xlabel(), view.get_ylabel(), view.get_zlabel()) == ("x (m)", "y (m)", "z (m)")
