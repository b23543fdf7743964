"""Recordings played the way `ros2 bag play` plays them reach the nodes: one publisher per topic with
the QoS rosbag2's player derives from the file's offered_qos_profiles, serialized messages in
log-time order. A command recording (transient-local) feeds the replay node's command
subscriptions; every shipped and a written decision-point recording drive the planner to the
decisions of `evaluate`.
Without the metadata (rosbag2's reliable + volatile fallback) the command subscriptions get nothing."""

from __future__ import annotations

import importlib
import time
from pathlib import Path
from typing import Any

import pytest
from ros_helpers import deployments_of, evaluate_deployments, make_mission, spin_until

from marsupial_deploy_ros.io.bags import read_deploy_commands, read_messages
from marsupial_deploy_ros.io.metadata import TopicMetadata, read_recorded_metadata
from marsupial_deploy_ros.nodes.common import qos_commands
from marsupial_deploy_ros.nodes.decision_point_replay import DecisionPointReplay
from marsupial_deploy_ros.nodes.deploy_planner import DeployPlanner

pytestmark = pytest.mark.ros

_COMPATIBILITY = ("reliability", "durability", "deadline", "liveliness", "liveliness_lease_duration")


def player_qos(meta: TopicMetadata | None) -> Any:
    """The QoS rosbag2's player offers for a recorded topic (Rosbag2QoS::adapt_offer_to_recorded_offers):
    the recorded profile when every recorded publisher agrees on the policies that decide
    compatibility, with the player's default history (keep last 10); else reliable + volatile."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    profiles = meta.offered_qos_profiles if meta else ()
    agreed = profiles and all(all(p[k] == profiles[0][k] for k in _COMPATIBILITY) for p in profiles)
    reliability, durability = (
        (profiles[0]["reliability"], profiles[0]["durability"]) if agreed else ("reliable", "volatile")
    )
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=10,
        reliability=ReliabilityPolicy[reliability.upper()],
        durability=DurabilityPolicy[durability.upper()],
    )


def message_class(msgtype: str) -> Any:
    package, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


class Player:
    """A `ros2 bag play` of one MCAP file on `node`: publishers from the file's metadata, messages
    published as serialized bytes at their log-time offsets divided by `rate`."""

    def __init__(self, node: Any, path: Path, rate: float = 1.0, metadata: bool = True) -> None:
        recorded = read_recorded_metadata(path).topics if metadata else {}
        from mcap.reader import make_reader

        with path.open("rb") as stream:
            reader = make_reader(stream)
            ordered = reader.iter_messages(log_time_order=True)
            self.messages = [(c.topic, m.log_time, m.data) for _s, c, m in ordered]
            channels = {c.topic: c for c in reader.get_summary().channels.values()}
        types = {topic: msgtype for topic, msgtype, _msg, _stamp in read_messages(path)}
        self.publishers = {
            topic: node.create_publisher(message_class(types[topic]), topic, player_qos(recorded.get(topic)))
            for topic in channels
        }
        self.rate = rate
        self.start: float | None = None
        self.sent = 0

    def matched(self) -> bool:
        return all(p.get_subscription_count() > 0 for p in self.publishers.values())

    def step(self) -> None:
        """Publish every message that is due."""
        now = time.monotonic()
        if self.start is None:
            self.start = now
        first = self.messages[0][1]
        while self.sent < len(self.messages):
            topic, log_time, data = self.messages[self.sent]
            if (log_time - first) / 1e9 / self.rate > now - self.start:
                return
            self.publishers[topic].publish(data)
            self.sent += 1

    @property
    def done(self) -> bool:
        return self.sent == len(self.messages)


def play(executor: Any, player: Player, until: Any, timeout: float) -> bool:
    """Wait for a subscriber on every topic (as `ros2 bag play --delay` would), play, spin until `until()`."""
    assert spin_until(executor, player.matched, timeout=20.0), "nodes did not subscribe"

    def progress() -> bool:
        player.step()
        return player.done and until()

    return spin_until(executor, progress, timeout=timeout)


def replay_node(ctx: Any, mission: dict, output: Path) -> Any:
    return DecisionPointReplay(
        {"bag": str(mission["bag"]), "output": str(output), "wait_for_subscribers": 0.0}, context=ctx
    )


def recorded_commands(ctx: Any, mission: dict, tmp_path: Path) -> Path:
    """A command recording: what the replay node wrote while playing the mission through a planner."""
    from rclpy.executors import SingleThreadedExecutor

    params = {"scenario": str(mission["scenario"]), "stage_timeout": 20.0, "algorithm": "ssap", "seed": 3}
    planner = DeployPlanner(params, context=ctx)
    replay = replay_node(ctx, mission, tmp_path / "commands.mcap")
    executor = SingleThreadedExecutor(context=ctx)
    for node in (planner, replay):
        executor.add_node(node)
    try:
        assert spin_until(executor, lambda: replay.done, timeout=120.0), "replay did not finish"
        assert replay.exit_code == 0, replay.summary
    finally:
        executor.shutdown()
        replay.destroy_node()
        planner.destroy_node()
    return tmp_path / "commands.mcap"


def test_command_recording_plays_into_the_replay_node(ros_context, tmp_path):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    mission = make_mission(tmp_path)
    commands = recorded_commands(ros_context, mission, tmp_path)
    meta = read_recorded_metadata(commands)
    assert {m.offered_qos_profiles[0]["durability"] for m in meta.topics.values()} == {"transient_local"}

    # the replay node again, now with the recorded commands played back instead of a planner
    replay = replay_node(ros_context, mission, tmp_path / "again.mcap")
    player_node = rclpy.create_node("rosbag2_player", context=ros_context)
    player = Player(player_node, commands, rate=4.0)
    executor = SingleThreadedExecutor(context=ros_context)
    for node in (replay, player_node):
        executor.add_node(node)
    try:
        assert play(executor, player, lambda: replay.done, timeout=120.0), "replay did not finish"
        assert replay.exit_code == 0, replay.summary
    finally:
        executor.shutdown()
        replay.destroy_node()
        player_node.destroy_node()
    # every recorded command arrived, unchanged (repr: NaN fields compare equal)
    assert list(map(repr, read_deploy_commands(tmp_path / "again.mcap"))) == list(
        map(repr, read_deploy_commands(commands))
    )


def test_without_metadata_commands_are_not_delivered(ros_context, tmp_path):
    """rosbag2's fallback offer (reliable + volatile) does not match the nodes' transient-local command
    subscription: what a file without offered_qos_profiles delivers."""
    import rclpy
    from marsupial_deploy_msgs.msg import DeployCommand
    from rclpy.executors import SingleThreadedExecutor

    mission = make_mission(tmp_path, carriers=("a",), stages=3, passengers=(1,))
    commands = recorded_commands(ros_context, mission, tmp_path)
    node = rclpy.create_node("listener", context=ros_context)
    got: list[Any] = []
    node.create_subscription(DeployCommand, "/a/deploy_command", got.append, qos_commands(mission["stages"]))
    player = Player(node, commands, metadata=False)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    try:
        # no match ever forms: wait a while for discovery, play everything, give delivery time
        assert not spin_until(executor, player.matched, timeout=3.0)
        spin_until(executor, lambda: (player.step(), player.done)[1], timeout=10.0)
        spin_until(executor, lambda: bool(got), timeout=2.0)
    finally:
        executor.shutdown()
        node.destroy_node()
    assert player.done and got == []


DATA = Path(__file__).resolve().parents[2] / "marsupial_deploy_ros" / "data"
SHIPPED = sorted(p.stem for p in DATA.glob("*.mcap"))


@pytest.mark.parametrize("name", ["written", *SHIPPED])
def test_decision_point_recording_drives_the_planner(ros_context, tmp_path, name):
    """Written and shipped recordings alike: the planner hears every point and decides as `evaluate`."""
    import rclpy
    from marsupial_deploy_msgs.msg import DeployCommand
    from rclpy.executors import SingleThreadedExecutor

    from marsupial_deploy_ros.io.messages import command_from_msg, deploy_command_topic
    from marsupial_deploy_ros.io.share import Resource, find
    from marsupial_deploy_ros.io.specs import load_scenario

    if name == "written":
        mission = make_mission(tmp_path)
        bag, scenario = mission["bag"], mission["scenario"]
    else:
        bag, scenario = find(name, Resource.RECORDING), find(name, Resource.SCENARIO)
    problem = load_scenario(scenario).problem
    carriers, stages = tuple(problem.carriers), int(problem.stages)
    params = {"scenario": str(scenario), "stage_timeout": 20.0, "algorithm": "ssap", "seed": 3}
    planner = DeployPlanner(params, context=ros_context)
    node = rclpy.create_node("rosbag2_player", context=ros_context)
    got: list[Any] = []
    for carrier in carriers:
        node.create_subscription(
            DeployCommand,
            deploy_command_topic(carrier),
            lambda msg: got.append(command_from_msg(msg)),
            qos_commands(stages),
        )
    player = Player(node, bag)
    span = (player.messages[-1][1] - player.messages[0][1]) / 1e9
    player.rate = max(1.0, span / 2.0)  # `ros2 bag play --rate`: the whole file in about 2 s
    executor = SingleThreadedExecutor(context=ros_context)
    for each in (planner, node):
        executor.add_node(each)
    try:
        everything = len(carriers) * stages
        assert play(executor, player, lambda: len({(r.carrier_id, r.stage) for r in got}) == everything, 60.0)
    finally:
        executor.shutdown()
        planner.destroy_node()
        node.destroy_node()
    dep = deployments_of(got, carriers, stages)
    assert (dep == evaluate_deployments(scenario, "ssap", 3, tmp_path)).all()


def test_replay_takes_an_installed_recording_name(tmp_path, monkeypatch):
    from marsupial_deploy_ros.nodes.decision_point_replay import replay_config

    monkeypatch.chdir(tmp_path)
    config = replay_config({"bag": "demo_synthetic.mcap"})
    assert Path(config.bag).name == "demo_synthetic.mcap" and Path(config.bag).is_file()
    assert replay_config({"bag": "missing.mcap"}).bag == "missing.mcap"  # reported when opened


def test_recorded_profile_and_type_hash_are_what_the_nodes_announce(ros_context, tmp_path):
    """What rosbag2 would record from the running nodes (discovered reliability, durability and type
    hash) equals what io.metadata writes for the same topics."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    from marsupial_deploy_ros.io.messages import decision_point_topic, deploy_command_topic
    from marsupial_deploy_ros.io.metadata import offered_qos, type_hash

    mission = make_mission(tmp_path, carriers=("a",), stages=3, passengers=(1,))
    params = {"scenario": str(mission["scenario"]), "stage_timeout": 20.0, "algorithm": "ssap"}
    planner = DeployPlanner(params, context=ros_context)
    replay = replay_node(ros_context, mission, tmp_path / "out.mcap")
    observer = rclpy.create_node("observer", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    for node in (planner, replay, observer):
        executor.add_node(node)
    try:
        for topic in (deploy_command_topic("a"), decision_point_topic("a")):
            assert spin_until(executor, lambda t=topic: bool(observer.get_publishers_info_by_topic(t)), 20.0)
            for info in observer.get_publishers_info_by_topic(topic):
                expected = offered_qos(topic)
                assert ReliabilityPolicy(info.qos_profile.reliability).name.lower() == expected["reliability"]
                assert DurabilityPolicy(info.qos_profile.durability).name.lower() == expected["durability"]
                assert str(info.topic_type_hash) == type_hash(info.topic_type), topic
    finally:
        executor.shutdown()
        for node in (planner, replay, observer):
            node.destroy_node()
