#!/usr/bin/env python3
"""launch_scripts/mujoco_plant.py: a MuJoCo cart-pole plant node speaking ros2_control's topics.

Loads an MJCF model (default: dm_control's cart-pole, launch_scripts/models/dm_control/, Apache-2.0;
variants beside it), steps its physics at 1 kHz, publishes sensor_msgs/JointState on /joint_states
as joint_state_broadcaster does (name, position, velocity, effort of every joint) at the controller's
50 Hz, and applies the efforts of a JointGroupEffortController's std_msgs/Float64MultiArray commands
(/effort_controller/commands, one per joint the controller owns, here the slider) through the
model's motor, clipped to its control range, holding the last effort when none comes.

Clocks:
  --clock sim        sim time: publishes /clock (rosgraph_msgs/Clock) and stamps readings with it; a
                     control period is stepped once the effort answering its reading has come (the
                     reading is sent again every 50 ms meanwhile), so a run is as fast as the loop
                     answers and deterministic for evaluation.
  --clock real-time  wall time: the physics follows the wall clock in 1-ms steps, whatever the
                     controller does; a period whose effort has not come before the next reading is
                     a deadline miss, and each reading's latency to the first effort after it is
                     recorded.

Episodes (evaluation): each starts from Gymnasium's CartPole-v1 start (every state component uniform
in [-0.05, 0.05], from seed SEED_BASE + k) and ends, as CartPole-v1's do, when |theta| > 12 degrees,
the cart reaches the rail's end (within 1 cm of the slider's range) or after 500 steps; before each, the policy's
~/reset (std_srvs/Trigger) is called. --oracle SIGMA acts instead of the policy: an LQR on the
model's own linearisation with a Kalman filter told SIGMA, reading the noise injector's copy. --continuous instead runs one episode for --duration-s with
no ending but a fall, pushing the cart every --push-every-s by --push-dv m/s (alternating sides); --set-sigma T:S,...
sets the noise injector's sigma at sim times as `ros2 param set /ipiv/noise sigma S` does.

--summary FILE writes a JSON summary (returns, steps, deadline misses, latencies, falls, the
ground truth of every step when --truth FILE is given). Needs rclpy, std_msgs, sensor_msgs,
rosgraph_msgs, std_srvs and mujoco (tests/ros-env installs them from PyPI).
"""
import argparse
import json
import math
import os
import pathlib
import sys
import threading
import time

import mujoco
import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, DurabilityPolicy, HistoryPolicy
from builtin_interfaces.msg import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

HERE = pathlib.Path(__file__).resolve().parent
MODELS = HERE / "models"
MODEL_NAMES = {
    "cartpole": MODELS / "dm_control" / "cartpole.xml",
    "long-heavy": MODELS / "cartpole_long_heavy.xml",
    "damped": MODELS / "cartpole_damped.xml",
    "weak-motor": MODELS / "cartpole_weak_motor.xml",
    "short-weak": MODELS / "cartpole_short_weak.xml",
}
PERIOD_S = 0.02
PHYSICS_DT = 0.001
THETA_LIMIT = 12 * 2 * math.pi / 360  # CartPole-v1's
MAX_STEPS = 500


def model_path(spec):
    if spec in MODEL_NAMES:
        return MODEL_NAMES[spec]
    p = pathlib.Path(spec)
    if not p.is_file():
        sys.exit(f"mujoco_plant: model {spec!r}: no such file, nor one of {sorted(MODEL_NAMES)}")
    return p


def stamp(t_s):
    ns = int(round(t_s * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class Plant:
    """The physics: the model at 1 kHz, its cart joint, pole joint and motor."""

    def __init__(self, path, cart, pole):
        self.model = mujoco.MjModel.from_xml_path(str(path))
        self.model.opt.timestep = PHYSICS_DT
        self.data = mujoco.MjData(self.model)
        self.names = [self.model.joint(i).name for i in range(self.model.njnt)]
        for j in (cart, pole):
            if j not in self.names:
                sys.exit(f"mujoco_plant: the model {path} has no joint {j!r} (it has {self.names})")
        self.cart = self.model.joint(cart)
        self.pole = self.model.joint(pole)
        motors = [a for a in range(self.model.nu) if self.model.actuator_trnid[a][0] == self.cart.id]
        if not motors:
            sys.exit(f"mujoco_plant: the model {path} has no actuator on joint {cart!r}")
        self.motor = motors[0]
        self.gear = float(self.model.actuator_gear[self.motor][0])
        self.ctrl_range = tuple(self.model.actuator_ctrlrange[self.motor])
        # CartPole-v1 ends an episode when the cart leaves its track (|x| > 2.4); on the model
        # the cart cannot leave the rail, so reaching its end stop (within 1 cm) ends it
        rng = self.model.jnt_range[self.cart.id]
        self.rail = float(rng[1]) - 0.01 if self.model.jnt_limited[self.cart.id] else 2.4
        self.effort = 0.0

    def reset(self, rng):
        mujoco.mj_resetData(self.model, self.data)
        x, x_dot, th, th_dot = rng.uniform(-0.05, 0.05, size=4)
        self.data.qpos[self.cart.qposadr[0]] = x
        self.data.qvel[self.cart.dofadr[0]] = x_dot
        self.data.qpos[self.pole.qposadr[0]] = th
        self.data.qvel[self.pole.dofadr[0]] = th_dot
        mujoco.mj_forward(self.model, self.data)
        self.effort = 0.0

    def state(self):
        d = self.data
        return [
            float(d.qpos[self.cart.qposadr[0]]),
            float(d.qvel[self.cart.dofadr[0]]),
            float(d.qpos[self.pole.qposadr[0]]),
            float(d.qvel[self.pole.dofadr[0]]),
        ]

    def push(self, dv):
        self.data.qvel[self.cart.dofadr[0]] += dv

    def apply(self, effort):
        self.effort = effort
        lo, hi = self.ctrl_range
        self.data.ctrl[self.motor] = min(max(effort / self.gear, lo), hi)

    def step(self, n):
        for _ in range(n):
            mujoco.mj_step(self.model, self.data)

    def fallen(self):
        x, _, th, _ = self.state()
        return abs(th) > THETA_LIMIT or abs(x) > self.rail

    def joint_state(self, t_s):
        d = self.data
        m = JointState()
        m.header.stamp = stamp(t_s)
        m.name = list(self.names)
        m.position = [float(d.qpos[self.model.joint(i).qposadr[0]]) for i in range(self.model.njnt)]
        m.velocity = [float(d.qvel[self.model.joint(i).dofadr[0]]) for i in range(self.model.njnt)]
        m.effort = [self.effort if i == self.cart.id else 0.0 for i in range(self.model.njnt)]
        return m


class Oracle:
    """The oracle beside the policy: an LQR designed on this MuJoCo model's own linearisation at
    upright (central finite differences of one 20-ms period of its physics: mjd_transitionFD does
    not take dm_control's RK4 integrator), the state cost and force cost of the project's shipped
    LQR (diag(1, 1, 10, 1), 0.1), bang-bang at +-FORCE like the policy's actions, on a linear Kalman
    filter told the noise (uniform: variance sigma^2/3 per component) and the episodes' start."""

    STATE_COST = np.diag([1.0, 1.0, 10.0, 1.0])
    START = np.eye(4) * (0.05**2 / 3.0)
    FORCE_COST = 0.1

    def __init__(self, path, cart, pole, sigma, force=10.0):
        p = Plant(path, cart, pole)
        self.force = force
        substeps = int(round(PERIOD_S / PHYSICS_DT))

        def period(s, effort):
            mujoco.mj_resetData(p.model, p.data)
            d = p.data
            d.qpos[p.cart.qposadr[0]], d.qvel[p.cart.dofadr[0]] = s[0], s[1]
            d.qpos[p.pole.qposadr[0]], d.qvel[p.pole.dofadr[0]] = s[2], s[3]
            p.apply(effort)
            p.step(substeps)
            return np.array(p.state())

        h = 1e-5
        self.A = np.column_stack([(period(h * e, 0.0) - period(-h * e, 0.0)) / (2 * h) for e in np.eye(4)])
        self.B = ((period(np.zeros(4), h) - period(np.zeros(4), -h)) / (2 * h)).reshape(4, 1)
        self.lo, self.hi = p.ctrl_range[0] * p.gear, p.ctrl_range[1] * p.gear
        self.K = dlqr(self.A, self.B, self.STATE_COST, self.FORCE_COST)
        self.told(sigma)
        self.Q = np.eye(4) * 1e-6
        self.reset()

    def told(self, sigma):
        """The noise's sigma (uniform: variance sigma^2 / 3), from now on."""
        self.R = np.eye(4) * (max(sigma, 1e-6) ** 2 / 3.0)

    def reset(self):
        self.x = None
        self.P = None
        self.u = 0.0

    def act(self, z):
        z = np.array(z)
        if self.x is None:
            # the episode's start is known as the policy knows it: CartPole-v1's (+-0.05
            # uniform around rest), fused with the first reading
            x0, P0 = np.zeros(4), self.START
            G = P0 @ np.linalg.inv(P0 + self.R)
            self.x, self.P = x0 + G @ (z - x0), (np.eye(4) - G) @ P0
        else:
            x = self.A @ self.x + (self.B * self.u).ravel()
            P = self.A @ self.P @ self.A.T + self.Q
            G = P @ np.linalg.inv(P + self.R)
            self.x, self.P = x + G @ (z - x), (np.eye(4) - G) @ P
        u = -(self.K @ self.x).item()
        effort = self.force if u > 0 else -self.force
        self.u = min(max(effort, self.lo), self.hi)  # what the motor gives
        return effort


def dlqr(A, B, Q, r):
    """The discrete LQR gain by the structured doubling algorithm (as the project's own LQR)."""
    ak, g, h = A.copy(), (B @ B.T) / r, Q.copy()
    for _ in range(100):
        w = np.linalg.inv(np.eye(4) + g @ h)
        na, ng, nh = ak @ w @ ak, g + ak @ w @ g @ ak.T, h + ak.T @ h @ w @ ak
        done = np.abs(nh - h).max() <= 1e-12 * np.abs(nh).max()
        ak, g, h = na, ng, nh
        if done:
            break
    return (B.T @ h @ A) / (r + (B.T @ h @ B).item())


class PlantNode(Node):
    def __init__(self, a, plant):
        super().__init__("mujoco_plant", namespace="/ipiv")
        self.a, self.plant = a, plant
        reliable = QoSProfile(
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.VOLATILE,
            history=HistoryPolicy.KEEP_LAST,
            depth=10,
        )
        self.states = self.create_publisher(JointState, a.joint_states, reliable)
        self.clock = self.create_publisher(Clock, "/clock", reliable) if a.clock == "sim" else None
        self.create_subscription(Float64MultiArray, a.commands, self.on_command, reliable)
        self.reset_client = self.create_client(Trigger, a.policy_reset) if a.policy_reset and a.oracle is None else None
        self.oracle = None
        if a.oracle is not None:
            self.oracle = Oracle(model_path(a.model), a.cart_joint, a.pole_joint, a.oracle)
            self.oracle_stamp = None
            self.create_subscription(JointState, a.oracle_readings, self.on_oracle_reading, reliable)
        self.sigma_client = None
        if a.set_sigma:
            from rcl_interfaces.srv import SetParameters

            self.sigma_client = self.create_client(SetParameters, "/ipiv/noise/set_parameters")
        self.sigma_changes = []  # (step, sigma, accepted)
        self.push_steps = []
        self.decisions = {}  # reading stamp (ns) -> (flagged, plant_flagged, estimate, sensor_flagged, sensor_degraded)
        self.truth = {}  # reading stamp (ns) -> (episode, step, true state)
        if a.diagnostics:
            from ipiv_msgs.msg import Diagnostics  # built by tests/ros-env from msg/

            self.create_subscription(Diagnostics, "/ipiv/diagnostics", self.on_diagnostics, reliable)
        self.lock = threading.Lock()
        self.answered = threading.Event()
        self.efforts = 0
        self.bad_commands = 0
        self.sent_at = None  # wall time the newest reading was published
        self.latencies_us = []

    def on_command(self, msg):
        n = len(self.a.controller_joints)
        if len(msg.data) != n or not all(math.isfinite(v) for v in msg.data):
            with self.lock:
                self.bad_commands += 1
            return
        self.take_effort(float(msg.data[self.a.controller_joints.index(self.a.cart_joint)]))

    def take_effort(self, effort):
        """An effort came: held from now on; the first after a reading answers it (an effort
        carries no reading's id: one that answers a reading sent again may come after the next
        reading, and is taken for its answer)."""
        with self.lock:
            arrived = time.monotonic()
            self.plant_effort = effort
            self.efforts += 1
            if self.sent_at is not None:
                self.latencies_us.append((arrived - self.sent_at) * 1e6)
                self.sent_at = None
                self.answered.set()

    def set_sigma(self, step, sigma):
        """What `ros2 param set /ipiv/noise sigma S` does: the injector's set_parameters."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        ok = False
        if self.sigma_client.wait_for_service(timeout_sec=5):
            req = SetParameters.Request()
            req.parameters = [Parameter("sigma", value=float(sigma)).to_parameter_msg()]
            fut = self.sigma_client.call_async(req)
            deadline = time.monotonic() + 5
            while not fut.done() and time.monotonic() < deadline:
                time.sleep(0.001)
            ok = fut.done() and fut.result().results[0].successful
        self.sigma_changes.append({"step": step, "sigma": sigma, "accepted": ok})
        if ok and self.oracle is not None:
            self.oracle.told(sigma)  # the oracle is told every change

    def on_oracle_reading(self, msg):
        """The oracle acts on the noise injector's copy of a reading, once per stamp."""
        st = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        if st != self.oracle_stamp:
            try:
                i, j = msg.name.index(self.a.cart_joint), msg.name.index(self.a.pole_joint)
                z = [msg.position[i], msg.velocity[i], msg.position[j], msg.velocity[j]]
            except (ValueError, IndexError):
                with self.lock:
                    self.bad_commands += 1  # a reading the oracle cannot read: no answer
                return
            self.oracle_effort = self.oracle.act(z)
            self.oracle_stamp = st
        self.take_effort(self.oracle_effort)

    def on_diagnostics(self, msg):
        ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        with self.lock:
            self.decisions[ns] = (bool(msg.flagged), bool(msg.plant_flagged), list(msg.estimate),
                                  bool(msg.sensor_flagged), bool(msg.sensor_degraded))

    def record_truth(self, t_s, episode, step):
        st = stamp(t_s)
        self.truth[st.sec * 1_000_000_000 + st.nanosec] = (episode, step, self.plant.state())

    def flag_summary(self):
        """The decisions' flags and the estimate's error against the true state of each reading."""
        with self.lock:
            decisions = dict(self.decisions)
        matched = [(self.truth[ns], d) for ns, d in decisions.items() if ns in self.truth]
        if not matched:
            return None
        n = len(matched)
        err_by_step = {}
        for (ep, step, true), (_, _, est, *_) in matched:
            if len(est) == 4:
                err_by_step.setdefault(step, []).append(abs(est[2] - true[2]))
        mean_err = {k: sum(v) / len(v) for k, v in err_by_step.items()}
        steady = [e for k, v in err_by_step.items() if k >= 100 for e in v]
        out = {
            "decisions": n,
            "readings": len(self.truth),
            "flagged_fraction": sum(d[0] for _, d in matched) / n,
            "plant_flagged_fraction": sum(d[1] for _, d in matched) / n,
            # the sensor monitor's flag and verdict (against the sensor's own normal)
            "sensor_flagged_fraction": sum(d[3] for _, d in matched) / n,
            "sensor_degraded_fraction": sum(d[4] for _, d in matched) / n,
        }
        if steady:
            level = sum(steady) / len(steady)
            out["theta_error_steady_rad"] = level
            # the first decision after a reset from which the mean error stays within 2x steady
            early = [mean_err.get(k) for k in range(0, 100)]
            within = [e is not None and e <= 2 * level for e in early]
            k = next((i for i in range(len(within)) if all(within[i:])), None)
            out["reacquire_decisions"] = k
            out["theta_error_first_decisions_rad"] = [round(e, 5) for e in early[:10] if e is not None]
        if self.push_steps:
            out["push_recovery"] = self.push_recovery(matched)
        return out

    def push_recovery(self, matched):
        """Per push: the estimate's theta error over the 25 decisions before it, and the decisions
        after it until a 5-decision mean of the error is back under that level."""
        err = {}
        for (ep, step, true), (_, _, est, *_) in matched:
            if len(est) == 4:
                err[step] = abs(est[2] - true[2])
        out = []
        for p in self.push_steps:
            before = [err[k] for k in range(p - 25, p) if k in err]
            if not before:
                continue
            level = sum(before) / len(before)
            back = None
            for k in range(p, p + 500):
                window = [err[j] for j in range(k, k + 5) if j in err]
                if len(window) == 5 and sum(window) / 5 <= level:
                    back = k - p
                    break
            peak = max((err[k] for k in range(p, p + 50) if k in err), default=None)
            out.append({"step": p, "pre_level_rad": level, "peak_rad": peak, "back_after": back})
        return out

    def publish(self, t_s):
        if self.clock is not None:
            self.clock.publish(Clock(clock=stamp(t_s)))
        with self.lock:
            self.sent_at = time.monotonic()
            self.answered.clear()
        self.states.publish(self.plant.joint_state(t_s))

    def latest_effort(self):
        with self.lock:
            return getattr(self, "plant_effort", 0.0)

    def reset_policy(self):
        if self.oracle is not None:
            self.oracle.reset()
            return True
        if self.reset_client is None:
            return True
        if not self.reset_client.wait_for_service(timeout_sec=self.a.answer_timeout_s):
            return False
        fut = self.reset_client.call_async(Trigger.Request())
        deadline = time.monotonic() + self.a.answer_timeout_s
        while not fut.done() and time.monotonic() < deadline:
            time.sleep(0.001)
        return fut.done()


def wait_for_loop(node, a):
    """Until the controller's commands have a writer and the readings a reader."""
    deadline = time.monotonic() + a.start_timeout_s
    while time.monotonic() < deadline:
        controller = a.oracle_readings if a.oracle is not None else a.commands
        if node.count_publishers(controller) > 0 and node.count_subscribers(a.joint_states) >= a.joint_states_readers:
            return True
        time.sleep(0.05)
    return False


def run_sim(node, plant, a, summary, truth):
    """Sim time: a period is stepped once its reading is answered."""
    t = 0.0
    substeps = int(round(PERIOD_S / PHYSICS_DT))
    episodes = 1 if a.continuous else a.episodes
    for k in range(episodes):
        rng = np.random.default_rng(a.seed_base + k)
        plant.reset(rng)
        if not node.reset_policy():
            summary["errors"].append(f"episode {k}: the policy's reset {a.policy_reset} did not answer")
        steps, pushes, fell = 0, 0, False
        max_steps = int(round(a.duration_s / PERIOD_S)) if a.continuous else MAX_STEPS
        while steps < max_steps:
            if a.continuous and a.push_every_s > 0 and steps > 0 and steps % int(round(a.push_every_s / PERIOD_S)) == 0:
                plant.push(a.push_dv if pushes % 2 == 0 else -a.push_dv)
                node.push_steps.append(steps)
                pushes += 1
            for at_s, sigma in a.set_sigma:
                if steps == int(round(at_s / PERIOD_S)):
                    node.set_sigma(steps, sigma)
            node.record_truth(t, k, steps)
            node.publish(t)
            if truth is not None:
                truth.append([k, steps, t] + plant.state())
            waited = 0.0
            while not node.answered.wait(0.05):
                waited += 0.05
                if waited >= a.answer_timeout_s:
                    summary["no_answer"] += 1
                    break
                node.states.publish(plant.joint_state(t))  # the same reading again
            plant.apply(node.latest_effort())
            plant.step(substeps)
            summary["max_abs_x_m"] = max(summary["max_abs_x_m"], abs(plant.state()[0]))
            t += PERIOD_S
            steps += 1
            if plant.fallen():
                fell = True
                break
        summary["returns"].append(steps)
        summary["falls"] += int(fell)
        summary["pushes"] += pushes
        summary["steps"] += steps
    node.publish(t)  # the last state, so its observers see where it ended


def run_real_time(node, plant, a, summary, truth):
    """Wall time: the physics follows the clock at 1 kHz; readings every period."""
    substeps = int(round(PERIOD_S / PHYSICS_DT))
    episodes = 1 if a.continuous else a.episodes
    late_ms = 0
    for k in range(episodes):
        rng = np.random.default_rng(a.seed_base + k)
        plant.reset(rng)
        if not node.reset_policy():
            summary["errors"].append(f"episode {k}: the policy's reset {a.policy_reset} did not answer")
        max_steps = int(round(a.duration_s / PERIOD_S)) if a.continuous else MAX_STEPS
        start = time.monotonic()
        wall0 = time.time()
        steps, pushes, fell, tick = 0, 0, False, 0
        node.record_truth(wall0, k, 0)
        node.publish(wall0)
        while steps < max_steps:
            tick += 1
            deadline = start + tick * PHYSICS_DT
            now = time.monotonic()
            if now < deadline:
                time.sleep(deadline - now)
            elif now - deadline > PHYSICS_DT:
                late_ms += 1
            plant.apply(node.latest_effort())
            plant.step(1)
            summary["max_abs_x_m"] = max(summary["max_abs_x_m"], abs(plant.state()[0]))
            if tick % substeps == 0:
                steps += 1
                if not node.answered.is_set():
                    summary["deadline_misses"] += 1
                    summary.setdefault("missed_at", []).append([k, steps])
                if plant.fallen():
                    fell = True
                    break
                if a.continuous and a.push_every_s > 0 and steps % int(round(a.push_every_s / PERIOD_S)) == 0:
                    plant.push(a.push_dv if pushes % 2 == 0 else -a.push_dv)
                    node.push_steps.append(steps)
                    pushes += 1
                for at_s, sigma in a.set_sigma:
                    if steps == int(round(at_s / PERIOD_S)):
                        # a service call may take a while: never in the physics' way
                        threading.Thread(target=node.set_sigma, args=(steps, sigma), daemon=True).start()
                t = wall0 + tick * PHYSICS_DT
                node.record_truth(t, k, steps)
                if truth is not None:
                    truth.append([k, steps, t] + plant.state())
                node.publish(t)
        summary["returns"].append(steps)
        summary["falls"] += int(fell)
        summary["pushes"] += pushes
        summary["steps"] += steps
    summary["physics_steps_late"] = late_ms


def follow_launcher():
    """Dies (SIGTERM) with the launcher that named itself in IPIV_DIE_WITH_PARENT, as every
    process an ipiv launcher starts does (src/ros/launch/orphans.rs): prctl(PR_SET_PDEATHSIG),
    and no start at all when that launcher is gone already."""
    value = os.environ.pop("IPIV_DIE_WITH_PARENT", None)
    if value is None:
        return
    import ctypes
    import signal

    libc = ctypes.CDLL(None, use_errno=True)
    PR_SET_PDEATHSIG = 1
    if libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) != 0:
        raise SystemExit(f"asking to die with its launcher (prctl): {os.strerror(ctypes.get_errno())}")
    if os.getppid() != int(value):
        raise SystemExit(f"its launcher (process {value}) is gone already: not starting on its own")


def main():
    follow_launcher()
    p = argparse.ArgumentParser(description=__doc__.split("\n")[1])
    p.add_argument("--model", default="cartpole", help=f"an MJCF file or one of {sorted(MODEL_NAMES)}")
    p.add_argument("--clock", choices=["sim", "real-time"], default="sim")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed-base", type=int, default=0)
    p.add_argument("--continuous", action="store_true")
    p.add_argument("--duration-s", type=float, default=600.0)
    p.add_argument("--push-every-s", type=float, default=0.0)
    p.add_argument("--push-dv", type=float, default=0.5)
    p.add_argument("--set-sigma", default=[], metavar="T:S,...",
                   type=lambda v: [tuple(map(float, x.split(":"))) for x in v.split(",") if x],
                   help="set the noise injector's sigma to S at sim time T s, as `ros2 param set` does")
    p.add_argument("--joint-states", default="/joint_states")
    p.add_argument("--joint-states-readers", type=int, default=1,
                   help="readers of the joint states to wait for before the first reading (a recorder too: 2)")
    p.add_argument("--commands", default="/effort_controller/commands")
    p.add_argument("--controller-joints", default="slider", type=lambda s: s.split(","))
    p.add_argument("--cart-joint", default="slider")
    p.add_argument("--pole-joint", default="hinge_1")
    p.add_argument("--policy-reset", default="/ipiv/policy/reset", help="'' for none")
    p.add_argument("--answer-timeout-s", type=float, default=5.0)
    p.add_argument("--start-timeout-s", type=float, default=60.0)
    p.add_argument("--oracle", type=float, metavar="SIGMA", help="act with the oracle told SIGMA instead of taking commands")
    p.add_argument("--oracle-readings", default="/joint_states/noisy", help="what the oracle reads")
    p.add_argument("--diagnostics", action="store_true", help="score /ipiv/diagnostics against the truth (needs ipiv_msgs)")
    p.add_argument("--summary")
    p.add_argument("--truth", help="a JSON file for every reading's true state")
    a = p.parse_args()
    if a.cart_joint not in a.controller_joints:
        sys.exit(f"mujoco_plant: --controller-joints {a.controller_joints} lacks the cart's {a.cart_joint!r}")
    plant = Plant(model_path(a.model), a.cart_joint, a.pole_joint)
    rclpy.init()
    node = PlantNode(a, plant)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    spinner = threading.Thread(target=ex.spin, daemon=True)
    spinner.start()
    summary = {
        "model": str(model_path(a.model)),
        "clock": a.clock,
        "returns": [],
        "steps": 0,
        "falls": 0,
        "pushes": 0,
        "max_abs_x_m": 0.0,
        "no_answer": 0,
        "deadline_misses": 0,
        "errors": [],
    }
    truth = [] if a.truth else None
    code = 0
    try:
        if not wait_for_loop(node, a):
            summary["errors"].append(f"no controller on {a.commands} and {a.joint_states} within {a.start_timeout_s} s")
            code = 1
        elif a.clock == "sim":
            run_sim(node, plant, a, summary, truth)
        else:
            run_real_time(node, plant, a, summary, truth)
    except KeyboardInterrupt:
        code = 130
    lat = sorted(node.latencies_us)
    if lat:
        summary["latency_us"] = {
            "n": len(lat),
            "p50": lat[len(lat) // 2],
            "p99": lat[min(len(lat) - 1, int(len(lat) * 0.99))],
            "max": lat[-1],
        }
    if a.diagnostics:
        summary["flags"] = node.flag_summary()
    summary["sigma_changes"] = node.sigma_changes
    summary["efforts"] = node.efforts
    summary["bad_commands"] = node.bad_commands
    r = summary["returns"]
    if r:
        summary["mean_return"] = sum(r) / len(r)
    if a.summary:
        pathlib.Path(a.summary).write_text(json.dumps(summary, indent=1))
    if truth is not None:
        pathlib.Path(a.truth).write_text(json.dumps(truth))
    print(json.dumps({k: v for k, v in summary.items() if k != "returns"}), file=sys.stderr)
    time.sleep(0.2)
    ex.shutdown(timeout_sec=2)
    spinner.join(timeout=2)
    node.destroy_node()
    rclpy.try_shutdown()
    sys.exit(code)


if __name__ == "__main__":
    main()
