"""The paper's experiments as presets (ROS 2 parameter files in ``config/``) and run files."""

from __future__ import annotations

import os
from pathlib import Path

from servo_sim import paramfile
from servo_sim.errors import ParameterError
from servo_sim.params import LOOP_NODES, RECORDER, SCHEMA, Config, FileConfig, read_config

#: Presets in the order of the paper's figures (SPEC §4), then the ones beyond the paper.
PRESETS = ('linear', 'saturation', 'friction', 'friction_compensated', 'backlash',
           'backlash_compensated', 'full_kp10', 'full_kp30', 'full_kp30_sine',
           'friction_dither', 'dead_zone', 'dead_zone_compensated', 'encoder_limit_cycle',
           'disturbance', 'disturbance_compensated')
#: The paper's own presets (its Figs. 3, 6, 8, 9).
PAPER_PRESETS = PRESETS[:8]


def config_dir() -> Path:
    """``config/`` of the source tree, else ``share/servo_sim/config`` of an install."""
    here = Path(__file__).resolve().parent.parent / 'config'
    if here.is_dir():
        return here
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        share = Path(prefix) / 'share' / 'servo_sim' / 'config'
        if prefix and share.is_dir():
            return share
    return here


def resolve(preset_or_file: str) -> tuple[str, Path]:
    """(name, path) of a preset name or a parameter file path."""
    path = Path(preset_or_file)
    if path.suffix in ('.yaml', '.yml') or path.exists():
        if not path.is_file():
            raise ParameterError(f'{path}: no such parameter file')
        return path.stem, path
    candidate = config_dir() / f'{preset_or_file}.yaml'
    if not candidate.is_file():
        raise ParameterError(f'unknown preset {preset_or_file!r}; expected one of '
                             f'{", ".join(PRESETS)} or a parameter file')
    return preset_or_file, candidate


def load(preset_or_file: str, *, namespace: str = '') -> tuple[str, Config]:
    """(name, validated full configuration) of a preset or parameter file, read as the
    graph's nodes under ``namespace`` read it (see :func:`servo_sim.params.read_config`)."""
    name, loaded = read(preset_or_file, namespace=namespace)
    return name, loaded.config


def read(preset_or_file: str, *, namespace: str = '') -> tuple[str, FileConfig]:
    """(name, :class:`~servo_sim.params.FileConfig`) of a preset or parameter file."""
    name, path = resolve(preset_or_file)
    return name, read_config(path, namespace=namespace)


def params_file_text(config: Config, nodes: tuple[str, ...] = tuple(SCHEMA)) -> str:
    """A ROS 2 parameter file holding every parameter of ``nodes`` (keys ``/**/<node>``),
    written so that rcl reads back every value with its type (:func:`paramfile.dump`)."""
    return paramfile.dump({f'/**/{node}': config[node] for node in nodes})


def run_nodes() -> tuple[str, ...]:
    """The node processes of one experiment: the loop and the recorder."""
    return LOOP_NODES + (RECORDER,)


__all__ = ['PAPER_PRESETS', 'PRESETS', 'config_dir', 'load', 'params_file_text', 'read',
           'resolve', 'run_nodes']
