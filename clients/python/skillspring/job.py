"""A training job on the trainer, and how its progress is shown while waiting for it."""

from __future__ import annotations

import sys
import time
import warnings
from typing import TYPE_CHECKING

from . import wire
from .data import Model
from .errors import NoReply, ProtocolError, TrainingFailed
from .subscription import _Updates

if TYPE_CHECKING:
    from .client import Client

# How long Job.wait goes on asking a trainer that does not answer (a restart), in seconds.
_UNREACHABLE_FOR = 60.0


class Job:
    """A training job on the trainer."""

    def __init__(self, client: Client, skill: str, id: int, max_iter: int):
        self.client, self.skill, self.id, self.max_iter = client, skill, id, max_iter
        self.converged: bool | None = None  # known once wait() returns
        self.warnings: list[str] = []

    def __repr__(self) -> str:
        return f"Job(skill={self.skill!r}, id={self.id})"

    def status(self, timeout: float | None = None) -> wire.JobStatus:
        """The job's state now (``.state``, ``.iteration``, ``.log_likelihood``, ...)."""
        for s in self.client.jobs(self.skill, timeout):
            if s.job == self.id:
                return s
        raise ProtocolError(f"the trainer does not list job {self.id} of `{self.skill}`")

    def cancel(self, timeout: float | None = None) -> wire.JobStatus:
        """Stops the job (its status says where it was)."""
        return self.client._ask(self.client.keys.train_cancel(self.skill), wire.JobStatus, wire.CancelRequest(self.id), timeout=timeout)

    def wait(self, progress: bool = True, timeout: float = 3600.0) -> Model:
        """Blocks until the job ends; returns the new model (TrainingFailed if it did not).
        The job's warnings are issued as :class:`UserWarning` and kept with whether EM
        converged: ``job.converged`` (False: it stopped at ``max_iter``), ``job.warnings``."""
        watch = _Updates(self.client.session, self.client.keys.progress(self.skill), wire.JobStatus)
        try:
            status = self._wait(watch, progress, timeout)
        finally:
            watch.close()
        self.converged, self.warnings = status.converged, list(status.warnings)
        for warning in status.warnings:
            warnings.warn(warning, stacklevel=2)
        return self.client.model(self.skill, status.model_version)

    def _wait(self, watch: "_Updates", progress: bool, timeout: float) -> wire.JobStatus:
        deadline = time.monotonic() + timeout
        bar = _progress_bar(self.skill, self.id, self.max_iter) if progress else None
        unreachable_since = None
        try:
            while True:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise NoReply(f"training job {self.id} of `{self.skill}` (not finished)", timeout, self.client.endpoints)
                status = watch.get(min(0.5, left))
                if status is None or status.job != self.id:
                    # Quiet for a while: ask. A trainer that restarts lists the job again (Failed,
                    # "the trainer restarted", if it was killed): one that does not answer is
                    # waited for up to _UNREACHABLE_FOR seconds, as `skill train --wait` does.
                    try:
                        status = self.status()
                        unreachable_since = None
                    except NoReply:
                        now = time.monotonic()
                        unreachable_since = now if unreachable_since is None else unreachable_since
                        if now - unreachable_since >= _UNREACHABLE_FOR:
                            raise
                        continue
                if bar is not None:
                    bar(status)
                if status.state.is_final:
                    break
        finally:
            if bar is not None:
                bar(None)
        if status.state != wire.JobState.DONE:
            raise TrainingFailed(status)
        return status


def _convergence(s) -> str:
    """``, not converged (EM stopped at max_iter)`` for a job done at the iteration cap."""
    return ", not converged (EM stopped at max_iter)" if s.state == wire.JobState.DONE and not s.converged else ""


def _progress_bar(skill: str, job: int, max_iter: int):
    """A function updating a tqdm bar of EM iterations (a plain stderr line without tqdm)."""
    try:
        from tqdm import tqdm
    except ImportError:
        tqdm = None
    if tqdm is None:
        last = [-1]

        def plain(s):
            if s is not None and (s.iteration // 10 != last[0] // 10 or s.state.is_final):
                last[0] = s.iteration
                print(f"train {skill} job {job}: iteration {s.iteration}/{s.max_iter} log-likelihood {s.log_likelihood:.6g} {s.state.name.lower()}{_convergence(s)}", file=sys.stderr)

        return plain
    # No rate: EM iterations take microseconds to milliseconds, an it/s figure says nothing.
    bar = tqdm(total=max_iter, desc=f"train {skill}", unit="it", file=sys.stderr, leave=True,
               bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} EM iterations [{elapsed}{postfix}]")  # fmt: skip

    def update(s):
        if s is None:
            bar.close()
            return
        if s.iteration > bar.n:
            bar.update(s.iteration - bar.n)
        bar.set_postfix(loglik=f"{s.log_likelihood:.5g}", state=s.state.name.lower() + _convergence(s), refresh=False)
        # Not converged: the bar stays at the iteration of the cap (99/100).
        if s.state.is_final and s.state == wire.JobState.DONE and s.converged:
            # Full at the iteration EM stopped at; close() draws that last line, once (a
            # refresh here drew it twice: in a log or a notebook both stay).
            bar.total = max(bar.n, 1)

    return update
