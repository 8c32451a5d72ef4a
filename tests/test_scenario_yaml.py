"""Scenario YAML loads as yaml.safe_load does, except that a key given twice in one
mapping is an error naming its path and lines (a plain load silently keeps the last)."""

import pytest
import yaml

from safetrack.config import DuplicateKeyError, builtin_scenarios, yaml_loader


def load(text):
    return yaml.load(text, Loader=yaml_loader())


@pytest.mark.parametrize("name", sorted(builtin_scenarios()))
def test_builtin_scenarios_load_as_safe_load_does(name):
    text = builtin_scenarios()[name]
    assert load(text) == yaml.safe_load(text)


SAME_AS_SAFE_LOAD = [
    # Merge keys: an explicit key overrides a merged one; a merged mapping that itself
    # merges (building it flattens it in place) is no duplicate either.
    "base: &b {a: 1, c: 0}\nmid: &m {<<: *b, a: 2}\ntop: {<<: *m, c: 5}\n",
    "x:\n  - &m {<<: &b {a: 1}, a: 2}\ny: {<<: *m}\n",
    "y: {<<: &m {<<: &b {a: 1}, a: 2}}\nz: *m\n",
    "y: {<<: [{a: 1}, {a: 2, b: 3}], b: 4}\n",
    "a: {x: 1}\nb: {x: 1}\n",  # the same key in two mappings
    "t: 2001-12-14\nb: !!binary aGVsbG8=\nn: ~\n",
]


@pytest.mark.parametrize("text", SAME_AS_SAFE_LOAD)
def test_merges_aliases_and_tags_load_as_safe_load_does(text):
    assert load(text) == yaml.safe_load(text)


def test_a_recursive_alias_loads():
    data = load("a: &a [1, *a]\n")
    assert data["a"][0] == 1 and data["a"][1] is data["a"]


DUPLICATES = [
    ("seed: 3\nseed: 4\n", "seed: duplicate key (line 2; first at line 1)"),
    (
        "robots:\n  u_max: 1\n  x: 2\n  u_max: 3\n",
        "robots.u_max: duplicate key (line 4; first at line 2)",
    ),
    ("a: [{x: 1}, {y: 1, y: 2}]\n", "a.1.y: duplicate key (line 1; first at line 1)"),
    ("a: {<<: {x: 1}, y: 1, y: 2}\n", "a.y: duplicate key (line 1; first at line 1)"),
    ("'a b': 1\n'a b': 2\n", "'a b': duplicate key (line 2; first at line 1)"),
    ('steps: 3\n"steps": 4\n', "steps: duplicate key (line 2; first at line 1)"),
]


@pytest.mark.parametrize(("text", "message"), DUPLICATES)
def test_a_key_given_twice_is_named_with_its_lines(text, message):
    with pytest.raises(DuplicateKeyError) as raised:
        load(text)
    assert str(raised.value) == message
