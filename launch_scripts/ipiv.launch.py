"""launch_scripts/ipiv.launch.py: the ipiv node set for users with ROS 2 installed.

    ros2 launch launch_scripts/ipiv.launch.py sigma:=0.2 mode:=rolling clock:=lockstep

The nodes are the `ipiv` binary's subcommands (pure Rust, not an ament package), so they are
started as processes; they join the ROS graph as /ipiv/sim, /ipiv/noise and /ipiv/policy and
honour ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE. `ipiv` must be on PATH (or pass
ipiv:=/path/to/ipiv). Ctrl-C stops all three; killed outright (SIGKILL), `ros2 launch` takes them
with it too: each is told this process's id (IPIV_DIE_WITH_PARENT) and asks the kernel for
SIGTERM when its parent dies.
"""

import os

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess
from launch.substitutions import LaunchConfiguration


def generate_launch_description():
    args = {
        "ipiv": ("ipiv", "the ipiv binary"),
        "sigma": ("0.1", "noise scale (raw state units)"),
        "noise": ("uniform", "uniform or gaussian"),
        "mode": ("none", "selection mode: none, rolling, backup, rolling+backup, estimate, filtered, ..."),
        "kf_sigma": ("auto", "what the policy's filter is told: auto (nothing) or a sigma"),
        "fault": ("none", "sensor fault KIND[:KEY=VALUE,...], e.g. bursts:on=50,off=150"),
        "physics": ("", "the plant's physics NAME=VALUE,..., e.g. length=0.65"),
        "clock": ("lockstep", "lockstep or real-time"),
        "period_ms": ("20", "real-time step period"),
    }
    declared = [DeclareLaunchArgument(k, default_value=v, description=d) for k, (v, d) in args.items()]
    c = {k: LaunchConfiguration(k) for k in args}
    # ros2 launch starts its processes itself: they die with it (src/ros/launch/orphans.rs).
    die_with_launch = {"IPIV_DIE_WITH_PARENT": str(os.getpid())}
    return LaunchDescription(
        declared
        + [
            # The policy's state estimator (modes estimate, filtered) is told nothing by default.
            ExecuteProcess(
                cmd=[
                    c["ipiv"], "policy", "--mode", c["mode"],
                    "--kf-sigma", c["kf_sigma"], "--kf-noise", c["noise"],
                ],
                name="ipiv_policy",
                output="screen",
                additional_env=die_with_launch,
            ),
            ExecuteProcess(
                cmd=[c["ipiv"], "noise", "--sigma", c["sigma"], "--noise", c["noise"],
                     "--fault", c["fault"]],
                name="ipiv_noise",
                output="screen",
                additional_env=die_with_launch,
            ),
            ExecuteProcess(
                cmd=[c["ipiv"], "sim", "--clock", c["clock"], "--period-ms", c["period_ms"],
                     "--physics", c["physics"]],
                name="ipiv_sim",
                output="screen",
                additional_env=die_with_launch,
            ),
        ]
    )
