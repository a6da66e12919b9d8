"""
The README and docs/: a README of at most 200 lines, and links that resolve.

Every link inside the repository names a file that exists, and a #fragment a heading of
it, as GitHub makes the anchors.
"""

from pathlib import Path
import re

import pytest

ROOT = Path(__file__).resolve().parents[2]
PAGES = [ROOT / 'README.md', *sorted((ROOT / 'docs').glob('*.md'))]
LINK = re.compile(r'\[[^\]]*\]\(([^)\s]+)\)')


def github_anchor(heading: str) -> str:
    """Return the anchor GitHub gives a heading: lower case, punctuation dropped, - for spaces."""
    text = re.sub(r'[`*_]', '', heading.strip().lower())
    text = re.sub(r'[^\w\- ]', '', text)
    return text.replace(' ', '-')


def anchors(page: Path) -> set:
    in_code, found = False, set()
    for line in page.read_text().splitlines():
        if line.startswith('```'):
            in_code = not in_code
        elif not in_code and line.startswith('#'):
            found.add(github_anchor(line.lstrip('#')))
    return found


def test_the_readme_is_at_most_200_lines():
    assert len((ROOT / 'README.md').read_text().splitlines()) <= 200


@pytest.mark.parametrize('page', PAGES, ids=lambda p: p.name)
def test_every_link_inside_the_repository_resolves(page):
    broken = []
    for target in LINK.findall(page.read_text()):
        if re.match(r'[a-z]+:', target):  # https:, mailto: ... : outside the repository
            continue
        path_text, _, fragment = target.partition('#')
        linked = (page.parent / path_text).resolve() if path_text else page
        if not linked.exists():
            broken.append(f'{target}: no such file')
        elif fragment and linked.suffix == '.md' and fragment not in anchors(linked):
            broken.append(f'{target}: no such heading')
    assert not broken, broken
