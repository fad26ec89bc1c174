"""Fuzzing the preset loader: any malformed document gives PresetError (one line), nothing else."""

import copy
import tomllib
from importlib import resources

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pkmerror.errors_base import PresetError
from pkmerror.mechanism import _build

BASE = tomllib.loads((resources.files("pkmerror") / "presets" / "2pru-1prs.toml").read_text())


def _paths(node, prefix=()):
    if isinstance(node, dict):
        for key, value in node.items():
            yield prefix + (key,)
            yield from _paths(value, prefix + (key,))
    elif isinstance(node, list):
        for i, value in enumerate(node):
            yield prefix + (i,)
            yield from _paths(value, prefix + (i,))


PATHS = list(_paths(BASE))
scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-10**6, 10**6),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=4),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
)
mutation = st.tuples(st.sampled_from(PATHS), st.sampled_from(["replace", "delete", "add"]), scalars)


def _mutate(data, path, how, value):
    target = data
    for part in path[:-1]:
        target = target[part]
    last = path[-1]
    if how == "delete":
        if isinstance(target, dict):
            del target[last]
        else:
            target.pop(last)
    elif how == "add" and isinstance(target, dict):
        target[f"extra_{len(target)}"] = value
    elif value is not None:
        target[last] = value


@settings(max_examples=1200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(mutation, min_size=1, max_size=3))
def test_mutated_presets_raise_only_preset_errors(mutations):
    data = copy.deepcopy(BASE)
    for path, how, value in mutations:
        try:
            _mutate(data, path, how, value)
        except (KeyError, IndexError, TypeError, AttributeError):
            continue   # an earlier mutation removed or retyped the parent
    try:
        head = _build(data, "fuzz")
    except PresetError as exc:
        assert "\n" not in str(exc)
        return
    # Whatever loads must be a usable head.
    assert np.isfinite(head.z_home)
    assert head.inverse_kinematics(head.z_home, 0.0, 0.0).feasible


@settings(max_examples=200, deadline=None)
@given(st.dictionaries(st.text(max_size=6), scalars, max_size=6))
def test_random_documents_raise_preset_errors(doc):
    with pytest.raises(PresetError):
        _build(doc, "fuzz")


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_through_a_file(tmp_path_factory, blob):
    from pkmerror import load_mechanism

    path = tmp_path_factory.mktemp("fuzz") / "x.toml"
    path.write_bytes(blob)
    with pytest.raises(PresetError):
        load_mechanism(path)


def test_round_trip_through_tomli_w(tmp_path):
    from pkmerror import load_mechanism

    path = tmp_path / "copy.toml"
    path.write_text(tomli_w.dumps(BASE))
    assert load_mechanism(path).z_home == load_mechanism("2pru-1prs").z_home
