"""The key expressions of ``proto/WIRE.md`` (``proto/src/keys.rs`` is their Rust home)."""

from __future__ import annotations

import re

from .errors import InvalidInput

DEFAULT_PREFIX = "skill"
_NAME = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")


def check_name(what: str, name: str) -> str:
    """A skill, frame or robot name: 1-64 characters from ``A-Z a-z 0-9 - _ .``."""
    if not isinstance(name, str) or not _NAME.match(name) or name in (".", ".."):
        raise InvalidInput(
            f"`{name}` is not a valid {what} name: use 1-64 characters from A-Z a-z 0-9 - _ ."
        )
    return name


class Keys:
    """Key expressions under one prefix (e.g. ``skill`` or ``lab/robot1``)."""

    def __init__(self, prefix: str = DEFAULT_PREFIX):
        prefix = prefix.strip("/")
        if not prefix:
            raise InvalidInput("the key prefix is empty")
        for chunk in prefix.split("/"):
            check_name("prefix", chunk)
        self.prefix = prefix

    def demo_add(self, skill: str) -> str:
        return f"{self.prefix}/demos/{check_name('skill', skill)}/add"

    def demo_list(self, skill: str) -> str:
        return f"{self.prefix}/demos/{check_name('skill', skill)}/list"

    def demo_get(self, skill: str, id: int) -> str:
        return f"{self.prefix}/demos/{check_name('skill', skill)}/get/{int(id)}"

    def demo_delete(self, skill: str, id: int) -> str:
        return f"{self.prefix}/demos/{check_name('skill', skill)}/delete/{int(id)}"

    def train(self, skill: str) -> str:
        return f"{self.prefix}/train/{check_name('skill', skill)}/start"

    def train_cancel(self, skill: str) -> str:
        return f"{self.prefix}/train/{check_name('skill', skill)}/cancel"

    def train_jobs(self, skill: str) -> str:
        return f"{self.prefix}/train/{check_name('skill', skill)}/jobs"

    def progress(self, skill: str) -> str:
        return f"{self.prefix}/progress/{check_name('skill', skill)}"

    def model(self, skill: str) -> str:
        return f"{self.prefix}/model/{check_name('skill', skill)}"

    def reproduce(self, skill: str) -> str:
        return f"{self.prefix}/reproduce/{check_name('skill', skill)}"

    def frame(self, skill: str, frame: str) -> str:
        return f"{self.prefix}/frames/{check_name('skill', skill)}/{check_name('frame', frame)}"

    def frames_all(self) -> str:
        return f"{self.prefix}/frames/*/*"

    def reproducer_control(self, robot: str) -> str:
        return f"{self.prefix}/reproducer/{check_name('robot', robot)}/control"

    def telemetry(self, robot: str) -> str:
        return f"{self.prefix}/reproducer/{check_name('robot', robot)}/telemetry"

    def loop_stats(self, robot: str) -> str:
        return f"{self.prefix}/reproducer/{check_name('robot', robot)}/stats"

    def joint_push(self, robot: str) -> str:
        return f"{self.prefix}/joint/{check_name('robot', robot)}/push"
