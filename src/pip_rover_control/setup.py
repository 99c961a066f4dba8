from setuptools import find_packages, setup

package_name = 'pip_rover_control'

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
    description='True Digital Control core and per-wheel PIP controller node.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'pip_design = pip_rover_control.cli.pip_design:main',
            'pip_controller = pip_rover_control.controller_node:main',
            'identify = pip_rover_control.cli.identify:main',
            'prbs_experiment = pip_rover_control.prbs_node:main',
        ],
    },
)
