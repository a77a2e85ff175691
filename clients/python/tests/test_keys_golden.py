"""The Python client's keys, name rule and defaults against the golden files the Rust side
writes (``proto/tests/golden.rs``: ``keys.json``, ``defaults.json``), as the golden bytes are
checked for messages: Rust is their one source, and this test fails when Python drifts."""

import dataclasses
import enum
import inspect
import json

import pytest
from conftest import GOLDEN

import skillspring.client
import skillspring.data
from skillspring import keys as K
from skillspring import wire
from skillspring.errors import InvalidInput

# Builders the services declare and no client uses: the Python client has none of them.
SERVICE_SIDE = {"demos_all", "train_all", "models_all", "reproduce_all", "poses_all", "alive", "alive_all"}


def golden(name: str) -> dict:
    return json.loads((GOLDEN / name).read_text())


def test_every_key_builder_gives_the_rust_key():
    g = golden("keys.json")
    keys = K.Keys(g["prefix"])
    mine = {name for name, _ in inspect.getmembers(K.Keys, inspect.isfunction) if not name.startswith("_")}
    assert mine | SERVICE_SIDE == set(g["keys"]), "a key builder is missing on one side"
    assert not mine & SERVICE_SIDE
    for name in sorted(mine):
        builder = getattr(keys, name)
        args = [g["args"][p] for p in inspect.signature(builder).parameters]
        assert builder(*args) == g["keys"][name], name
    assert K.DEFAULT_PREFIX == g["default_prefix"]


@pytest.mark.parametrize("name,valid", sorted(golden("keys.json")["name_is_valid"].items()))
def test_the_name_rule_is_the_rust_one(name, valid):
    if valid:
        assert K.check_name("skill", name) == name
    else:
        with pytest.raises(InvalidInput):
            K.check_name("skill", name)


def test_the_defaults_are_the_rust_ones():
    g = golden("defaults.json")
    assert skillspring.client.DEFAULT_ENDPOINT == g["endpoint"]
    assert skillspring.data.FAR_START_SHARE == g["far_start_share"]
    settings = dataclasses.asdict(wire.TrainingSettings(components=1))
    del settings["components"]
    as_json = {k: (v.name.lower() if isinstance(v, enum.Enum) else v) for k, v in settings.items()}
    assert as_json == g["training"]
