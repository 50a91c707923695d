"""``servo_benchmark``'s markdown tables (``--markdown``, ``--from-json``) from its figures."""

from __future__ import annotations

import json
from pathlib import Path

from servo_sim.cli import benchmark

DATA = {
    'machine': {'cpus': 2, 'cpu_model': 'Test CPU', 'load_avg_start': [0.5, 0.4, 0.3],
                'load_avg_end': [1.5, 1.0, 0.5], 'python': '3.11.7', 'quick': False,
                'preset': 'full_kp30', 'date': '2026-12-22', 'wall_s': 301.4},
    'table': [
        {'title': '1. Model core', 'rows': [
            ['engine.simulate vs solve_ivp', '37 x RT', '0.5 x RT', '74 x', 'rtol 1e-4'],
            ['engine vs reference: max |dtheta_s|', '5.4e-13 rad', '', '', 'goal'],
        ], 'notes': ['  indented note  ']},
        {'title': '2. Graph', 'rows': [['section graph', 'FAILED', '', '', 'timeout']],
         'notes': []},
    ],
}


def test_markdown_has_the_machine_every_row_and_the_notes():
    text = benchmark.markdown(DATA)
    lines = text.splitlines()
    assert lines[0] == ('Figures of a full run of `servo_benchmark` on 2026-12-22: preset '
                        '`full_kp30`, 2 CPUs (Test CPU), Python 3.11.7, load average '
                        '[0.5, 0.4, 0.3] at the start and [1.5, 1.0, 0.5] at the end, 301 s '
                        'in all.')
    assert '**1. Model core**' in lines and '**2. Graph**' in lines
    # a | inside a cell is escaped, so every row keeps five cells
    assert ('| engine vs reference: max \\|dtheta_s\\| | 5.4e-13 rad |  |  | goal |'
            in lines)
    assert '| section graph | FAILED |  |  | timeout |' in lines
    assert '- indented note' in lines
    for line in lines:
        if line.startswith('| ') and '---' not in line:
            assert line.replace('\\|', '').count('|') == 6, line


def test_from_json_writes_the_block_and_keeps_the_rest(tmp_path: Path, capsys):
    figures = tmp_path / 'speed.json'
    figures.write_text(json.dumps(DATA))
    doc = tmp_path / 'speed.md'
    doc.write_text(f'# Speed\n\n{benchmark.MARKDOWN_BEGIN}\nold\n{benchmark.MARKDOWN_END}\n'
                   f'\nprose\n')
    assert benchmark.main(['--from-json', str(figures), '--markdown', str(doc)]) == 0
    assert doc.read_text() == (f'# Speed\n\n{benchmark.MARKDOWN_BEGIN}\n'
                               f'{benchmark.markdown(DATA)}\n{benchmark.MARKDOWN_END}\n'
                               f'\nprose\n')


def test_from_json_errors_are_one_line(tmp_path: Path, capsys):
    doc = tmp_path / 'plain.md'
    doc.write_text('no markers\n')
    figures = tmp_path / 'speed.json'
    figures.write_text(json.dumps(DATA))
    assert benchmark.main(['--from-json', str(figures), '--markdown', str(doc)]) == 1
    assert benchmark.main(['--from-json', str(tmp_path / 'missing.json'), '--markdown',
                           str(doc)]) == 1
    assert benchmark.main(['--from-json', str(figures)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith('servo_benchmark: ') for line in err), err
    assert 'markers' in err[0] and 'missing.json' in err[1] and '--markdown' in err[2]
    assert doc.read_text() == 'no markers\n'
