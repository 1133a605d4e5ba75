"""The reference pages stay true to the code and the repository stays self-contained.

References: the schema itself (docs/scene-keys.md must be what dpib_taichi.scene.keys_doc
writes from it), the file tree (every relative link of README.md and docs/*.md names a file
that exists), and the rule that the code points to nothing outside the repository (no module
cites a design document or a session's notes that a user of the package does not have).
"""
import re
from pathlib import Path

from dpib_taichi.scene import keys_doc

ROOT = Path(__file__).resolve().parents[2]


def test_scene_key_page_is_the_schema():
    page = (ROOT / "docs" / "scene-keys.md").read_text()
    assert page == keys_doc.markdown(), ("docs/scene-keys.md differs from the schema: rerun "
                                         "`python -m dpib_taichi.scene.keys_doc > docs/scene-keys.md`")


def test_every_schema_key_is_on_the_page():
    """The generator reaches nested tables (e.g. [contact.wall]): each key appears in a row."""
    page = keys_doc.markdown()

    def walk(spec):
        for name, k in spec.items():
            if isinstance(k, dict):
                yield from walk(k)
            else:
                yield name

    from dpib_taichi.scene.schema import SCHEMA
    missing = [n for n in walk(SCHEMA) if f"| `{n}` |" not in page]
    assert not missing, missing


def test_relative_links_resolve():
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    broken = []
    for page in pages:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text()):
            if "://" in target:
                continue
            if not (page.parent / target).exists():
                broken.append(f"{page.relative_to(ROOT)} -> {target}")
    assert not broken, broken


def test_the_code_points_inside_the_repository():
    """No module, test, benchmark or scene cites a document, issue or session a reader of the
    repository cannot open."""
    bad = []
    files = [p for top in ("dpib_taichi", "tests", "benchmarks", "scenes")
             for p in (ROOT / top).rglob("*") if p.suffix in (".py", ".toml", ".md", ".sh")]
    for p in sorted(files):
        if p == Path(__file__).resolve():
            continue
        for i, line in enumerate(p.read_text().splitlines(), 1):
            if re.search(r"\bDESIGN\b|DESIGN\.md|\b[Ss]ession \d+|\b[Ii]ssues? \d+", line):
                bad.append(f"{p.relative_to(ROOT)}:{i}: {line.strip()}")
    assert not bad, "\n".join(bad)
