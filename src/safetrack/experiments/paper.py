"""`safetrack paper`: the paper's figures in one go."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

from safetrack.config import load_scenario
from safetrack.sim.loop import run_scenario
from safetrack.sim.output import write_run

QUALITATIVE = ("paper-n4m5", "paper-n5m5", "paper-n6m5")


def reproduce(out: Path, quiet: bool = True, animation: bool = True) -> Iterator[str]:
    """Run the three qualitative settings into out/<name>/ and render Fig. 2 as
    out/fig2.png (one column per setting). Yields a line per finished piece."""
    from safetrack.viz.plots import plot_fig2_grid

    results = []
    for name in QUALITATIVE:
        result = run_scenario(load_scenario(name))
        write_run(result, out / name, animation=animation)
        results.append(result)
        yield f"{name}: written to {out / name}/"
    plot_fig2_grid(results, out / "fig2.png")
    yield f"Fig. 2: {out / 'fig2.png'}"
