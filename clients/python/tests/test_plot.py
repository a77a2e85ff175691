"""skillspring.plot on data made by the `skill` binary (synth -> train -> reproduce): every figure
is written, is a real PNG with something drawn, and shows what it claims (ellipses, bands,
relevance, log-likelihood); the command line writes the files and fails cleanly on bad ones."""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys

import matplotlib.image
import matplotlib.text
import numpy as np
import pytest

from skillspring import plot
from skillspring.data import Model, Reproduction, load_demos, save_frames
from skillspring.errors import InvalidInput

PY_ROOT = pathlib.Path(__file__).resolve().parents[1]  # clients/python
REPO = pathlib.Path(__file__).resolve().parents[3]
SKILL = pathlib.Path(os.environ.get("SKILL_BIN") or REPO / "target" / "release" / "skill")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
K = 3


def _skill(*args):
    r = subprocess.run([str(SKILL), *map(str, args)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, f"skill {' '.join(map(str, args))} failed: {r.stderr}"
    return r


def _situation(dim: int) -> list:
    """A new situation (start at the origin, goal turned and moved, distractor elsewhere)."""
    c, s = np.cos(0.6), np.sin(0.6)
    rot = np.eye(dim)
    rot[:2, :2] = [[c, -s], [s, c]]
    goal = np.zeros(dim)
    goal[:2] = [0.6, 0.4]
    far = np.full(dim, 0.3)
    far[1] = 0.9
    return [(np.eye(dim), np.zeros(dim)), (rot, goal), (np.eye(dim), far)]


def _make(tmp: pathlib.Path, dim: int) -> dict:
    """demos -> model -> reproduction with the real binary; the files' paths."""
    demos, model = tmp / f"d{dim}.demos.json", tmp / f"d{dim}.model.json"
    frames, repro = tmp / f"d{dim}.frames.json", tmp / f"d{dim}.repro.json"
    _skill("synth", "--dim", dim, "--demos", 4, "--samples", 80, "-o", demos)
    _skill("train", demos, "--components", K, "-o", model)
    save_frames(frames, _situation(dim))
    x0 = ",".join(["0.02"] * dim)
    _skill("reproduce", model, "--frames", frames, f"--x0={x0}", "--samples", 3, "-o", repro)
    return {"demos": demos, "model": model, "frames": frames, "repro": repro}


def with_world(rep: Reproduction, k: int = K, spread: float = 0.04) -> Reproduction:
    """The reproduction with made-up world components (K, V) / (K, V, V), positive definite,
    placed along the attractor, as the trainer's reproductions carry (a .repro.json does not)."""
    n, d = rep.x.shape
    u = rep.input.shape[1]
    idx = np.linspace(0, n - 1, k).astype(int)
    rng = np.random.default_rng(3)
    sigma = np.zeros((k, u + d, u + d))
    for i in range(len(idx)):
        B = rng.normal(size=(u + d, u + d)) * spread
        sigma[i] = B @ B.T + 1e-3 * np.eye(u + d)
    rep.world_mu = np.concatenate([rep.input[idx], rep.attractor[idx]], axis=1)
    rep.world_sigma = sigma
    return rep


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    if not SKILL.is_file():
        pytest.fail(f"the skill binary is not built at {SKILL}: run `cargo build --release --workspace` (deploy/test.sh does), or set SKILL_BIN")
    tmp = tmp_path_factory.mktemp("plotdata")
    return {2: _make(tmp, 2), 3: _make(tmp, 3)}


def _image(path: pathlib.Path) -> np.ndarray:
    """The PNG's pixels (H, W, 3) after checking it is a PNG with something drawn on it."""
    assert path.is_file(), path
    assert path.read_bytes()[:8] == PNG_MAGIC, f"{path} is not a PNG"
    img = matplotlib.image.imread(path)[..., :3]
    assert img.shape[0] > 200 and img.shape[1] > 300, img.shape
    non_white = float(np.mean(img.min(axis=2) < 0.92))
    rgb = (img * 255).astype(np.uint32)
    colors = len(np.unique(rgb[..., 0] << 16 | rgb[..., 1] << 8 | rgb[..., 2]))
    assert non_white > 0.02, f"{path} is nearly blank ({non_white:.3%} non-white)"
    assert colors > 50, f"{path} has only {colors} colors"
    return img


def _orange(img: np.ndarray) -> int:
    """How many pixels have the GMM's orange hue (tab:orange, possibly faded on white)."""
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(np.sum((r > 0.9) & (r - b > 0.2) & (g > b + 0.08) & (r - g > 0.08)))


def test_save_all_2d_writes_every_figure(files, tmp_path):
    f = files[2]
    rep = with_world(Reproduction.load(f["repro"]))
    model, demos = Model.load(f["model"]), load_demos(f["demos"])
    frames = plot.load_frames(f["frames"])
    out = tmp_path / "figs" / "nested"
    written = plot.save_all(out, rep, model, demos, frames, prefix="r_")
    names = sorted(p.name for p in written)
    assert names == ["r_attractor.png", "r_loglik.png", "r_paths.png", "r_relevance.png"]
    for p in written:
        _image(p)
    # Only what the inputs allow: a model alone gives its log-likelihood only.
    assert [p.name for p in plot.save_all(tmp_path / "m", model=model)] == ["loglik.png"]
    assert [p.name for p in plot.save_all(tmp_path / "d", demos=demos, fmt="svg")] == ["paths.svg"]


def test_paths_2d_draws_the_gmm_ellipses(files, tmp_path):
    f = files[2]
    bare = Reproduction.load(f["repro"])
    rep = with_world(Reproduction.load(f["repro"]))
    demos = load_demos(f["demos"])
    frames = plot.load_frames(f["frames"])
    fig = plot.paths(demos, rep, frames)
    ax = fig.axes[0]
    ellipses = [p for p in ax.patches if type(p).__name__ == "Ellipse"]
    assert len(ellipses) == 2 * K  # 1 and 2 std per component
    # The 1-std ellipse of component 0 has the axes of its output covariance's eigenvalues.
    lam = np.linalg.eigvalsh(rep.world_sigma[0, 1:, 1:])
    one = ellipses[0]
    assert np.allclose(sorted([one.width, one.height]), 2 * np.sqrt(lam), rtol=1e-6)
    assert np.allclose(one.center, rep.world_mu[0, 1:])
    assert np.allclose(ellipses[1].width, 2 * one.width)
    # The reproduction x is drawn as given, and the legend names the frames.
    assert any(line.get_xydata().shape == rep.x.shape and np.allclose(line.get_xydata(), rep.x)
               for line in ax.lines)  # fmt: skip
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert {"frame: start", "frame: goal", "frame: distractor", "reproduction x"} <= set(legend)
    with_gmm, without = tmp_path / "with.png", tmp_path / "without.png"
    fig.savefig(with_gmm, dpi=80)
    plot.paths(demos, bare, frames).savefig(without, dpi=80)
    assert _orange(_image(with_gmm)) > _orange(_image(without)) + 500
    # Another pair of dimensions, and bad ones.
    assert plot.paths(reproduction=rep, dims=(1, 0)).axes[0].get_xlabel() == "y (m)"
    with pytest.raises(ValueError):
        plot.paths(reproduction=rep, dims=(0, 2))


def test_paths_3d_draws_ellipsoids(files, tmp_path):
    f = files[3]
    rep = with_world(Reproduction.load(f["repro"]))
    fig = plot.paths(load_demos(f["demos"]), rep, plot.load_frames(f["frames"]), title="3-D")
    ax = fig.axes[0]
    assert ax.name == "3d"
    wires = [c for c in ax.collections if type(c).__name__ == "Line3DCollection"]
    assert len(wires) == K
    fig.savefig(tmp_path / "p3.png", dpi=80)
    assert _orange(_image(tmp_path / "p3.png")) > 100
    # Explicit dims give a 2-D projection of the 3-D data.
    flat = plot.paths(reproduction=rep, dims=(0, 2)).axes[0]
    assert flat.name != "3d" and flat.get_ylabel() == "z (m)"
    assert len([p for p in flat.patches if type(p).__name__ == "Ellipse"]) == 2 * K


def test_attractor_tube_band_is_two_std(files):
    rep = Reproduction.load(files[3]["repro"])
    fig = plot.attractor_tube(rep)
    assert len(fig.axes) == 3
    std = np.sqrt(rep.attractor_cov[:, 2, 2])
    ax = fig.axes[2]
    band = ax.collections[0].get_paths()[0].vertices[:, 1]
    assert np.isclose(band.max(), np.max(rep.attractor[:, 2] + 2 * std))
    assert np.isclose(band.min(), np.min(rep.attractor[:, 2] - 2 * std))
    ys = [line.get_ydata() for line in ax.lines]
    assert any(np.allclose(y, rep.x[:, 2]) for y in ys)
    assert any(np.allclose(y, rep.attractor[:, 2]) for y in ys)
    assert sum(np.allclose(y, s[:, 2]) for y in ys for s in rep.sample_x) == len(rep.sample_x) == 3


def test_relevance_names_and_values(files):
    rep = Reproduction.load(files[2]["repro"])
    names = Model.load(files[2]["model"]).frame_names
    ax = plot.relevance(rep, names).axes[0]
    assert ax.get_ylim() == (0.0, 1.0)
    assert [t.get_text() for t in ax.get_legend().get_texts()] == names
    lines = plot.relevance(rep, names, stacked=False).axes[0].lines
    for j, line in enumerate(lines):
        assert np.allclose(line.get_ydata(), rep.relevance[:, j])
    assert len(lines) == rep.relevance.shape[1]


def test_log_likelihood_curve_and_final_value(files):
    model = Model.load(files[2]["model"])
    fig = plot.log_likelihood(model)
    ax = fig.axes[0]
    assert np.allclose(ax.lines[0].get_ydata(), model.log_likelihood_history)
    texts = [t.get_text() for t in fig.findobj(matplotlib.text.Text)]  # the inset's too
    assert any(f"{model.log_likelihood_history[-1]:.6g}" in t for t in texts), texts


def _cli(*args):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(PY_ROOT), os.environ.get("PYTHONPATH", "")]))
    return subprocess.run([sys.executable, "-m", "skillspring.plot", *map(str, args)],
                          capture_output=True, text=True, env=env, timeout=60)  # fmt: skip


def test_cli_writes_the_figures(files, tmp_path):
    f = files[2]
    r = _cli("--model", f["model"], "--repro", f["repro"], "--demos", f["demos"],
             "--frames", f["frames"], "--out", tmp_path / "out", "--prefix", "c_")  # fmt: skip
    assert r.returncode == 0, r.stderr
    printed = [pathlib.Path(line) for line in r.stdout.splitlines()]
    assert sorted(p.name for p in printed) == ["c_attractor.png", "c_loglik.png", "c_paths.png",
                                               "c_relevance.png"]  # fmt: skip
    for p in printed:
        _image(p)
    assert "save_npz" in r.stderr  # a .repro.json has no world components: says how to get them
    # A reproduction saved with its world components: the ellipses are drawn, no note.
    npz = tmp_path / "rep.npz"
    with_world(Reproduction.load(f["repro"])).save_npz(npz)
    r = _cli("--repro", npz, "--out", tmp_path / "npz", "--format", "svg")
    assert r.returncode == 0, r.stderr
    assert "save_npz" not in r.stderr
    svg = tmp_path / "npz" / "paths.svg"
    assert pathlib.Path(r.stdout.splitlines()[0]) == svg and "<svg" in svg.read_text()[:500]


@pytest.mark.parametrize("case", ["missing", "bad_json", "wrong_kind", "mismatch"])
def test_cli_bad_files_exit_2_with_one_line(files, tmp_path, case):
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    args = {
        "missing": ["--model", tmp_path / "nope.model.json", "--repro", files[2]["repro"]],
        "bad_json": ["--model", bad],
        "wrong_kind": ["--repro", files[2]["model"]],  # a model where a reproduction goes
        "mismatch": ["--model", files[3]["model"], "--repro", files[2]["repro"]],
    }[case]
    r = _cli(*args, "--out", tmp_path / "out")
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("skillspring.plot: error:"), r.stderr
    assert r.stdout == ""
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_without_matplotlib_import_works_and_plot_says_how_to_install():
    code = (
        "import sys; sys.modules['matplotlib'] = None\n"
        "import skillspring, skillspring.plot as p\n"
        "try:\n    p.relevance(None)\nexcept ImportError as e:\n    print(e)\n"
    )
    env = dict(os.environ, PYTHONPATH=str(PY_ROOT))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "skillspring.plot needs matplotlib: pip install 'skillspring[plot]'"


def test_live_draws_telemetry_against_the_plan(files, tmp_path):
    from skillspring.data import Telemetry
    from skillspring.wire import ReproducerState

    rep = Reproduction.load(files[2]["repro"])
    n = rep.t.size
    samples = [
        Telemetry("arm", "reach", 0, ReproducerState.Running, 1, i, float(rep.t[i]), rep.input[i], rep.attractor[i], rep.attractor_cov[i],
                  np.eye(2) * 100, rep.x[i] + 0.01, np.full(rep.relevance.shape[1], 0.5), rep.relevance_axes[i], 0)
        for i in range(0, n, 5)
    ]  # fmt: skip
    fig = plot.live(samples, rep)
    lines = {ln.get_label(): ln for ln in fig.axes[0].get_lines()}
    assert np.allclose(lines["x (robot)"].get_ydata(), [s.x[0] for s in samples])
    # The plan where the skill's clock was at each sample (here every 5th step of the plan).
    assert np.allclose(lines["plan x at the skill's clock"].get_ydata(), rep.x[::5, 0])
    path = plot.live(samples, rep, tmp_path / "live.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(InvalidInput):
        plot.live([], rep)
