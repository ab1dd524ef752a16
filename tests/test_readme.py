"""The README and the pages in ``docs/``: the Python example runs, the links resolve, CI runs the test command."""

import math
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]


def _anchor(heading: str) -> str:
    """GitHub's anchor for a Markdown heading: lower case, punctuation dropped, spaces to hyphens."""
    text = heading.strip().lower().replace("`", "")
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    return {_anchor(line.lstrip("#")) for line in page.read_text().splitlines() if line.startswith("#")}


def test_the_readme_python_example_runs_as_printed():
    """The ``python`` block under "In Python" is run as a user would paste it (full size, so a few seconds)."""
    text = README.read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) == 1, "the README has one Python example"
    namespace: dict = {}
    exec(compile(blocks[0], str(README), "exec"), namespace)  # noqa: S102  (the project's own README)
    # What its comments promise: the detector finds the rendered wire, the pipeline is differentiable.
    found, = namespace["detect_plumb"](namespace["frame"][None], namespace["camera"])
    assert found.found and abs(found.x - namespace["truth"]["x"]) < 0.5
    grad = namespace["soft"].front_end.canny.high.grad
    assert grad is not None and math.isfinite(float(grad))


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_relative_link_and_anchor_resolves(page):
    text = page.read_text()
    links = re.findall(r"\]\(([^)\s]+)\)", text)
    assert page != README or links, "the README links to its docs pages"
    for link in links:
        if link.startswith(("http://", "https://")):
            continue
        target, _, anchor = link.partition("#")
        target_path = (page.parent / target).resolve() if target else page
        assert target_path.exists(), f"{page.name}: link to a missing file {link!r}"
        if anchor:
            assert anchor in _anchors(target_path), f"{page.name}: link to a missing heading {link!r}"


def test_ci_runs_the_readme_test_command():
    readme_commands = re.search(r"```bash\n(.*?)```", README.read_text(), flags=re.S).group(1).splitlines()
    test_command = next(line for line in readme_commands if "pytest" in line)
    assert test_command.strip() in (ROOT / ".ci" / "run").read_text()


def test_ci_runs_the_suite_with_the_oldest_opencv_the_package_admits():
    blocks = re.findall(r"```bash\n(.*?)```", README.read_text(), flags=re.S)
    command = next(line for block in blocks for line in block.splitlines() if "opencv-python-headless==" in line)
    assert "pytest" in command and command.strip() in (ROOT / ".ci" / "run").read_text()
    pinned = re.search(r"opencv-python-headless==(\d+)\.(\d+)\.", command).groups()
    floor = re.search(r'"opencv-python-headless>=(\d+)\.(\d+)"', (ROOT / "pyproject.toml").read_text()).groups()
    assert pinned == floor


def test_code_points_only_at_headings_that_exist():
    """Docstrings and comments cite docs pages as ``(docs/page.md, "Heading")``; each heading must be there."""
    cited = []
    for source in (ROOT / "wirenet").rglob("*.py"):
        text = re.sub(r"\s*\n\s*(#\s*)?", " ", source.read_text())  # citations wrap across lines
        cited += [(source.name, page, heading) for page, heading in re.findall(r"(docs/\w+\.md), \"([^\"]+)\"", text)]
    assert cited, "wirenet's docstrings cite the docs pages"
    for source, page, heading in cited:
        headings = [line.lstrip("# ").strip() for line in (ROOT / page).read_text().splitlines() if line.startswith("#")]
        assert any(h.startswith(heading) for h in headings), f"{source} cites a missing heading {page}, {heading!r}"
