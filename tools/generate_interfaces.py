"""
Generate the ROS interface packages PyPI lacks into a Python environment.

Usage: python3 tools/generate_interfaces.py VENV_PYTHON

tf2_msgs, composition_interfaces, apriltag_msgs and vision_msgs are not on PyPI. On a
robot they come from apt (package.xml declares them); for development and CI this
builds them from their definitions in interfaces/ with rosidl from PyPI into the
environment of VENV_PYTHON (its prefix is the ament prefix the ROS wheels use), so the
tests exchange real tf2_msgs/TFMessage, apriltag_msgs and vision_msgs messages over DDS
and launch_ros finds composition_interfaces. Needs cmake (taken from PyPI when absent)
and a C/C++ compiler (a prerequisite: `apt install build-essential`). A package is
rebuilt only when its definitions or the generator pins change. When the wheels of
ros2cli and launch (not on PyPI) are in ../shared/ros2-python, they are installed too.
"""

import hashlib
import os
from pathlib import Path
import shutil
import subprocess
import sys
import tempfile

ROOT = Path(__file__).resolve().parent.parent
DEFINITIONS = ROOT / 'interfaces'
PINS = Path(__file__).resolve().parent / 'interfaces-requirements.txt'
ROS2CLI_PINS = Path(__file__).resolve().parent / 'ros2cli-requirements.txt'
# Wheels of ros2cli and launch (Jazzy branches; not on PyPI), beside a checkout at /work/NAME.
ROS2CLI_WHEELS = ROOT.parent / 'shared' / 'ros2-python'

# package -> (interface files, dependencies). Only what the package and launch_ros use is
# generated (each type's hash depends on it and its fields alone, so these are the types of
# apt's packages): the C++ type support rosidl builds for every type is most of the time.
PACKAGES = {
    'tf2_msgs': (['msg/TF2Error.msg', 'msg/TFMessage.msg'],
                 ['builtin_interfaces', 'geometry_msgs']),
    'composition_interfaces': (['srv/LoadNode.srv', 'srv/ListNodes.srv', 'srv/UnloadNode.srv'],
                               ['rcl_interfaces']),
    'apriltag_msgs': (['msg/Point.msg', 'msg/AprilTagDetection.msg',
                       'msg/AprilTagDetectionArray.msg'], ['std_msgs']),
    'vision_msgs': ([f'msg/{name}.msg' for name in (
        'Point2D', 'Pose2D', 'BoundingBox2D', 'ObjectHypothesis', 'ObjectHypothesisWithPose',
        'Detection2D', 'Detection2DArray')], ['std_msgs', 'geometry_msgs']),
}

CMAKE_LISTS = """cmake_minimum_required(VERSION 3.5)
project({name})
find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
{find_dependencies}
rosidl_generate_interfaces(${{PROJECT_NAME}}
  {files}
  DEPENDENCIES {dependencies})
ament_export_dependencies(rosidl_default_runtime)
ament_package()
"""


class SetupError(RuntimeError):
    """A prerequisite is missing; the message says what to install."""


def _target_paths(python: str) -> dict:
    """Return the target environment's prefix, include dirs and version, from itself."""
    code = ('import sys, sysconfig\n'
            'try:\n import numpy; npinc = numpy.get_include()\n'
            'except ImportError:\n npinc = ""\n'
            'print(sys.prefix); print(sysconfig.get_paths()["include"]); print(npinc);'
            ' print("%d.%d" % sys.version_info[:2])')
    out = subprocess.run([python, '-c', code], check=True, capture_output=True, text=True)
    prefix, include, numpy_include, version = out.stdout.split('\n')[:4]
    return {'prefix': Path(prefix), 'include': include, 'numpy_include': numpy_include,
            'version': version}


def _check_compiler() -> None:
    for names in (('CC', 'cc', 'gcc', 'clang'), ('CXX', 'c++', 'g++', 'clang++')):
        given = os.environ.get(names[0])
        if given and shutil.which(given.split()[0]):
            continue
        if not any(shutil.which(name) for name in names[1:]):
            raise SetupError(
                'generating the ROS interface packages (tf2_msgs, apriltag_msgs, vision_msgs, '
                f'composition_interfaces) needs a C and C++ compiler; none of '
                f'{", ".join(names[1:])} was found. Install one (Debian/Ubuntu: '
                '`sudo apt install build-essential`) and run make again.')


def _pip_install(python: str, *args: str) -> None:
    subprocess.run([python, '-m', 'pip', 'install', '--quiet', '--disable-pip-version-check',
                    *args], check=True)


def _cmake(python: str) -> str:
    """Return a cmake >= 3.22: the system's, else the one from PyPI in the target env."""
    local = Path(python).parent / 'cmake'
    if not local.exists() and shutil.which('cmake') is None:
        _pip_install(python, 'cmake>=3.22,<4')
    return str(local) if local.exists() else shutil.which('cmake')


def _fix_wheel_cmake_paths(paths: dict) -> None:
    """
    Point the wheels' exported CMake files at this environment's Python and numpy.

    About 20 *.cmake files of the ROS wheels hard-code the wheel builder's include
    directories (/opt/python/cp3XX-cp3XX/...); rosidl's Python generator then fails to
    find Python.h and numpy. Rewrite those paths (idempotent).
    """
    share = paths['prefix'] / 'share'
    for path in share.glob('*/cmake/**/*.cmake'):
        text = path.read_text(errors='replace')
        if '/opt/python/' not in text:
            continue
        fixed = []
        for line in text.splitlines(keepends=True):
            if '/opt/python/' in line:
                line = _replace_builder_paths(line, paths)
            fixed.append(line)
        path.write_text(''.join(fixed))


def _replace_builder_paths(line: str, paths: dict) -> str:
    """Replace every /opt/python/... include path in one line by the target's own."""
    parts, out = line.split(';'), []
    for part in parts:
        start = part.find('/opt/python/')
        if start < 0:
            out.append(part)
            continue
        end = start
        while end < len(part) and part[end] not in '"\' )\n':
            end += 1
        old = part[start:end]
        new = paths['numpy_include'] if 'numpy' in old else paths['include']
        out.append(part[:start] + new + part[end:])
    return ';'.join(out)


def _fingerprint(name: str) -> str:
    digest = hashlib.sha256(PINS.read_bytes())
    digest.update(CMAKE_LISTS.encode())
    digest.update(repr(PACKAGES[name]).encode())
    for path in sorted((DEFINITIONS / name).rglob('*')):
        if path.is_file():
            digest.update(str(path.relative_to(DEFINITIONS)).encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


def _generate(name: str, python: str, cmake: str, paths: dict) -> None:
    files, dependencies = PACKAGES[name]
    prefix = paths['prefix']
    stamp = prefix / 'share' / name / '.uncal_localizer_generated'
    fingerprint = _fingerprint(name)
    if stamp.is_file() and stamp.read_text() == fingerprint:
        return
    print(f'generating {name} into {prefix} ...', flush=True)
    with tempfile.TemporaryDirectory(prefix=f'uncal_{name}_') as scratch:
        source = Path(scratch) / name
        shutil.copytree(DEFINITIONS / name, source)
        (source / 'CMakeLists.txt').write_text(CMAKE_LISTS.format(
            name=name, files='\n  '.join(files), dependencies=' '.join(dependencies),
            find_dependencies='\n'.join(f'find_package({d} REQUIRED)' for d in dependencies)))
        build = Path(scratch) / 'build'
        env = dict(os.environ, AMENT_PREFIX_PATH=str(prefix),
                   CMAKE_PREFIX_PATH=str(prefix),
                   PATH=f'{Path(python).parent}{os.pathsep}{os.environ.get("PATH", "")}')
        log = Path(scratch) / 'log.txt'
        steps = [
            [cmake, '-S', str(source), '-B', str(build), '-DCMAKE_BUILD_TYPE=Release',
             f'-DCMAKE_INSTALL_PREFIX={prefix}', f'-DPython3_EXECUTABLE={python}',
             f'-DPYTHON_EXECUTABLE={python}', f'-DCMAKE_INSTALL_RPATH={prefix / "lib"}',
             '-DBUILD_TESTING=OFF', '-DPython3_FIND_VIRTUALENV=ONLY'],
            [cmake, '--build', str(build), '--parallel', str(os.cpu_count() or 1)],
            [cmake, '--install', str(build)],
        ]
        with open(log, 'w') as handle:
            for step in steps:
                if subprocess.run(step, stdout=handle, stderr=subprocess.STDOUT,
                                  env=env).returncode != 0:
                    handle.close()
                    tail = ''.join(log.read_text().splitlines(keepends=True)[-40:])
                    raise SetupError(f'generating {name} failed at `{" ".join(step[:2])}`:\n'
                                     f'{tail}')
    stamp.parent.mkdir(parents=True, exist_ok=True)
    stamp.write_text(fingerprint)


def _install_ros2cli(python: str) -> None:
    """Install the ros2cli and launch wheels when their folder is there (tests skip otherwise)."""
    wheels = sorted(ROS2CLI_WHEELS.glob('*.whl'))
    if not wheels:
        print(f'generate_interfaces: no ros2cli wheels in {ROS2CLI_WHEELS}: the tests of '
              '`ros2 launch/run/lifecycle/param` will be skipped', file=sys.stderr)
        return
    _pip_install(python, '-r', str(ROS2CLI_PINS))
    _pip_install(python, '--no-deps', *map(str, wheels))


def main(argv: list) -> int:
    """Generate every package of PACKAGES into the environment of argv[1]."""
    if len(argv) != 2:
        print(__doc__.strip().splitlines()[2], file=sys.stderr)
        return 2
    python = str(Path(argv[1]).absolute())
    try:
        _check_compiler()
        _pip_install(python, '-r', str(PINS))
        cmake = _cmake(python)
        paths = _target_paths(python)
        _fix_wheel_cmake_paths(paths)
        for name in PACKAGES:
            _generate(name, python, cmake, paths)
        _install_ros2cli(python)
    except SetupError as error:
        print(f'generate_interfaces: {error}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv))
