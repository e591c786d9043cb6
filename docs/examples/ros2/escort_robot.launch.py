"""ROS 2 (Jazzy) launch file: escort-robot beside the robot's stack. An example, not
verified on a ROS 2 machine here (see docs/ros2.md).

    ros2 launch escort_robot.launch.py venue:=airport robot:=diffbot

escort-robot is not a ROS package: it runs as a plain process that speaks the graph
itself (zenoh as rmw_zenoh does, or DDS), so this only starts it with the right specs.
Start it after the base and camera drivers and the Nav2 collision monitor it feeds.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess
from launch.substitutions import LaunchConfiguration


def generate_launch_description() -> LaunchDescription:
    transport = LaunchConfiguration("transport")
    link = ["transport=", transport, "&domain=", LaunchConfiguration("domain")]
    return LaunchDescription(
        [
            DeclareLaunchArgument("venue", default_value="airport"),
            DeclareLaunchArgument("robot", default_value="diffbot"),
            DeclareLaunchArgument("transport", default_value="zenoh"),  # or dds
            DeclareLaunchArgument("domain", default_value="0"),
            DeclareLaunchArgument("cmd_vel", default_value="cmd_vel_smoothed"),
            DeclareLaunchArgument(
                "escort_robot", default_value="/opt/escort-robot/.venv/bin/escort-robot"
            ),
            ExecuteProcess(
                cmd=[
                    LaunchConfiguration("escort_robot"),
                    "run",
                    "--venue",
                    LaunchConfiguration("venue"),
                    "--robot",
                    LaunchConfiguration("robot"),
                    "--camera",
                    ["ros2:///rear_camera/image_raw/compressed?", *link],
                    "--base",
                    ["ros2://", LaunchConfiguration("cmd_vel"), "?odom=odom&", *link],
                    "--ros2",
                    ["ros2://?", *link],
                    "--operator",
                ],
                output="screen",
                # SIGINT brakes to zero before the process exits (docs/ros2.md).
                sigterm_timeout="10",
            ),
        ]
    )
