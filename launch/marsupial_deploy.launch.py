"""The deploy planner with a source of decision points: a recording's replay or the carrier simulator.

    ros2 launch marsupial_deploy_ros marsupial_deploy.launch.py
    ros2 launch marsupial_deploy_ros marsupial_deploy.launch.py bag:=subt_alpha_team.mcap \\
        params_file:=/path/to/planner.yaml namespace:=fleet_a
    ros2 launch marsupial_deploy_ros marsupial_deploy.launch.py source:=simulator
    ros2 launch marsupial_deploy_ros marsupial_deploy.launch.py use_sim_time:=true

Both nodes run in `namespace`, so the carriers' relative topics (<carrier_id>/decision_point,
<carrier_id>/deploy_command) connect them. `bag` is a path, or the name of a recording installed
with the package (share/marsupial_deploy_ros/data). With `use_sim_time:=true` the planner runs on
/clock, which the replay publishes in its clock mode (set here); the simulator does not publish
/clock, so with `source:=simulator` a clock source must come from elsewhere.
"""

from launch.actions import DeclareLaunchArgument
from launch.conditions import LaunchConfigurationEquals
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution, PythonExpression
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from launch import LaunchDescription

PACKAGE = "marsupial_deploy_ros"


def generate_launch_description() -> LaunchDescription:
    share = FindPackageShare(PACKAGE)
    namespace = LaunchConfiguration("namespace")
    use_sim_time = LaunchConfiguration("use_sim_time")
    arguments = [
        DeclareLaunchArgument("namespace", default_value="", description="namespace of every node"),
        DeclareLaunchArgument(
            "use_sim_time", default_value="false", choices=["true", "false"], description="planner on /clock"
        ),
        DeclareLaunchArgument(
            "params_file",
            default_value=PathJoinSubstitution([share, "config", "planner.yaml"]),
            description="deploy_planner parameters (ROS 2 params file; a /** section applies to every node)",
        ),
        DeclareLaunchArgument(
            "source",
            default_value="replay",
            choices=["replay", "simulator"],
            description="where the decision points come from",
        ),
        DeclareLaunchArgument(
            "bag",
            default_value="demo_synthetic.mcap",
            description="recording to replay (a path, or the name of an installed recording)",
        ),
        DeclareLaunchArgument(
            "replay_params_file",
            default_value=PathJoinSubstitution([share, "config", "replay.yaml"]),
            description="decision_point_replay parameters",
        ),
        DeclareLaunchArgument(
            "simulator_params_file",
            default_value=PathJoinSubstitution([share, "config", "simulator.yaml"]),
            description="carrier_simulator parameters",
        ),
    ]
    planner = Node(
        package=PACKAGE,
        executable="deploy_planner",
        name="deploy_planner",
        namespace=namespace,
        parameters=[LaunchConfiguration("params_file"), {"use_sim_time": use_sim_time}],
        output="screen",
    )
    replay = Node(
        package=PACKAGE,
        executable="decision_point_replay",
        name="decision_point_replay",
        namespace=namespace,
        parameters=[
            LaunchConfiguration("replay_params_file"),
            {
                "bag": LaunchConfiguration("bag"),
                "mode": PythonExpression(["'clock' if '", use_sim_time, "' == 'true' else 'lockstep'"]),
            },
        ],
        condition=LaunchConfigurationEquals("source", "replay"),
        output="screen",
    )
    simulator = Node(
        package=PACKAGE,
        executable="carrier_simulator",
        name="carrier_simulator",
        namespace=namespace,
        parameters=[LaunchConfiguration("simulator_params_file")],
        condition=LaunchConfigurationEquals("source", "simulator"),
        output="screen",
    )
    return LaunchDescription([*arguments, planner, replay, simulator])
