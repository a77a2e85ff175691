"""skillspring.render: a recording of two Panda arms (the Panda of gymnasium-robotics, attached
twice with MjSpec as skillspring-mujoco's scene is) drawn offscreen to PNG frames and a GIF, and
the errors a bad recording gets. The pictures need OSMesa (Debian's libosmesa6): without it
those tests skip with the reason, except under CI=true, where deploy/test.sh installs it and a
skip would hide a broken render step."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import skip_or_fail

from skillspring import InvalidInput, render

# The arm's joints in a comfortable pose (7 arm joints, 2 fingers), and a second pose with
# each arm turned 1 rad outwards about its base: the two frames the pictures must tell apart.
HOME = [0.0, -0.5, 0.0, -2.2, 0.0, 1.7, 0.785, 0.02, 0.02]
TURN = 1.0
RATE_HZ = 50
SECONDS = 1.0


def _panda_assets() -> Path:
    # find_spec, not import: gymnasium_robotics prints a notice on import.
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        skip_or_fail("gymnasium-robotics is not installed (tests/python/requirements.txt pins it)")
    return Path(spec.submodule_search_locations[0]) / "envs" / "assets" / "kitchen_franka" / "franka_assets"


def _panda(mujoco, assets: Path):
    """One Panda as an MjSpec, its meshes at absolute paths (assets.xml's meshdir is relative to
    the kitchen model that includes it)."""
    xml = (
        f'<mujoco><compiler angle="radian" inertiafromgeom="auto" inertiagrouprange="3 5"/>'
        f'<include file="{assets}/assets.xml"/>'
        f'<worldbody><body name="base"><include file="{assets}/chain.xml"/></body></worldbody></mujoco>'
    )
    arm = mujoco.MjSpec.from_string(xml)
    for mesh in arm.meshes:
        file = Path(mesh.file)
        mesh.file = str(assets / "meshes" / file.parent.name / file.name)
    arm.meshdir = ""
    arm.nuser_actuator = -1  # its actuators are not included; keeps attach from warning
    return arm


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    """A two-arm scene and one second at 50 Hz of both arms turning outwards."""
    mujoco = render._mujoco()  # MUJOCO_GL chosen before mujoco's first import
    assets = _panda_assets()
    scene = mujoco.MjSpec()
    scene.worldbody.add_light(pos=[0, 0, 3], dir=[0, 0, -1])
    scene.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2, 2, 0.1], rgba=[0.3, 0.3, 0.35, 1])
    for side, y in (("left", 0.25), ("right", -0.25)):
        scene.worldbody.add_frame(pos=[0, y, 0]).attach_body(_panda(mujoco, assets).body("base"), f"{side}/", "")
    model = scene.compile()
    assert model.nq == 2 * len(HOME)
    work = tmp_path_factory.mktemp("render")
    (work / "scene.xml").write_text(scene.to_xml())
    joints = [model.joint(i).name for i in range(model.njnt)]
    lines = [json.dumps({"scene": "scene.xml", "nq": model.nq, "joints": joints, "rate_hz": RATE_HZ})]
    for k in range(int(SECONDS * RATE_HZ) + 1):
        left, right = list(HOME), list(HOME)
        left[0], right[0] = TURN * k / (SECONDS * RATE_HZ), -TURN * k / (SECONDS * RATE_HZ)
        lines.append(json.dumps({"t": k / RATE_HZ, "qpos": left + right}))
    path = work / "two-arms.rec.jsonl"
    path.write_text("\n".join(lines) + "\n")
    return path


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "skillspring.render", *args],
                          capture_output=True, text=True, timeout=120)  # fmt: skip


def _need_osmesa() -> None:
    reason = render.osmesa_missing()
    if reason:
        skip_or_fail(reason)


def _arm_pixels(image: np.ndarray) -> np.ndarray:
    """Where the arms' near-white paint (rgba .95 .99 .92) is, shaded: the sky is black and the
    lit floor under 80 in every channel, so an empty or mis-aimed picture has none."""
    return image.min(axis=2) > 100


def test_png_frames_show_both_arms_and_follow_qpos(recording, tmp_path):
    _need_osmesa()
    from PIL import Image

    done = _cli(str(recording), "--frames", "0,1", "--out", str(tmp_path), "--width", "320", "--height", "240")
    assert done.returncode == 0, done.stderr
    paths = [Path(p) for p in done.stdout.split()]
    assert [p.name for p in paths] == ["frame-0.000s.png", "frame-1.000s.png"]
    images = []
    for path in paths:
        with Image.open(path) as png:
            assert png.format == "PNG" and png.size == (320, 240)
            images.append(np.asarray(png.convert("RGB")))
    shares = [float(np.mean(_arm_pixels(im))) for im in images]
    changed = float(np.mean(np.abs(images[0].astype(int) - images[1].astype(int)).max(axis=2) > 30))
    print(f"arm pixels {shares[0]:.1%} and {shares[1]:.1%}; pixels changed between the poses {changed:.1%}")
    assert min(shares) > 0.01, "the arms are not in the picture"
    assert changed > 0.02, "turning both arms by 1 rad did not change the picture"

    # Each side in its half: from the front (azimuth 180), the left arm (y = +0.25) is on the
    # image's right. Turned outwards, each arm's paint moves further out on its own side.
    def columns(im):
        cols = np.nonzero(_arm_pixels(im).any(axis=0))[0]
        return cols.min(), cols.max()

    (lo0, hi0), (lo1, hi1) = columns(images[0]), columns(images[1])
    print(f"arm columns: home {lo0}-{hi0}, turned {lo1}-{hi1} of 320")
    assert lo1 < lo0 - 10 and hi1 > hi0 + 10, "the arms did not spread apart in the picture"


def test_gif_is_the_recording_at_the_fps_asked(recording, tmp_path):
    _need_osmesa()
    from PIL import Image

    gif = tmp_path / "two-arms.gif"
    done = _cli(str(recording), "--gif", str(gif), "--fps", "10", "--width", "160", "--height", "120")
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == [str(gif)]
    with Image.open(gif) as anim:
        assert anim.format == "GIF" and anim.size == (160, 120)
        assert anim.n_frames == int(SECONDS * 10) + 1
        frames = []
        for i in (0, anim.n_frames - 1):
            anim.seek(i)
            frames.append(np.asarray(anim.convert("RGB")).astype(int))
            assert anim.info["duration"] == 100
    assert np.mean(np.abs(frames[0] - frames[1]).max(axis=2) > 30) > 0.02, "the GIF does not move"


def test_nearest_sample(recording):
    rec = render.load_recording(recording)
    assert rec.scene == recording.parent / "scene.xml"
    assert [rec.index_at(t) for t in (0.0, 0.009, 0.011, 0.5, 1.0, 1.009)] == [0, 0, 1, 25, 50, 50]
    with pytest.raises(InvalidInput, match="outside"):
        rec.index_at(1.02)


def _write(tmp_path: Path, lines: list[str]) -> Path:
    path = tmp_path / f"bad{len(list(tmp_path.glob('bad*')))}.rec.jsonl"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_bad_recordings_name_the_file_and_line(recording, tmp_path):
    good = recording.read_text().splitlines()
    header = json.loads(good[0])
    header["scene"] = str(recording.parent / "scene.xml")
    head = json.dumps(header)
    missing = tmp_path / "nope.jsonl"
    cases = [
        ([str(missing), "--frames", "0"], f"cannot read recording {missing}"),
        ([str(_write(tmp_path, [head, good[1], "{not json"])), "--frames", "0"], "line 3: not JSON"),
        ([str(_write(tmp_path, [head, good[1], good[2], '{"t": 0.1, "qpos": [1, 2]}'])), "--frames", "0"],
         "line 4: qpos must be a list of nq = 18 numbers"),
        ([str(_write(tmp_path, [head, good[2], good[1]])), "--frames", "0"], "line 3: t = 0 s goes back"),
        ([str(_write(tmp_path, [head, '{"t": NaN, "qpos": []}'])), "--frames", "0"], "line 2: t must be a finite"),
        ([str(_write(tmp_path, ['{"nq": 18}'])), "--frames", "0"], "line 1: the header has no 'scene'"),
        ([str(recording), "--frames", "2.5"], "time 2.5 s is outside"),
        ([str(recording)], "nothing to render"),
    ]  # fmt: skip
    for args, message in cases:
        done = _cli(*args)
        assert done.returncode == 2 and message in done.stderr, (args, done.stderr)


def test_a_last_line_cut_short_is_left_out_and_an_earlier_one_is_an_error(recording, tmp_path):
    good = recording.read_text().splitlines()
    header = json.loads(good[0])
    header["scene"] = str(recording.parent / "scene.xml")
    cut = tmp_path / "cut.rec.jsonl"
    # As a killed recorder leaves it: the last sample half written, no newline.
    cut.write_text("\n".join([json.dumps(header), good[1], good[2], good[3][:20]]))
    with pytest.warns(UserWarning, match="line 4: cut short"):
        rec = render.load_recording(cut)
    assert len(rec.t) == 2
    # The same line with its newline was written whole: it is an error.
    cut.write_text("\n".join([json.dumps(header), good[1], good[2], good[3][:20]]) + "\n")
    with pytest.raises(InvalidInput, match="line 4: not JSON"):
        render.load_recording(cut)


def test_a_scene_that_does_not_fit_is_refused(recording, tmp_path):
    lines = recording.read_text().splitlines()
    header = json.loads(lines[0])
    header["scene"] = str(recording.parent / "scene.xml")
    header["joints"] = header["joints"] + ["torso:joint1"]
    done = _cli(str(_write(tmp_path, [json.dumps(header), *lines[1:]])), "--frames", "0")
    assert done.returncode == 1 and "has no joint 'torso:joint1'" in done.stderr, done.stderr
    header["scene"] = str(tmp_path / "missing.xml")
    done = _cli(str(_write(tmp_path, [json.dumps(header), *lines[1:]])), "--frames", "0")
    assert done.returncode == 1 and "missing.xml" in done.stderr and "does not load" in done.stderr, done.stderr


def test_without_osmesa_the_error_says_what_to_install(recording, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    monkeypatch.setattr(render.ctypes.util, "find_library", lambda name: None)
    assert render.main([str(recording), "--frames", "0", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert "libosmesa6" in err and "apt-get install libosmesa6" in err, err
    assert not list(tmp_path.glob("*.png"))
