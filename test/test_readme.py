"""The README documents what the code does: generated parameter table, commands, executables."""

import ast
import re
from pathlib import Path

from servo_sim.params import README_BEGIN, README_END, markdown_table

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / 'README.md').read_text()


def test_parameter_table_is_the_generated_one():
    """Regenerate with: python -m servo_sim.params --readme README.md"""
    table = README.split(README_BEGIN, 1)[1].split(README_END, 1)[0].strip()
    assert table == markdown_table()


def test_the_two_setup_commands_exist_and_ci_calls_the_test_command():
    for command in ('./run_experiments.sh', './run_tests.sh'):
        assert f'\n{command}' in README
        assert (ROOT / command).stat().st_mode & 0o111
    assert './run_tests.sh' in (ROOT / '.ci' / 'run').read_text()


def test_every_executable_is_documented():
    tree = ast.parse((ROOT / 'setup.py').read_text())
    scripts = next(ast.literal_eval(node.value) for node in tree.body
                   if isinstance(node, ast.Assign)
                   and getattr(node.targets[0], 'id', '') == 'CONSOLE_SCRIPTS')
    for entry in scripts:
        name = entry.split('=')[0].strip()
        # as code (a code span or block line that runs it), not only a word of the prose
        assert re.search(rf'(`|\n\$?\S*/){re.escape(name)}[` ]', README), name
