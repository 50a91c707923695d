"""servo_sim.cli.soak: the long-run check itself, on a short run (the 200,000-tick soak is
run by hand: docs/reliability.md)."""

from __future__ import annotations

import os
import random
from pathlib import Path

import pytest

from servo_sim.cli.soak import check_bag, main, rss_kib, soak, SoakReport, tick_topics

TICK_TOPICS = tick_topics()


@pytest.fixture
def own_domain(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv('ROS_DOMAIN_ID', str(random.randint(1, 101)))
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


def test_a_short_soak_samples_every_process_and_checks_every_tick(own_domain, tmp_path, faults):
    report = soak(ticks=3000, out=tmp_path / 'soak', sample_s=0.1)
    assert set(report.samples) == {'plant', 'encoder', 'step_reference', 'p_controller',
                                   'lead_compensator', 'friction_compensator', 'recorder'}
    assert report.counts == dict.fromkeys(TICK_TOPICS, 3001)
    assert report.lost == 0
    for name in report.samples:   # a Python node with rclpy holds tens of MiB
        assert 20 * 1024 < report.at(name, 0.10) < 1024 * 1024, name
    assert 'ticks missing or repeated' in report.table()
    faults.add('load', 'soak, 3000 ticks (200,000 by hand: docs/reliability.md)', handled=1,
               checked=sum(report.counts.values()), lost=report.lost)


def test_check_bag_finds_a_missing_and_a_repeated_tick(tmp_path):
    """check_bag against a bag written here with tick 2 missing on one topic and tick 1
    twice on another (the recorder never writes such a bag; the check must still see it)."""
    from servo_sim.bag import BagWriter
    from servo_sim.core.cdr import encode_joint_state
    with BagWriter(tmp_path / 'b') as writer:
        channels = {t: writer.add_topic(t, 'sensor_msgs/msg/JointState') for t in TICK_TOPICS}
        for topic, channel in channels.items():
            ticks = {'/joint_states': [0, 1, 3], '/reference': [0, 1, 1, 2, 3]}.get(
                topic, [0, 1, 2, 3])
            for k in ticks:
                writer.write(channel, encode_joint_state(stamp_ns=k, names=('j',),
                                                         position=(0.0,)), k)
    counts, bad = check_bag(tmp_path / 'b', 1, 3)
    assert counts['/joint_states'] == 3 and counts['/reference'] == 5
    assert bad == {**dict.fromkeys(TICK_TOPICS, 0), '/joint_states': 1, '/reference': 1}


def test_growth_and_verdict():
    report = SoakReport(ticks=1000, wall_s=1.0, samples={
        'flat': [(50, 40_000), (100, 40_100), (960, 41_000)],
        'grows': [(100, 40_000), (950, 60_000)],
        'unsampled': [(500, 40_000)]})
    assert report.growth_mib('flat') == pytest.approx(900 / 1024)
    assert report.growth_mib('grows') == pytest.approx(20_000 / 1024)
    assert report.growth_mib('unsampled') is None
    assert not report.flat()
    del report.samples['grows'], report.samples['unsampled']
    assert report.flat()


def test_rss_of_this_process_and_of_none():
    assert rss_kib(os.getpid()) > 10_000
    assert rss_kib(2 ** 22 + 1) is None


def test_command_line_refuses_a_short_run(capsys):
    with pytest.raises(SystemExit):
        main(['--ticks', '10', '--out', str(Path('/nonexistent'))])
    assert 'at least 100' in capsys.readouterr().err
