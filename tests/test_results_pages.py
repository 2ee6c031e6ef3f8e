"""The results pages against the committed runs: the index is short, the README and the index show the same
findings table, its numbers are those of the committed summaries, the PlaNet-100k table is what its script
makes from the committed runs, and every figure and page a page names exists."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
RESULTS = DOCS / "results"


def findings_table(text: str) -> list[str]:
    """The rows of the "the paper's finding" table of a page."""
    lines = text.split("\n")
    start = next(i for i, line in enumerate(lines) if line.startswith("| the paper's finding |"))
    rows = []
    for line in lines[start + 2 :]:
        if not line.startswith("|"):
            break
        rows.append(line)
    return rows


def test_the_index_is_short_and_links_every_page():
    index = (DOCS / "results.md").read_text()
    assert len(index.split("\n")) <= 300
    pages = sorted(p.name for p in (DOCS / "experiments").glob("*.md"))
    assert pages and all(f"(experiments/{name})" in index for name in pages)
    nav = (ROOT / "mkdocs.yml").read_text()
    assert all(f"experiments/{name}" in nav for name in pages)


def test_the_readme_and_the_index_show_the_same_findings():
    readme = findings_table((ROOT / "README.md").read_text())
    index = findings_table((DOCS / "results.md").read_text())
    assert len(index) >= 10
    assert [row.replace("](docs/experiments/", "](experiments/") for row in readme] == index


#: the committed summary each finding's numbers come from (rows not named here cite pages whose runs were
#: not committed: the robustness analyses, the more-augmentation runs, the point counts)
SOURCES = {
    "3D Reacher": ["reacher3d_summary.md"],
    "RGB-D helps": ["reacher3d_summary.md"],
    "3D augmentation helps PointNet": ["augmentation_summary.md"],
    "Sparse conv behaves": ["augmentation_summary.md"],
    "One-hot frame stacking": ["temporal_10k_summary.md", "temporal_restated_summary.md"],
    "DMC: point clouds": ["planet100k_table.md", "planet100k_default_runs/planet100k_table.md"],
}


@pytest.mark.parametrize("finding", sorted(SOURCES))
def test_every_number_of_a_finding_is_in_its_committed_summary(finding):
    (row,) = [r for r in findings_table((DOCS / "results.md").read_text()) if finding in r]
    measured = row.split(" | ")[2]
    numbers = re.findall(r"\d+(?:\.\d+)? ± \d+(?:\.\d+)?", measured)
    assert numbers, row
    committed = "\n".join((RESULTS / name).read_text() for name in SOURCES[finding])
    missing = [n for n in numbers if n not in committed]
    assert not missing, f"{finding}: {missing} not in {SOURCES[finding]}"


@pytest.mark.parametrize(
    "marker, folder, committed",
    [
        # the first grid ("before" issue 44's DMC default), its table copied beside the folder
        ("planet100k-table", "planet100k_runs", "planet100k_table.md"),
        # the runs of the new default and the unchanged agents, gathered by --reuse-only
        (
            "planet100k-default-table",
            "planet100k_default_runs",
            "planet100k_default_runs/planet100k_table.md",
        ),
    ],
)
def test_the_planet100k_table_is_what_its_script_makes_of_the_committed_runs(marker, folder, committed):
    from sb3_pointcloud.experiments.planet_figure import collect, goals, random_returns, table

    runs = RESULTS / folder
    results = collect(runs)
    random = random_returns(sorted(results), runs)  # cached in the folder: no env is run
    made = "\n".join([table(results, random), "", *(f"- {line}" for line in goals(results, random))])
    page = (DOCS / "experiments" / "planet100k.md").read_text()
    block = re.search(rf"<!-- {marker}:[^\n]*-->\n(.*?)\n<!-- /{marker} -->", page, re.DOTALL)
    assert block, f"the planet100k page has no {marker} block"
    assert block.group(1).strip() == made.strip()
    assert (RESULTS / committed).read_text().strip() == made.strip()


def test_every_figure_and_page_a_page_links_exists():
    pages = [ROOT / "README.md", *DOCS.glob("*.md"), *(DOCS / "experiments").glob("*.md")]
    missing = []
    for page in pages:
        fence = False
        for line in page.read_text().split("\n"):
            if line.startswith("```"):
                fence = not fence
            if fence:
                continue
            for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", line):
                if "://" in target or target.startswith("mailto:"):
                    continue
                if not (page.parent / target).exists():
                    missing.append(f"{page.relative_to(ROOT)}: {target}")
    assert not missing, missing


def test_the_readme_and_the_docs_name_every_extractor():
    from sb3_pointcloud.common.extractors import EXTRACTORS

    readme = (ROOT / "README.md").read_text()
    algorithms = (DOCS / "algorithms.md").read_text()
    for name in EXTRACTORS:
        assert f"| `{name}` |" in readme, name
        assert f"| `{name}` |" in algorithms, name
