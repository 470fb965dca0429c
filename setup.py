"""Setup script of the qeelgs_ros ament_python package."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'qeelgs_ros'

setup(
    name=package_name,
    version='0.1.0',
    # Only the library itself: not bench/, test/ or anything else with an __init__.py.
    packages=find_packages(include=[package_name, package_name + '.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    # `colcon test` runs pytest only for packages that declare it as a test dependency.
    extras_require={'test': ['pytest']},
    zip_safe=True,
    maintainer='qeelgs developers',
    maintainer_email='dev@qeelgs.example',
    description='ROS 2 node and command-line tools of qeelgs.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'qeelgs_node = qeelgs_ros.node.main:main',
            'qeelgs_lifecycle_node = qeelgs_ros.node.main:lifecycle_main',
            'qeelgs = qeelgs_ros.cli.main:main',
            'qeelgs_plant = qeelgs_ros.node.plant_main:main',
        ],
    },
)
