"""The README stays true: every parameter, executable and make target it must document."""

from pathlib import Path
import re

from uncal_localizer.localizer_config import LOCALIZER_PARAMETERS
from uncal_localizer.parameters import markdown_table

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / 'README.md').read_text()


def test_every_localizer_parameter_is_documented():
    for spec in LOCALIZER_PARAMETERS:
        assert f'| `{spec.name}` |' in README, f'README lacks parameter {spec.name}'


def test_parameter_table_matches_the_code():
    begin = README.index('<!-- localizer parameters: generated from localizer_config.py -->')
    end = README.index('<!-- end of localizer parameters -->')
    table = README[begin:end].split('\n', 1)[1].strip()
    assert table == markdown_table(LOCALIZER_PARAMETERS), (
        'README parameter table is stale: paste markdown_table(LOCALIZER_PARAMETERS)')


def test_every_executable_is_documented():
    setup_py = (ROOT / 'setup.py').read_text()
    executables = re.findall(r"^    '([a-z_]+)': 'uncal_localizer\.", setup_py, re.MULTILINE)
    assert 'localizer' in executables
    for name in executables:
        assert f'ros2 run uncal_localizer {name}' in README, f'README lacks executable {name}'


def test_the_two_commands_are_shown_and_exist():
    makefile = (ROOT / 'Makefile').read_text()
    for target in ('test', 'demo'):
        assert f'make {target}' in README
        assert re.search(rf'^{target}:', makefile, re.MULTILINE)
    assert 'make test' in (ROOT / '.ci' / 'run').read_text()
