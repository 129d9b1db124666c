"""Install uncal_localizer the ament_python way (colcon, or setup.py install --prefix)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE_NAME = 'uncal_localizer'

# Each executable lands in PREFIX/lib/uncal_localizer/ (setup.cfg), where `ros2 run` looks.
# The localizer, structure and replay start through nodes/executables.py: one BLAS thread
# unless the user set a count (README, "BLAS threads").
EXECUTABLES = {
    'anonymous_index': 'uncal_localizer.maps.anonymous_index:main',
    'detector': 'uncal_localizer.nodes.detector:main',
    'localizer': 'uncal_localizer.nodes.executables:localizer',
    'player': 'uncal_localizer.nodes.player:main',
    'replay': 'uncal_localizer.nodes.executables:replay',
    'simulate': 'uncal_localizer.tools.simulate:main',
    'structure': 'uncal_localizer.nodes.executables:structure',
    'wpilib_layout': 'uncal_localizer.maps.wpilib_layout:main',
}

setup(
    name=PACKAGE_NAME,
    version='0.1.0',
    packages=find_packages(include=[PACKAGE_NAME, PACKAGE_NAME + '.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE_NAME]),
        ('share/' + PACKAGE_NAME, ['package.xml', 'README.md']),
        ('share/' + PACKAGE_NAME + '/config', sorted(glob('config/*.yaml'))),
        ('share/' + PACKAGE_NAME + '/launch', sorted(glob('launch/*.launch.py'))),
    ],
    install_requires=['setuptools'],
    python_requires='>=3.10',
    zip_safe=True,
    maintainer='uncal_localizer maintainers',
    maintainer_email='maintainers@uncal-localizer.invalid',
    description='Camera localization from known landmarks without camera calibration.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            f'{name} = {target}' for name, target in sorted(EXECUTABLES.items())
        ],
    },
)
