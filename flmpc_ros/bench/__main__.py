"""``python -m flmpc_ros.bench``: the same as ``flmpc-bench``."""

import sys

from flmpc_ros.bench.cli import main

sys.exit(main())
