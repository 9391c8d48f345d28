"""The README and the pages in docs/: the Quick start, the Python examples, the command table
and every relative link work as written, and the README stays short."""

import re
from pathlib import Path
from urllib.parse import unquote

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]
#: Pages whose ``python`` blocks are complete programs, run as written.
RUNNABLE = [README, ROOT / "docs" / "python.md"]
MAX_README_LINES = 150


def _section(title: str) -> str:
    text = README.read_text()
    match = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## |\Z)", text, re.S | re.M)
    assert match, f"README has no section {title!r}"
    return match.group(1)


def _without_code(text: str) -> str:
    """The Markdown outside fenced blocks and inline code spans."""
    text = re.sub(r"^```.*?^```", "", text, flags=re.S | re.M)
    return re.sub(r"`[^`\n]*`", "", text)


def _slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[`*_]", "", heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    headings = re.findall(r"^#{1,6} (.+)$", _without_code(page.read_text()), re.M)
    return {_slug(h) for h in headings}


def test_readme_is_short():
    lines = README.read_text().splitlines()
    assert len(lines) <= MAX_README_LINES, f"README.md has {len(lines)} lines"


def test_quick_start_has_exactly_two_commands():
    blocks = re.findall(r"```bash\n(.*?)```", _section("Quick start"), re.S)
    assert blocks
    lines = [line for line in blocks[0].splitlines() if line.split("#")[0].strip()]
    commands = [line.split("#")[0].strip() for line in lines]
    assert commands == ["make reproduce", "make test"]
    assert re.search(r"#.*\d+ minutes", lines[0]), "say beside `make reproduce` how long it takes"
    ci = (ROOT / ".ci" / "run").read_text()
    assert "make test" in ci


def test_command_table_names_every_subcommand(capsys):
    from torchnav.cli import main  # the console script's entry point

    with pytest.raises(SystemExit) as exit_:
        main(["--help"])
    assert exit_.value.code == 0
    usage = capsys.readouterr().out
    choices = re.search(r"\{([\w,-]+)\}", usage)
    assert choices, usage
    rows = re.findall(
        r"^\| `([\w-]+)` \|.*\| `(torchnav [^`]+)` \|$", _section("Command line"), re.M
    )
    assert sorted(name for name, _ in rows) == sorted(choices.group(1).split(","))
    for name, example in rows:
        assert example.split()[1] == name, example


_BLOCKS = [
    (page, block)
    for page in RUNNABLE
    for block in re.findall(r"```python\n(.*?)```", page.read_text(), re.S)
]


@pytest.mark.parametrize(
    ("page", "block"), _BLOCKS, ids=[f"{p.name}-{i}" for i, (p, _) in enumerate(_BLOCKS)]
)
def test_python_examples_run(page, block, capsys):
    exec(compile(block, str(page.relative_to(ROOT)), "exec"), {})


def _broken_links(page: Path, root: Path = ROOT) -> list[str]:
    """The relative links of ``page`` (outside code) to no file under ``root``, or to no
    heading of the Markdown page they name."""
    broken = []
    for link in re.findall(r"\]\(([^)\s]+)\)", _without_code(page.read_text())):
        if re.match(r"[a-z][a-z0-9+.-]*:", link):
            continue  # a URL, not a file of the project
        target, _, anchor = link.partition("#")
        path = (page.parent / unquote(target)).resolve() if target else page
        if not path.exists() or root.resolve() not in (path, *path.parents):
            broken.append(link)
        elif anchor and path.suffix == ".md" and anchor not in _anchors(path):
            broken.append(link)
    return broken


@pytest.mark.parametrize("page", PAGES, ids=[p.relative_to(ROOT).as_posix() for p in PAGES])
def test_relative_links_point_to_existing_files(page):
    assert not _broken_links(page), f"{page.name}: links to nothing"


def test_link_check_finds_missing_files_and_headings(tmp_path):
    root = tmp_path / "repo"
    (root / "docs").mkdir(parents=True)
    (root / "docs" / "a.md").write_text("# A page\n\n## Fig. 3, reproduced\n")
    (tmp_path / "x.md").touch()  # a file, but outside the project
    page = root / "README.md"
    page.write_text(
        "[ok](docs/a.md) [ok](docs/a.md#fig-3-reproduced) [web](https://example.org/x.md)\n"
        "[gone](docs/b.md) [no heading](docs/a.md#fig-4) [outside](../x.md) `[code](c.md)`\n"
        "```\n[in a block](d.md)\n```\n"
    )
    assert _broken_links(page, root) == ["docs/b.md", "docs/a.md#fig-4", "../x.md"]
