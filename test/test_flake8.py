"""Style gate: flake8 (config: setup.cfg [flake8], max-line-length 99) over all Python code."""
from pathlib import Path
import subprocess
import sys

ROOT = Path(__file__).resolve().parents[1]
TARGETS = ('servo_sim', 'test', 'launch', 'scripts', 'examples', 'setup.py')


def test_flake8():
    targets = [t for t in TARGETS if (ROOT / t).exists()]
    proc = subprocess.run(
        [sys.executable, '-m', 'flake8', '--max-line-length=99', *targets],
        cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, 'flake8 found problems:\n' + proc.stdout + proc.stderr
