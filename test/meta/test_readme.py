"""The parameter reference stays true: docs/parameters.md holds the generated tables."""

from pathlib import Path
import re

from rmpc_controller.tools.param_table import tables

REPO = Path(__file__).resolve().parents[2]
PARAMETERS = REPO / 'docs' / 'parameters.md'


def test_parameter_tables_match_the_schemas():
    text = PARAMETERS.read_text()
    m = re.search(r'<!-- params -->\n(.*?)<!-- /params -->', text, re.S)
    assert m, 'docs/parameters.md lacks the <!-- params --> section'
    assert m.group(1) == tables(), \
        'docs/parameters.md tables are stale: run python -m rmpc_controller.tools.param_table'


def test_readme_links_the_parameter_reference():
    assert '(docs/parameters.md)' in (REPO / 'README.md').read_text()
