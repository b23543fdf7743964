"""Point the PyPI ROS wheels' exported CMake files at this virtualenv's Python and numpy headers.

The wheels are built in a manylinux image and name /opt/python/cp311-cp311/... include paths;
rosidl's Python generator links against them when building marsupial_deploy_msgs. Idempotent.
"""

from __future__ import annotations

import re
import sys
import sysconfig
from pathlib import Path

import numpy

PATTERN = re.compile(
    r"/opt/python/cp3\d+-cp3\d+/(include/python3\.\d+|lib/python3\.\d+/site-packages/numpy/_core/include)"
)


def main() -> int:
    prefix = Path(sys.prefix)
    python_include = sysconfig.get_paths()["include"]
    numpy_include = numpy.get_include()

    def replace(match: re.Match[str]) -> str:
        return python_include if match.group(1).startswith("include") else numpy_include

    changed = 0
    for path in sorted(prefix.glob("share/*/cmake/*.cmake")):
        text = path.read_text()
        new = PATTERN.sub(replace, text)
        if new != text:
            path.write_text(new)
            changed += 1
    print(f"fix_ros_cmake: rewrote {changed} CMake file(s) under {prefix}/share")
    return 0


if __name__ == "__main__":
    sys.exit(main())
