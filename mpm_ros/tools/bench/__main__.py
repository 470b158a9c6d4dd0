"""``python -m mpm_ros.tools.bench``: the same as ``mpm-bench``."""

import sys

from mpm_ros.tools.bench.command import main

sys.exit(main())
