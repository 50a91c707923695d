"""ament_python build script of servo_sim (also used by `pip install -e .`)."""
from glob import glob

from setuptools import find_packages
from setuptools import setup

package_name = 'servo_sim'

# THE list of executables (`ros2 run servo_sim <name>`, `.venv/bin/<name>`).
# Kept as a plain literal: test/test_package.py reads it with ast.literal_eval.
CONSOLE_SCRIPTS = (
    'plant = servo_sim.nodes.plant:main',
    'encoder = servo_sim.nodes.encoder:main',
    'step_reference = servo_sim.nodes.step_reference:main',
    'p_controller = servo_sim.nodes.p_controller:main',
    'lead_compensator = servo_sim.nodes.lead_compensator:main',
    'friction_compensator = servo_sim.nodes.friction_compensator:main',
    'recorder = servo_sim.nodes.recorder:main',
    'replay = servo_sim.nodes.replay:main',
    'experiment = servo_sim.cli.experiment:main',
    'report = servo_sim.cli.report:main',
    'reindex = servo_sim.cli.reindex:main',
    'verify = servo_sim.cli.verify:main',
    'servo_benchmark = servo_sim.cli.benchmark:main',
)


def _files(pattern):
    """Return the files matching pattern (relative to the package root, the cwd), sorted."""
    return sorted(glob(pattern))


setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', _files('config/*.yaml')),
        ('share/' + package_name + '/launch', _files('launch/*.launch.py')),
        ('share/' + package_name + '/examples', _files('examples/*.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='servo_sim maintainers',
    maintainer_email='servo-sim@example.com',
    description='Position servomechanism of a robot joint with hard nonlinearities, '
                'simulated as rclpy nodes.',
    license='Apache-2.0',
    python_requires='>=3.10',
    extras_require={'test': ['pytest']},
    entry_points={'console_scripts': list(CONSOLE_SCRIPTS)},
)
