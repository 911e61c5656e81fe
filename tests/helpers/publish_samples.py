"""Publisher process for the interface test: publishes sample messages of every
airpulse_msgs type on `samples/<Type>` (reliable) at 20 Hz until interrupted."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import rclpy  # noqa: E402
from rclpy.executors import ExternalShutdownException  # noqa: E402
from rclpy.node import Node  # noqa: E402

from tests.helpers.msg_samples import MSG_TYPES, msg_class, sample  # noqa: E402


class SamplePublisher(Node):
    def __init__(self):
        super().__init__('sample_publisher')
        self.pubs = {n: self.create_publisher(msg_class(n), f'samples/{n}', 10) for n in MSG_TYPES}
        self.timer = self.create_timer(0.05, self.tick)

    def tick(self):
        for name, pub in self.pubs.items():
            pub.publish(sample(name, seq=7))


def main():
    rclpy.init()
    node = SamplePublisher()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
