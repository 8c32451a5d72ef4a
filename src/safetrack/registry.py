"""The names of the pluggable parts, in a leaf module that imports nothing of safetrack:
the configuration validates names against it and the packages load from it, without
either importing the other."""

# Planner name -> "module:Class", imported on use so that optional dependencies (pydrake
# for the NLP baselines) stay optional. Adding a planner: its module, and one line here.
PLANNERS: dict[str, str] = {
    "greedy": "safetrack.planning.greedy:GreedyPlanner",
    "random": "safetrack.planning.random:RandomPlanner",
    "exhaustive": "safetrack.planning.exhaustive:ExhaustivePlanner",
    "nlp": "safetrack.planning.nlp:UnboundedNLPPlanner",
    "nlp-bounded": "safetrack.planning.nlp:BoundedNLPPlanner",
}
