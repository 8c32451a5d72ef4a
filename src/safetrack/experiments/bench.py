"""`safetrack bench`: the speed and quality figures, measured on this machine. This module
is the registry: each section (a :class:`~safetrack.experiments.bench_core.Section`) lives
in the module of its subject, and `safetrack bench` runs them in the order listed here."""

from __future__ import annotations

import json
from pathlib import Path

from safetrack.experiments import (
    bench_association,
    bench_central,
    bench_gps,
    bench_scale,
    bench_service,
    bench_team,
)
from safetrack.experiments.bench_core import Section
from safetrack.io import write_text

SECTIONS: dict[str, Section] = {
    section.name: section
    for module in (
        bench_central,
        bench_gps,
        bench_service,
        bench_scale,
        bench_team,
        bench_association,
    )
    for section in module.SECTIONS
}


def run_bench(
    sections: list[str],
    quick: bool = False,
    out: str | Path | None = None,
    markdown: str | Path | None = None,
    command: str = "safetrack bench",
) -> str:
    """Run ``sections``; return the printed text, and write the rows as JSON to ``out``
    and as a Markdown page (:mod:`safetrack.experiments.bench_page`) to ``markdown``."""
    by_section = {name: SECTIONS[name].run(quick) for name in sections}
    if out is not None:
        rows = [row for name in sections for row in by_section[name]]
        write_text(out, json.dumps(rows, indent=1))
    if markdown is not None:
        from safetrack.experiments import bench_page

        write_text(
            markdown, bench_page.page([SECTIONS[n] for n in sections], by_section, command, quick)
        )
    return "\n".join(line for name in sections for line in SECTIONS[name].text(by_section[name]))
