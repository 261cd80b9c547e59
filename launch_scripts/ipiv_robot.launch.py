"""launch_scripts/ipiv_robot.launch.py: the robot contract with the MuJoCo plant, for users with ROS 2.

    ros2 launch launch_scripts/ipiv_robot.launch.py sigma:=0.2 model:=cartpole episodes:=10

What `ipiv run --plant mujoco[:MODEL]` starts, as `ros2 launch` processes: the MuJoCo plant
(launch_scripts/mujoco_plant.py: dm_control's cart-pole or a variant, /joint_states and
/effort_controller/commands, episodes reset through the policy's ~/reset), the noise injector
on /joint_states (its copy on /joint_states/noisy) and the policy on the copy. The launch ends
when the plant's episodes do. `ipiv` must be on PATH (or ipiv:=/path/to/ipiv) and `python` must
have rclpy and mujoco (tests/ros-env's env, or a ROS 2 Jazzy install with `pip install mujoco`).
clock:=real-time runs the plant on the wall clock (then use_sim_time:=false). Each process is
told this process's id (IPIV_DIE_WITH_PARENT) and asks the kernel for SIGTERM when its parent
dies, as ipiv.launch.py's do.
"""

import os

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess, Shutdown
from launch.substitutions import LaunchConfiguration

HERE = os.path.dirname(os.path.abspath(__file__))


def generate_launch_description():
    args = {
        "ipiv": ("ipiv", "the ipiv binary"),
        "python": ("python3", "a Python with rclpy and mujoco, for the plant"),
        "model": ("cartpole", "cartpole (dm_control's), long-heavy, damped, weak-motor, short-weak or an MJCF file"),
        "episodes": ("10", "the plant's episodes (Gymnasium's rule on the model)"),
        "seed_base": ("0", "episode k starts from seed SEED_BASE + k; the injector's draws from SEED_BASE"),
        "sigma": ("0.2", "noise scale (raw state units), from power-on"),
        "noise": ("uniform", "uniform or gaussian"),
        "fault": ("none", "sensor fault KIND[:KEY=VALUE,...] on top of the noise"),
        "mode": ("estimate", "the policy's selection mode"),
        "rail": ("1.8", "the cart's travel either side of its 0, metres (dm_control's rail); 0: no guard"),
        "clock": ("sim", "sim (the plant publishes /clock and steps on answers) or real-time"),
        "use_sim_time": ("true", "the policy follows /clock (false with clock:=real-time)"),
    }
    declared = [DeclareLaunchArgument(k, default_value=v, description=d) for k, (v, d) in args.items()]
    c = {k: LaunchConfiguration(k) for k in args}
    die_with_launch = {"IPIV_DIE_WITH_PARENT": str(os.getpid())}
    return LaunchDescription(
        declared
        + [
            ExecuteProcess(
                cmd=[
                    c["ipiv"], "noise", "--robot", "--readers", "0", "--sigma", c["sigma"],
                    "--noise", c["noise"], "--warmup", "0", "--fault", c["fault"],
                    "--seed-base", c["seed_base"],
                ],
                name="ipiv_noise",
                output="screen",
                additional_env=die_with_launch,
            ),
            ExecuteProcess(
                cmd=[
                    c["ipiv"], "policy", "--robot", "--command-readers", "0",
                    "--joint-states", "/joint_states/noisy", "--mode", c["mode"], "--hold", "10",
                    "--kf-sigma", "auto", "--rail", c["rail"],
                    "--ros-args", "-p", ["use_sim_time:=", c["use_sim_time"]],
                ],
                name="ipiv_policy",
                output="screen",
                additional_env=die_with_launch,
            ),
            ExecuteProcess(
                cmd=[
                    c["python"], os.path.join(HERE, "mujoco_plant.py"), "--model", c["model"],
                    "--clock", c["clock"], "--episodes", c["episodes"],
                    "--seed-base", c["seed_base"], "--start-timeout-s", "120",
                ],
                name="mujoco_plant",
                output="screen",
                additional_env=die_with_launch,
                # the run is the plant's episodes: when they end, so does the launch
                on_exit=Shutdown(reason="the plant's episodes ended"),
            ),
        ]
    )
