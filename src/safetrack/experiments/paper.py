"""`safetrack paper`: the paper's figures in one go."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

from safetrack.config import load_scenario
from safetrack.sim.loop import run_scenario
from safetrack.sim.output import write_run

QUALITATIVE = ("paper-n4m5", "paper-n5m5", "paper-n6m5")


def reproduce(
    out: Path, quiet: bool = True, animation: bool = True, quick: bool = False, workers: int = 1
) -> Iterator[str]:
    """Run the three qualitative settings into out/<name>/ and render Fig. 2 as
    out/fig2.png (one column per setting); then the single-step comparison into
    out/compare/ and its Fig. 3 (sizes 2..10, 30 trials; ``quick``: sizes 2..5, 3 trials).
    Yields a line per finished piece."""
    from safetrack.experiments.compare import DEFAULT_PLANNERS, compare, summary_table
    from safetrack.experiments.executors import local_executor
    from safetrack.io import write_text
    from safetrack.viz.plots import plot_comparison, plot_fig2_grid

    results = []
    for name in QUALITATIVE:
        result = run_scenario(load_scenario(name))
        write_run(result, out / name, animation=animation)
        results.append(result)
        yield f"{name}: written to {out / name}/"
    plot_fig2_grid(results, out / "fig2.png")
    yield f"Fig. 2: {out / 'fig2.png'}"
    sizes, trials = (range(2, 6), 3) if quick else (range(2, 11), 30)
    rows = compare(out / "compare", sizes, trials, DEFAULT_PLANNERS, local_executor(workers))
    write_text(out / "compare" / "summary.md", summary_table(rows) + "\n")
    plot_comparison(rows, out / "compare" / "figures" / "fig3.png")
    yield f"Fig. 3: {out / 'compare' / 'figures' / 'fig3.png'} ({len(rows)} rows)"
