"""Per-module scores of the last `mutmut run` (`make mutation`), from the .meta files mutmut
writes beside each mutated module: killed / (killed + survived + timeouts + no tests)."""

import json
from collections import Counter
from pathlib import Path

from mutmut.stats import status_by_exit_code


def main() -> None:
    print(f"{'module':42s} {'mutants':>7s} {'killed':>6s} {'survived':>8s} {'no tests':>8s} score")
    for meta in sorted(Path("mutants/src").rglob("*.py.meta")):
        codes = json.loads(meta.read_text())["exit_code_by_key"]
        counts = Counter(status_by_exit_code[code] for code in codes.values())
        judged = counts["killed"] + counts["survived"] + counts["timeout"] + counts["no tests"]
        score = f"{100 * counts['killed'] / judged:5.1f} %" if judged else "  (none)"
        module = str(meta.relative_to("mutants/src")).removesuffix(".meta")
        print(
            f"{module:42s} {len(codes):7d} {counts['killed']:6d} {counts['survived']:8d} "
            f"{counts['no tests']:8d} {score}"
        )


if __name__ == "__main__":
    main()
