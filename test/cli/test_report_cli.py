"""``report``: metrics.json against the engine, PNG figures, claims exit codes, bad bags."""

from __future__ import annotations

import json
import math
import os
import random
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from servo_sim.bag import BagWriter
from servo_sim.cli.report import EXIT_CLAIM_FAILED, main, metrics_record
from servo_sim.core.cdr import encode_joint_state
from servo_sim.core.engine import simulate
from servo_sim.core.metrics import step_metrics
from servo_sim.figures import linear_ideal_config
from servo_sim.presets import load

BIN = Path(sys.executable).parent
#: sim time of the recorded runs [s] (short: each run takes ~1-2 s of wall time)
DURATION = 1.5
PRESETS = ('friction', 'friction_compensated')
#: values of the recording against the engine [rad, s, %]
EXACT = 1e-9
#: a PNG of a figure is larger than this [bytes] (an empty 700x460 canvas is ~5 KB)
MIN_PNG_BYTES = 15_000


def _env() -> dict[str, str]:
    """This module's environment: a ROS domain of its own, discovery on localhost."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(random.randint(1, 101))
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return env


def _run(name: str, args: list[str], cwd: Path, timeout: float = 120.0
         ) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / name), *args], env=_env(), cwd=cwd, capture_output=True,
                          text=True, timeout=timeout)


@pytest.fixture(scope='module')
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """bags/<preset>/ of PRESETS recorded by ``experiment --single-process`` (DURATION s)."""
    root = tmp_path_factory.mktemp('report') / 'bags'
    for preset in PRESETS:
        done = _run('experiment', [preset, '--single-process', '--duration', str(DURATION),
                                   '--out', str(root / preset)], cwd=root.parent)
        assert done.returncode == 0, done.stderr
    return root


@pytest.fixture(scope='module')
def reported(recorded: Path) -> subprocess.CompletedProcess:
    """``report`` (the executable) on the recorded bags."""
    return _run('report', [str(recorded / p) for p in PRESETS], cwd=recorded.parent)


def _expected_metrics(preset: str) -> dict:
    """metrics.json's ``metrics`` from the engine for the preset's own parameter file."""
    _, config = load(preset)
    trace = simulate(config, duration=DURATION)
    info = step_metrics(trace.t_ns, trace['reference'], trace['theta_s'])
    return metrics_record(preset, len(trace), info)['metrics']


def test_metrics_json_equals_engine(recorded, reported):
    assert reported.returncode in (0, EXIT_CLAIM_FAILED), reported.stderr
    for preset in PRESETS:
        written = json.loads((recorded / preset / 'metrics.json').read_text())
        assert written['preset'] == preset
        assert written['ticks'] == round(DURATION * 1000) + 1
        assert written['wall_s'] > 0  # the runner's wall time survives the report
        expected = _expected_metrics(preset)
        assert written['metrics'].keys() == expected.keys()
        for key, value in expected.items():
            got = written['metrics'][key]
            if value is None:
                assert got is None, key
            else:
                assert got == pytest.approx(value, rel=0, abs=EXACT), key
        assert f'\n{preset} ' in reported.stdout  # a row of the printed table


def test_metrics_table_has_every_metric(reported):
    head = reported.stdout.splitlines()[0]
    for title in ('rise s', 'settle s', 'overshoot %', 'undershoot %', 'peak rad', 'peak t s',
                  'final rad', 'ss error rad', 'residual rad'):
        assert title in head


def _assert_png(path: Path) -> None:
    from matplotlib.image import imread
    assert path.is_file(), path
    assert path.stat().st_size > MIN_PNG_BYTES, path
    image = imread(path)
    assert image.ndim == 3 and image.shape[0] > 300 and image.shape[1] > 500, image.shape
    assert float(np.std(image[..., :3])) > 0.05, f'{path} is (nearly) blank'


def test_figures_are_valid_pngs(recorded, reported):
    for preset in PRESETS:
        _assert_png(recorded / preset / 'response.png')
    _assert_png(recorded / 'fig6_friction.png')    # the pair of Fig. 6 is present
    for other in ('fig3_saturation.png', 'fig8_backlash.png', 'fig9_full.png'):
        assert not (recorded / other).exists()     # their presets are not
    assert f'figure: {recorded / "fig6_friction.png"}' in reported.stdout


def test_claim_lines_and_exit_code_agree(reported):
    lines = [ln for ln in reported.stdout.splitlines() if ln.startswith(('PASS', 'FAIL'))]
    assert [ln.split()[1] for ln in lines] == ['friction:', 'friction_compensated:']
    failed = any(ln.startswith('FAIL') for ln in lines)
    assert reported.returncode == (EXIT_CLAIM_FAILED if failed else 0), reported.stdout
    for ln in lines:
        assert 'rad' in ln  # the numbers behind the verdict


def test_fig9_ideal_at_kp10_is_the_linear_preset():
    """The linear ideal of Fig. 9 (documented): for K_P = 10 it is the linear preset."""
    ideal = simulate(linear_ideal_config(load('full_kp10')[1]), ticks=1500)
    linear = simulate(load('linear')[1], ticks=1500)
    np.testing.assert_array_equal(ideal['theta_s'], linear['theta_s'])
    kp30 = linear_ideal_config(load('full_kp30')[1])
    assert kp30['p_controller']['kp'] == 30.0 and kp30['plant']['friction.model'] == 'none'


# --- synthetic bags: claims PASS/FAIL semantics without depending on the model tuning ------
def _synthetic_bag(path: Path, final: float, preset: str = 'backlash_compensated') -> Path:
    """1 s at 1 kHz: unit step at 0.1 s, first-order response settling at ``final`` rad."""
    with BagWriter(path, custom_data={'servo_sim.preset': preset}) as writer:
        joint = writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        ref = writer.add_topic('/reference', 'sensor_msgs/msg/JointState')
        for k in range(1001):
            t = k * 1_000_000
            step = 1.0 if k >= 100 else 0.0
            y = final * (1.0 - math.exp(-(k - 100) / 50.0)) if k >= 100 else 0.0
            writer.write(ref, encode_joint_state(stamp_ns=t, names=('j',), position=(step,)), t)
            writer.write(joint, encode_joint_state(stamp_ns=t, names=('j',), position=(y,),
                                                   velocity=(0.0,)), t)
    return path


def test_claim_pass_exits_0_and_fail_exits_3(tmp_path, capsys):
    good = _synthetic_bag(tmp_path / 'good', final=1.0)
    assert main([str(good), '--no-figures']) == 0
    out = capsys.readouterr().out
    assert 'PASS  backlash_compensated' in out and 'claims: all 1 PASS' in out
    bad = _synthetic_bag(tmp_path / 'bad', final=0.99)
    assert main([str(bad), '--no-figures']) == EXIT_CLAIM_FAILED
    captured = capsys.readouterr()
    assert 'FAIL  backlash_compensated' in captured.out
    assert 'residual 0.01000 rad' in captured.out
    assert '1 of 1 claims FAIL' in captured.err


def test_no_claim_applies_exits_0(tmp_path, capsys):
    bag = _synthetic_bag(tmp_path / 'custom', final=0.9, preset='my_experiment')
    assert main([str(bag), '--fig-dir', str(tmp_path / 'figs')]) == 0
    assert 'none apply' in capsys.readouterr().out
    _assert_png(bag / 'response.png')
    record = json.loads((bag / 'metrics.json').read_text())
    assert record['preset'] == 'my_experiment' and 'wall_s' not in record
    assert record['metrics']['steady_state_error'] == pytest.approx(0.1, abs=1e-6)


# --- bad bags: exit 1, one line naming the file, nothing written --------------------------
def _garbage(bag: Path) -> Path:
    bag.mkdir()
    (bag / 'garbage_0.mcap').write_bytes(b'this is not an MCAP file\n' * 40)
    return bag / 'garbage_0.mcap'


def _corrupt_chunk(bag: Path, source: Path) -> Path:
    shutil.copytree(source, bag)
    for stale in ('metrics.json', 'response.png'):
        (bag / stale).unlink(missing_ok=True)
    mcap = next(bag.glob('*.mcap'))
    data = bytearray(mcap.read_bytes())
    middle = len(data) // 2
    data[middle:middle + 64] = bytes(64)     # inside a chunk: fails its CRC / decompression
    mcap.write_bytes(bytes(data))
    return mcap


def _truncated_header(bag: Path, source: Path) -> Path:
    bag.mkdir()
    mcap = bag / 'cut_0.mcap'
    mcap.write_bytes(next(source.glob('*.mcap')).read_bytes()[:5])
    return mcap


@pytest.mark.parametrize('make', ['garbage', 'corrupt_chunk', 'truncated_header', 'missing'])
def test_bad_bag_exits_1_with_one_line(make, recorded, tmp_path):
    bag = tmp_path / make
    source = recorded / 'friction'
    named = {'garbage': lambda: _garbage(bag),
             'corrupt_chunk': lambda: _corrupt_chunk(bag, source),
             'truncated_header': lambda: _truncated_header(bag, source),
             'missing': lambda: bag}[make]()
    done = _run('report', [str(source), str(bag)], cwd=tmp_path, timeout=60)
    assert done.returncode == 1, done.stdout + done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert 'Traceback' not in done.stderr
    assert lines[0].startswith('report: ') and str(bag) in lines[0]
    assert str(named) in lines[0] or named == bag
    assert done.stdout == ''                  # nothing reported for the good bag either
    assert not (bag / 'metrics.json').exists() and not (bag / 'response.png').exists()


def test_markdown_tables_are_the_metrics_json_values(recorded, tmp_path):
    """``--markdown FILE``: one row per bag in the paper's order with the values of its
    metrics.json, the claims with their verdicts; the rest of FILE stays as it was."""
    from servo_sim.cli.report import MARKDOWN_BEGIN, MARKDOWN_END
    doc = tmp_path / 'experiments.md'
    doc.write_text(f'# head\n{MARKDOWN_BEGIN}\nold\n{MARKDOWN_END}\ntail\n')
    bags = [recorded / p for p in reversed(PRESETS)]
    code = main([*map(str, bags), '--no-figures', '--markdown', str(doc)])
    assert code in (0, EXIT_CLAIM_FAILED)
    text = doc.read_text()
    assert text.startswith(f'# head\n{MARKDOWN_BEGIN}\n') and text.endswith(
        f'\n{MARKDOWN_END}\ntail\n')
    rows = [ln for ln in text.splitlines() if ln.startswith('| `')]
    assert [r.split('`')[1] for r in rows] == list(PRESETS)     # the paper's order
    for row, preset in zip(rows, PRESETS):
        m = json.loads((recorded / preset / 'metrics.json').read_text())['metrics']
        cells = [c.strip() for c in row.strip('|').split('|')]
        assert float(cells[2]) == pytest.approx(m['rise_time'], abs=5e-4)
        assert float(cells[5]) == pytest.approx(m['steady_state_value'], abs=5e-5)
        sse = float(cells[6].replace('\u2212', '-'))
        assert sse == pytest.approx(m['steady_state_error'], abs=5e-5)
    claims = [ln for ln in text.splitlines() if ln.endswith(('| PASS |', '| FAIL |'))]
    assert [c.split(' | ')[0] for c in claims] == [
        '| friction: considerable steady-state error',
        '| friction_compensated: sse ~gone, overshoot appears, settling longer']


def test_markdown_without_markers_is_one_line_and_exit_1(recorded, tmp_path, capsys):
    doc = tmp_path / 'plain.md'
    doc.write_text('# no markers\n')
    assert main([str(recorded / 'friction'), '--no-figures', '--markdown', str(doc)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(doc) in err[0] and 'markers' in err[0], err
    assert doc.read_text() == '# no markers\n'
