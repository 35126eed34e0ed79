"""Style gate, the ament way: ament_pep257 over the packages and the tests.

The convention is ament's (all of pydocstyle's checks but D100-D107, D203, D212 and D404) less six
more, on purpose, to fit how the project writes docstrings: a summary starts on the line of the
opening quotes (D213) and may wrap over two lines (D205); the closing quotes end the last line of
text (D209); summaries are phrases or sentences in the third person (D401) that end where the
sentence does, not always with a period (D400, D415). The rest holds, among them: a blank line after
the last numpy-style section (D413), a capitalized first word (D403), no signature as the summary
(D402), every argument described once a Parameters section names some (D417).
"""
import logging
import re
from pathlib import Path

import pytest
from ament_pep257.main import main

ROOT = Path(__file__).resolve().parents[1]
ADD_IGNORE = ['D205', 'D209', 'D213', 'D400', 'D401', 'D415']


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257(monkeypatch, capsys, caplog):
    monkeypatch.chdir(ROOT)
    caplog.set_level(logging.WARNING, logger='pydocstyle.utils')  # not a line per file checked
    rc = main(argv=['--add-ignore', *ADD_IGNORE, '--', 'tdrive_control', 'tdrive_sim', 'test', 'setup.py'])
    # on stderr: a line per error, then the count
    errors = [line for line in capsys.readouterr().err.splitlines() if line and not re.fullmatch(r'\d+ errors', line)]
    assert rc == 0, f'Found {len(errors)} docstring style errors:\n' + '\n'.join(errors)
