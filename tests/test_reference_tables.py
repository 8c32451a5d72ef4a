"""docs/reference.md against the code: every key of the scenario schema (config.py's
models, walked recursively) is in section 3 with its default, and every flag of every
command is in section 4's command table."""

from __future__ import annotations

import re
import typing
from pathlib import Path

import pytest
from pydantic import BaseModel
from pydantic_core import PydanticUndefined

from safetrack.cli import build_parser
from safetrack.config import Scenario

REFERENCE = Path(__file__).resolve().parents[1] / "docs" / "reference.md"


def section(number: str) -> str:
    text = REFERENCE.read_text()
    start = re.search(rf"^## {number}\. ", text, re.M)
    assert start, number
    end = re.search(r"^## \d+\. ", text[start.end() :], re.M)
    return text[start.start() : start.end() + end.start() if end else None]


def rows(text: str) -> dict[str, str]:
    """A table's rows by their first cell's first backticked word."""
    out = {}
    for line in text.splitlines():
        match = re.match(r"\| `([^`]+)`", line)
        if match:
            out[match.group(1)] = line
    return out


# -- section 3: the scenario schema -------------------------------------------------------

# Keys a kind needs and no default stands for: their null means "not given", and the kind
# that needs them refuses it (only their name is looked for).
NO_DEFAULT_TO_SHOW = {"targets.motion.velocities", "targets.motion.waypoints"}


def models_in(annotation) -> list[type[BaseModel]]:
    """The models an annotation holds: itself, a union's members, a list's items."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    return [m for arg in typing.get_args(annotation) for m in models_in(arg)]


def keys(model: type[BaseModel], path: tuple[str, ...] = (), item: bool = False):
    """(dotted path, default or PydanticUndefined, reached through a union or list item)
    of every key a scenario may hold; a block (a field that is a model) is walked, not
    listed."""
    for name, info in model.model_fields.items():
        here = (*path, info.alias or name)
        annotation = info.annotation
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            yield from keys(annotation, here, item)
            continue
        yield ".".join(here), info.default, item
        for inner in models_in(annotation):
            yield from keys(inner, here, True)


def renderings(value) -> list[str]:
    """How the reference may write a default."""
    if value is None:
        return ["null"]
    if isinstance(value, bool):
        return [str(value).lower()]
    if isinstance(value, int):
        digits = str(value)
        power = [f"10^{len(digits) - 1}"] if re.fullmatch(r"10+", digits) and value > 1000 else []
        return [digits, *power]
    if isinstance(value, float):
        return [repr(value), f"{value:g}"]
    if isinstance(value, list):
        if not value:
            return ["[]"]
        return ["[" + ", ".join(renderings(v)[k] for v in value) + "]" for k in (0, 1)]
    return [str(value)]


SCHEMA = list(keys(Scenario))


def test_the_schema_walk_finds_the_nested_keys():
    paths = {path for path, _, _ in SCHEMA}
    assert {"seed", "model.relative.std0", "planner.candidates.headings", "team.max_hops"} <= paths
    assert {"robots.initial.radius", "failures.robot", "gps.faults.bias"} <= paths
    assert len(paths) > 100


@pytest.mark.parametrize("path, default, item", SCHEMA, ids=[p for p, _, _ in SCHEMA])
def test_every_scenario_key_is_in_section_3_with_its_default(path, default, item):
    text = section("3")
    table = rows(text)
    prose = "\n".join(line for line in text.splitlines() if not line.startswith("|"))
    name = path.rsplit(".", 1)[-1]
    if path in table:  # its own row: the default column says it
        cell = table[path].split("|")[2].strip()
        expected = ["required"] if default is PydanticUndefined else renderings(default)
        assert cell in expected, (path, cell, expected)
        return
    # Else within the rows of its block (and, for a layout, a failure or a GPS window,
    # the text that describes those), its name then its default.
    block = path.split(".")[0]
    scope = "\n".join(line for key, line in table.items() if key.split(".")[0] == block)
    if item:
        scope += "\n" + prose
    assert re.search(rf"(?<![\w.]){re.escape(name)}\b", scope), f"{path} is not in section 3"
    if default is PydanticUndefined or path in NO_DEFAULT_TO_SHOW:
        return
    separator = r"`?(?::\s*|\s*\|\s*|\s+)"
    found = any(
        re.search(
            rf"(?<![\w]){re.escape(name)}{separator}{re.escape(shown)}(?![\w.])",
            scope,
        )
        for shown in renderings(default)
    )
    assert found, f"{path}: its default {renderings(default)[0]} is not in section 3"


# -- section 4: the command table ----------------------------------------------------------


def commands() -> dict[str, list[str]]:
    parser = build_parser()
    (sub,) = [a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction"]
    return {
        name: sorted(
            flag
            for action in command._actions
            for flag in action.option_strings
            if flag.startswith("--") and flag != "--help"
        )
        for name, command in sub.choices.items()
    }


def named(cell: str) -> set[str]:
    """The commands a table cell names: `safetrack run\\|team ...` names run and team."""
    return {
        name
        for names in re.findall(r"safetrack ([a-z]+(?:\\\|[a-z]+)*)", cell)
        for name in names.split("\\|")
    }


@pytest.mark.parametrize("command", sorted(commands()))
def test_every_flag_is_in_the_command_table(command):
    text = section("4")
    table = [line for line in text.splitlines() if line.startswith("| `safetrack ")]
    mine = [line for line in table if command in named(line.split(" | ")[0])]
    assert mine, f"safetrack {command} is not in the command table"
    described = "\n".join(mine)
    if command == "team":  # `team SCENARIO ... ...`: and run's flags
        described += "\n" + "\n".join(line for line in table if "`safetrack run SCENARIO" in line)
    if "[limits]" in described:  # the limits table below
        described += "\n" + "\n".join(rows(text).values())
    missing = [f for f in commands()[command] if not re.search(rf"{f}(?![\w-])", described)]
    assert not missing, f"safetrack {command}: {missing} are not in section 4's command table"


def test_the_qp_columns_name_every_status_and_graph():
    from safetrack.safety.cbf import ConnectivityMode, QPStatus

    (row,) = [line for line in section("4").splitlines() if line.startswith("| `qp_status`")]
    for value in [*QPStatus, *ConnectivityMode]:
        assert re.search(rf"\b{value.value}\b", row), value
