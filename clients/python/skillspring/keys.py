"""The key expressions of ``proto/WIRE.md`` (``proto/src/keys.rs`` is their Rust home)."""

from __future__ import annotations

import functools
import inspect
import re
import string

from .errors import InvalidInput

DEFAULT_PREFIX = "skill"
_NAME = re.compile(r"[A-Za-z0-9_.\-]{1,64}")


def is_name(name) -> bool:
    """A skill, frame or robot name: 1-64 characters from ``A-Z a-z 0-9 - _ .``, not ``.`` or
    ``..`` (the whole string: a trailing newline is not a name)."""
    return isinstance(name, str) and _NAME.fullmatch(name) is not None and name not in (".", "..")


def name_rule(what: str, name) -> str:
    """Why ``name`` is not a valid ``what`` name."""
    return f"`{name}` is not a valid {what} name: use 1-64 characters from A-Z a-z 0-9 - _ ."


def check_name(what: str, name: str) -> str:
    """``name`` if :func:`is_name`, else :class:`InvalidInput`."""
    if not is_name(name):
        raise InvalidInput(name_rule(what, name))
    return name


# Every key a client uses, after the prefix: a ``{part}`` is the builder's argument of that name.
_KEYS = {
    "demo_add": "demos/{skill}/add",
    "demo_list": "demos/{skill}/list",
    "demo_get": "demos/{skill}/get/{id}",
    "demo_delete": "demos/{skill}/delete/{id}",
    "demo_restore": "demos/{skill}/restore/{id}",
    "train": "train/{skill}/start",
    "train_cancel": "train/{skill}/cancel",
    "train_jobs": "train/{skill}/jobs",
    "progress": "progress/{skill}",
    "model": "model/{skill}",
    "reproduce": "reproduce/{skill}",
    "frame": "frames/{skill}/{frame}",
    "frames_all": "frames/*/*",
    "pose": "poses/{name}",
    "effector_pose": "joint/{robot}/effector/{effector}",
    "reproducer_control": "reproducer/{robot}/control",
    "telemetry": "reproducer/{robot}/telemetry",
    "loop_stats": "reproducer/{robot}/stats",
    "joint_push": "joint/{robot}/push",
    "alive_reproducer": "alive/reproducer/{robot}/{effector}",
    "alive_reproducers": "alive/reproducer/{robot}/*",
    "alive_reproducers_all": "alive/reproducer/*/*",
}


# Parts that are numbers (an id, an effector's index); every other part is a name.
_NUMBERS = {"id", "effector"}


def _part(kind: str) -> inspect.Parameter:
    """A builder's argument: an ``id`` or an ``effector`` is an integer; any other part is a name (a skill, frame or
    robot), checked by the name rule so that no argument can add a ``/`` or a wildcard."""
    return inspect.Parameter(kind, inspect.Parameter.POSITIONAL_OR_KEYWORD, annotation=int if kind in _NUMBERS else str)


def _builder(name: str, template: str):
    """The ``Keys`` method ``name``: its arguments are the template's parts, in order."""
    parts = [_part(field) for _, field, _, _ in string.Formatter().parse(template) if field]
    checks = {p.name: (int if p.annotation is int else functools.partial(check_name, p.name)) for p in parts}
    receiver = inspect.Parameter("self", inspect.Parameter.POSITIONAL_OR_KEYWORD)
    signature = inspect.Signature([receiver, *parts], return_annotation=str)

    def build(self, *args, **kwargs) -> str:
        given = signature.bind(self, *args, **kwargs).arguments  # wrong arguments: a def's TypeError
        return f"{self.prefix}/" + template.format(**{p: check(given[p]) for p, check in checks.items()})

    build.__name__, build.__qualname__ = name, f"Keys.{name}"
    build.__signature__ = signature
    build.__doc__ = f"``<prefix>/{template}``"
    return build


class Keys:
    """Key expressions under one prefix (e.g. ``skill`` or ``lab/robot1``); one method per key
    of ``_KEYS``, e.g. ``Keys().demo_get("reach", 7) == "skill/demos/reach/get/7"``."""

    def __init__(self, prefix: str = DEFAULT_PREFIX):
        prefix = prefix.strip("/")
        if not prefix:
            raise InvalidInput("the key prefix is empty")
        for chunk in prefix.split("/"):
            check_name("prefix", chunk)
        self.prefix = prefix


for _name, _template in _KEYS.items():
    setattr(Keys, _name, _builder(_name, _template))
del _name, _template
