#!/usr/bin/env python3
"""tests/launch_standin.py: runs a launch file's processes as `ros2 launch` would, where ROS 2's
`launch` package is not installed (it is not on PyPI): a stand-in for the few parts of
`launch` our launch files use (LaunchDescription, DeclareLaunchArgument, ExecuteProcess with
cmd, additional_env and on_exit=Shutdown, LaunchConfiguration, and lists of text and
substitutions joined into one argument). It checks the file's command lines, not `ros2 launch`.

    python tests/launch_standin.py FILE [NAME:=VALUE ...]

Starts every process; ends when one with on_exit=Shutdown exits (or any exits, if none has),
stops the others (SIGINT, then SIGKILL after 10 s) and exits with that process's status.
"""
import importlib.util
import os
import signal
import subprocess
import sys
import time
import types


class LaunchConfiguration:
    def __init__(self, name):
        self.name = name


class DeclareLaunchArgument:
    def __init__(self, name, default_value="", description=""):
        self.name, self.default_value = name, default_value


class Shutdown:
    def __init__(self, reason=""):
        self.reason = reason


class ExecuteProcess:
    def __init__(self, cmd, name=None, output=None, additional_env=None, on_exit=None, **_):
        self.cmd, self.name, self.env, self.on_exit = cmd, name, additional_env or {}, on_exit


class LaunchDescription:
    def __init__(self, entities):
        self.entities = entities


def install():
    launch = types.ModuleType("launch")
    launch.LaunchDescription = LaunchDescription
    actions = types.ModuleType("launch.actions")
    actions.DeclareLaunchArgument, actions.ExecuteProcess, actions.Shutdown = DeclareLaunchArgument, ExecuteProcess, Shutdown
    subs = types.ModuleType("launch.substitutions")
    subs.LaunchConfiguration = LaunchConfiguration
    launch.actions, launch.substitutions = actions, subs
    sys.modules.update({"launch": launch, "launch.actions": actions, "launch.substitutions": subs})


def resolve(part, values):
    if isinstance(part, LaunchConfiguration):
        if part.name not in values:
            sys.exit(f"launch_standin: {part.name} is not a declared launch argument")
        return values[part.name]
    if isinstance(part, (list, tuple)):
        return "".join(resolve(p, values) for p in part)
    return str(part)


def main():
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    install()
    spec = importlib.util.spec_from_file_location("launch_file", sys.argv[1])
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    values = {e.name: e.default_value for e in description.entities if isinstance(e, DeclareLaunchArgument)}
    for arg in sys.argv[2:]:
        name, _, value = arg.partition(":=")
        if name not in values:
            sys.exit(f"launch_standin: {name} is not an argument of {sys.argv[1]} (it takes {', '.join(values)})")
        values[name] = value
    procs = []
    for e in description.entities:
        if isinstance(e, ExecuteProcess):
            cmd = [resolve(p, values) for p in e.cmd]
            print(f"launch_standin: {e.name}: {' '.join(cmd)}", file=sys.stderr, flush=True)
            procs.append((e, subprocess.Popen(cmd, env=dict(os.environ, **e.env))))
    ending = [(e, p) for e, p in procs if isinstance(e.on_exit, Shutdown)] or procs
    code = None
    while code is None:
        for e, p in procs:
            if p.poll() is not None and ((e, p) in ending or p.returncode != 0):
                print(f"launch_standin: {e.name} exited with {p.returncode}", file=sys.stderr, flush=True)
                code = p.returncode
                break
        time.sleep(0.1)
    for e, p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    deadline = time.monotonic() + 10
    for e, p in procs:
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
    sys.exit(code)


if __name__ == "__main__":
    main()
