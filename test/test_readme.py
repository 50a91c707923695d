"""The README and docs/ document what the code does: generated tables, commands, executables,
links that resolve."""

import ast
import re
from pathlib import Path

import pytest

from servo_sim import paramfile
from servo_sim.params import README_BEGIN, README_END, markdown_table

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / 'README.md').read_text()
PARAMETERS_DOC = (ROOT / 'docs' / 'parameters.md').read_text()


def _block(text: str, begin: str, end: str) -> str:
    return text.split(begin, 1)[1].split(end, 1)[0].strip()


def test_parameter_table_is_the_generated_one():
    """Regenerate with: python -m servo_sim.params --readme docs/parameters.md"""
    assert _block(PARAMETERS_DOC, README_BEGIN, README_END) == markdown_table()


def test_spellings_table_is_the_generated_one():
    """Regenerate with: python -m servo_sim.paramfile --docs docs/parameters.md"""
    block = _block(PARAMETERS_DOC, paramfile.DOCS_BEGIN, paramfile.DOCS_END)
    assert block == paramfile.spellings_table()


def test_the_documented_spellings_are_checked_against_rcl():
    import test_paramfile
    assert set(paramfile.DOC_SPELLINGS) <= set(test_paramfile.SPELLINGS)


def test_experiments_tables_are_generated_from_the_committed_bags():
    """Regenerate with: report bags/*/ --markdown docs/experiments.md"""
    from servo_sim.cli import report
    from servo_sim.presets import PRESETS
    recordings = [report.load_recording(ROOT / 'bags' / name) for name in PRESETS]
    claims = report.claims_of(report._by_preset(recordings))
    text = (ROOT / 'docs' / 'experiments.md').read_text()
    block = _block(text, report.MARKDOWN_BEGIN, report.MARKDOWN_END)
    assert block == report.markdown_tables(recordings, claims)
    assert len(claims) == 10 and block.count('| PASS |') == 10


def test_speed_tables_are_generated_from_the_committed_figures():
    """Regenerate with: servo_benchmark --markdown docs/speed.md --json docs/speed.json
    (or, from the committed figures: --from-json docs/speed.json --markdown docs/speed.md)"""
    import json
    from servo_sim.cli import benchmark
    data = json.loads((ROOT / 'docs' / 'speed.json').read_text())
    assert not data['machine']['quick'], 'docs/speed.json must be of a full run'
    text = (ROOT / 'docs' / 'speed.md').read_text()
    assert _block(text, benchmark.MARKDOWN_BEGIN, benchmark.MARKDOWN_END) == \
        benchmark.markdown(data)


def test_readme_is_a_front_page():
    lines = README.splitlines()
    assert len(lines) <= 200, f'README.md has {len(lines)} lines'
    first_screen = '\n'.join(lines[:60])
    for command in ('./run_experiments.sh', './run_tests.sh', '$B/plant '):
        assert command in first_screen, command


def _markdown_files() -> list[Path]:
    return [ROOT / 'README.md', ROOT / 'config' / 'README.md',
            *sorted((ROOT / 'docs').glob('*.md'))]


@pytest.mark.parametrize('path', _markdown_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(path):
    """Links to files (and their #anchors, for markdown files) exist."""
    text = path.read_text()
    for target in re.findall(r'\]\(([^)\s]+)\)', text):
        if re.match(r'[a-z]+:', target):
            continue  # http:, mailto:
        file_part, _, anchor = target.partition('#')
        dest = (path.parent / file_part).resolve() if file_part else path
        assert dest.exists(), f'{path.name}: {target}'
        if anchor and dest.suffix == '.md':
            headings = {_anchor(h) for h in re.findall(r'^#+ (.+)$', dest.read_text(), re.M)}
            assert anchor in headings, f'{path.name}: {target}'


def _anchor(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to dashes."""
    text = re.sub(r'[^\w\- ]', '', heading.strip().lower())
    return text.replace(' ', '-')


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
