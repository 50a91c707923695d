"""Smoke test of ``servo_benchmark --quick``: every section prints figures, nothing is left over.

Not a timed test: it checks that the figures exist and are numbers, never how fast they are.
"""

from __future__ import annotations

import json
import math
import os
import random
import re
import subprocess
import sys
import time
from pathlib import Path

from servo_sim.cli import benchmark
from servo_sim.presets import run_nodes

BIN = Path(sys.executable).parent
SECTIONS = ('1. Model core', '2. Lockstep node graph', '3. Real-time mode', '4. Recorder')
NUMBER = re.compile(r'\d[\d,]*(\.\d+)?(e[+-]?\d+)?')


def _leftovers(tag: str) -> list[str]:
    """Command lines of live processes that belong to the benchmark run ``tag``."""
    found = []
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / 'cmdline').read_bytes().replace(b'\0', b' ').decode()
            state = (entry / 'stat').read_text().rsplit(')', 1)[1].split()[0]
        except OSError:
            continue
        if tag in cmdline and state != 'Z':
            found.append(cmdline)
    return found


def _finite(value: object) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value)


def test_benchmark_quick_prints_every_section(tmp_path: Path) -> None:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
    out = tmp_path / 'bench.json'
    doc = tmp_path / 'speed.md'
    doc.write_text(f'# Speed\n\n{benchmark.MARKDOWN_BEGIN}\nold\n{benchmark.MARKDOWN_END}\n'
                   f'\n## after\n')
    # the safety-net timeout is not a speed check: --quick is sized for ~30 s
    proc = subprocess.run(
        [str(BIN / 'servo_benchmark'), '--quick', '--json', str(out), '--markdown', str(doc),
         '--domain-base', str(random.randint(1, 101))],
        env=env, capture_output=True, text=True, timeout=180, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    text = proc.stdout
    assert 'FAILED' not in text, text
    starts = [text.index(f'== {title}') for title in SECTIONS]
    assert starts == sorted(starts), text
    for begin, end in zip(starts, starts[1:] + [len(text)]):
        body = text[begin:end].split('\n', 1)[1]
        assert NUMBER.search(body), f'no figures in section:\n{text[begin:end]}'
    for label in ('engine.simulate', 'Plant.advance', 'substeps', '--single-process',
                  'separate processes', 'deadline misses', 'period p99',
                  'loop latency', 'BagWriter.write', 'JointState decode',
                  'JointState encode'):
        assert label in text, f'{label!r} missing:\n{text}'

    data = json.loads(out.read_text())
    _check_markdown(doc, data, text)
    model = data['model_core']
    for key in ('simulate_x_realtime', 'solve_ivp_x_realtime', 'control_x_realtime',
                'engine_max_dtheta_s_vs_reference_rad', 'plant_advance_us_mean',
                'substeps_max_dtheta_s_rad'):
        assert _finite(model[key]), (key, model[key])
    graph = data['graph']
    assert graph['hops']['critical_hops'] == 5
    for mode in ('single_process', 'processes', 'processes_unpinned'):
        for key in ('graph_ticks_per_s', 'floor_ticks_per_s'):
            assert _finite(graph[mode][key]) and graph[mode][key] > 0, (mode, key)
    # the pinned row pins every process of the graph (on >= 2 CPUs), the others none
    for mode in ('processes',):
        pinned = sorted(graph[mode]['graph_runs'][0]['pinned'])
        assert pinned == (sorted(run_nodes()) if len(os.sched_getaffinity(0)) >= 2 else [])
    for mode in ('single_process', 'processes_unpinned'):
        assert graph[mode]['graph_runs'][0]['pinned'] == [], mode
    realtime = data['realtime']
    for key in ('deadline_misses', 'tick', 'period_p50_us', 'period_p99_us',
                'latency_p50_us', 'latency_p99_us'):
        assert _finite(realtime['graph'][key]), (key, realtime['graph'])
    assert _finite(realtime['sleep_loop']['period_p99_us'])
    assert realtime['rcl_timer']['expected'] > 0
    assert data['recorder']['bagwriter_msgs_per_s'] > 0
    assert data['recorder']['bagwriter_batched_msgs_per_s'] > 0
    for key in ('decode_us', 'decode_generic_us', 'decode_generic_finite_us', 'encode_layout_us',
                'encode_generic_us', 'rclpy_serialize_us'):
        assert _finite(data['recorder'][key]) and data['recorder'][key] > 0, key

    # no node or ring process of this run outlives it
    tag = f'bench_{_pid_of(text)}_'
    deadline = time.monotonic() + 5.0
    while _leftovers(tag) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not _leftovers(tag)


def _check_markdown(doc: Path, data: dict, text: str) -> None:
    """--markdown: the block holds every printed row of every section, as a table row, and
    is what --from-json writes from the run's --json."""
    body = doc.read_text()
    assert body.startswith('# Speed\n') and body.endswith('\n## after\n')
    block = body.split(benchmark.MARKDOWN_BEGIN)[1].split(benchmark.MARKDOWN_END)[0]
    assert 'old' not in block and 'quick' in block and 'load average' in block
    for title in SECTIONS:
        assert f'**{title}' in block, title
    printed = [line.split()[0] for line in text.splitlines() if line.startswith('  ')
               and not line.startswith(('  figure', '    '))]
    rows = [line for line in block.splitlines() if line.startswith('| ') and '---' not in line
            and not line.startswith('| figure |')]
    assert len(rows) == len(printed) > 10, (rows, printed)
    again = doc.with_name('again.md')
    again.write_text(f'{benchmark.MARKDOWN_BEGIN}\n{benchmark.MARKDOWN_END}\n')
    assert benchmark.main(['--from-json', str(doc.with_name('bench.json')), '--markdown',
                           str(again)]) == 0
    assert again.read_text() == f'{benchmark.MARKDOWN_BEGIN}\n{benchmark.markdown(data)}\n' \
        f'{benchmark.MARKDOWN_END}\n'


def _pid_of(text: str) -> str:
    match = re.search(r'pid (\d+)', text)
    assert match, text
    return match.group(1)
