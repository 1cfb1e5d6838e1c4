"""`dilic ros2 ...` whose every ROS 2 publish takes ``SLOW`` s more, as rclpy's does on a
loaded machine (for tests/test_ros2_bridge.py: a bridge slower than the team still
gets every agent's last report, though the agents close their sessions soon after
the experiment's end).

    python tests/slow_ros2.py ros2 --connect tcp/127.0.0.1:7447 ...
"""

import sys
import time

from dilic.agents.results import ros2_bridge
from dilic.cli.main import app

SLOW = 0.0005  # s per publish: 2 agents' 1000-sample trials keep the bridge seconds behind the team
original = ros2_bridge.Publishers.write


def slow_write(self, *args, **kwargs):
    original(self, *args, **kwargs)
    time.sleep(SLOW)


ros2_bridge.Publishers.write = slow_write

if __name__ == "__main__":
    sys.argv = ["dilic", *sys.argv[1:]]
    app()
