"""Every citation of the project's docs resolves: `<name>.md §N[.M]` names a file in docs/ with that section
heading, and every plain `docs/<name>.md` exists (issue 9 item 6: the docs stand alone in a clone)."""
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / 'docs'
SCANNED = ('wmr_common', 'wmr_control', 'wmr_hw_bridge', 'wmr_sim_stub', 'wmr_bringup', 'test', 'bench', 'launch',
           'docs', 'config')
SUFFIXES = {'.py', '.md', '.yaml'}

SECTION_CITATION = re.compile(r'(?<![\w/.-])(?:docs/)?([A-Za-z0-9_-]+)\.md §(\d+(?:\.\d+)?)')
PLAIN_REFERENCE = re.compile(r'(?<![\w/.-])docs/([A-Za-z0-9_-]+)\.md')
SECTION_HEADING = re.compile(r'^#+\s+(\d+(?:\.\d+)?)[.\s]', re.MULTILINE)


def sections(doc: Path) -> set[str]:
    """The numbers of a document's numbered headings (`## 3. Plant` → '3', `### 3.5 …` → '3.5')."""
    return set(SECTION_HEADING.findall(doc.read_text(encoding='utf-8')))


def citation_errors(text: str, docs_dir: Path) -> list[str]:
    """What in `text` cites a document missing from docs_dir, or a section that document lacks."""
    errors = []
    for name, section in SECTION_CITATION.findall(text):
        doc = docs_dir / f'{name}.md'
        if not doc.is_file():
            errors.append(f'{name}.md §{section}: no docs/{name}.md')
        elif section not in sections(doc):
            errors.append(f'{name}.md §{section}: no heading "{section}" in docs/{name}.md')
    for name in PLAIN_REFERENCE.findall(text):
        if not (docs_dir / f'{name}.md').is_file():
            errors.append(f'docs/{name}.md: no such document')
    return errors


def scanned_files():
    yield ROOT / 'README.md'
    for top in SCANNED:
        for path in sorted((ROOT / top).rglob('*')):
            if path.suffix in SUFFIXES and path.is_file() and path != Path(__file__).resolve():
                yield path


def test_every_citation_resolves():
    errors = []
    count = 0
    for path in scanned_files():
        text = path.read_text(encoding='utf-8')
        count += len(SECTION_CITATION.findall(text))
        errors += [f'{path.relative_to(ROOT)}: {e}' for e in citation_errors(text, DOCS)]
    assert not errors, '\n'.join(errors)
    assert count > 50   # the scan sees the code's citations (about 60 of model.md and controllers.md alone)


def test_no_reference_outside_the_repository():
    offenders = [str(p.relative_to(ROOT)) for p in scanned_files()
                 if re.search(r'\.\./shared|shared/docs', p.read_text(encoding='utf-8'))]
    assert not offenders


@pytest.mark.parametrize('text, expected', [
    ('see nosuch.md §1', 'no docs/nosuch.md'),
    ('see model.md §3.99', 'no heading "3.99" in docs/model.md'),
    ('see controllers.md §99', 'no heading "99" in docs/controllers.md'),
    ('read docs/nosuch.md first', 'docs/nosuch.md: no such document'),
])
def test_a_bad_citation_is_caught(text, expected):
    errors = citation_errors(text, DOCS)
    assert len(errors) == 1 and expected in errors[0]


def test_good_citations_pass():
    assert citation_errors('docs/model.md §3.5, controllers.md §7.3, docs/toolchain.md §6, docs/imu.md', DOCS) == []
