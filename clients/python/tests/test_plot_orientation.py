"""The hands' orientation in the offline paths figure, headless (matplotlib's Agg backend): the
local x, y, z axes drawn as short red, green and blue lines along the path at a few samples,
from the reproduction's ``q`` and the demos' ``q``; nothing of the kind without orientation."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from skillspring import plot  # noqa: E402
from skillspring.data import Demo, Demos, Reproduction, rotation_from_quaternion  # noqa: E402

N = 40
COLORS = {"red": 0, "green": 1, "blue": 2}  # the local axis each colour draws


def turning(n: int = N) -> np.ndarray:
    """A quarter turn about z, then a quarter about x, as unit quaternions (x, y, z, w)."""
    a = np.linspace(0, np.pi / 2, n)
    about_z = np.c_[np.zeros(n), np.zeros(n), np.sin(a / 2), np.cos(a / 2)]
    about_x = np.array([np.sin(np.pi / 8), 0, 0, np.cos(np.pi / 8)])
    # q ⊗ about_x, Hamilton product.
    x1, y1, z1, w1 = about_z.T
    x2, y2, z2, w2 = about_x
    return np.c_[w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2, w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                 w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2, w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2]  # fmt: skip


def reproduction(dim: int, q) -> Reproduction:
    t = np.arange(1, N + 1) * 0.01
    x = np.zeros((N, dim))
    x[:, 0], x[:, 1] = np.linspace(0, 0.5, N), np.sin(np.linspace(0, 3, N)) * 0.2
    rows = lambda w: np.zeros((N, w))  # noqa: E731
    return Reproduction(
        skill="turn", model_version=1, t=t, input=t[:, None], attractor=x + 0.01,
        attractor_cov=np.repeat(np.eye(dim)[None] * 1e-4, N, 0), x=x, dx=rows(dim), ddx=rows(dim),
        relevance=np.ones((N, 1)), relevance_axes=None, activations=np.ones((N, 1)),
        stiffness_mode="constant", stiffness=None, sample_attractor=np.zeros((0, N, dim)),
        sample_x=np.zeros((0, N, dim)), q=q,
    )  # fmt: skip


def axis_lines(ax) -> list:
    """(colour, start, end) of every two-point line in an orientation colour."""
    out = []
    for line in ax.lines:
        color = line.get_color()
        if color in COLORS:
            xyz = np.array(line.get_data_3d() if hasattr(line, "get_data_3d") else line.get_data()).T
            if len(xyz) == 2:
                out.append((color, xyz[0], xyz[1]))
    return out


@pytest.mark.parametrize("dim", [2, 3])
def test_the_reproductions_orientation_is_drawn_as_its_local_axes(dim, tmp_path):
    q = turning()
    rep = reproduction(dim, q)
    fig = plot.paths(reproduction=rep)
    ax = fig.axes[0]
    drawn = axis_lines(ax)
    starts = {tuple(np.round(s, 12)) for _, s, _ in drawn}
    assert 4 <= len(starts) <= 8 and len(drawn) == 3 * len(starts), len(drawn)
    dims = (0, 1, 2) if dim == 3 else (0, 1)
    lengths = []
    for color, start, end in drawn:
        # From a sample of the path, along that sample's local axis (projected on the view),
        # every axis as long as the others.
        n = int(np.argmin(np.linalg.norm(rep.x[:, list(dims)] - start[: len(dims)], axis=1)))
        assert np.allclose(start[: len(dims)], rep.x[n, list(dims)])
        axis = rotation_from_quaternion(q[n])[list(dims), COLORS[color]]
        step = end[: len(dims)] - start[: len(dims)]
        if np.linalg.norm(axis) > 0.1:
            lengths.append(np.linalg.norm(step) / np.linalg.norm(axis))
            assert np.allclose(step, lengths[-1] * axis), (color, n)
    assert len(lengths) >= len(starts) * 2 and np.ptp(lengths) < 1e-9 * max(lengths) and min(lengths) > 0
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "hand's z axis (orientation)" in legend
    fig.savefig(tmp_path / "turn.png", dpi=60)
    assert (tmp_path / "turn.png").stat().st_size > 1000
    # The same plan without orientation draws none of them.
    plain = plot.paths(reproduction=reproduction(dim, None)).axes[0]
    assert axis_lines(plain) == []
    assert "hand's z axis (orientation)" not in [t.get_text() for t in plain.get_legend().get_texts()]


def test_the_demos_orientation_is_drawn_and_survives_a_save(tmp_path):
    rep = reproduction(3, None)
    frames = [(np.eye(3), np.zeros(3))]
    demos = Demos(0.01, ["start"], [Demo.checked(rep.x + 0.05 * k, frames, q=turning()) for k in range(2)])
    ax = plot.paths(demos).axes[0]
    assert len(axis_lines(ax)) >= 2 * 3 * 4
    written = plot.save_all(tmp_path, demos=demos)
    assert [p.name for p in written] == ["paths.png"]
