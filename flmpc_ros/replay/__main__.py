"""Run flmpc-replay as ``python -m flmpc_ros.replay``."""

import sys

from flmpc_ros.replay.cli import main

sys.exit(main())
