"""
ament_flake8 and ament_pep257 over the package, as `colcon test` runs them.

These are the checks ament_python packages ship as test_flake8.py and
test_pep257.py, with the same default configuration (ament_flake8.ini, the
'ament' pydocstyle convention).  Deselect with `-m "not lint"`.
"""

import collections
import os

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
LINT_PATHS = ['flmpc_ros', 'sim_node', 'msg_bridge', 'launch', 'test', 'setup.py']


def _lint_paths():
    # Absolute paths, so the linters can run from a neutral working directory:
    # ament_flake8 walks its whole cwd first (it would crawl .venv at the root).
    return [os.path.join(ROOT, p) for p in LINT_PATHS if os.path.exists(os.path.join(ROOT, p))]


@pytest.mark.lint
def test_flake8(tmp_path, monkeypatch):
    from ament_flake8.main import main_with_errors

    monkeypatch.chdir(tmp_path)
    rc, errors = main_with_errors(argv=_lint_paths())
    codes = collections.Counter(e.split(': ', 1)[1].split(' ', 1)[0] for e in errors)
    assert rc == 0, 'Found %d code style errors / warnings (%s):\n%s' % (
        len(errors), ', '.join('%s x%d' % kv for kv in codes.most_common()),
        '\n'.join(errors))


@pytest.mark.lint
def test_pep257(tmp_path, monkeypatch):
    from ament_pep257.main import main

    monkeypatch.chdir(tmp_path)
    rc = main(argv=_lint_paths())
    assert rc == 0, 'Found code style errors / warnings (see captured output)'
