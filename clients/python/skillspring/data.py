"""What a user holds: demonstrations, frames, models and reproductions as numpy arrays, with
their JSON file forms (docs/formats.md: ``*.demos.json``, ``*.frames.json``, ``*.model.json``,
``*.repro.json``) and their wire forms (``wire.py``). Shapes: N samples, D dimensions of the
end-effector, U of the input, P frames, K components, V = U + D."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import typing
from typing import Iterable, Sequence

import numpy as np

from . import wire
from .errors import InvalidInput, ProtocolError


def _array(name: str, value, ndim: int | Sequence[int], width: int | None = None) -> np.ndarray:
    """A finite float64 array of the given rank(s), or InvalidInput saying what is wrong."""
    try:
        a = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise InvalidInput(f"{name}: not an array of numbers ({e})") from None
    ranks = (ndim,) if isinstance(ndim, int) else tuple(ndim)
    if a.ndim not in ranks:
        raise InvalidInput(f"{name} must have {' or '.join(map(str, ranks))} dimensions, got shape {a.shape}")
    if width is not None and a.shape[-1] != width:
        raise InvalidInput(f"{name} must have {width} columns, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InvalidInput(f"{name} holds NaN or infinite numbers")
    return a


# More numbers than any payload holds (32 GiB of f64). Sizes whose product is an array's length
# are bounded by the payload, unless one of them is 0: then the others can be anything, and
# numpy cannot make even an empty (0, 2**40, 2**40) array. Such a shape (zeros aside) is refused.
_MAX_NUMBERS = 1 << 32

# A plan whose first attractor is further from x0 than this share of how far its motion goes
# is warned about (proto/src/files.rs FAR_START_SHARE, checked by proto/golden/defaults.json).
FAR_START_SHARE = 0.25


def _numbers(n: int) -> str:
    return "1 number" if n == 1 else f"{n} numbers"


def frame_dim(frames) -> int | None:
    """The dimension D the candidate frames give (the columns of each one's ``A``), when every
    frame is a Frame or an ``(A, b)`` pair whose ``A`` is a matrix (or one per pose) and they
    agree; else None (``Frame.of`` then says which frame is wrong)."""
    dims = set()
    for f in frames:
        A = f.A if isinstance(f, Frame) else (f[0] if isinstance(f, (tuple, list)) and len(f) == 2 else None)
        shape = np.shape(A) if A is not None else ()
        if len(shape) not in (2, 3):
            return None
        dims.add(shape[-1])
    return dims.pop() if len(dims) == 1 else None


def frames_in_order(frames: typing.Mapping, names: Sequence[str], whose: str) -> list:
    """The values of a frames dict ``{name: frame}`` in the order of ``names`` (``whose``
    frames, e.g. "the model's"), or InvalidInput naming the missing and unknown ones."""
    missing = [n for n in names if n not in frames]
    unknown = [str(n) for n in frames if n not in names]
    if missing or unknown:
        raise InvalidInput(
            f"{whose} frames are {', '.join(names)}"
            + (f"; missing {', '.join(missing)}" if missing else "")
            + (f"; unknown {', '.join(unknown)}" if unknown else "")
        )
    return [frames[n] for n in names]


def _short(a, items: int = 6) -> str:
    """A short text of an array: 3 significant digits, at most ``items`` numbers."""
    flat = np.asarray(a, dtype=float).reshape(-1)
    text = ", ".join(f"{v:.3g}" for v in flat[:items])
    return f"[{text}{', ...' if flat.size > items else ''}]"


def _names(names: Sequence[str], chars: int = 100) -> str:
    """Names joined by commas, cut to about ``chars`` characters."""
    out = ""
    for j, n in enumerate(names):
        if len(out) + len(n) > chars:
            return f"{out}, +{len(names) - j} more" if out else f"+{len(names)} frames"
        out = f"{out}, {n}" if out else n
    return out


class _WireSizes:
    """The sizes that travel beside a message's flat arrays (WIRE.md), and the arrays shaped by
    them. The sizes come from the network: each length is checked against their product, in
    Python ints (no overflow), before numpy sees the shape, and a mismatch is a ProtocolError
    naming the message and the field, e.g. ``malformed skillspring/Reproduction/4 payload: x
    has 5 numbers but steps * dim = 6``."""

    def __init__(self, schema: str, sizes: dict, prefix: str = ""):
        self.schema, self.sizes, self.prefix = schema, sizes, prefix

    def fail(self, detail: str) -> ProtocolError:
        return ProtocolError(f"malformed {self.schema} payload: {self.prefix}{detail}")

    def shape(self, field: str, flat: np.ndarray, *names: str) -> np.ndarray:
        """``flat`` as an array of the named sizes, row-major."""
        shape = tuple(int(self.sizes[n]) for n in names)
        product = " * ".join(names)
        expected = math.prod(shape)
        if flat.size != expected:
            raise self.fail(f"{field} has {_numbers(flat.size)} but {product} = {expected}")
        if math.prod(max(n, 1) for n in shape) > _MAX_NUMBERS:
            dims = " * ".join(map(str, shape))
            raise self.fail(f"{field}: {product} = {dims} is too large a shape, even for no numbers")
        return flat.reshape(shape)

    def optional(self, field: str, flat: np.ndarray, *names: str) -> np.ndarray | None:
        """None for an empty array (the sender has none), else :meth:`shape`."""
        return None if flat.size == 0 else self.shape(field, flat, *names)

    def empty(self, field: str, flat: np.ndarray, why: str) -> None:
        """None, for an array the sender leaves empty (``why``)."""
        if flat.size:
            raise self.fail(f"{field} has {_numbers(flat.size)} but {why} sends none")
        return None

    def count(self, field: str, items: list, what: str, name: str) -> None:
        """A list of one item per ``name``."""
        if len(items) != self.sizes[name]:
            raise self.fail(f"{field} has {len(items)} {what} but {name} = {self.sizes[name]}")


@dataclasses.dataclass
class Frame:
    """A candidate frame: ``world = A @ local + b``. Constant: ``A`` (D, D), ``b`` (D,); moving:
    ``A`` (N, D, D) and/or ``b`` (N, D)."""

    A: np.ndarray
    b: np.ndarray

    @classmethod
    def of(cls, value, dim: int, name: str = "frame") -> "Frame":
        """A Frame from a Frame or an ``(A, b)`` pair, checked against D."""
        if isinstance(value, Frame):
            A, b = value.A, value.b
        else:
            try:
                A, b = value
            except (TypeError, ValueError):
                raise InvalidInput(f"{name} must be a Frame or an (A, b) pair") from None
        A = _array(f"{name} A", A, (2, 3), dim)
        b = _array(f"{name} b", b, (1, 2), dim)
        if A.shape[-2] != dim:
            raise InvalidInput(f"{name} A must be {dim} x {dim}, got shape {A.shape}")
        if A.ndim == 3 and b.ndim == 2 and A.shape[0] != b.shape[0]:
            raise InvalidInput(f"{name}: A has {A.shape[0]} poses but b has {b.shape[0]}")
        return cls(A, b)

    @classmethod
    def from_pose(cls, position, quaternion=None) -> "Frame":
        """A 3-D frame from a position (3,) and a unit quaternion ``(x, y, z, w)`` (ROS order;
        normalised here); no quaternion means no rotation."""
        b = _array("position", position, 1)
        if quaternion is None:
            return cls(np.eye(b.size), b)
        if b.size != 3:
            raise InvalidInput(f"a quaternion needs a 3-D position, got {b.size}-D")
        return cls(rotation_from_quaternion(quaternion), b)

    @property
    def moving(self) -> bool:
        return self.A.ndim == 3 or self.b.ndim == 2

    def poses(self) -> int:
        """1 when constant, else the number of poses."""
        if self.A.ndim == 3:
            return self.A.shape[0]
        return self.b.shape[0] if self.b.ndim == 2 else 1

    def to_wire(self, samples: int | None = None) -> wire.WireFrame:
        """The flat form; the constant part of a moving frame is repeated per pose."""
        if not self.moving:
            return wire.WireFrame(False, self.A.reshape(-1), self.b.reshape(-1))
        n = self.poses() if samples is None else samples
        A = self.A if self.A.ndim == 3 else np.broadcast_to(self.A, (n,) + self.A.shape)
        b = self.b if self.b.ndim == 2 else np.broadcast_to(self.b, (n,) + self.b.shape)
        return wire.WireFrame(True, A.reshape(-1), b.reshape(-1))

    @classmethod
    def from_wire(cls, f: wire.WireFrame, sizes: _WireSizes, field: str) -> "Frame":
        """A demo's frame from its flat form: D = ``dim`` and, when moving, one pose per sample
        (``samples``), as ``to_wire`` sends it."""
        if f.moving:
            return cls(sizes.shape(f"{field}.a", f.a, "samples", "dim", "dim"),
                       sizes.shape(f"{field}.b", f.b, "samples", "dim"))  # fmt: skip
        return cls(sizes.shape(f"{field}.a", f.a, "dim", "dim"), sizes.shape(f"{field}.b", f.b, "dim"))

    def to_json(self) -> dict:
        return {"A": self.A.tolist(), "b": self.b.tolist()}


def rotation_from_quaternion(quaternion) -> np.ndarray:
    """The rotation matrix of ``(x, y, z, w)``."""
    q = _array("quaternion", quaternion, 1)
    if q.size != 4:
        raise InvalidInput(f"quaternion must have 4 numbers (x, y, z, w), got {q.size}")
    norm = float(np.linalg.norm(q))
    if norm < 1e-9:
        raise InvalidInput("quaternion has zero length")
    x, y, z, w = q / norm
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip


@dataclasses.dataclass
class Demo:
    """One demonstration: positions ``x`` (N, D); optional ``dx``, ``ddx`` (N, D) (derived by
    the trainer when absent), time stamps ``t`` (N,) (default ``n * dt``), task variables
    ``input`` (N, U); one :class:`Frame` per candidate frame; the hand's orientation ``q``
    (N, 4), unit quaternions ``x, y, z, w`` whose sign may flip between samples (a skill's
    demos all have it or none; its frames' ``A`` must then be rotations)."""

    x: np.ndarray
    frames: list
    dx: np.ndarray | None = None
    ddx: np.ndarray | None = None
    t: np.ndarray | None = None
    input: np.ndarray | None = None
    q: np.ndarray | None = None

    @classmethod
    def checked(cls, x, frames, dx=None, ddx=None, t=None, input=None, names=None, q=None) -> "Demo":
        """A Demo with every shape and number checked (InvalidInput names the culprit; a frame
        by its name in ``names``, else by its index; a quaternion of ``q`` that is not unit
        within 1 % by its sample)."""
        x = _array("x", x, 2)
        n, d = x.shape
        frames_d = frame_dim(frames or [])
        if frames_d is not None and d != frames_d:
            # The frames' A say D: the positions are the ones to name.
            hint = ": transposed?" if n == frames_d else f" (D = {frames_d}, as the frames' A)"
            raise InvalidInput(f"x must be N x {frames_d} (samples x dimension), got shape {x.shape}{hint}")
        if n < 2 or d < 1:
            raise InvalidInput(f"x must be N x D with N >= 2 samples, got shape {x.shape}")

        def rows(name, v, width=d):
            if v is None:
                return None
            a = _array(name, v, 2, width)
            if a.shape[0] != n:
                raise InvalidInput(f"{name} has {a.shape[0]} rows but x has {n}")
            return a

        if t is not None:
            t = _array("t", t, 1)
            if t.size != n:
                raise InvalidInput(f"t has {t.size} time stamps but x has {n} samples")
        if input is not None:
            input = np.asarray(input, dtype=np.float64)
            if input.ndim == 1:
                input = input.reshape(n, -1) if input.size == n else input
            input = rows("input", input, None)
        if frames is None or len(frames) == 0:
            raise InvalidInput("a demo needs at least one frame")
        label = [f"frame `{m}`" for m in names] if names is not None else [f"frame {j}" for j in range(len(frames))]
        checked = [Frame.of(f, d, label[j]) for j, f in enumerate(frames)]
        for j, f in enumerate(checked):
            if f.moving and f.poses() != n:
                raise InvalidInput(f"{label[j]} moves with {f.poses()} poses but x has {n} samples")
        q = rows("q", q, 4)
        off = [] if q is None else np.flatnonzero(np.abs(np.linalg.norm(q, axis=1) - 1.0) > 0.01)
        if len(off):
            raise InvalidInput(f"q at sample {off[0]} is not a unit quaternion within 1 % (length {np.linalg.norm(q[off[0]]):.4g})")
        return cls(x, checked, rows("dx", dx), rows("ddx", ddx), t, input, q)

    def to_wire(self) -> wire.WireDemo:
        n, d = self.x.shape
        empty = np.zeros(0)
        flat = lambda a: empty if a is None else a.reshape(-1)  # noqa: E731
        return wire.WireDemo(
            samples=n,
            dim=d,
            t=flat(self.t),
            x=self.x.reshape(-1),
            dx=flat(self.dx),
            ddx=flat(self.ddx),
            input_dim=0 if self.input is None else self.input.shape[1],
            input=flat(self.input),
            frames=[f.to_wire(n) for f in self.frames],
            q=flat(self.q),
        )

    @classmethod
    def from_wire(cls, w: wire.WireDemo) -> "Demo":
        """The demo of a ``DemoUpload`` (the reply to a demo get); empty ``t``, ``dx``, ``ddx``,
        ``input`` and ``q`` are absent. ProtocolError when a length does not fit the sizes."""
        sizes = _WireSizes(wire.DemoUpload.SCHEMA,
                           {"samples": w.samples, "dim": w.dim, "input_dim": w.input_dim, "4": 4}, "demo.")  # fmt: skip
        # In wire order, so that the first field that does not fit is the one named.
        t = sizes.optional("t", w.t, "samples")
        x = sizes.shape("x", w.x, "samples", "dim")
        dx = sizes.optional("dx", w.dx, "samples", "dim")
        ddx = sizes.optional("ddx", w.ddx, "samples", "dim")
        input = sizes.optional("input", w.input, "samples", "input_dim")
        frames = [Frame.from_wire(f, sizes, f"frames[{j}]") for j, f in enumerate(w.frames)]
        q = sizes.optional("q", w.q, "samples", "4")
        return cls(x=x, frames=frames, dx=dx, ddx=ddx, t=t, input=input, q=q)

    def to_json(self) -> dict:
        out = {}
        if self.t is not None:
            out["t"] = self.t.tolist()
        out["x"] = self.x.tolist()
        for name in ("dx", "ddx", "input", "q"):
            v = getattr(self, name)
            if v is not None:
                out[name] = v.tolist()
        out["frames"] = [f.to_json() for f in self.frames]
        return out

    @classmethod
    def from_json(cls, d: dict) -> "Demo":
        unknown = set(d) - {"t", "x", "dx", "ddx", "input", "q", "frames"}
        if unknown:
            raise InvalidInput(f"unknown key(s) in a demo: {', '.join(sorted(unknown))}")
        frames = []
        for j, f in enumerate(d.get("frames", [])):
            if not isinstance(f, dict) or set(f) != {"A", "b"}:
                raise InvalidInput(f"frame {j} must be an object with exactly `A` and `b`")
            frames.append((f["A"], f["b"]))
        if "x" not in d:
            raise InvalidInput("a demo needs `x`")
        return cls.checked(d["x"], frames, d.get("dx"), d.get("ddx"), d.get("t"), d.get("input"), q=d.get("q"))


@dataclasses.dataclass
class Demos:
    """A demos file: the sampling period ``dt``, the frame names, the demonstrations."""

    dt: float
    frame_names: list
    demos: list


def load_demos(path) -> Demos:
    """Reads a ``*.demos.json`` file (docs/formats.md)."""
    with open(path, encoding="utf-8") as f:
        try:
            d = json.load(f)
        except json.JSONDecodeError as e:
            raise InvalidInput(f"{path}: {e}") from None
    if not isinstance(d, dict) or set(d) != {"dt", "frames", "demos"}:
        raise InvalidInput(f"{path}: a demos file is an object with `dt`, `frames` and `demos`")
    try:
        demos = [Demo.from_json(x) for x in d["demos"]]
    except InvalidInput as e:
        raise InvalidInput(f"{path}: {e}") from None
    return Demos(float(d["dt"]), list(d["frames"]), demos)


def save_demos(path, demos: Demos | Iterable[Demo], dt: float | None = None, frame_names=None) -> None:
    """Writes a ``*.demos.json`` file: a :class:`Demos`, or demos with ``dt`` and frame names."""
    if not isinstance(demos, Demos):
        if dt is None or frame_names is None:
            raise InvalidInput("save_demos needs dt and frame_names with a list of demos")
        demos = Demos(float(dt), list(frame_names), list(demos))
    doc = {"dt": demos.dt, "frames": demos.frame_names, "demos": [d.to_json() for d in demos.demos]}
    _write_json(path, doc)


def _write_json(path, doc) -> None:
    # Python writes the shortest repr that reads back as the same float: files round-trip.
    tmp = f"{os.fspath(path)}.tmp"
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(doc, f, allow_nan=False)
    os.replace(tmp, path)


def save_frames(path, frames: Sequence, input=None) -> None:
    """Writes a ``*.frames.json`` situation (for ``skill reproduce``): one Frame or ``(A, b)``
    per frame of the model, and the task variables for task-input models."""
    checked = []
    for j, f in enumerate(frames):
        a = f.A if isinstance(f, Frame) else np.asarray(f[0])
        checked.append(Frame.of(f, a.shape[-1], f"frame {j}").to_json())
    doc = {"frames": checked}
    if input is not None:
        doc["input"] = np.atleast_2d(_array("input", input, (1, 2))).tolist()
    _write_json(path, doc)


_INPUT_NAMES = {wire.InputKind.TIME: "time", wire.InputKind.PHASE: "phase", wire.InputKind.TASK: "task"}
_INIT_NAMES = {
    wire.InitKind.TIME: "time",
    wire.InitKind.KMEANS: "kmeans",
    wire.InitKind.KBINS: "kbins",
}


def _held(message: type, sizes: tuple[str, ...]) -> dict:
    """The fields of what a user holds of ``message``: the message's own, in wire order, less
    the ``sizes`` that travel beside its flat arrays (the shaped arrays carry them). One field
    list, the message's, serves both, and ``from_wire`` copies the fields by it. The types are
    resolved (they name wire's classes, which are not this module's names)."""
    hints = typing.get_type_hints(message)
    return {f.name: hints[f.name] for f in dataclasses.fields(message) if f.name not in sizes}


def settings_to_json(s: wire.TrainingSettings) -> dict:
    d = dataclasses.asdict(s)
    d["input"] = _INPUT_NAMES[s.input]
    d["init"] = _INIT_NAMES[s.init]
    return d


def settings_from_json(d: dict) -> wire.TrainingSettings:
    d = dict(d)
    d["input"] = {v: k for k, v in _INPUT_NAMES.items()}[d.get("input", "time")]
    d["init"] = {v: k for k, v in _INIT_NAMES.items()}[d.get("init", "time")]
    if d.get("variable_stiffness") is not None:
        d["variable_stiffness"] = wire.KpRange(**d["variable_stiffness"])
    return wire.TrainingSettings(**d)


@dataclasses.dataclass
class Model:
    """A trained TP-GMM over ``[input; attractor]``: ``priors`` (K,), ``mu`` (K, P, V),
    ``sigma`` (K, P, V, V) in each frame's coordinates, with what reproduction needs. With
    orientation ``mu_q`` (K, P, 4) holds the orientation means (``x, y, z, w``) and ``sigma`` is
    (K, P, V + 3, V + 3), its last 3 coordinates tangent at ``mu_q``; else ``mu_q`` is None."""

    # skill and version, then WireModel's fields in its order but the sizes K, P and V (the
    # arrays' shapes carry them); input_min and input_max are (U,), or empty: no clamp.
    __annotations__ = {"skill": str, "version": int, **_held(wire.WireModel, ("components", "frames", "dim")), "mu_q": np.ndarray | None}
    mu_q = None

    @property
    def components(self) -> int:
        return self.priors.size

    def __repr__(self) -> str:
        # Short: the arrays (thousands of numbers) are the fields, not the summary.
        return (f"Model(skill={self.skill!r}, version={self.version}, K={self.components}, D={self.dim}, "
                f"U={self.input_dim}, frames=[{_names(self.frame_names)}], input={_INPUT_NAMES.get(self.input_kind, self.input_kind)}, "
                f"kp={self.kp:g}, dt={self.dt:g}, steps={self.steps}, iterations={self.iterations}, "
                f"log_likelihood={self.log_likelihood:.5g})")  # fmt: skip

    @property
    def dim(self) -> int:
        """D, the end-effector's dimension."""
        return self.mu.shape[2] - self.input_dim

    @classmethod
    def from_wire(cls, m: wire.ModelMessage) -> "Model":
        """A ``ModelMessage``'s model; ProtocolError when a length does not fit the sizes K
        (``components``), P (``frames``), V (``dim``) and U (``input_dim``)."""
        w = m.model
        sizes = _WireSizes(m.SCHEMA, {"components": w.components, "frames": w.frames, "dim": w.dim,
                                      "input_dim": w.input_dim, "4": 4, "(dim + 3)": w.dim + 3}, "model.")  # fmt: skip
        priors = sizes.shape("priors", w.priors, "components")
        mu = sizes.shape("mu", w.mu, "components", "frames", "dim")
        width = "dim" if w.mu_q.size == 0 else "(dim + 3)"  # with orientation, W = V + 3
        sigma = sizes.shape("sigma", w.sigma, "components", "frames", width, width)
        sizes.count("frame_names", w.frame_names, "names", "frames")
        if w.input_dim > w.dim:  # V = U + D: the end-effector's D = V - U would be negative
            raise sizes.fail(f"input_dim = {w.input_dim} is more than dim = {w.dim} (V = U + D)")
        # The range seen in training, per input dimension, or none (no clamp).
        input_min = sizes.optional("input_min", w.input_min, "input_dim")
        input_max = sizes.optional("input_max", w.input_max, "input_dim")
        mu_q = sizes.optional("mu_q", w.mu_q, "components", "frames", "4")
        held = {f.name: getattr(w, f.name) for f in dataclasses.fields(cls) if f.name not in ("skill", "version")}
        return cls(**{
            **held, "skill": m.skill, "version": m.version, "priors": priors, "mu": mu, "sigma": sigma, "mu_q": mu_q,
            "frame_names": list(w.frame_names), "input_min": np.zeros(0) if input_min is None else input_min,
            "input_max": np.zeros(0) if input_max is None else input_max,
        })  # fmt: skip

    def to_json(self) -> dict:
        """The ``*.model.json`` form (what ``skill train -o`` writes)."""
        inp = {"kind": _INPUT_NAMES[self.input_kind], "dim": self.input_dim,
               "phase_alpha": self.phase_alpha, "phase_tau": self.phase_tau}  # fmt: skip
        if self.input_min.size:
            inp["min"] = self.input_min.tolist()
            inp["max"] = self.input_max.tolist()
        orientation = {} if self.mu_q is None else {"mu_q": self.mu_q.tolist()}
        return {
            "priors": self.priors.tolist(), "mu": self.mu.tolist(), "sigma": self.sigma.tolist(), **orientation,
            "frames": self.frame_names, "kp": self.kp, "kv": self.kv, "input": inp,
            "dt": self.dt, "steps": self.steps, "log_likelihood": self.log_likelihood,
            "iterations": self.iterations,
            "log_likelihood_history": self.log_likelihood_history.tolist(),
            "settings": settings_to_json(self.settings),
        }  # fmt: skip

    def save(self, path) -> None:
        _write_json(path, self.to_json())

    @classmethod
    def load(cls, path, skill: str = "", version: int = 0) -> "Model":
        """Reads a ``*.model.json`` file."""
        with open(path, encoding="utf-8") as f:
            d = json.load(f)
        inp = d["input"]
        return cls(
            skill=skill, version=version, priors=np.array(d["priors"], dtype=float),
            mu=np.array(d["mu"], dtype=float), sigma=np.array(d["sigma"], dtype=float),
            frame_names=list(d["frames"]), kp=float(d["kp"]), kv=float(d["kv"]),
            input_kind={v: k for k, v in _INPUT_NAMES.items()}[inp["kind"]],
            input_dim=int(inp["dim"]), phase_alpha=float(inp.get("phase_alpha", math.log(100))),
            phase_tau=float(inp.get("phase_tau", 1.0)),
            input_min=np.array(inp.get("min", []), dtype=float),
            input_max=np.array(inp.get("max", []), dtype=float), dt=float(d["dt"]),
            steps=int(d["steps"]), log_likelihood=float(d["log_likelihood"]),
            iterations=int(d["iterations"]),
            log_likelihood_history=np.array(d.get("log_likelihood_history", []), dtype=float),
            settings=settings_from_json(d["settings"]),
            mu_q=np.array(d["mu_q"], dtype=float) if d.get("mu_q") is not None else None,
        )  # fmt: skip


# A reproduction's orientation fields (docs/formats.md), absent without orientation, and their
# shapes after N (the wire's sizes).
_ORIENTATION = {"q_attractor": ("4",), "q_cov": ("3", "3"), "q": ("4",), "omega": ("3",), "q_relevance": ("frames",)}


@dataclasses.dataclass
class Reproduction:
    """A reproduction (``*.repro.json``): ``t`` (N,), ``input`` (N, U), ``attractor`` (N, D) and
    its covariance ``attractor_cov`` (N, D, D), the motion ``x``, ``dx``, ``ddx`` (N, D), frame
    relevance ``relevance`` (N, P) and per world axis ``relevance_axes`` (N, P, D: r_jd, each
    axis summing to 1 over the frames; None from a file written without it), GMR weights
    ``activations`` (N, K), ``stiffness`` (N, D, D) when variable, stochastic
    ``sample_attractor`` and ``sample_x`` (S, N, D), and the model's components in the world
    frame of the first step, ``world_mu`` (K, V) and ``world_sigma`` (K, V, V), input first
    (from the trainer; None when read from a file). With orientation (else None): the GMR
    orientation ``q_attractor`` (N, 4, ``x, y, z, w``), its covariance ``q_cov`` (N, 3, 3) in
    the tangent space at it, the integrated ``q`` (N, 4) and ``omega`` (N, 3, world frame), and
    the frames' relevance for the orientation ``q_relevance`` (N, P, summing to 1 over them)."""

    # WireReproduction's fields in its order but the sizes N, D, U, P, K and S (the arrays'
    # shapes carry them); the stiffness mode as a word, no stiffness when constant.
    __annotations__ = {
        **_held(wire.WireReproduction, ("steps", "dim", "input_dim", "frames", "components", "sample_count")),
        "relevance_axes": np.ndarray | None,
        "stiffness_mode": str, "stiffness": np.ndarray | None,
        "world_mu": np.ndarray | None, "world_sigma": np.ndarray | None,
        **{name: np.ndarray | None for name in _ORIENTATION},
    }  # fmt: skip
    world_mu = None
    world_sigma = None
    q_attractor = q_cov = q = omega = q_relevance = None

    def far_start_warning(self, x0) -> str | None:
        """A warning when the plan's first attractor is further from ``x0`` than
        ``FAR_START_SHARE`` of how far its motion goes from ``x0``, as ``skill reproduce``
        prints: the motion starts with a pull away from where the robot is (a poor model, or a
        start unlike the demos'); None otherwise."""
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        if len(self.attractor) == 0 or self.attractor.shape[1] != x0.size:
            return None
        first = float(np.linalg.norm(self.attractor[0] - x0))
        extent = float(np.max(np.linalg.norm(self.x - x0, axis=1), initial=0.0))
        if first > 0.0 and first > FAR_START_SHARE * extent:
            return (
                f"the plan's first attractor is {first:.4f} from x0, more than {FAR_START_SHARE:.0%} of how far "
                f"the motion goes ({extent:.4f}): it starts with a pull toward a point away from x0; start nearer "
                "the demos' starts in this situation, or check the model (few demos per component, EM not converged)"
            )
        return None

    @classmethod
    def from_wire(cls, r: wire.WireReproduction) -> "Reproduction":
        """A ``Reproduction`` reply; ProtocolError when a length does not fit the sizes N
        (``steps``), D (``dim``), U (``input_dim``), P (``frames``), K (``components``) and S
        (``sample_count``)."""
        sizes = _WireSizes(r.SCHEMA, {
            "steps": r.steps, "dim": r.dim, "input_dim": r.input_dim, "frames": r.frames,
            "components": r.components, "sample_count": r.sample_count,
            "(input_dim + dim)": r.input_dim + r.dim, "3": 3, "4": 4,
        })  # fmt: skip
        variable = r.stiffness_mode == wire.StiffnessKind.VARIABLE
        v = "(input_dim + dim)"  # V
        shaped = {  # in wire order, so that the first field that does not fit is the one named
            "t": sizes.shape("t", r.t, "steps"),
            "input": sizes.shape("input", r.input, "steps", "input_dim"),
            "attractor": sizes.shape("attractor", r.attractor, "steps", "dim"),
            "attractor_cov": sizes.shape("attractor_cov", r.attractor_cov, "steps", "dim", "dim"),
            "x": sizes.shape("x", r.x, "steps", "dim"),
            "dx": sizes.shape("dx", r.dx, "steps", "dim"),
            "ddx": sizes.shape("ddx", r.ddx, "steps", "dim"),
            "relevance": sizes.shape("relevance", r.relevance, "steps", "frames"),
            "relevance_axes": sizes.shape("relevance_axes", r.relevance_axes, "steps", "frames", "dim"),
            "activations": sizes.shape("activations", r.activations, "steps", "components"),
            "stiffness": (sizes.shape("stiffness", r.stiffness, "steps", "dim", "dim") if variable
                          else sizes.empty("stiffness", r.stiffness, "constant stiffness")),
            "sample_attractor": sizes.shape("sample_attractor", r.sample_attractor, "sample_count", "steps", "dim"),
            "sample_x": sizes.shape("sample_x", r.sample_x, "sample_count", "steps", "dim"),
            "world_mu": sizes.shape("world_mu", r.world_mu, "components", v),
            "world_sigma": sizes.shape("world_sigma", r.world_sigma, "components", v, v),
            # The orientation's, each absent (empty) without one.
            **{name: sizes.optional(name, getattr(r, name), "steps", *shape) for name, shape in _ORIENTATION.items()},
        }  # fmt: skip
        return cls(skill=r.skill, model_version=r.model_version,
                   stiffness_mode="variable" if variable else "constant", **shaped)  # fmt: skip

    def save_npz(self, path) -> None:
        """Writes every array (world components included) to a numpy ``.npz`` file."""
        arrays = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        arrays = {k: (np.zeros(0) if v is None else np.asarray(v)) for k, v in arrays.items()}
        np.savez(path, **arrays)

    @classmethod
    def load_npz(cls, path) -> "Reproduction":
        """Reads a file written by :meth:`save_npz`."""
        with np.load(path, allow_pickle=False) as z:
            get = {k: z[k] for k in z.files}
        out = {}
        for f in dataclasses.fields(cls):
            # Files written before relevance_axes or the orientation have none of them.
            v = get.get(f.name, np.zeros(0)) if f.name in ("relevance_axes", *_ORIENTATION) else get[f.name]
            if f.name in ("skill", "stiffness_mode"):
                v = str(v)
            elif f.name == "model_version":
                v = int(v)
            elif f.name in ("stiffness", "world_mu", "world_sigma", *_ORIENTATION) and v.size == 0:
                v = None
            elif f.name == "relevance_axes" and v.shape == (0,):
                v = None  # saved as None; a reproduction of no steps is (0, P, D)
            out[f.name] = v
        return cls(**out)

    @classmethod
    def load(cls, path) -> "Reproduction":
        """Reads a ``*.repro.json`` file (``skill reproduce -o``), or a ``.npz`` file of
        :meth:`save_npz`."""
        if str(path).endswith(".npz"):
            return cls.load_npz(path)
        with open(path, encoding="utf-8") as f:
            d = json.load(f)
        arr = lambda key: np.array(d[key], dtype=float)  # noqa: E731
        n, dim = len(d["t"]), len(d["x"][0])
        samples = d.get("samples", [])
        stack = lambda key: (np.array([s[key] for s in samples], dtype=float)  # noqa: E731
                             if samples else np.zeros((0, n, dim)))
        return cls(
            skill="", model_version=0, t=arr("t"), input=arr("input"), attractor=arr("attractor"),
            attractor_cov=arr("attractor_cov"), x=arr("x"), dx=arr("dx"), ddx=arr("ddx"),
            relevance=arr("relevance"),
            relevance_axes=arr("relevance_axes") if "relevance_axes" in d else None,
            activations=arr("activations"),
            stiffness_mode=d["stiffness_mode"],
            stiffness=arr("stiffness") if "stiffness" in d else None,
            sample_attractor=stack("attractor"), sample_x=stack("x"),
            **{name: arr(name) if d.get(name) is not None else None for name in _ORIENTATION},
        )  # fmt: skip


@dataclasses.dataclass
class Telemetry(wire.ReproducerTelemetry):
    """One downsampled state of a reproducer's loop: the wire message's fields, with the matrices shaped.
    The lifecycle ``state`` (:class:`~skillspring.ReproducerState`, at this tick: telemetry flows in every
    state, with D = 0 without a model), the skill's clock ``t``, the input (U,), the attractor (D,) and its
    covariance ``attractor_cov`` (D, D), the stiffness K^P (D, D), the measured position ``x`` (D,), frame
    relevance (P,) and per world axis ``relevance_axes`` (P, D: r_jd, each axis summing to 1 over the
    frames), a bit per stale frame in ``stale_frames``, and which arm: the ``skill`` followed and the
    ``effector`` driven. With orientation the measured ``q`` and ``q_attractor`` (4,: ``x, y, z, w``) and
    ``orientation_residual`` (2,: the tick's last product and GMR steps, rad); else None."""

    q: np.ndarray | None = None
    q_attractor: np.ndarray | None = None
    orientation_residual: np.ndarray | None = None

    def __repr__(self) -> str:
        state = getattr(self.state, "name", self.state)
        return (f"Telemetry(robot={self.robot!r}, skill={self.skill!r}, effector={self.effector}, state={state}, "
                f"model_version={self.model_version}, t={self.t:.3f}, x={_short(self.x)}, "
                f"relevance={_short(self.relevance)}, stale_frames={self.stale_frames})")  # fmt: skip

    @classmethod
    def from_wire(cls, m: wire.ReproducerTelemetry) -> "Telemetry":
        """The matrices shaped by D, the length of ``x``, and P, the length of ``relevance`` (no
        size travels beside them); ProtocolError when ``attractor``, ``attractor_cov``,
        ``stiffness``, ``relevance_axes``, ``q``, ``q_attractor`` or ``orientation_residual`` does not fit."""
        fields = {f.name: getattr(m, f.name) for f in dataclasses.fields(m)}
        sizes = _WireSizes(m.SCHEMA, {"len(x)": m.x.size, "len(relevance)": m.relevance.size, "(x, y, z, w)": 4, "(product, GMR)": 2})  # fmt: skip
        sizes.shape("attractor", m.attractor, "len(x)")
        fields["attractor_cov"] = sizes.shape("attractor_cov", m.attractor_cov, "len(x)", "len(x)")
        fields["stiffness"] = sizes.shape("stiffness", m.stiffness, "len(x)", "len(x)")
        fields["relevance_axes"] = sizes.shape("relevance_axes", m.relevance_axes, "len(relevance)", "len(x)")
        for name, size in [("q", "(x, y, z, w)"), ("q_attractor", "(x, y, z, w)"), ("orientation_residual", "(product, GMR)")]:
            fields[name] = sizes.optional(name, getattr(m, name), size)
        return cls(**fields)
