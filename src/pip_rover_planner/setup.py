from setuptools import find_packages, setup

package_name = 'pip_rover_planner'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='pip-rover developers',
    maintainer_email='pip-rover@example.com',
    description='Obstacle-avoidance path planner and odometry nodes.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'path_planner = pip_rover_planner.planner_node:main',
            'odometry = pip_rover_planner.odometry_node:main',
            'track_design = pip_rover_planner.track_design:main',
            'twist_to_wheels = pip_rover_planner.twist_node:main',
        ],
    },
)
