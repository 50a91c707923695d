"""Fixtures of the bag tests (the helpers are in bag_support.py)."""
from bag_support import Sample, write_sample_bag
from disk_support import small_disk_at  # test/ (pytest pythonpath), shared with test/nodes
import pytest


@pytest.fixture
def sample(tmp_path) -> Sample:
    """A finished sample bag in tmp_path/sample."""
    return write_sample_bag(tmp_path / 'sample')


small_disk = pytest.fixture(small_disk_at)
