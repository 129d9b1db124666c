"""
Build the invariants index of a map's anonymous landmarks (issue 19) and write it beside.

``ros2 run uncal_localizer anonymous_index map.yaml`` reads the params file (the
landmarks ``landmarks.anonymous_ids`` or ``landmarks.all_anonymous`` name), builds the
index (``core.association.index``) and writes ``map.index.npz`` next to it (``--out``
elsewhere). The localizer and replay load it at start and refuse it once the map changes.
:func:`write_index` is what the structure node calls (``write_anonymous_index``).
"""

import argparse
import sys
from typing import Optional

from .landmark_map import LandmarkMap, MapError
from ..anonymous import anonymous_index
from ..core.association.index import InvariantIndex
from ..core.association.storage import default_index_path, save_index


def write_index(the_map: LandmarkMap, map_file: str, out: Optional[str] = None) -> tuple:
    """
    Build the index of the anonymous landmarks of ``the_map`` (read from ``map_file``).

    Write it to ``out`` (default: <map>.index.npz beside ``map_file``), atomically; return
    (path, InvariantIndex). Raise MapError when the map has no anonymous landmarks.
    """
    if not the_map.has_anonymous:
        raise MapError(f'{map_file} has no anonymous landmarks: set landmarks.anonymous_ids '
                       'or landmarks.all_anonymous')
    index: InvariantIndex = anonymous_index(the_map)
    path = out or str(default_index_path(map_file))
    save_index(index, path)
    return path, index


def main(argv: Optional[list] = None) -> int:
    """Build and write the index; print what it holds; exit 2 on a bad map."""
    parser = argparse.ArgumentParser(prog='anonymous_index', description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('map', help='landmark map params file (YAML)')
    parser.add_argument('--out', help='index file (default: <map>.index.npz beside the map)')
    parser.add_argument('--node-name', default='localizer',
                        help='node whose ros__parameters hold the map')
    args = parser.parse_args(argv)
    try:
        the_map = LandmarkMap.from_params_file(args.map, args.node_name)
    except MapError as error:
        print(f'anonymous_index: {error}', file=sys.stderr)
        return 2
    try:
        out, index = write_index(the_map, args.map, args.out)
    except MapError as error:
        print(f'anonymous_index: {error}', file=sys.stderr)
        return 2
    print(f'{out}: {len(the_map.anonymous_ids)} anonymous landmarks, {len(index.planes)} '
          f'planes, {len(index.groups)} five-point groups, {index.nbytes / 1e6:.1f} MB, '
          f'built in {index.build_seconds:.2f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
