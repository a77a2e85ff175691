"""The client: one zenoh session to the trainer and reproducers (``proto/WIRE.md``).

Every call has a timeout (the client's ``timeout``, or the call's) and raises a typed
exception (``errors.py``): :class:`~skillspring.errors.NoReply` when no service answered, a
:class:`~skillspring.errors.ServiceError` subclass carrying the service's message when it
refused, :class:`~skillspring.errors.InvalidInput` when an argument is refused before sending.
"""

from __future__ import annotations

import json
import math
import operator
import threading
import time
import warnings
from typing import Callable, Mapping, Sequence, Type, TypeVar

import numpy as np
import zenoh

from . import wire
from .control import ReproducerControl, _reproducer_tokens
from .data import Demo, Demos, Frame, Model, Reproduction, Telemetry, _array, frame_dim, frames_in_order
from .errors import (
    ConnectionFailed,
    InvalidInput,
    NoReply,
    ProtocolError,
    SkillspringError,
    service_error,
)
from .job import Job
from .keys import DEFAULT_PREFIX, Keys, check_name
from .record import record as _record
from .session import DEFAULT_ENDPOINT, session_config
from .subscription import Subscription, _Updates

R = TypeVar("R", bound=wire.Message)
# How long a query that reached nobody is sent again (seconds, at most the call's timeout): as
# `skill` waits for the trainer's declarations (clients/cli/src/remote/mod.rs).
DISCOVERY = 3.0


def _enum(kind, value, what: str):
    if isinstance(value, kind):
        return value
    try:
        return kind[str(value).upper().replace("-", "_")]
    except KeyError:
        names = ", ".join(k.name.lower() for k in kind)
        raise InvalidInput(f"{what} must be one of {names}, got `{value}`") from None


def _training_settings(components, kp, kv, input, init, reg, init_reg, tol, min_iter, max_iter, seed, phase_alpha,
                       smooth, stiffness, kp_min, kp_max) -> wire.TrainingSettings:  # fmt: skip
    """:meth:`Client.train`'s arguments as the request's settings, checked (InvalidInput)."""
    if stiffness not in ("constant", "variable"):
        raise InvalidInput(f'stiffness must be "constant" or "variable", got {stiffness!r}')
    if stiffness == "constant" and (kp_min is not None or kp_max is not None):
        raise InvalidInput('kp_min/kp_max need stiffness="variable"')
    variable = None
    if stiffness == "variable":
        variable = wire.KpRange(
            float(kp / 2 if kp_min is None else kp_min), float(2 * kp if kp_max is None else kp_max)
        )
        if not (0.0 < variable.kp_min <= variable.kp_max < math.inf):
            raise InvalidInput(
                f"variable stiffness needs 0 < kp_min <= kp_max, both finite, got kp_min = "
                f"{variable.kp_min}, kp_max = {variable.kp_max}"
            )
    settings = wire.TrainingSettings(
        components=int(components), kp=float(kp), kv=None if kv is None else float(kv),
        input=_enum(wire.InputKind, input, "input"), init=_enum(wire.InitKind, init, "init"),
        reg=float(reg), init_reg=float(init_reg), tol=float(tol), min_iter=int(min_iter),
        max_iter=int(max_iter), seed=int(seed), phase_alpha=float(phase_alpha),
        smooth=None if smooth is None else float(smooth), variable_stiffness=variable,
    )  # fmt: skip
    if settings.smooth is not None and not (0.0 < settings.smooth <= 10.0):
        raise InvalidInput(f"smooth must be a window in seconds, above 0 and at most 10, got {settings.smooth}")
    for name in ("kp", "reg", "init_reg", "tol", "phase_alpha"):
        if not math.isfinite(getattr(settings, name)):
            raise InvalidInput(f"{name} must be a finite number")
    if settings.components < 1 or settings.min_iter < 0 or settings.max_iter < 0 or settings.seed < 0:
        raise InvalidInput("components must be >= 1; min_iter, max_iter and seed >= 0")
    return settings


class Client:
    """A connection to skillspring services.

    ``Client()`` connects to a trainer on this machine (``tcp/127.0.0.1:7447``);
    ``Client(connect="tcp/HOST:7447")`` to another; ``Client(zenoh_config="peer.json5")`` uses a
    zenoh configuration file as it is. Without a file, multicast scouting is off, and the
    session listens nowhere (``listen`` to change that): it connects to the peers the trainer
    tells it about (a reproducer, joint-sim) itself, so a closed client leaves them no address
    to try again (and their logs no ``Unable to connect to any locator of scouted peer``).

    With endpoints to connect to, ``Client()`` waits until one of them is linked (a zenoh peer
    or router), at most ``timeout``, and raises :class:`~skillspring.errors.ConnectionFailed`
    otherwise (e.g. ``Client("tcp/127.0.0.1:1")``). With a configuration file and no
    ``connect``, it does not wait: the file may as well wait for peers to come.
    """

    def __init__(
        self,
        connect: str | Sequence[str] | None = DEFAULT_ENDPOINT,
        prefix: str = DEFAULT_PREFIX,
        *,
        zenoh_config: str | None = None,
        mode: str = "peer",
        listen: Sequence[str] | None = (),
        timeout: float = 10.0,
    ):
        begun = time.monotonic()
        self.keys = Keys(prefix)
        if not (timeout > 0 and math.isfinite(timeout)):
            raise InvalidInput(f"timeout must be a positive number of seconds, got {timeout}")
        self.timeout = float(timeout)
        if mode not in ("peer", "client"):
            raise InvalidInput(f"mode must be peer or client, got `{mode}`")
        config, self.endpoints = session_config(connect, zenoh_config, mode, listen)
        self.zenoh_config = zenoh_config  # also the recorder's (record)
        try:
            self.session = zenoh.open(config)
        except Exception as e:  # zenoh raises its own ZError
            raise ConnectionFailed(
                f"cannot open the zenoh session ({', '.join(self.endpoints) or zenoh_config}): {e}"
            ) from None
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._lock = threading.Lock()
        self._closed = False
        self._frame_order: dict[str, list[str]] = {}  # each skill's frame names, as its demos have them
        if self.endpoints:
            self._await_link(begun + self.timeout)

    def _await_link(self, deadline: float) -> None:
        """Returns once the session is linked to a peer or a router; else, at ``deadline``,
        closes it and raises ConnectionFailed. zenoh opens a peer session whose endpoints do
        not answer without an error, and goes on trying them in the background."""
        pause = 0.001
        while True:
            info = self.session.info
            if info.peers_zid() or info.routers_zid():
                return
            if time.monotonic() >= deadline:
                self.close()
                raise ConnectionFailed(
                    f"nothing answered at {', '.join(self.endpoints)} within {self.timeout:g} s: is the "
                    "trainer (or router) running there, and is the endpoint right?"
                )
            time.sleep(pause)
            pause = min(2 * pause, 0.05)

    # ---- lifetime ----

    def close(self) -> None:
        """Closes the session (also on leaving a ``with`` block)."""
        if not self._closed:
            self._closed = True
            for p in self._publishers.values():
                p.undeclare()
            self.session.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- request / reply ----

    def _replies(
        self, key: str, payload: bytes | None, encoding: str | None, parameters: str, timeout: float, every: bool
    ):
        """Sends one query; its replies, as zenoh hands them (the iterator ends at ``timeout``).
        ``every``: to every queryable on ``key``, each one's reply (target ALL, consolidation
        NONE), the iterator ending once all have answered; else zenoh's defaults (target best
        matching, consolidation auto), of which ``_get`` reads the first reply.

        A query that ends before its timeout without a reply reached nobody: the answerer's
        declaration has not reached this session yet (a reproducer or joint-sim is linked a few
        milliseconds after the trainer, once the trainer has told us about it), or a router's
        access control dropped it. It is sent again, 5 ms later, then at doubling pauses up to
        100 ms, for at most ``DISCOVERY`` (and ``timeout``): nobody received it, so sending it
        again repeats nothing."""
        selector = f"{key}?{parameters}" if parameters else key
        kwargs = {} if payload is None else {"payload": payload, "encoding": zenoh.Encoding(encoding)}
        if every:
            kwargs.update(target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE)
        begun = time.monotonic()
        deadline, discovery = begun + timeout, begun + min(timeout, DISCOVERY)
        pause = 0.005
        while True:
            sent = time.monotonic()
            left = max(deadline - sent, 0.001)
            replies = iter(self.session.get(selector, timeout=left, **kwargs))
            first = next(replies, None)
            if first is not None:
                yield first
                yield from replies
                return
            now = time.monotonic()
            if now - sent >= 0.9 * left or now + pause >= discovery:  # it waited its timeout out, or no time is left
                return
            time.sleep(pause)
            pause = min(2 * pause, 0.1)

    def _get(self, key: str, payload: bytes | None, encoding: str | None, parameters: str, timeout: float | None):
        """One query: the first reply (``ok`` sample or ``err``), or NoReply after ``timeout``."""
        timeout = self.timeout if timeout is None else float(timeout)
        for r in self._replies(key, payload, encoding, parameters, timeout, every=False):
            return r
        raise NoReply(key, timeout, self.endpoints)

    @staticmethod
    def _decode(key: str, reply: Type[R], r) -> R:
        """One reply: its ``ok`` sample decoded as ``reply``, or its ``err`` (an ErrorReply)
        raised as the :class:`~skillspring.errors.ServiceError` of its code."""
        if r.ok is not None:
            return wire.decode(reply, str(r.ok.encoding), r.ok.payload.to_bytes())
        e = r.err
        try:
            er = wire.decode(wire.ErrorReply, str(e.encoding), e.payload.to_bytes())
        except ProtocolError:
            raise ProtocolError(f"{key}: an error reply that is not an ErrorReply: {e.payload.to_bytes()[:200]!r}") from None
        raise service_error(key, er.code, er.message)

    def _ask(
        self,
        key: str,
        reply: Type[R],
        request: wire.Message | None = None,
        parameters: str = "",
        timeout: float | None = None,
    ) -> R:
        payload = None if request is None else wire.encode(request)
        encoding = None if request is None else request.encoding()
        return self._decode(key, reply, self._get(key, payload, encoding, parameters, timeout))

    def _ask_all(
        self,
        key: str,
        reply: Type[R],
        request: wire.Message,
        parameters: str = "",
        timeout: float | None = None,
    ) -> list[R]:
        """``request`` to every queryable on ``key``: each one's reply, decoded as ``_ask``
        does, in the order they came. Waits until all have answered, at most ``timeout``. Every
        reply is collected before an error is raised (the first one's), so that the request
        has reached every queryable when one refused it; none answering is NoReply."""
        timeout = self.timeout if timeout is None else float(timeout)
        out: list[R] = []
        error: SkillspringError | None = None
        for r in self._replies(key, wire.encode(request), request.encoding(), parameters, timeout, every=True):
            try:
                out.append(self._decode(key, reply, r))
            except SkillspringError as e:  # a ServiceError, or a ProtocolError for a bad payload
                error = error or e
        if error is not None:
            raise error
        if not out:
            raise NoReply(key, timeout, self.endpoints)
        return out

    # ---- demonstrations ----

    def add_demo(
        self,
        skill: str,
        x,
        dx=None,
        ddx=None,
        t=None,
        frames: Sequence | Mapping = (),
        input=None,
        *,
        q=None,
        dt: float | None = None,
        frame_names: Sequence[str] | None = None,
        request_id: int | None = None,
        timeout: float | None = None,
    ) -> int:
        """Adds one demonstration to ``skill`` and returns its id once the trainer has it on disk.

        ``x`` (N, D) positions; ``dx``, ``ddx`` (N, D) if measured (else derived); ``t`` (N,)
        time stamps (default ``n * dt``); ``input`` (N, U) task variables for task-input skills;
        ``q`` (N, 4) the hand's orientation, unit quaternions ``x, y, z, w`` (all demos of a skill or none).
        ``frames``: one ``(A, b)`` or :class:`Frame` per candidate frame, ``A`` (D, D) or
        (N, D, D), ``b`` (D,) or (N, D); or a dict ``{name: (A, b)}`` that also names them, put
        in the skill's frame order whatever its own (asked of the trainer once per skill; a
        name the skill does not have, or one missing, is refused naming it). ``dt`` and
        ``frame_names`` default to the skill's; the first demo of a skill needs them.

        The upload carries ``request_id`` (1 to 2**64-1; a random one by default): the trainer
        answers a repeated id of the skill with the first demo's id instead of storing it
        twice. So after a timeout the upload is retried once with the same id (the wait can
        reach twice ``timeout``) before NoReply; pass your own id to retry safely later too.
        """
        named = isinstance(frames, Mapping)
        given = [str(n) for n in frames] if named else None
        if named and frame_names is not None and sorted(map(str, frame_names)) != sorted(given):
            raise InvalidInput("frame_names differ from the names of the frames dict")
        demo = Demo.checked(x, list(frames.values() if named else frames), dx, ddx, t, input, names=given, q=q)
        known = None
        # A dict's frames go in the skill's order: asked once per skill, then remembered.
        order = self._frame_order.get(skill) if named else None
        if dt is None or (order is None if named else frame_names is None):
            try:
                known = self.demos(skill, timeout=timeout)
                order = list(known.frame_names)
            except LookupError:
                if dt is None or (frame_names is None and not named):
                    raise InvalidInput(
                        f"skill `{skill}` has no demos yet: give dt and frame names (frame_names=, "
                        "or frames as a dict) with its first demo"
                    ) from None
        if named:
            whose = f"skill `{skill}`'s" if order is not None else "frame_names'"
            order = order if order is not None else list(frame_names or given)
            demo.frames = frames_in_order(dict(zip(given, demo.frames)), order, whose)
            frame_names = order
        if known is not None:
            dt = known.dt if dt is None else dt
            frame_names = known.frame_names if frame_names is None else frame_names
        return self._upload(skill, demo, float(dt), list(frame_names), request_id, timeout)

    def _upload(self, skill: str, demo: Demo, dt: float, frame_names: list, request_id: int | None, timeout) -> int:
        for name in frame_names:
            check_name("frame", name)
        if len(frame_names) != len(demo.frames):
            raise InvalidInput(f"{len(demo.frames)} frames given but {len(frame_names)} names ({', '.join(frame_names)})")
        if not (dt > 0 and math.isfinite(dt)):
            raise InvalidInput(f"dt must be a positive number of seconds, got {dt}")
        if request_id is None:
            request_id = wire.new_request_id()
        if not (isinstance(request_id, (int, np.integer)) and 0 < int(request_id) < 1 << 64):
            raise InvalidInput(f"request_id must be an integer from 1 to 2**64-1 (0 means none), got {request_id!r}")
        upload = wire.DemoUpload(dt, frame_names, demo.to_wire(), int(request_id))
        key = self.keys.demo_add(skill)
        try:
            added = self._ask(key, wire.DemoAdded, upload, timeout=timeout).id
        except NoReply:
            # The demo may be stored and only its reply lost: the same request_id makes the
            # trainer answer with that demo's id rather than store it again.
            added = self._ask(key, wire.DemoAdded, upload, timeout=timeout).id
        self._frame_order[skill] = list(frame_names)  # the skill's order now
        return added

    def add_demos(self, skill: str, demos: Demos, timeout: float | None = None) -> list[int]:
        """Adds every demo of a :class:`Demos` (e.g. from :func:`skillspring.load_demos`), each
        as :meth:`add_demo` does (its own random request id, one retry after a timeout)."""
        return [self._upload(skill, d, demos.dt, demos.frame_names, None, timeout) for d in demos.demos]

    def demos(self, skill: str, timeout: float | None = None) -> wire.DemoList:
        """The skill's demos: ``.dt``, ``.frame_names`` and ``.demos`` (``id``, ``samples``,
        ``dim`` each), oldest first. Raises NotFound for a skill without demos."""
        return self._ask(self.keys.demo_list(skill), wire.DemoList, timeout=timeout)

    def demo(self, skill: str, id: int, timeout: float | None = None) -> Demo:
        """One stored demonstration (the trainer replies with a ``DemoUpload``, request id 0)."""
        up = self._ask(self.keys.demo_get(skill, id), wire.DemoUpload, timeout=timeout)
        return Demo.from_wire(up.demo)

    def download_demos(self, skill: str, timeout: float | None = None) -> Demos:
        """All of a skill's demos, to save with :func:`skillspring.save_demos`."""
        info = self.demos(skill, timeout)
        return Demos(info.dt, list(info.frame_names), [self.demo(skill, d.id, timeout) for d in info.demos])

    def delete_demo(self, skill: str, id: int, timeout: float | None = None) -> None:
        """Deletes a demo (its id is not reused) into the trainer's trash: :meth:`restore_demo`
        brings it back until the trainer's trash time (a week by default) has passed. The
        trainer logs the delete with this session's zenoh id."""
        self._ask(self.keys.demo_delete(skill, id), wire.DemoDeleted, parameters=self._requester(), timeout=timeout)

    def restore_demo(self, skill: str, id: int, timeout: float | None = None) -> wire.DemoAdded:
        """Brings a deleted demo back from the trash under its id (``.id``, ``.samples``).
        Raises NotFound once its trash time has passed, or if it was never deleted."""
        return self._ask(self.keys.demo_restore(skill, id), wire.DemoAdded, parameters=self._requester(), timeout=timeout)

    def _requester(self) -> str:
        # Names this session in the trainer's log; declared by us, so it proves nothing (WIRE.md).
        return f"requester={self.session.info.zid()}"

    # ---- training ----

    def train(
        self,
        skill: str,
        components: int,
        kp: float = 100.0,
        kv: float | None = None,
        input: str = "time",
        init: str = "time",
        reg: float = 1e-8,
        init_reg: float = 1e-4,
        tol: float = 1e-5,
        min_iter: int = 5,
        max_iter: int = 100,
        seed: int = 0,
        phase_alpha: float = math.log(100.0),
        smooth: float | None = None,
        stiffness: str = "constant",
        kp_min: float | None = None,
        kp_max: float | None = None,
        *,
        wait: bool = True,
        progress: bool = True,
        timeout: float | None = None,
        wait_timeout: float = 3600.0,
    ) -> "Model | Job":
        """Trains a TP-GMM of K = ``components`` on all of the skill's demos (defaults as
        pbdlib's, docs/formats.md). With ``wait`` (default) it blocks until the model is stored,
        showing a progress bar of EM iterations on stderr (``progress=False`` for none), and
        returns the :class:`Model`; raises TrainingFailed if the job fails or is cancelled.
        With ``wait=False`` it returns the :class:`Job` at once. ``smooth`` (seconds, off by
        default: pbdlib's forward differences) derives the demos' missing velocities and
        accelerations from a local polynomial fit over that window; when the trainer finds
        derivative noise dominating the attractor samples, the done job's warnings say so and
        ``train`` issues each as a :class:`UserWarning`, as it does when there are fewer than 2
        demos per component and when EM stopped at ``max_iter`` (not converged: the progress
        bar says so too). ``stiffness="variable"`` learns the
        attractor for the variable stiffness in ``[kp_min, kp_max]`` (default kp/2, 2 kp) that
        the model itself gives, so that :meth:`reproduce` with ``stiffness="variable"`` and the
        same range follows the demos (the default learns it for the constant ``kp``, ``kv``)."""
        settings = _training_settings(components, kp, kv, input, init, reg, init_reg, tol, min_iter, max_iter, seed,
                                      phase_alpha, smooth, stiffness, kp_min, kp_max)  # fmt: skip
        # Subscribe before starting so that no progress publication is missed.
        watch = _Updates(self.session, self.keys.progress(skill), wire.JobStatus) if wait else None
        try:
            accepted = self._ask(self.keys.train(skill), wire.TrainAccepted, wire.TrainRequest(settings), timeout=timeout)
            job = Job(self, skill, accepted.job, settings.max_iter)
            if not wait:
                return job
            status = job._wait(watch, progress, wait_timeout)
        finally:
            if watch is not None:
                watch.close()
        for warning in status.warnings:  # few demos per component, derivative noise, EM at max_iter
            warnings.warn(warning, stacklevel=2)
        return self.model(skill, status.model_version, timeout=timeout)

    def jobs(self, skill: str, timeout: float | None = None) -> list[wire.JobStatus]:
        """The skill's training jobs the trainer knows about."""
        return self._ask(self.keys.train_jobs(skill), wire.JobList, timeout=timeout).jobs

    def model(self, skill: str, version: int | None = None, timeout: float | None = None) -> Model:
        """The skill's latest model, or ``version``."""
        params = "" if version is None else f"version={int(version)}"
        return Model.from_wire(self._ask(self.keys.model(skill), wire.ModelMessage, parameters=params, timeout=timeout))

    # ---- planning without a robot ----

    def reproduce(
        self,
        skill: str,
        frames: Sequence | Mapping,
        x0,
        *,
        version: int | None = None,
        input=None,
        steps: int | None = None,
        dt: float | None = None,
        stiffness: str = "constant",
        kp_min: float | None = None,
        kp_max: float | None = None,
        covariance: str = "moment_matched",
        samples: int = 0,
        seed: int = 0,
        noise_correlation: float | None = None,
        q0=None,
        timeout: float | None = None,
    ) -> Reproduction:
        """Reproduces the skill in a situation, computed by the trainer as ``skill reproduce``
        does: ``frames`` one ``(A, b)`` or :class:`Frame` per frame of the model (constant, or
        moving with one pose per step), or a dict by frame name; ``x0`` (D,) the start, at rest;
        ``input`` task variables, (U,) held or (steps, U). ``steps``/``dt`` default to the
        model's. ``stiffness="variable"`` takes K^P from the attractor's variability in
        ``[kp_min, kp_max]`` (default kp/2, 2 kp); ``covariance="paper"`` uses sum h_i^2 S_i;
        ``samples`` stochastic reproductions. ``q0`` (4,: ``x, y, z, w``, unit within 1 %) is the
        hand's start orientation, at rest, for a skill with orientation (default the identity; the
        trainer refuses a bad one, or one for a model without orientation, with BadRequest).
        Returns a :class:`Reproduction`, with the frames' relevance per world axis in
        ``relevance_axes`` (N, P, D), and with orientation ``q``, ``q_relevance`` and the rest.
        A plan whose first attractor is far from ``x0`` (:meth:`Reproduction.far_start_warning`)
        warns (``UserWarning``)."""
        x0 = _array("x0", x0, 1)
        model_d = None
        if isinstance(frames, Mapping):
            model = self.model(skill, version, timeout)
            frames, model_d = frames_in_order(frames, model.frame_names, "the model's"), model.dim
        elif frame_dim(frames) not in (None, x0.size):
            # x0 and the frames disagree on D: the model tells which one is wrong.
            model_d = self.model(skill, version, timeout).dim
        if model_d is not None and x0.size != model_d:
            raise InvalidInput(f"x0 must have {model_d} numbers (the model's dimension D), got {x0.size}")
        d = x0.size
        wire_frames = [Frame.of(f, d, f"frame {j}").to_wire() for j, f in enumerate(frames)]
        if input is None:
            u, flat = 0, np.zeros(0)
        else:
            rows = np.atleast_2d(_array("input", input, (1, 2)))
            u, flat = rows.shape[1], rows.reshape(-1)
        for name, v in (("dt", dt), ("kp_min", kp_min), ("kp_max", kp_max), ("noise_correlation", noise_correlation)):
            if v is not None and not math.isfinite(v):
                raise InvalidInput(f"{name} must be a finite number")
        request = wire.ReproduceRequest(
            version=0 if version is None else int(version), frames=wire_frames, input_dim=u,
            input=flat, x0=x0, dt=None if dt is None else float(dt),
            steps=None if steps is None else int(steps),
            stiffness=_enum(wire.StiffnessKind, stiffness, "stiffness"),
            kp_min=None if kp_min is None else float(kp_min),
            kp_max=None if kp_max is None else float(kp_max),
            covariance=_enum(wire.CovarianceKind, "moment_matched" if covariance == "moment" else covariance, "covariance"),
            samples=int(samples), seed=int(seed),
            noise_correlation=None if noise_correlation is None else float(noise_correlation),
            q0=np.zeros(0) if q0 is None else _array("q0", q0, 1),
        )  # fmt: skip
        if request.samples < 0 or request.seed < 0 or (request.steps is not None and request.steps < 1):
            raise InvalidInput("samples and seed must be >= 0, steps >= 1")
        plan = Reproduction.from_wire(self._ask(self.keys.reproduce(skill), wire.WireReproduction, request, timeout=timeout))
        warning = plan.far_start_warning(x0)
        if warning is not None:
            warnings.warn(warning, stacklevel=2)
        return plan

    # ---- live: frames, reproducers, telemetry ----

    def publish_frame(
        self,
        skill: str,
        name: str,
        A=None,
        b=None,
        *,
        position=None,
        quaternion=None,
        captured_ns: int | None = None,
    ) -> None:
        """Publishes the current pose of a candidate frame to the skill's reproducers:
        ``world = A @ local + b`` with ``A`` (D, D) (default identity) and ``b`` (D,), or a 3-D
        ``position`` with a unit ``quaternion`` ``(x, y, z, w)``. Latest wins; stream it at
        30-120 Hz as poses change.

        ``captured_ns`` is when the pose was measured, UNIX time in nanoseconds (the clock of
        :func:`time.time_ns`); by default the time of this call. Pass the sensor's stamp when
        you have one (a ROS header: ``sec * 10**9 + nanosec``): the reproducer judges the pose's
        age on it (age = its UNIX clock minus ``captured_ns``), so a buffered or replayed pose
        is not taken for a fresh one. A pose older than its ``--max-frame-age-ms`` is stale; one
        more than ``--clock-tolerance-ms`` (default 50) in the future is refused (a publisher
        whose clock runs ahead: keep the hosts' clocks synchronised, NTP or PTP)."""
        if captured_ns is None:
            captured_ns = time.time_ns()
        else:
            captured_ns = _capture_time(captured_ns)
        if position is not None:
            if A is not None or b is not None:
                raise InvalidInput("give either A and b, or position and quaternion")
            frame = Frame.from_pose(position, quaternion)
        else:
            if quaternion is not None:
                raise InvalidInput("a quaternion needs position=")
            if b is None:
                raise InvalidInput("publish_frame needs b (or position)")
            bb = _array("b", b, 1)
            frame = Frame.of((np.eye(bb.size) if A is None else A, bb), bb.size, f"frame `{name}`")
        if frame.moving:
            raise InvalidInput("publish_frame takes one pose: A (D, D) and b (D,)")
        key = self.keys.frame(skill, name)
        with self._lock:
            pub = self._publishers.get(key)
            if pub is None:
                pub = self.session.declare_publisher(key, encoding=zenoh.Encoding(wire.FramePose.encoding()))
                self._publishers[key] = pub
        pub.put(wire.encode(wire.FramePose(frame.A.reshape(-1), frame.b, captured_ns)))

    def record(self, hand: str, frames: Mapping[str, str] | Sequence[str] | None = None, input: str | None = None,
               *, seconds: float, rate: float = 100.0, max_gap_ms: float = 100.0, smooth: float | None = None,
               ros_domain: int = 0, orientation: bool = False, progress: bool = True) -> Demo:  # fmt: skip
        """Records one demonstration from live pose sources with the Rust recorder (``skill
        record --json`` on this client's endpoints, prefix and zenoh configuration;
        ``skillspring.record``), and returns it as a :class:`Demo` (``dt = 1 / rate``).

        A source is ``stream:NAME`` (a ``FramePose`` stream on ``<prefix>/poses/NAME``, what a
        mocap bridge publishes), ``ros2:/TOPIC[#CHILD]`` (a ROS 2 ``PoseStamped``,
        ``TransformStamped`` or ``TFMessage``'s transform of CHILD over rmw_zenoh, on domain
        ``ros_domain``), ``robot:ROBOT/N`` (effector N of a robot under kinesthetic teaching) or
        ``fixed:X,Y,Z[,QX,QY,QZ,QW]``. ``hand`` gives the demo's ``x``; ``frames`` its frames,
        ``{name: source}`` (or ``NAME=SOURCE`` strings) in order, each constant if its source
        never moved; ``input`` the task variables' source (its positions).

        Every sample is kept with its capture time for ``seconds`` (at most 600; Ctrl-C ends it
        early and keeps the demo), then put on one clock at ``rate`` Hz over the span all
        sources cover (slerp for orientations); ``smooth`` (s) fits ``x``, ``dx``, ``ddx``
        locally. ``orientation`` also records the hand's orientation (``skill record
        --orientation``), slerped onto the clock, as the demo's ``q`` (N, 4; ``x, y, z, w``).
        ``progress`` relays the recorder's line per source every second to stderr.
        Raises InvalidInput for a bad argument, NoSamples (a :class:`NoReply`) when a source
        sent fewer than two poses, RecordingRefused when the sources do not overlap or one has
        a gap longer than ``max_gap_ms``, ConnectionFailed, SpawnFailed (no ``skill``)."""
        return _record(self, hand, frames, input, seconds=seconds, rate=rate, max_gap_ms=max_gap_ms,
                       smooth=smooth, ros_domain=ros_domain, orientation=orientation,
                       progress=progress)  # fmt: skip

    def reproducer(self, robot: str) -> "ReproducerControl":
        """The control of the robot's reproducer (start, stop, reset, time scaling), or of all of
        them when it has several (one per arm): see :class:`ReproducerControl`."""
        check_name("robot", robot)
        return ReproducerControl(self, robot)

    def stop_all(self, timeout: float | None = None) -> dict[str, list[wire.ReproducerStatus]]:
        """Stops every robot of the site (every robot with a reproducer token): each robot's
        statuses, by robot. Every robot is asked before a failure (the first) is raised;
        NoReply when no reproducer is seen within ``timeout``."""
        timeout = self.timeout if timeout is None else float(timeout)
        found = _reproducer_tokens(self, self.keys.alive_reproducers_all(), timeout)
        if not found:
            raise NoReply(self.keys.alive_reproducers_all(), timeout, self.endpoints)
        out: dict[str, list[wire.ReproducerStatus]] = {}
        error: SkillspringError | None = None
        for robot in sorted(found):
            try:
                out[robot] = ReproducerControl(self, robot)._control(wire.ControlCommand.STOP, timeout=timeout)
            except SkillspringError as e:
                error = error or e
        if error is not None:
            raise error
        return out

    def telemetry(
        self,
        robot: str,
        callback: Callable[[Telemetry], None] | None = None,
        buffer: int = 1000,
        effector: int | None = None,
    ) -> "Subscription":
        """The reproducer's telemetry (downsampled loop state, :class:`Telemetry`; its ``state``
        is a :class:`~skillspring.ReproducerState`, in every state; ``relevance_axes`` the
        frames' relevance per world axis, (P, D)): iterate over
        the returned :class:`Subscription` (``next(sub)``, ``sub.get(timeout)``, ``sub.take(n)``),
        or give ``callback`` to be called on zenoh's thread. Every reproducer of the robot (one
        per arm) publishes on its key; ``.skill`` and ``.effector`` tell them apart, and
        ``effector`` keeps one arm's only. Close it (or use ``with``) when done."""
        if effector is None:
            convert = Telemetry.from_wire
        else:
            effector = int(effector)

            def convert(m: wire.ReproducerTelemetry) -> Telemetry | None:
                return Telemetry.from_wire(m) if m.effector == effector else None

        return Subscription(self, self.keys.telemetry(robot), wire.ReproducerTelemetry, convert, callback, buffer)

    def loop_stats(self, robot: str, callback=None, buffer: int = 100, effector: int | None = None) -> "Subscription":
        """The reproducer's loop statistics (:class:`~skillspring.wire.LoopStats`, every second),
        of every reproducer of the robot (one per arm: ``.effector`` tells them apart), or of
        ``effector``'s only."""
        keep = None if effector is None else int(effector)
        return Subscription(self, self.keys.loop_stats(robot), wire.LoopStats,
                            lambda m: m if keep is None or m.effector == keep else None, callback, buffer)  # fmt: skip

    def effector_poses(self, robot: str, effector: int, callback=None, buffer: int = 1000) -> "Subscription":
        """An effector's poses as the robot's joint side measures and publishes them
        (``--pose-rate`` times a second; a :class:`~skillspring.wire.FramePose`: ``b`` the
        position, ``captured_ns`` the UNIX time of its period), e.g. to record a live run."""
        return Subscription(self, self.keys.effector_pose(robot, effector), wire.FramePose, lambda m: m, callback, buffer)

    def push(self, robot: str, force, duration: float, effector: int = 0, timeout: float | None = None) -> None:
        """Pushes an effector of a simulated robot (skillspring-joint-sim) with ``force`` (3,) N
        for ``duration`` s: a perturbation to watch the reproduction react to. Sent to every
        answerer on the robot's push key and every reply read, as the robot's control is."""
        f = _array("force", force, 1)
        body = json.dumps({"effector": int(effector), "force": f.tolist(), "duration": float(duration)})
        key = self.keys.joint_push(robot)
        timeout = self.timeout if timeout is None else float(timeout)
        replies = list(self._replies(key, body.encode(), "application/json", "", timeout, every=True))
        if not replies:
            raise NoReply(key, timeout, self.endpoints)
        for r in replies:
            if r.err is not None:
                raise service_error(key, wire.ErrorCode.BAD_REQUEST, r.err.payload.to_bytes().decode("utf-8", "replace"))


def _capture_time(captured_ns) -> int:
    """A caller's ``captured_ns``: a positive integer of UNIX nanoseconds that fits a u64."""
    if isinstance(captured_ns, (bool, np.bool_)):
        raise InvalidInput(f"captured_ns must be an integer of UNIX nanoseconds, got {captured_ns!r}")
    try:
        n = operator.index(captured_ns)  # an int (or numpy integer), not a float in seconds
    except TypeError:
        raise InvalidInput(
            f"captured_ns must be an integer of UNIX nanoseconds (time.time_ns()), got {captured_ns!r}"
        ) from None
    if not 0 < n < 1 << 64:
        raise InvalidInput(f"captured_ns must be between 1 and 2**64-1 UNIX nanoseconds, got {n}")
    return n
