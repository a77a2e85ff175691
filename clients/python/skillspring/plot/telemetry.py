"""The live picture: a run on the robot, from the reproducer's telemetry, against the plan and
over the robot's time: how the springs track the attractor and absorb a push (marked), in which
lifecycle state (shaded)."""

from __future__ import annotations

import pathlib
from typing import NamedTuple, Sequence

import numpy as np

from ..data import Reproduction
from ..errors import InvalidInput
from .common import (
    ATTRACTOR_COLOR,
    DEMO_COLOR,
    DPI,
    STIFFNESS_UNIT,
    X_COLOR,
    axis_name,
    load_matplotlib,
    position_label,
)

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
    mpl = load_matplotlib()
    run = _series(telemetry, period)
    rows = run.dim + 1 + int(run.variable)
    fig = mpl.figure.Figure(figsize=(8, 1.55 * rows + 1.3), layout="constrained")
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    spans = _state_spans(run.time, [s.state for s in telemetry])
    marks = _push_marks(pushes, run)
    _shade(axes, spans, marks)
    _draw_run(axes, run, plan)
    axes[-1].set_xlabel(f"robot time (s): state_seq x {period * 1000:g} ms from the first sample")
    _legend(fig, axes, run, marks, spans, mpl)
    fig.suptitle(title or f"Live run of {telemetry[0].skill or 'the skill'} on {telemetry[0].robot}")
    if path is None:
        return fig
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    return pathlib.Path(path)


class _Run(NamedTuple):
    """The telemetry as series over N samples: robot time and skill's clock (N,), the hand x,
    the loop's attractor and the diagonal of K^P (N, D; NaN where a sample has no model)."""

    time: np.ndarray
    t: np.ndarray
    x: np.ndarray
    attractor: np.ndarray
    stiffness: np.ndarray

    @property
    def dim(self) -> int:
        return self.x.shape[1]

    @property
    def variable(self) -> bool:
        """K^P changes over the run (variable stiffness): it gets a row of its own."""
        first = self.stiffness[np.isfinite(self.stiffness[:, 0])][0]
        return bool(np.nanmax(np.abs(self.stiffness - first)) > 1e-9 * max(1.0, float(np.abs(first).max())))


def _checked_dim(telemetry: Sequence, period: float) -> int:
    """The model's D, or InvalidInput for telemetry `live` cannot draw as one run of one arm."""
    if len(telemetry) == 0:
        raise InvalidInput("live needs at least one telemetry sample")
    if not period > 0:
        raise InvalidInput(f"period must be positive, got {period}")
    _arm(telemetry)
    dim = max(s.x.size for s in telemetry)
    if dim == 0 or any(0 < s.x.size != dim for s in telemetry):
        sizes = sorted({s.x.size for s in telemetry})
        raise InvalidInput(f"live needs the telemetry of one model with D > 0, got D in {sizes}")
    return dim


def _series(telemetry: Sequence, period: float) -> _Run:
    """The run's series; robot time is ``state_seq`` x ``period`` from the first sample, which
    must not go back (a restarted joint side)."""
    dim = _checked_dim(telemetry, period)
    seq = np.array([s.state_seq for s in telemetry], dtype=np.int64)
    if np.any(np.diff(seq) < 0):
        i = int(np.argmax(np.diff(seq) < 0)) + 1
        raise InvalidInput(f"state_seq goes back at sample {i} ({seq[i - 1]} -> {seq[i]}): the joint "
                           "side restarted; give the telemetry of one run")  # fmt: skip
    nan = np.full(dim, np.nan)  # samples without a model (Idle) leave gaps
    return _Run(
        time=(seq - seq[0]) * period,
        t=np.array([s.t for s in telemetry]),
        x=np.array([s.x if s.x.size else nan for s in telemetry]),
        attractor=np.array([s.attractor if s.x.size else nan for s in telemetry]),
        stiffness=np.array([np.diagonal(s.stiffness) if s.x.size else nan for s in telemetry]),
    )


def _push_marks(pushes: Sequence, run: _Run) -> list[tuple[float, str, float]]:
    """Each push as (robot time of the first sample from its skill time on, label, duration);
    a push after the last sample is not drawn."""
    marks = []
    for push in pushes:
        at, label, lasts = (push, "push", 0.0) if np.isscalar(push) else (*push[:2], push[2] if len(push) > 2 else 0.0)
        later = np.nonzero(run.t >= float(at))[0]
        if later.size:
            marks.append((float(run.time[later[0]]), str(label), float(lasts)))
    return marks


def _shade(axes, spans, marks) -> None:
    """Every row: the lifecycle states' bands, the pushes' lines (and spans), a grid."""
    for ax in axes:
        for t0, t1, state in spans:
            ax.axvspan(t0, t1, color=_STATE_COLORS.get(state, "0.9"), lw=0, zorder=0)
        for at, _, lasts in marks:
            ax.axvline(at, color=_PUSH_COLOR, ls=":", lw=1.4, zorder=1)
            if lasts > 0:
                ax.axvspan(at, at + lasts, color=_PUSH_COLOR, alpha=0.2, lw=0, zorder=1)
        ax.grid(True, lw=0.4, alpha=0.5)


def _draw_run(axes, run: _Run, plan: Reproduction | None) -> None:
    """A row per dimension (plan, attractor, x), the skill's clock, and K^P if it varies."""
    dim, time = run.dim, run.time
    for d, ax in enumerate(axes[:dim]):
        if plan is not None:  # where the plan is at the skill's clock of each sample
            ax.plot(time, np.interp(run.t, plan.t, plan.x[:, d]), color=DEMO_COLOR, lw=3,
                    label="plan x at the skill's clock")  # fmt: skip
        ax.plot(time, run.attractor[:, d], "--", color=ATTRACTOR_COLOR, lw=1.3, label="attractor (loop)")
        ax.plot(time, run.x[:, d], color=X_COLOR, lw=1.4, label="x (robot)")
        ax.set_ylabel(position_label(d, dim))
    clock = axes[dim]
    clock.plot(time, run.t, color="tab:blue", lw=1.4)
    if plan is not None:
        clock.axhline(plan.t[-1], color=DEMO_COLOR, ls="--", lw=1.0, label="the plan's end")
    clock.set_ylabel("skill's clock t (s)")
    if run.variable:
        for d in range(dim):
            axes[-1].plot(time, run.stiffness[:, d], lw=1.3, label=f"K^P {axis_name(d, dim)}")
        axes[-1].set_ylabel(f"stiffness ({STIFFNESS_UNIT})")


def _legend(fig, axes, run: _Run, marks, spans, mpl) -> None:
    """One legend below the rows: the curves, each push's label and each state's color."""
    handles, labels = [], []
    for ax in (axes[0], axes[run.dim], axes[-1]) if run.variable else (axes[0], axes[run.dim]):
        more = ax.get_legend_handles_labels()
        handles, labels = handles + more[0], labels + more[1]
    for label in dict.fromkeys(label for _, label, _ in marks):
        handles.append(mpl.lines.Line2D([], [], color=_PUSH_COLOR, ls=":", lw=1.4))
        labels.append(label)
    for state in dict.fromkeys(state for _, _, state in spans):
        handles.append(mpl.patches.Patch(color=_STATE_COLORS.get(state, "0.9")))
        labels.append(f"state: {state}")
    fig.legend(handles, labels, fontsize="small", loc="outside lower center", ncols=4, frameon=False)
