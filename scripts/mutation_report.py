"""
Summarise one cosmic-ray session: the counts, the score and every surviving mutant.

Usage: ``python scripts/mutation_report.py SESSION.sqlite MODULE``. Reads the session
database directly (standard library only). The last line, ``counts KILLED COMPLETED``,
is for scripts/mutation.sh to add up.
"""

import sqlite3
import sys


def main(session: str, module: str) -> int:
    """Print the summary of the session; return 0."""
    db = sqlite3.connect(session)
    rows = db.execute(
        'SELECT s.operator_name, s.start_pos_row, s.start_pos_col, r.worker_outcome, '
        'r.test_outcome, r.diff FROM mutation_specs s LEFT JOIN work_results r '
        'ON s.job_id = r.job_id ORDER BY s.start_pos_row, s.start_pos_col').fetchall()
    counts = dict.fromkeys(('killed', 'survived', 'timeout', 'skipped', 'pending'), 0)
    survivors = []
    for operator, line, column, worker, test, diff in rows:
        worker, test = (worker or '').lower() or None, (test or '').lower()
        if worker is None:
            counts['pending'] += 1
        elif worker == 'skipped':
            counts['skipped'] += 1
        elif worker == 'timeout':
            counts['timeout'] += 1
        elif test == 'survived':
            counts['survived'] += 1
            survivors.append((operator, line, column, diff))
        else:  # the tests failed, or the mutant did not even import
            counts['killed'] += 1
    completed = counts['killed'] + counts['survived']
    score = f'{100.0 * counts["killed"] / completed:.1f} %' if completed else '-'
    print(f'{module}: ' + ', '.join(f'{n} {k}' for k, n in counts.items())
          + f'; score {score} (killed / (killed + survived); skipped: filtered operators)')
    for operator, line, column, diff in survivors:
        print(f'  SURVIVED {module}:{line}:{column} {operator}')
        for text in (diff or '').splitlines():
            if text.startswith(('+', '-')) and not text.startswith(('+++', '---')):
                print(f'      {text}')
    print(f'counts {counts["killed"]} {completed}')
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1], sys.argv[2]))
