"""The code cites only files in the repository, and every cited section and test exists.

A citation is a path with a folder, ending in .md, .rst or .txt (``docs/design.md``), or a document
named in capitals (``DESIGN.md``, ``ROS-NOTES``); a bare lower-case name (``report.md``) is a file a
program writes. A path must name a file of
the repository; ``docs/model.md, "Hertz contact"`` must name a heading of that file; a test that a document
names (``test_something``) must be defined under test/.
"""
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = sorted(path for folder in ('tdrive_control', 'tdrive_sim', 'test') for path in (ROOT / folder).rglob('*.py'))
DOCUMENTS = sorted((ROOT / 'docs').rglob('*.md')) + [ROOT / 'README.md']

PATH = re.compile(r'(?<![\w/.-])((?:\.\./)*[\w.-]+(?:/[\w.-]+)+\.(?:md|rst|txt))\b')
NAMED_DOCUMENT = re.compile(r'\b(?:[A-Z][A-Z0-9]+(?:-[A-Z0-9]+)*\.md|ROS-NOTES|DASK-NOTES)\b')
SECTION = re.compile(r'(docs/[\w/.-]+\.md)`?,? "([^"]+)"')
TEST_NAME = re.compile(r'`(test_\w+)`')

# Citations of documents outside the repository still to be replaced in code that is not the model's.
# Each entry must still be present, so the list only shrinks: remove an entry once its citation goes.
PENDING: set[tuple[str, str]] = set()


def flat(path: Path) -> str:
    """The file's text with every run of white space as one space, so citations that wrap are found."""
    return re.sub(r'\s+', ' ', path.read_text(encoding='utf-8'))


def outside_citations(path: Path) -> set[str]:
    """The documents `path` cites that are not files of the repository."""
    text = flat(path)
    found = {cited for cited in NAMED_DOCUMENT.findall(text) if not (ROOT / cited).is_file()}
    for cited in PATH.findall(text):
        if cited.startswith('../') or not (ROOT / cited).is_file():
            found.add(cited)
    return found


def test_the_code_cites_no_document_outside_the_repository():
    found = {(str(path.relative_to(ROOT)), cited) for path in SOURCES for cited in outside_citations(path)}
    found = {entry for entry in found if entry[0] != 'test/test_citations.py'}  # its own examples
    assert found - PENDING == set(), 'cite a file of the repository (docs/...) instead'
    assert PENDING - found == set(), 'these citations are gone: remove them from PENDING'


@pytest.mark.parametrize('text, expected', [
    ('the profiles (DESIGN.md, "QoS")', {'DESIGN.md'}),
    ('see ../shared/MODEL.md section 5', {'MODEL.md', '../shared/MODEL.md'}),
    ('as measured (ROS-NOTES: 86k)', {'ROS-NOTES'}),
    ('docs/model.md, "Hertz contact"', set()),
    ('docs/nowhere.md', {'docs/nowhere.md'}),
    ('writes report.md and README.md', set()),
])
def test_the_scan_finds_what_a_wrong_citation_looks_like(tmp_path, text, expected):
    source = tmp_path / 'module.py'
    source.write_text(f'"""{text}"""\n')
    assert outside_citations(source) == expected


def headings(path: Path) -> list[str]:
    return [line.lstrip('#').strip().lower() for line in path.read_text(encoding='utf-8').splitlines()
            if line.startswith('#')]


def test_every_cited_section_is_a_heading_of_its_document():
    missing = []
    for path in SOURCES + DOCUMENTS:
        for document, section in SECTION.findall(flat(path)):
            target = ROOT / document
            if not target.is_file() or not any(section.lower() in heading for heading in headings(target)):
                missing.append(f'{path.relative_to(ROOT)}: {document}, "{section}"')
    assert missing == []


def test_every_test_a_document_names_exists():
    defined = {name for path in (ROOT / 'test').rglob('test_*.py')
               for name in re.findall(r'^def (test_\w+)', path.read_text(encoding='utf-8'), re.MULTILINE)}
    named = {(str(path.relative_to(ROOT)), name) for path in DOCUMENTS for name in TEST_NAME.findall(flat(path))}
    assert {(document, name) for document, name in named if name not in defined} == set()
