"""The README's navigation parameter table is the code's (nav/parameters.py)."""

from pathlib import Path

from uncal_localizer.nav.parameters import LIFECYCLE_PARAMETERS, NAV_PARAMETERS
from uncal_localizer.parameters import markdown_table

README = (Path(__file__).resolve().parents[1] / 'README.md').read_text()


def test_nav_parameter_table_matches_the_code():
    begin = README.index('<!-- nav parameters: generated from nav/parameters.py -->')
    end = README.index('<!-- end of nav parameters -->')
    table = README[begin:end].split('\n', 1)[1].strip()
    assert table == markdown_table(NAV_PARAMETERS + LIFECYCLE_PARAMETERS), (
        'README nav parameter table is stale: paste markdown_table(NAV_PARAMETERS + '
        'LIFECYCLE_PARAMETERS)')


def test_nav_topics_and_launch_files_are_documented():
    for name in ('base_pose_with_covariance', 'set_pose', 'localizer.launch.py',
                 'structure.launch.py', 'bond_timeout: 0.0', '## With nav2'):
        assert name in README, f'README lacks {name}'
