"""The paper's experiments as presets (ROS 2 parameter files in ``config/``) and run files."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from servo_sim.errors import ParameterError
from servo_sim.params import LOOP_NODES, RECORDER, SCHEMA, Config, load_config

#: Presets in the order of the paper's figures (SPEC §4).
PRESETS = ('linear', 'saturation', 'friction', 'friction_compensated', 'backlash',
           'backlash_compensated', 'full_kp10', 'full_kp30')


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


def load(preset_or_file: str) -> tuple[str, Config]:
    """(name, validated full configuration) of a preset or parameter file."""
    name, path = resolve(preset_or_file)
    return name, load_config(path)


def _nest(values: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, value in values.items():
        parts = name.split('.')
        node = out
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return out


def params_file_text(config: Config, nodes: tuple[str, ...] = tuple(SCHEMA)) -> str:
    """A ROS 2 parameter file holding every parameter of ``nodes`` (keys ``/**/<node>``)."""
    tree = {f'/**/{node}': {'ros__parameters': _nest(config[node])} for node in nodes}
    return yaml.safe_dump(tree, sort_keys=False, default_flow_style=False)


def run_nodes() -> tuple[str, ...]:
    """The node processes of one experiment: the loop and the recorder."""
    return LOOP_NODES + (RECORDER,)


__all__ = ['PRESETS', 'config_dir', 'load', 'params_file_text', 'resolve', 'run_nodes']
