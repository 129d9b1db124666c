"""
YAML for params files and bag metadata: libyaml's C parser and emitter when PyYAML has them.

PyYAML's pure-Python SafeLoader reads a 100,000-landmark map in tens of seconds; its
libyaml binding (``CSafeLoader``, in the PyPI wheels and Debian's python3-yaml) builds
the same safe types several times faster, and its emitter writes the same text. Both
raise ``yaml.YAMLError`` on bad text.
"""

from typing import Any, IO, Optional

import yaml

SAFE_LOADER = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)
SAFE_DUMPER = getattr(yaml, 'CSafeDumper', yaml.SafeDumper)


def safe_load(text: str) -> Any:
    """Return the document in ``text`` with safe types only, parsed by libyaml if present."""
    return yaml.load(text, Loader=SAFE_LOADER)


def safe_dump(document: Any, stream: Optional[IO[str]] = None, **options: Any) -> Optional[str]:
    """Write ``document`` (plain types) to ``stream`` as yaml.safe_dump; no stream: return it."""
    return yaml.dump(document, stream, Dumper=SAFE_DUMPER, **options)
