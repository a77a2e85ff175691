"""Pictures of a MuJoCo run, after it: PNG frames and an animated GIF of what
``skillspring-mujoco --record FILE`` wrote, rendered offscreen.

The 1 kHz loop never renders (on two cores it would starve both loops); it records the joint
positions at 30-100 Hz, and this module draws them afterwards. The recording is JSON lines:

- line 1, the header: ``{"scene": PATH, "nq": N, "joints": [NAME, ...], "rate_hz": R}``, where
  PATH is the MJCF file of the simulated scene (relative paths are read from the recording's
  folder), N the length of its ``qpos`` and ``joints`` names of joints the scene must have;
- every other line, one sample: ``{"t": SECONDS, "qpos": [N numbers]}``, ``t`` not decreasing.

Offscreen rendering is MuJoCo's OSMesa backend (``MUJOCO_GL=osmesa``, set here when unset,
before mujoco is imported), which needs Debian's ``libosmesa6``. Another backend
(``MUJOCO_GL=egl``) is used as given.

>>> from skillspring import render
>>> rec = render.load_recording("clap.rec.jsonl")
>>> render.save_frames(rec, [1.0, 2.5], "figs")     # figs/frame-1.000s.png, figs/frame-2.500s.png
>>> render.save_gif(rec, "figs/clap.gif", fps=20)
"""

from __future__ import annotations

import argparse
import ctypes.util
import dataclasses
import json
import math
import os
import sys
import warnings
from pathlib import Path
from typing import Sequence

import numpy as np

from .errors import InvalidInput, SkillspringError


class RenderError(SkillspringError, RuntimeError):
    """The recording cannot be drawn: its scene does not load or fit it, or there is no
    offscreen OpenGL (the message says what to install)."""


@dataclasses.dataclass(frozen=True)
class Recording:
    """A recording as read: ``t`` (S,) seconds, ``qpos`` (S, nq)."""

    path: Path
    scene: Path
    nq: int
    joints: list[str]
    rate_hz: float
    t: np.ndarray
    qpos: np.ndarray

    def index_at(self, t: float) -> int:
        """The sample nearest to time ``t``; refused outside the recording by more than half a
        sample period."""
        slack = 0.5 / self.rate_hz
        if not (self.t[0] - slack <= t <= self.t[-1] + slack):
            raise InvalidInput(f"time {t:g} s is outside {self.path} ({self.t[0]:g} to {self.t[-1]:g} s)")
        i = int(np.searchsorted(self.t, t))
        if i == len(self.t) or (i > 0 and t - self.t[i - 1] <= self.t[i] - t):
            i -= 1
        return i


@dataclasses.dataclass(frozen=True)
class Camera:
    """A fixed free camera. ``azimuth`` is the direction it looks in, in degrees about the world
    z axis (180: looking along -x, at the front of arms that face +x, as the Panda's base
    does); ``elevation`` is negative looking down. ``distance`` (m) and ``lookat`` (x, y, z)
    default to the scene's own extent and centre (MuJoCo's ``model.stat``)."""

    azimuth: float = 180.0
    elevation: float = -20.0
    distance: float | None = None
    lookat: tuple[float, float, float] | None = None


def _number(value, what: str, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InvalidInput(f"{where}: {what} must be a finite number, got {value!r}")
    return float(value)


def load_recording(path: str | os.PathLike) -> Recording:
    """Reads a ``--record`` file; an error names the file, the line and what is wrong."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise InvalidInput(f"cannot read recording {path}: {e.strerror or e}") from None
    except UnicodeDecodeError:
        raise InvalidInput(f"recording {path} is not UTF-8 text (JSON lines)") from None
    lines = text.splitlines()
    # A process stopped while writing (SIGKILL, power) leaves its last line cut short, without
    # its newline: that sample is dropped, every complete one is kept.
    unfinished = len(lines) if text and not text.endswith("\n") else None
    rows = []
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        where = f"{path} line {number}"
        try:
            row = json.loads(line)
        except json.JSONDecodeError as e:
            if number == unfinished and rows:
                warnings.warn(f"{where}: cut short (the recorder stopped while writing it), left out", stacklevel=2)
                break
            raise InvalidInput(f"{where}: not JSON ({e.msg} at column {e.colno})") from None
        if not isinstance(row, dict):
            raise InvalidInput(f"{where}: expected a JSON object, got {type(row).__name__}")
        rows.append((where, row))
    if not rows:
        raise InvalidInput(f"recording {path} is empty")
    (where, header), samples = rows[0], rows[1:]
    for key in ("scene", "nq", "joints", "rate_hz"):
        if key not in header:
            raise InvalidInput(f"{where}: the header has no {key!r} (is this a skillspring-mujoco --record file?)")
    if not isinstance(header["scene"], str) or not header["scene"]:
        raise InvalidInput(f"{where}: scene must be the path of an MJCF file")
    nq = header["nq"]
    if isinstance(nq, bool) or not isinstance(nq, int) or nq < 1:
        raise InvalidInput(f"{where}: nq must be a positive integer, got {nq!r}")
    joints = header["joints"]
    if not isinstance(joints, list) or not all(isinstance(j, str) for j in joints):
        raise InvalidInput(f"{where}: joints must be a list of joint names")
    rate_hz = _number(header["rate_hz"], "rate_hz", where)
    if rate_hz <= 0:
        raise InvalidInput(f"{where}: rate_hz must be positive, got {rate_hz:g}")
    if not samples:
        raise InvalidInput(f"recording {path} has a header but no samples")
    t = np.empty(len(samples))
    qpos = np.empty((len(samples), nq))
    for i, (where, row) in enumerate(samples):
        if "t" not in row or "qpos" not in row:
            raise InvalidInput(f"{where}: a sample needs 't' and 'qpos'")
        t[i] = _number(row["t"], "t", where)
        if i and t[i] < t[i - 1]:
            raise InvalidInput(f"{where}: t = {t[i]:g} s goes back from {t[i - 1]:g} s")
        q = row["qpos"]
        if not isinstance(q, list) or len(q) != nq:
            raise InvalidInput(f"{where}: qpos must be a list of nq = {nq} numbers")
        qpos[i] = [_number(v, "every qpos value", where) for v in q]
    scene = Path(header["scene"])
    if not scene.is_absolute():
        scene = path.parent / scene
    return Recording(path, scene, nq, joints, rate_hz, t, qpos)


def osmesa_missing() -> str | None:
    """Why offscreen rendering through OSMesa cannot work here, or None when it can (or when
    another backend is chosen with MUJOCO_GL)."""
    if os.environ.get("MUJOCO_GL", "osmesa").lower() != "osmesa":
        return None
    if ctypes.util.find_library("OSMesa") is None:
        return ("offscreen rendering needs OSMesa (MUJOCO_GL=osmesa) and libOSMesa is not installed: "
                "install Debian's libosmesa6 (apt-get install libosmesa6, or, as root, "
                "bash deploy/mujoco-setup.sh --render)")  # fmt: skip
    return None


def _mujoco():
    """mujoco, imported with the OpenGL backend chosen: mujoco reads MUJOCO_GL when it is
    first imported, and without a working backend it has no ``Renderer`` at all."""
    os.environ.setdefault("MUJOCO_GL", "osmesa")
    try:
        import mujoco
    except ImportError as e:
        raise RenderError(f"rendering needs the mujoco package (pip install mujoco): {e}") from None
    return mujoco


def _check_gl(mujoco) -> None:
    """A clear error, before any OpenGL call, when offscreen rendering cannot work."""
    reason = osmesa_missing()
    if reason:
        raise RenderError(reason)
    wanted = os.environ["MUJOCO_GL"].lower().strip()
    gl_context = sys.modules.get("mujoco.rendering.classic.gl_context")
    chosen = getattr(gl_context, "_MUJOCO_GL", None)
    if chosen is not None and chosen != wanted:
        raise RenderError(f"mujoco was imported with MUJOCO_GL={chosen!r} before skillspring.render asked for "
                          f"{wanted!r}: import skillspring.render first, or set MUJOCO_GL before starting Python")  # fmt: skip
    if not hasattr(mujoco, "Renderer") or gl_context is None:
        raise RenderError(f"mujoco's OpenGL backend for MUJOCO_GL={wanted} failed to load "
                          "(for osmesa: install Debian's libosmesa6)")  # fmt: skip


class Renderer:
    """Draws a recording's samples from one fixed camera, ``width`` x ``height`` RGB."""

    def __init__(self, recording: Recording, camera: Camera = Camera(), width: int = 640, height: int = 480):
        if not (16 <= width <= 4096 and 16 <= height <= 4096):
            raise InvalidInput(f"image size {width}x{height} must be 16 to 4096 pixels a side")
        mujoco = _mujoco()
        self._mujoco, self.recording = mujoco, recording
        try:
            self.model = _staged(mujoco, recording.scene)
        except (ValueError, OSError) as e:
            raise RenderError(f"scene {recording.scene} of {recording.path} does not load: {e}".strip()) from None
        if self.model.nq != recording.nq:
            raise RenderError(f"scene {recording.scene} has nq = {self.model.nq}, but {recording.path} records nq = {recording.nq}")
        names = {self.model.joint(i).name for i in range(self.model.njnt)}
        unknown = [j for j in recording.joints if j not in names]
        if unknown:
            raise RenderError(f"scene {recording.scene} has no joint {unknown[0]!r} named in {recording.path}")
        # The offscreen buffer is the model's (640x480 by default): grown to the image asked.
        self.model.vis.global_.offwidth = max(self.model.vis.global_.offwidth, width)
        self.model.vis.global_.offheight = max(self.model.vis.global_.offheight, height)
        self.data = mujoco.MjData(self.model)
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.camera.azimuth, self.camera.elevation = camera.azimuth, camera.elevation
        self.camera.distance = camera.distance if camera.distance is not None else 1.6 * self.model.stat.extent
        self.camera.lookat[:] = camera.lookat if camera.lookat is not None else self.model.stat.center
        _check_gl(mujoco)
        try:
            self._renderer = mujoco.Renderer(self.model, height=height, width=width)
        except Exception as e:  # the GL context's own errors (PyOpenGL, OSMesa) have many types
            raise RenderError(f"no offscreen OpenGL context (MUJOCO_GL={os.environ['MUJOCO_GL']}): {e}; "
                              "for osmesa install libosmesa6") from None  # fmt: skip

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def image(self, qpos: np.ndarray) -> np.ndarray:
        """The scene at joint positions ``qpos``, (height, width, 3) uint8."""
        self.data.qpos[:] = qpos
        self._mujoco.mj_kinematics(self.model, self.data)
        self._mujoco.mj_camlight(self.model, self.data)
        self._renderer.update_scene(self.data, camera=self.camera)
        return self._renderer.render().copy()

    def at(self, t: float) -> np.ndarray:
        """The image of the sample nearest to time ``t``."""
        return self.image(self.recording.qpos[self.recording.index_at(t)])


def _staged(mujoco, scene: Path):
    """The scene compiled for pictures: a physics scene (skillspring-mujoco's has neither) gets
    a light above and a floor under its lowest body, so the arms are lit and stand somewhere."""
    spec = mujoco.MjSpec.from_file(str(scene))
    model = spec.compile()
    if model.nlight > 0 and any(model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE):
        return model
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    lowest = float(data.xpos[1:, 2].min()) if model.nbody > 1 else 0.0
    if model.nlight == 0:
        spec.worldbody.add_light(pos=[0, 0, lowest + 3], dir=[0, 0, -1])
    if not any(model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE):
        # Drawn only (no collisions: the recording's joints are set, not simulated).
        spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2, 2, 0.1], pos=[0, 0, lowest],
                                rgba=[0.3, 0.3, 0.35, 1], contype=0, conaffinity=0)  # fmt: skip
    return spec.compile()


def _pil():
    try:
        from PIL import Image
    except ImportError as e:
        raise RenderError(f"writing images needs Pillow (pip install pillow): {e}") from None
    return Image


def save_frames(recording: Recording, times: Sequence[float], out_dir: str | os.PathLike, *,
                camera: Camera = Camera(), width: int = 640, height: int = 480) -> list[Path]:  # fmt: skip
    """One PNG per time, ``out_dir/frame-<t>s.png``; returns the paths written."""
    for t in times:
        recording.index_at(t)  # every time checked before the first image
    Image = _pil()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    with Renderer(recording, camera, width, height) as r:
        for t in times:
            path = out / f"frame-{t:.3f}s.png"
            Image.fromarray(r.at(t)).save(path)
            written.append(path)
    return written


def save_gif(recording: Recording, path: str | os.PathLike, *, fps: float = 20.0, max_frames: int = 1000,
             camera: Camera = Camera(), width: int = 640, height: int = 480) -> Path:  # fmt: skip
    """The whole recording as an animated GIF in real time, subsampled to ``fps``; refused if
    that is more than ``max_frames`` images (lower ``fps``)."""
    if not (0 < fps <= 100):
        raise InvalidInput(f"fps must be in (0, 100] (a GIF's frame time is in 10 ms steps), got {fps:g}")
    t0, t1 = recording.t[0], recording.t[-1]
    count = int(math.floor((t1 - t0) * fps + 1e-9)) + 1
    if count > max_frames:
        raise InvalidInput(f"{count} frames at {fps:g} fps over {t1 - t0:g} s is more than max_frames = {max_frames}")
    Image = _pil()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with Renderer(recording, camera, width, height) as r:
        frames = [Image.fromarray(r.at(t0 + k / fps)) for k in range(count)]
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=round(1000 / fps), loop=0)
    return path


def _floats(text: str, what: str, count: int | None = None) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise InvalidInput(f"{what} must be comma-separated numbers, got {text!r}") from None
    if count is not None and len(values) != count:
        raise InvalidInput(f"{what} must be {count} numbers, got {text!r}")
    if not all(math.isfinite(v) for v in values):
        raise InvalidInput(f"{what} must be finite, got {text!r}")
    return values


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m skillspring.render",
        description="Render a `skillspring-mujoco --record` file offscreen to PNG frames and/or an "
        "animated GIF, and print the path of each file written. Uses MUJOCO_GL=osmesa (Debian's "
        "libosmesa6) unless MUJOCO_GL says otherwise.",
        epilog="example:\n  python -m skillspring.render clap.rec.jsonl --frames 1.2,3.4 --out figs "
        "--gif figs/clap.gif --fps 20",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("recording", help="the JSON-lines file of skillspring-mujoco --record")
    p.add_argument("--frames", metavar="T1,T2,...", help="times (s) of the PNG frames")
    p.add_argument("--out", default=".", metavar="DIR", help="folder of the PNG frames (created; default .)")
    p.add_argument("--gif", metavar="FILE.gif", help="write the whole recording as an animated GIF")
    p.add_argument("--fps", type=float, default=20.0, help="GIF frames per second of recorded time (default 20; a GIF's frame time is in 10 ms "
                   "steps, so 10, 20, 25 or 50 play in real time exactly)")
    p.add_argument("--max-frames", type=int, default=1000, help="refuse a GIF of more frames (default 1000)")
    p.add_argument("--width", type=int, default=640, help="image width in pixels (default 640)")
    p.add_argument("--height", type=int, default=480, help="image height in pixels (default 480)")
    p.add_argument("--azimuth", type=float, default=Camera.azimuth,
                   help="camera direction about z, degrees (default 180: from the front of arms facing +x)")
    p.add_argument("--elevation", type=float, default=Camera.elevation,
                   help="camera elevation, degrees, negative looking down (default -20)")
    p.add_argument("--distance", type=float, help="camera distance from --lookat, m (default: from the scene's extent)")
    p.add_argument("--lookat", metavar="X,Y,Z", help="point the camera looks at, m (default: the scene's centre)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """The command line; returns 0, 2 for a bad argument or file, 1 when rendering cannot
    work here (no OSMesa, a scene that does not load). Errors are one line on stderr."""
    args = _parser().parse_args(argv)
    try:
        if not (args.frames or args.gif):
            raise InvalidInput("nothing to render: give --frames and/or --gif")
        times = _floats(args.frames, "--frames") if args.frames else []
        lookat = tuple(_floats(args.lookat, "--lookat", 3)) if args.lookat else None
        if args.distance is not None and not (math.isfinite(args.distance) and args.distance > 0):
            raise InvalidInput(f"--distance must be positive, got {args.distance:g}")
        camera = Camera(args.azimuth, args.elevation, args.distance, lookat)
        rec = load_recording(args.recording)
        size = {"camera": camera, "width": args.width, "height": args.height}
        written = save_frames(rec, times, args.out, **size) if times else []
        if args.gif:
            written.append(save_gif(rec, args.gif, fps=args.fps, max_frames=args.max_frames, **size))
    except InvalidInput as e:
        print(f"skillspring.render: error: {e}", file=sys.stderr)
        return 2
    except RenderError as e:
        print(f"skillspring.render: {e}", file=sys.stderr)
        return 1
    except OSError as e:  # an image that cannot be written
        print(f"skillspring.render: error: cannot write {e.filename}: {e.strerror or e}", file=sys.stderr)
        return 2
    for path in written:
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
