"""The names of the pluggable parts, in a leaf module that imports nothing of safetrack:
the configuration validates names against it and the packages load from it, without
either importing the other.

Other packages add planners, sensors and target motion models through entry points in the
groups of :data:`GROUPS` (reference 4.1). They are looked up only when a scenario names a
kind that is not built in, so a broken plugin harms only the scenarios that name it: the
name is then refused with one line naming the entry point (ValueError, which the
configuration reports under the field's name).
"""

from __future__ import annotations

# Planner name -> "module:Class", imported on use so that optional dependencies (pydrake
# for the NLP baselines) stay optional. Adding a planner: its module, and one line here.
PLANNERS: dict[str, str] = {
    "greedy": "safetrack.planning.greedy:GreedyPlanner",
    "random": "safetrack.planning.random:RandomPlanner",
    "exhaustive": "safetrack.planning.exhaustive:ExhaustivePlanner",
    "nlp": "safetrack.planning.nlp:UnboundedNLPPlanner",
    "nlp-bounded": "safetrack.planning.nlp:BoundedNLPPlanner",
}
# Built by safetrack.models.sensors.make_pair_sensor and safetrack.models.motion.target_motion.
SENSORS: tuple[str, ...] = ("relative", "range_bearing", "range_only", "bearing_only")
MOTIONS: tuple[str, ...] = ("random_walk", "constant_velocity")

# A part's kind -> the entry-point group its plugins are declared in.
GROUPS = {
    "planner": "safetrack.planners",
    "sensor": "safetrack.sensors",
    "motion": "safetrack.motions",
}
_BUILTIN = {"planner": PLANNERS, "sensor": SENSORS, "motion": MOTIONS}
_LABEL = {"planner": "planner", "sensor": "sensor", "motion": "target motion model"}

_found: dict[str, dict[str, list]] | None = None  # kind -> name -> its entry points
_loaded: dict[tuple[str, str], object] = {}


def _plugins() -> dict[str, dict[str, list]]:
    """Every installed plugin, by kind and name (found once per process)."""
    global _found
    if _found is None:
        from importlib.metadata import entry_points

        found: dict[str, dict[str, list]] = {kind: {} for kind in GROUPS}
        try:
            for kind, group in GROUPS.items():
                for entry in entry_points(group=group):
                    if entry.name not in _BUILTIN[kind]:  # a built-in cannot be replaced
                        found[kind].setdefault(entry.name, []).append(entry)
        except Exception as error:  # a distribution's metadata that cannot be read
            raise ValueError(
                f"cannot read the installed plugins' entry points ({say_error(error)})"
            ) from None
        _found = found
    return _found


def forget_plugins() -> None:
    """Look for plugins again on next use (after installing one in a running process)."""
    global _found
    _found = None
    _loaded.clear()


def kinds(kind: str) -> list[str]:
    """The names ``kind`` ("planner", "sensor", "motion") accepts: built-ins first, then
    the plugins'."""
    return [*_BUILTIN[kind], *sorted(_plugins()[kind])]


def check(kind: str, name: str) -> str:
    """``name`` if it is a built-in ``kind`` or a plugin that loads; ValueError (one line)
    saying why not, listing the known names for an unknown one."""
    if name in _BUILTIN[kind]:
        return name
    if name not in _plugins()[kind]:
        raise ValueError(f"unknown {_LABEL[kind]} {name!r}; known: {', '.join(kinds(kind))}")
    load(kind, name)
    return name


def load(kind: str, name: str) -> object:
    """The object a plugin's entry point names (imported once); ValueError (one line,
    naming the entry point) if it cannot be imported or two plugins declare the name."""
    if (kind, name) in _loaded:
        return _loaded[kind, name]
    entries = _plugins()[kind].get(name)
    if not entries:
        raise ValueError(f"unknown {_LABEL[kind]} {name!r}; known: {', '.join(kinds(kind))}")
    if len({(entry.value, _dist(entry)) for entry in entries}) > 1:
        declared = "; ".join(describe(entry) for entry in entries)
        raise ValueError(f"{_LABEL[kind]} {name!r} is declared by more than one plugin: {declared}")
    try:
        target = entries[0].load()
    except Exception as error:
        raise ValueError(
            f"{_LABEL[kind]} {name!r}: its plugin, {describe(entries[0])}, failed to load: "
            f"{say_error(error)}"
        ) from None
    _loaded[kind, name] = target
    return target


def source(kind: str, name: str) -> str:
    """Where a plugin's ``kind`` called ``name`` is declared (see :func:`describe`)."""
    entries = _plugins()[kind].get(name)
    return describe(entries[0]) if entries else f"no plugin declares {name!r}"


def describe(entry) -> str:
    """An entry point as its declaration reads, with its group and distribution."""
    return f"entry point '{entry.name} = {entry.value}' in {entry.group} of {_dist(entry)}"


def _dist(entry) -> str:
    dist = getattr(entry, "dist", None)
    return getattr(dist, "name", None) or "an unnamed distribution"


def say_error(error: BaseException) -> str:
    """An exception on one line: its type and message."""
    message = " ".join(str(error).split())
    return f"{type(error).__name__}: {message}" if message else type(error).__name__
