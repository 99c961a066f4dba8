from glob import glob

from setuptools import find_packages, setup

package_name = 'pip_rover_sim'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        # The repository's params files, so that a run outside the source tree finds them:
        # --params-file $(ros2 pkg prefix pip_rover_sim)/share/pip_rover_sim/config/rover.yaml
        ('share/' + package_name + '/config', sorted(glob('../../config/*.yaml'))
         + sorted(glob('../../config/*.rviz'))),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='pip-rover developers',
    maintainer_email='pip-rover@example.com',
    description='Simulated rover plant node.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'rover_sim = pip_rover_sim.sim_node:main',
            'mission = pip_rover_sim.mission:main',
            'robustness = pip_rover_sim.robustness:main',
            'record = pip_rover_sim.record:main',
            'mission_report = pip_rover_sim.mission_report:main',
        ],
    },
)
