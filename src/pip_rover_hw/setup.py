from setuptools import find_packages, setup

package_name = 'pip_rover_hw'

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
    description='Wheel I/O: shared sample loop and the LabJack U12 backend.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'wheel_io = pip_rover_hw.wheel_io_node:main',
        ],
    },
)
