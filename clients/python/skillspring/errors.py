"""Typed exceptions. Every error a service sends back becomes a :class:`ServiceError` subclass
chosen by its ``ErrorCode``, carrying the service's message and the key asked."""

from __future__ import annotations


class SkillspringError(Exception):
    """Base of every skillspring exception."""


class InvalidInput(SkillspringError, ValueError):
    """An argument was refused before anything was sent (bad shape, NaN, unknown name...)."""


class ConnectionFailed(SkillspringError, ConnectionError):
    """The zenoh session could not be opened (e.g. an endpoint zenoh cannot parse or resolve),
    or none of the endpoints given to connect to answered within the client's timeout."""


class SpawnFailed(SkillspringError, RuntimeError):
    """A service started by :func:`skillspring.spawn` was not found, exited or did not answer
    (the message ends with its log's last lines). From :func:`skillspring.spawn`,
    ``services`` is the group it stopped (its logs stay in ``services.work``)."""

    services = None


class ProtocolError(SkillspringError):
    """A payload did not decode as the message it should be (see proto/WIRE.md)."""


class NoReply(SkillspringError, TimeoutError):
    """Nobody answered within the timeout: the service is not running or not reachable."""

    def __init__(self, key: str, timeout: float, endpoints: list[str]):
        where = ", ".join(endpoints) if endpoints else "the configured zenoh endpoints"
        super().__init__(
            f"no reply on {key} within {timeout:g} s: is the service running and reachable "
            f"at {where}?"
        )
        self.key = key
        self.timeout = timeout


class ServiceError(SkillspringError):
    """The service refused the request; ``message`` says why."""

    def __init__(self, key: str, code, message: str):
        super().__init__(f"{key}: {message}")
        self.key = key
        self.code = code
        self.message = message


class BadRequest(ServiceError, ValueError):
    """The request is malformed or invalid."""


class NotFound(ServiceError, LookupError):
    """No such skill, demo, job or model version."""


class Conflict(ServiceError):
    """It conflicts with the current state (e.g. a training of the skill already runs)."""


class TooLarge(ServiceError):
    """Over one of the service's size limits."""


class Unavailable(ServiceError):
    """The service cannot do it now (shutting down, disk full)."""


class InternalError(ServiceError):
    """A bug in the service."""


class TrainingFailed(SkillspringError):
    """A training job ended as failed or cancelled."""

    def __init__(self, status):
        super().__init__(
            f"training job {status.job} of `{status.skill}` ended {status.state.name.lower()}"
            + (f": {status.message}" if status.message else "")
        )
        self.status = status


class RobotNotHeld(SkillspringError):
    """A Stop that did not hold every reproducer of a robot (one answered in a driving state),
    or a robot whose reproducers are misconfigured (two answering for one effector)."""

    def __init__(self, message: str, statuses=()):
        super().__init__(message)
        self.statuses = list(statuses)


def service_error(key: str, code, message: str) -> ServiceError:
    """The exception for an ``ErrorReply`` of ``code``."""
    from .wire import ErrorCode

    cls = {
        ErrorCode.BAD_REQUEST: BadRequest,
        ErrorCode.NOT_FOUND: NotFound,
        ErrorCode.CONFLICT: Conflict,
        ErrorCode.TOO_LARGE: TooLarge,
        ErrorCode.UNAVAILABLE: Unavailable,
        ErrorCode.INTERNAL: InternalError,
    }.get(code, ServiceError)
    return cls(key, code, message)
