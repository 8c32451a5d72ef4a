"""Every reference the code makes resolves: cited sections of docs/reference.md exist,
and the README's links point at files of the repository."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "docs" / "reference.md"


def sections() -> set[str]:
    heads = re.findall(r"^#{2,3} (\d+(?:\.\d+)?)\.? ", REFERENCE.read_text(), re.M)
    return set(heads)


def test_every_cited_section_exists():
    known = sections()
    assert {"1", "2.3", "2.7", "4", "7.5", "8"} <= known
    cited = set()
    for path in [*(ROOT / "src").rglob("*.py"), *(ROOT / "tests").rglob("*.py")]:
        for match in re.finditer(
            r"reference (\d+(?:\.\d+)?)(?:-(\d+(?:\.\d+)?))?", path.read_text()
        ):
            cited.update(part for part in match.groups() if part)
    assert cited and cited <= known, sorted(cited - known)


def test_readme_links_resolve():
    for target in re.findall(r"\]\(([^)#]+)\)", (ROOT / "README.md").read_text()):
        if not target.startswith("http"):
            assert (ROOT / target).exists(), target
