"""
Bag player node: publish a bag's messages over ROS 2 with their recorded timing.

``player BAG [--rate R | --no-timing] [--topics T ...] [--loop] [--no-clock]
[--wait-for-subscribers S] [--ros-args ...]``

Messages go out in log-time order, spaced as recorded (divided by ``--rate``), or as
fast as possible with ``--no-timing``. /clock (rosgraph_msgs/Clock) carries the bag time
of each message (for nodes with use_sim_time). The raw CDR bytes from the bag are
published as they are (rclpy publishes serialized messages); publishers use the message
classes of the installed ROS packages, so topics whose type is not installed are skipped
with a warning. Each topic is offered with the reliability/durability recorded in the bag
(default reliable, volatile).
"""

import argparse
from dataclasses import dataclass
import importlib
import sys
import threading
import time
from typing import Any, Dict, Iterator, List, Optional

from ..bags.reader import BagError, BagReader, RawMessage

_PAUSE_CHUNK_S = 0.05


@dataclass(frozen=True)
class PlayerOptions:
    """How to play the bag."""

    bag: str
    rate: float = 1.0
    timing: bool = True
    topics: Optional[tuple] = None
    loop: bool = False
    clock: bool = True
    wait_for_subscribers_s: float = 0.0


@dataclass
class PlayStats:
    """Counters of one play."""

    published: int = 0
    skipped_topics: tuple = ()
    loops: int = 0
    wall_time_s: float = 0.0


def message_class(msgtype: str) -> Any:
    """Return the installed rclpy class of 'pkg/msg/Name', or None when not installed."""
    package, kind, name = msgtype.split('/')
    try:
        return getattr(importlib.import_module(f'{package}.{kind}'), name)
    except (ImportError, AttributeError):
        return None


def _qos_for(reader: BagReader, topic: str):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    profiles = _recorded_qos(reader, topic)
    if profiles:
        first = profiles[0]
        if first.reliability.name == 'BEST_EFFORT':
            qos.reliability = ReliabilityPolicy.BEST_EFFORT
        if first.durability.name == 'TRANSIENT_LOCAL':
            qos.durability = DurabilityPolicy.TRANSIENT_LOCAL
    return qos


def _recorded_qos(reader: BagReader, topic: str) -> list:
    """Return the QoS profiles metadata.yaml recorded for ``topic`` (may be empty)."""
    from rosbags.rosbag2.metadata import parse_qos

    for entry in reader.metadata.get('topics_with_message_count', []) or []:
        meta = (entry or {}).get('topic_metadata', {}) or {}
        if meta.get('name') == topic:
            try:
                return parse_qos(meta.get('offered_qos_profiles', []) or [])
            except Exception:  # an unparsable profile: use the defaults
                return []
    return []


class Player:
    """Publish a bag through an rclpy node; ``play`` blocks until done or stopped."""

    def __init__(self, node: Any, options: PlayerOptions):
        from rosgraph_msgs.msg import Clock

        if options.timing and not options.rate > 0:
            raise ValueError(f'--rate must be > 0; got {options.rate}')
        self.node = node
        self.options = options
        self.reader = BagReader(options.bag)
        self._stop = threading.Event()
        self._clock_class = Clock
        self.clock_pub = node.create_publisher(Clock, '/clock', 10) if options.clock else None
        self.publishers: Dict[str, Any] = {}
        skipped = []
        wanted = options.topics
        if wanted is not None:
            absent = [t for t in wanted if t not in self.reader.topics]
            if absent:
                self.reader.close()
                raise BagError(f'topics {absent} are not in the bag; available:\n'
                               f'{self.reader.describe_topics()}')
        for name, info in self.reader.topics.items():
            if wanted is not None and name not in wanted:
                continue
            cls = message_class(info.msgtype) if info.msgtype.count('/') == 2 else None
            if cls is None:
                skipped.append(name)
                node.get_logger().warning(f'skipping {name}: message type {info.msgtype} '
                                          'is not installed')
                continue
            self.publishers[name] = node.create_publisher(cls, name,
                                                          _qos_for(self.reader, name))
        self.stats = PlayStats(skipped_topics=tuple(skipped))

    def stop(self) -> None:
        """Make ``play`` return soon."""
        self._stop.set()

    def close(self) -> None:
        """Close the bag."""
        self.reader.close()

    def wait_for_subscribers(self, timeout_s: float) -> bool:
        """Wait until every played topic has a subscriber, or timeout; return whether so."""
        deadline = time.monotonic() + timeout_s
        while not self._stop.is_set():
            if all(pub.get_subscription_count() > 0 for pub in self.publishers.values()):
                return True
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            self._stop.wait(min(_PAUSE_CHUNK_S, remaining))
        return False

    def _messages(self) -> Iterator[RawMessage]:
        return self.reader.raw_messages(list(self.publishers))

    def play(self) -> PlayStats:
        """Publish the bag (again and again with ``loop``) until done or stopped."""
        started = time.monotonic()
        if self.options.wait_for_subscribers_s > 0:
            if not self.wait_for_subscribers(self.options.wait_for_subscribers_s):
                self.node.get_logger().warning('not every topic has a subscriber; playing '
                                               'anyway')
        while not self._stop.is_set():
            self._play_once()
            self.stats.loops += 1
            if not self.options.loop or not self.publishers:
                break
        self.stats.wall_time_s = time.monotonic() - started
        return self.stats

    def _play_once(self) -> None:
        first_log: Optional[int] = None
        wall_start = time.monotonic()
        for raw in self._messages():
            if self._stop.is_set():
                return
            if first_log is None:
                first_log = raw.log_time_ns
            if self.options.timing:
                due = wall_start + (raw.log_time_ns - first_log) * 1e-9 / self.options.rate
                self._wait_until(due)
                if self._stop.is_set():
                    return
            self._publish_clock(raw.log_time_ns)
            self.publishers[raw.topic].publish(raw.data)
            self.stats.published += 1

    def _wait_until(self, due: float) -> None:
        """Wait for a message's wall-clock due time (playback pacing, not synchronisation)."""
        while not self._stop.is_set():
            remaining = due - time.monotonic()
            if remaining <= 0:
                return
            self._stop.wait(min(_PAUSE_CHUNK_S, remaining))

    def _publish_clock(self, bag_time_ns: int) -> None:
        if self.clock_pub is None:
            return
        msg = self._clock_class()
        msg.clock.sec, msg.clock.nanosec = divmod(int(bag_time_ns), 1_000_000_000)
        self.clock_pub.publish(msg)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='player', description='Publish a bag (rosbag2 directory or .mcap) over ROS 2 '
        'with its recorded timing, and /clock for use_sim_time.')
    parser.add_argument('bag', metavar='BAG', help='rosbag2 directory or .mcap file')
    parser.add_argument('--rate', type=float, default=1.0,
                        help='playback speed factor (default 1.0)')
    parser.add_argument('--no-timing', action='store_true',
                        help='publish as fast as possible, ignoring the recorded timing')
    parser.add_argument('--topics', nargs='+', metavar='TOPIC',
                        help='play only these topics (default all)')
    parser.add_argument('--loop', action='store_true', help='play again and again')
    parser.add_argument('--no-clock', action='store_true', help='do not publish /clock')
    parser.add_argument('--wait-for-subscribers', type=float, default=0.0, metavar='S',
                        help='wait up to S seconds for a subscriber on every played topic')
    return parser


def options_from_args(args: argparse.Namespace) -> PlayerOptions:
    """Return the PlayerOptions of parsed CLI arguments."""
    return PlayerOptions(bag=args.bag, rate=args.rate, timing=not args.no_timing,
                         topics=tuple(args.topics) if args.topics else None, loop=args.loop,
                         clock=not args.no_clock,
                         wait_for_subscribers_s=args.wait_for_subscribers)


def main(args: Optional[List[str]] = None) -> int:
    """Play the bag; return 0, or 2 on bad input (missing bag, unknown topic)."""
    argv = sys.argv if args is None else args
    user_args = argv[1:]
    if '--ros-args' in user_args:
        user_args = user_args[:user_args.index('--ros-args')]
    options = options_from_args(_parser().parse_args(user_args))
    if options.timing and not options.rate > 0:
        print(f'player: --rate must be > 0; got {options.rate}', file=sys.stderr)
        return 2

    import rclpy

    from ..ros.node_main import (await_signal_shutdown, ignore_stop_signals,
                                 install_stop_signals, shutdown_once, StopRequest,
                                 stopping_cleanly)

    install_stop_signals()
    rclpy.init(args=argv)
    node = rclpy.create_node('player')
    player = None
    stop = StopRequest()  # bound even when a signal lands before the with statement binds it
    try:
        with stopping_cleanly() as stop:
            player = Player(node, options)
            stats = player.play()
            node.get_logger().info(f'published {stats.published} messages in '
                                   f'{stats.wall_time_s:.2f} s')
    except (BagError, ValueError) as error:
        print(f'player: {error}', file=sys.stderr)
        return 2
    finally:
        ignore_stop_signals()
        if stop.requested:
            await_signal_shutdown(node.context)
        if player is not None:
            player.close()
        node.destroy_node()
        shutdown_once()
    return 0


if __name__ == '__main__':
    sys.exit(main())
