"""The README stays true: its parameter tables are the generated ones."""

from pathlib import Path
import re

from rmpc_controller.tools.param_table import tables

README = Path(__file__).resolve().parents[2] / 'README.md'


def test_readme_parameter_tables_match_the_schemas():
    text = README.read_text()
    m = re.search(r'<!-- params -->\n(.*?)<!-- /params -->', text, re.S)
    assert m, 'README.md lacks the <!-- params --> section'
    assert m.group(1) == tables(), \
        'README parameter tables are stale: run python -m rmpc_controller.tools.param_table'
