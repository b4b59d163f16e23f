"""The simulator, the four controller nodes and the state publisher for `ros2 launch` on a full ROS 2 Jazzy install.

    ros2 launch quad_stability quad_stability.launch.py [params_file:=FILE] [gait:=walk|trot|stand]
                                                        [namespace:=NS] [use_sim_time:=true|false]

Each node in a process of its own, as `quad-stability-launch` starts them (without its
monitor, --cmd schedule and summary: drive the robot with /cmd_vel). All start at once:
until the first command comes (for up to the simulator's startup_timeout_s, 10 s of wall
time) the simulator offers tick 0 again, so the order does not matter.
namespace:=NS puts every node in /NS; as every topic name is relative, they all move,
and /clock (absolute: rclpy's time source reads it) is remapped to /NS/clock, so that
several robots, each with its own simulator, share a domain. ROS launch is not
installable in the pip-only venv: there, quad-stability-launch does the same.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

PACKAGE = "quad_stability"
# node name = executable; all on sim time (state_publisher: tf and robot_description)
CONTROLLER_NODES = ("gait_scheduler", "state_estimator", "com_planner", "grf_controller", "state_publisher")
SIMULATOR = "pybullet_sim"  # the clock: it runs on wall time


def nodes(context):
    ns = LaunchConfiguration("namespace").perform(context).strip("/")
    params_file = LaunchConfiguration("params_file").perform(context)
    gait = LaunchConfiguration("gait").perform(context)
    use_sim_time = LaunchConfiguration("use_sim_time").perform(context).lower() in ("true", "1")
    remappings = [("/clock", f"/{ns}/clock")] if ns else []

    def node(name, overrides):
        return Node(package=PACKAGE, executable=name, name=name, namespace=ns, output="screen",
                    parameters=[params_file, overrides], remappings=remappings)

    actions = []
    for name in CONTROLLER_NODES:
        overrides = {"use_sim_time": use_sim_time}
        if name == "gait_scheduler" and gait:
            overrides["gait"] = gait
        actions.append(node(name, overrides))
    actions.append(node(SIMULATOR, {"use_sim_time": False}))
    return actions


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("params_file", default_value=PathJoinSubstitution(
            [FindPackageShare(PACKAGE), "config", "tuned.yaml"]), description="ROS params file of every node"),
        DeclareLaunchArgument("gait", default_value="", choices=["", "walk", "trot", "stand"],
                              description="initial gait (empty: the params file's)"),
        DeclareLaunchArgument("namespace", default_value="", description="every node in this namespace (empty: the root)"),
        DeclareLaunchArgument("use_sim_time", default_value="true", choices=["true", "false"],
                              description="the controller nodes on the simulator's clock"),
        OpaqueFunction(function=nodes),
    ])
