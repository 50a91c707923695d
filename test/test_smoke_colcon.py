"""Tiny, fast import check; test/test_package.py also runs it through `colcon test`."""
import importlib
import os
from pathlib import Path


def test_package_imports():
    servo_sim = importlib.import_module('servo_sim')
    for sub in ('core', 'bag', 'nodes', 'cli'):
        importlib.import_module('servo_sim.' + sub)
    workspace = os.environ.get('SERVO_SIM_EXPECT_WORKSPACE')
    if workspace:
        # under `colcon test` (see test_package.py): the package under test is the
        # workspace's copy, and the colcon install space is registered in the ament index
        workspace = Path(workspace).resolve()
        assert Path(servo_sim.__file__).resolve().is_relative_to(workspace)
        from ament_index_python.packages import get_package_share_directory
        share = Path(get_package_share_directory('servo_sim')).resolve()
        assert share == workspace / 'install' / 'servo_sim' / 'share' / 'servo_sim'
        assert (share / 'package.xml').is_file()
