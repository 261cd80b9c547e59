"""tests/ros_peer.py: a real ROS 2 Jazzy peer (rclpy on Fast DDS, or Cyclone DDS) for the interop
tests in tests/ros_interop.rs; run with target/rosenv/env.sh sourced (tests/ros-env).

  ros_peer.py echo OUT          rclpy: subscribe to our four topics, write every message
  ros_peer.py cyclone OUT       Cyclone DDS (no ROS layer): the same, with IDL types of our own
  ros_peer.py drive OUT N BAD   rclpy: close the loop with our simulator for N episodes, sending
                                malformed commands at step BAD of episode 0 first
  ros_peer.py params OUT        rclpy: watch state and observation, set the noise injector's
                                sigma through its parameter services, record what changed
  ros_peer.py sigma-step OUT A B  rclpy: watch state, observation and diagnostics; set the noise
                                injector's sigma to 0.4 when episode 0 reaches step A and back to
                                0 at step B (`ros2 param set /ipiv/noise sigma …`), until it ends
  ros_peer.py graph OUT         rclpy: wait for our three nodes, write the graph as rclpy sees it
  ros_peer.py cli-pub OUT       rclpy: publish states as `ros2 topic pub` does (zero header stamp),
                                then a step no episode reaches and a valid state after it; record
                                the commands that come back and how long each took
  ros_peer.py diagnostics OUT N  rclpy with diagnostic_msgs: every DiagnosticStatus on /diagnostics,
                                with the time it came in, and every rcl_interfaces/Log on /rosout
                                (as {"log": ...}), until N statuses of each of our three nodes and
                                the policy's WARN on /rosout came in
  ros_peer.py echo-once OUT S   rclpy: follow /ipiv/diagnostics for S seconds, then subscribe anew
                                with the QoS `ros2 topic echo` picks for a new subscriber and
                                write its first message beside the newest the follower had seen
  ros_peer.py lifecycle OUT     rclpy with lifecycle_msgs: walk /ipiv/noise (started --managed)
                                through every transition, one refused; count the observations it
                                publishes in each state; record its transition events
  ros_peer.py intrude OUT S     rclpy, a plain participant on a run's domain until OUT.stop exists
                                (at most S seconds): count what arrives on state, observation and
                                diagnostics, and publish, every 100 ms, a command (push right) for
                                every step of episodes 0–2; write the counts and the commands sent
  ros_peer.py robot-pub OUT     rclpy with sensor_msgs: publish JointStates to the robot policy as
                                `ros2 topic pub` does (zero stamp), then bad ones (a joint missing,
                                arrays of unequal length, NaN, a stamp from the past or the far
                                future), absurd ones, and a good one; call its ~/reset
                                (std_srvs/Trigger); stop reading the efforts and send one more;
                                record the efforts each brought back and the policy's /diagnostics
                                counts
  ros_peer.py robot-ping OUT NS  rclpy: /clock at 777 s (+20 ms before each), three zero-stamp JointStates on
                                NS/joint_states, then /clock back at 700 s and a fourth; record the
                                efforts on NS/effort_controller/commands, the stamps and episodes on
                                NS/ipiv/diagnostics and whether NS/policy/reset answers
  ros_peer.py serialize OUT OURS  rclpy's own CDR typesupport (no DDS): one example message of
                                each of our types, as {"type": ..., "cdr": hex, "reads_ours":
                                whether rclpy decodes the hex line of OURS to the same message}

OUT gets one JSON document per line; messages as {"topic": ..., "msg": {field: value}} with the
.msg field names, so the Rust side compares them with what it decoded itself. Every mode stops
after IDLE seconds without a message once it has seen one, or at its deadline.
"""
import json
import math
import sys
import time

IDLE = 3.0
DEADLINE = 90.0
TOPICS = {
    "/cartpole/state": "CartPoleState",
    "/cartpole/observation": "CartPoleState",
    "/cartpole/command": "Command",
    "/ipiv/diagnostics": "Diagnostics",
}


def to_dict(msg):
    """A ROS message as plain JSON values, field by field."""
    if hasattr(msg, "get_fields_and_field_types"):
        return {f: to_dict(getattr(msg, f)) for f in msg.get_fields_and_field_types()}
    if isinstance(msg, (list, tuple)) or type(msg).__name__ in ("array", "ndarray"):
        return [to_dict(v) for v in msg]
    return msg


def rclpy_qos(depth=1000):
    """Reliable, volatile, KeepLast(depth): what our writers offer, with depth 1000 (deeper for a reader
    that must record every sample of a stream while it also calls services)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        history=HistoryPolicy.KEEP_LAST,
        durability=DurabilityPolicy.VOLATILE,
    )


def spin_until(node, done):
    """Spins until done() or the idle/overall deadline; returns why it stopped."""
    import rclpy

    start = time.time()
    while time.time() - start < DEADLINE:
        rclpy.spin_once(node, timeout_sec=0.05)
        if done():
            return "done"
        last = getattr(node, "last_message_at", None)
        if last is not None and time.time() - last > IDLE:
            return "idle"
    return "deadline"


def echo(out):
    import rclpy
    from rclpy.node import Node
    import ipiv_msgs.msg as m

    rclpy.init()
    node = Node("rclpy_echo")
    node.last_message_at = None
    lines = []

    def on(topic):
        def cb(msg):
            node.last_message_at = time.time()
            lines.append({"topic": topic, "msg": to_dict(msg)})

        return cb

    for topic, ty in TOPICS.items():
        node.create_subscription(getattr(m, ty), topic, on(topic), rclpy_qos())
    why = spin_until(node, lambda: False)
    write(out, lines + [{"stopped": why}])
    node.destroy_node()
    rclpy.shutdown()


def cyclone(out):
    """The same subscription on Cyclone DDS: DDS type names and topic names as rmw maps them."""
    import os
    from dataclasses import asdict, dataclass

    from cyclonedds.core import Qos, Policy
    from cyclonedds.domain import DomainParticipant
    from cyclonedds.idl import IdlStruct
    from cyclonedds.idl.types import float64, int32, sequence, uint8, uint32
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic

    @dataclass
    class Time_(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
        sec: int32
        nanosec: uint32

    @dataclass
    class Header_(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
        stamp: Time_
        frame_id: str

    @dataclass
    class CartPoleState_(IdlStruct, typename="ipiv_msgs::msg::dds_::CartPoleState_"):
        header: Header_
        episode: uint32
        step: uint32
        x: float64
        x_dot: float64
        theta: float64
        theta_dot: float64
        terminated: bool
        truncated: bool

    @dataclass
    class Command_(IdlStruct, typename="ipiv_msgs::msg::dds_::Command_"):
        header: Header_
        episode: uint32
        step: uint32
        action: uint8
        force: float64

    @dataclass
    class Diagnostics_(IdlStruct, typename="ipiv_msgs::msg::dds_::Diagnostics_"):
        header: Header_
        episode: uint32
        step: uint32
        q: sequence[float64]
        lower: sequence[float64]
        upper: sequence[float64]
        width: sequence[float64]
        ais: float64
        detector: str
        statistic: float64
        flagged: bool
        consecutive: uint32
        mode: str
        backup_after: uint32
        window: uint32
        blend: float64
        hold: uint32
        controller: str
        used: str
        estimate: sequence[float64]
        estimator_reset: bool
        invalid_input: bool
        action: uint8
        noise_std: sequence[float64]
        skipped: uint8
        plant_flagged: bool
        plant_model: sequence[float64]
        sensor_innovation: float64
        sensor_innovation_threshold: float64
        sensor_cusum: float64
        sensor_cusum_threshold: float64
        sensor_intervals: float64
        sensor_intervals_threshold: float64
        sensor_fired: sequence[str]
        sensor_flagged: bool
        sensor_degraded: bool
        plant_left_to_sensor: bool

    types = {"CartPoleState": CartPoleState_, "Command": Command_, "Diagnostics": Diagnostics_}
    dp = DomainParticipant(int(os.environ.get("ROS_DOMAIN_ID", "0")))
    # Volatile, as our writers: they wait until this reader is matched before the first sample.
    qos = Qos(
        Policy.Reliability.Reliable(max_blocking_time=1_000_000_000),
        Policy.History.KeepLast(1000),
        Policy.Durability.Volatile,
    )
    readers = {
        name: (DataReader(dp, Topic(dp, "rt" + name, types[ty]), qos=qos), types[ty])
        for name, ty in TOPICS.items()
    }
    lines, start, last = [], time.time(), None
    why = "deadline"
    while time.time() - start < DEADLINE:
        got = False
        for name, (r, ty) in readers.items():
            for s in r.take(N=1000):
                got = True
                # Cyclone also hands out "invalid samples" (no data: a writer went away).
                if isinstance(s, ty):
                    lines.append({"topic": name, "msg": asdict(s)})
        if got:
            last = time.time()
        elif last is not None and time.time() - last > IDLE:
            why = "idle"
            break
        else:
            time.sleep(0.01)
    write(out, lines + [{"stopped": why}])


def drive(out, episodes, bad_at):
    """Answers each state with a simple rule (push towards the pole's fall) until N episodes end."""
    import rclpy
    from rclpy.node import Node
    from ipiv_msgs.msg import CartPoleState, Command

    rclpy.init()
    node = Node("rclpy_driver")
    node.last_message_at = None
    pub = node.create_publisher(Command, "/cartpole/command", rclpy_qos())
    lines, answered, ended, sent_bad = [], {}, set(), []

    def send(s, action, force, step):
        c = Command()
        c.header = s.header
        c.episode, c.step, c.action, c.force = s.episode, step, action, force
        pub.publish(c)

    def on_state(s):
        node.last_message_at = time.time()
        key = (s.episode, s.step)
        lines.append({"topic": "/cartpole/state", "msg": to_dict(s)})
        if s.terminated or s.truncated:
            ended.add(s.episode)
            return
        if key not in answered:
            answered[key] = 1 if s.theta + 0.5 * s.theta_dot > 0 else 0
            lines.append({"action": {"episode": s.episode, "step": s.step, "action": answered[key]}})
        if key == (0, bad_at) and not sent_bad:
            # Malformed answers first: an action that does not exist, a NaN force, a step that
            # no state has reached. The simulator must reject each and still take the good one.
            send(s, 2, 10.0, s.step)
            send(s, 1, float("nan"), s.step)
            send(s, 1, 10.0, s.step + 7)
            sent_bad.append(s.step)
        a = answered[key]
        send(s, a, 10.0 if a == 1 else -10.0, s.step)

    node.create_subscription(CartPoleState, "/cartpole/state", on_state, rclpy_qos())
    why = spin_until(node, lambda: len(ended) >= episodes)
    # Stay matched a moment so the last commands are acknowledged before this node leaves.
    t = time.time()
    while time.time() - t < 0.5:
        rclpy.spin_once(node, timeout_sec=0.05)
    write(out, lines + [{"stopped": why, "bad_sent_at": sent_bad}])
    node.destroy_node()
    rclpy.shutdown()


def call(node, client, request):
    import rclpy

    # Spin while the service is discovered: `wait_for_service` does not, and a peer that
    # records a 500 Hz stream would let its readers' history overflow meanwhile.
    deadline = time.time() + 15.0
    while not client.service_is_ready():
        if time.time() > deadline:
            raise SystemExit(f"service {client.srv_name} not available")
        rclpy.spin_once(node, timeout_sec=0.01)
    fut = client.call_async(request)
    rclpy.spin_until_future_complete(node, fut, timeout_sec=15.0)
    if fut.result() is None:
        raise SystemExit(f"service {client.srv_name} did not answer")
    return fut.result()


def params(out):
    """Sets sigma on /ipiv/noise once 200 observations went by unperturbed (σ = 0 at start)."""
    import rclpy
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rcl_interfaces.msg import ParameterEvent
    from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters, SetParameters
    from ipiv_msgs.msg import CartPoleState

    rclpy.init()
    node = Node("rclpy_param_client")
    node.last_message_at = None
    events = []

    def on_event(e):
        if e.node.startswith("/ipiv/"):
            events.append({
                "node": e.node,
                "new": [p.name for p in e.new_parameters],
                "changed": [{"name": p.name, "type": p.value.type, "double": p.value.double_value,
                             "string": p.value.string_value} for p in e.changed_parameters],
            })

    node.create_subscription(ParameterEvent, "/parameter_events", on_event, 100)
    set_cli = node.create_client(SetParameters, "/ipiv/noise/set_parameters")
    get_cli = node.create_client(GetParameters, "/ipiv/noise/get_parameters")
    policy_set = node.create_client(SetParameters, "/ipiv/policy/set_parameters")
    policy_get = node.create_client(GetParameters, "/ipiv/policy/get_parameters")
    phase = {"n": 0}
    lines = []

    def on(topic):
        def cb(s):
            node.last_message_at = time.time()
            lines.append({"topic": topic, "phase": phase["n"], "msg": to_dict(s)})

        return cb

    deep = rclpy_qos(depth=100_000)  # the whole run: a peer slower than the stream falls behind
    node.create_subscription(CartPoleState, "/cartpole/state", on("/cartpole/state"), deep)
    node.create_subscription(CartPoleState, "/cartpole/observation", on("/cartpole/observation"), deep)
    obs = lambda: sum(1 for l in lines if l["topic"] == "/cartpole/observation")
    spin_until(node, lambda: obs() >= 200)
    results = []
    for name, value in [("sigma", -1.0), ("sigma", float("nan")), ("sigma", "big"), ("sigma", 0.3)]:
        req = SetParameters.Request()
        req.parameters = [Parameter(name, value=value).to_parameter_msg()]
        r = call(node, set_cli, req).results[0]
        results.append({"name": name, "value": repr(value), "ok": r.successful, "reason": r.reason})
    phase["n"] = 1  # everything from here on was received after σ = 0.3 was accepted
    req = GetParameters.Request()
    req.names = ["sigma", "model", "warmup"]
    got = call(node, get_cli, req).values
    got = [{"type": v.type, "double": v.double_value, "string": v.string_value,
            "integer": v.integer_value} for v in got]
    # The policy's filter is told the new σ the same way.
    policy_results = []
    for value in [-1.0, 0.3]:
        req = SetParameters.Request()
        req.parameters = [Parameter("kf_sigma", value=value).to_parameter_msg()]
        r = call(node, policy_set, req).results[0]
        policy_results.append({"value": value, "ok": r.successful, "reason": r.reason})
    req = GetParameters.Request()
    req.names = ["kf_sigma"]
    policy_got = [v.double_value for v in call(node, policy_get, req).values]
    # Descriptors (`ros2 param describe`), read-only and out-of-range sets, the list.
    described = {}
    for n, names in [("noise", ["sigma", "model", "warmup", "fault", "gain"]),
                     ("policy", ["mode", "ais", "controller", "kf_sigma"]),
                     ("sim", ["clock", "period_ms", "seed_base", "physics", "physics_draw",
                              "plant_change"])]:
        req = DescribeParameters.Request()
        req.names = names
        cli = node.create_client(DescribeParameters, f"/ipiv/{n}/describe_parameters")
        described[n] = [{
            "name": d.name, "type": d.type, "description": d.description,
            "constraints": d.additional_constraints, "read_only": d.read_only,
            "dynamic_typing": d.dynamic_typing,
            "float_range": [[r.from_value, r.to_value] for r in d.floating_point_range],
            "integer_range": [[r.from_value, r.to_value] for r in d.integer_range],
        } for d in call(node, cli, req).descriptors]
    refused = []
    for n, name, value in [("policy", "controller", "lqr"), ("sim", "clock", "real-time"),
                           ("noise", "warmup", -1), ("noise", "sigma", 11.0),
                           # bad plants and sensors, as a ROS user may send them
                           ("sim", "physics_draw", "length=0.8..0.3"),
                           ("sim", "physics", "masscart=0"),
                           ("sim", "plant_change", "step=600,length=0.75"),
                           ("noise", "fault", "quantized:res=0"),
                           ("noise", "fault", "late:steps=11")]:
        req = SetParameters.Request()
        req.parameters = [Parameter(name, value=value).to_parameter_msg()]
        cli = node.create_client(SetParameters, f"/ipiv/{n}/set_parameters")
        r = call(node, cli, req).results[0]
        refused.append({"node": n, "name": name, "ok": r.successful, "reason": r.reason})
    req = ListParameters.Request()
    listed = sorted(call(node, node.create_client(ListParameters, "/ipiv/noise/list_parameters"),
                         req).result.names)
    base = obs()
    why = spin_until(node, lambda: obs() >= base + 500)
    write(out, lines + [{"set": results, "get": got, "policy_set": policy_results,
                         "policy_get": policy_got, "described": described, "refused": refused,
                         "listed": listed, "events": events, "stopped": why}])
    node.destroy_node()
    rclpy.shutdown()


def sigma_step(out, up_at, down_at):
    """Steps /ipiv/noise's sigma 0 → 0.4 → 0 during episode 0 and records what every node said."""
    import rclpy
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rcl_interfaces.srv import SetParameters
    from ipiv_msgs.msg import CartPoleState, Diagnostics

    rclpy.init()
    node = Node("rclpy_sigma_step")
    node.last_message_at = None
    set_cli = node.create_client(SetParameters, "/ipiv/noise/set_parameters")
    lines, state = [], {"step": -1, "ended": False}

    def on(topic):
        def cb(s):
            node.last_message_at = time.time()
            lines.append({"topic": topic, "msg": to_dict(s)})
            if topic == "/cartpole/state" and s.episode == 0:
                state["step"] = s.step
                state["ended"] |= s.terminated or s.truncated

        return cb

    node.create_subscription(CartPoleState, "/cartpole/state", on("/cartpole/state"), rclpy_qos())
    node.create_subscription(
        CartPoleState, "/cartpole/observation", on("/cartpole/observation"), rclpy_qos()
    )
    node.create_subscription(Diagnostics, "/ipiv/diagnostics", on("/ipiv/diagnostics"), rclpy_qos())
    # Faults a user may mistype, refused with a reason while the episode goes on.
    refused = []
    spin_until(node, lambda: state["step"] >= 20 or state["ended"])
    for spec in ["pink", "dropout:p=2", "bursts:on=-5", "stuck:gain=1"]:
        req = SetParameters.Request()
        req.parameters = [Parameter("fault", value=spec).to_parameter_msg()]
        r = call(node, set_cli, req).results[0]
        refused.append({"fault": spec, "ok": r.successful, "reason": r.reason})
    sets = []
    for sigma, at in [(0.4, up_at), (0.0, down_at)]:
        spin_until(node, lambda: state["step"] >= at or state["ended"])
        req = SetParameters.Request()
        req.parameters = [Parameter("sigma", value=sigma).to_parameter_msg()]
        r = call(node, set_cli, req).results[0]
        sets.append({"sigma": sigma, "seen_step": state["step"], "ok": r.successful, "reason": r.reason})
    why = spin_until(node, lambda: state["ended"])
    write(out, lines + [{"sets": sets, "refused": refused, "stopped": why}])
    node.destroy_node()
    rclpy.shutdown()


def graph(out):
    import rclpy
    from rclpy.node import Node

    rclpy.init()
    node = Node("rclpy_graph")
    want = {"/ipiv/sim", "/ipiv/noise", "/ipiv/policy"}

    def names():
        return {ns.rstrip("/") + "/" + n for n, ns in node.get_node_names_and_namespaces()}

    start = time.time()
    while time.time() - start < 30 and not want <= names():
        rclpy.spin_once(node, timeout_sec=0.1)
    # The endpoints come in after the node list (later still on a busy machine): wait until
    # every topic has its publisher and the three read by a node their subscriber, then a
    # second more, so an endpoint that should not be there would have shown up too.
    def complete():
        return all(node.get_publishers_info_by_topic(t) for t in TOPICS) and all(
            node.get_subscriptions_info_by_topic(t) for t in TOPICS if t != "/ipiv/diagnostics"
        )

    start = time.time()
    while time.time() - start < 30 and not complete():
        rclpy.spin_once(node, timeout_sec=0.1)
    t = time.time()
    while time.time() - t < 1.0:
        rclpy.spin_once(node, timeout_sec=0.1)
    topics = {t: ty for t, ty in node.get_topic_names_and_types()}
    endpoints = {}
    for t in TOPICS:
        endpoints[t] = {
            "publishers": sorted(
                (i.node_namespace.rstrip("/") + "/" + i.node_name, i.topic_type,
                 i.qos_profile.reliability.name)
                for i in node.get_publishers_info_by_topic(t)
            ),
            "subscribers": sorted(
                (i.node_namespace.rstrip("/") + "/" + i.node_name, i.topic_type)
                for i in node.get_subscriptions_info_by_topic(t)
            ),
        }
    write(out, [{"nodes": sorted(names()), "topics": topics, "endpoints": endpoints}])
    node.destroy_node()
    rclpy.shutdown()


def cli_pub(out):
    import rclpy
    from rclpy.node import Node
    from ipiv_msgs.msg import CartPoleState, Command

    rclpy.init()
    node = Node("rclpy_cli_pub")
    commands = []
    node.create_subscription(
        Command, "/cartpole/command", lambda c: commands.append((time.time(), to_dict(c))),
        rclpy_qos(),
    )
    # QoS of `ros2 topic pub`: reliable, volatile
    pub = node.create_publisher(CartPoleState, "/cartpole/state", rclpy_qos())
    start = time.time()
    while time.time() - start < 30 and (
        pub.get_subscription_count() < 1 or node.count_publishers("/cartpole/command") < 1
    ):
        rclpy.spin_once(node, timeout_sec=0.05)
    time.sleep(1.0)  # let discovery settle both ways, as the CLI's own wait does

    def send(episode, step, theta):
        m = CartPoleState()  # header.stamp stays 0, as `ros2 topic pub` leaves it
        m.episode, m.step, m.theta = episode, step, theta
        pub.publish(m)
        return time.time()

    def answered(episode, step, timeout=5.0):
        t0 = time.time()
        while time.time() - t0 < timeout:
            rclpy.spin_once(node, timeout_sec=0.005)
            for t, c in commands:
                if (c["episode"], c["step"]) == (episode, step):
                    return t
        return None

    results = []
    sent = send(0, 0, 0.01)
    got = answered(0, 0)
    results.append({"case": "zero stamp", "answered_after_s": None if got is None else got - sent})
    send(1, 4294967295, 0.0)
    sent = send(1, 0, 0.02)
    got = answered(1, 0)
    results.append({"case": "after a huge step", "answered_after_s": None if got is None else got - sent})
    write(out, [{"results": results, "commands": [c for _, c in commands]}])
    node.destroy_node()
    rclpy.shutdown()


def robot_pub(out):
    import math
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from std_srvs.srv import Trigger
    from diagnostic_msgs.msg import DiagnosticArray

    rclpy.init()
    node = Node("rclpy_robot_pub")
    efforts, statuses = [], []
    commands = node.create_subscription(
        Float64MultiArray, "/effort_controller/commands", lambda m: efforts.append(list(m.data)), 10
    )

    def on_diag(msg):
        for st in msg.status:
            if st.name.startswith("policy:"):
                statuses.append({kv.key: kv.value for kv in st.values})

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    pub = node.create_publisher(JointState, "/joint_states", 10)  # `ros2 topic pub`'s QoS
    reset = node.create_client(Trigger, "/ipiv/policy/reset")
    start = time.time()
    while time.time() - start < 30 and (
        pub.get_subscription_count() < 1 or node.count_publishers("/effort_controller/commands") < 1
    ):
        rclpy.spin_once(node, timeout_sec=0.05)
    time.sleep(1.0)  # let discovery settle both ways, as the CLI's own wait does

    def send(names, pos, vel, sec=0, nanosec=0):
        m = JointState()
        m.header.stamp.sec, m.header.stamp.nanosec = sec, nanosec
        m.name, m.position, m.velocity = names, pos, vel
        before = len(efforts)
        pub.publish(m)
        t0 = time.time()
        while time.time() - t0 < 1.5:
            rclpy.spin_once(node, timeout_sec=0.01)
        return efforts[before:]

    J = ["slider", "hinge_1"]
    cases = [
        ("zero stamp", send(J, [0.0, 0.05], [0.0, 0.0])),
        ("joints in another order, with a wheel", send(["wheel", "hinge_1", "slider"], [1.0, -0.05, 0.0], [0.0, 0.0, 0.0], 100, 0)),
        ("a joint missing", send(["slider"], [0.0], [0.0], 100, 40_000_000)),
        ("arrays of unequal length", send(J, [0.0], [0.0, 0.0], 100, 60_000_000)),
        ("NaN position", send(J, [0.0, math.nan], [0.0, 0.0], 100, 80_000_000)),
        ("a stamp from the past", send(J, [0.0, 0.01], [0.0, 0.0], 99, 990_000_000)),
        ("absurd values", send(J, [1e300, -1e300], [1e308, 0.0], 100, 100_000_000)),
        ("a stamp from the far future", send(J, [0.0, 0.01], [0.0, 0.0], 2_100_000_000, 0)),
        ("good again", send(J, [0.0, -0.05], [0.0, 0.0], 100, 120_000_000)),
    ]
    r = call(node, reset, Trigger.Request())
    answer = {"success": r.success, "message": r.message}
    after_reset = send(J, [0.0, 0.05], [0.0, 0.0], 100, 140_000_000)
    # the controller goes away: the next effort has no reader
    node.destroy_subscription(commands)
    t0 = time.time()
    while time.time() - t0 < 1.5:
        rclpy.spin_once(node, timeout_sec=0.05)
    send(J, [0.0, 0.05], [0.0, 0.0], 100, 160_000_000)
    t0 = time.time()
    while time.time() - t0 < 2.5:
        rclpy.spin_once(node, timeout_sec=0.05)
    write(
        out,
        [{"case": c, "efforts": e} for c, e in cases]
        + [{"reset": answer, "after_reset": after_reset}, {"policy_status": statuses[-1] if statuses else None}],
    )
    node.destroy_node()
    rclpy.shutdown()


def robot_ping(out, ns):
    import rclpy
    from builtin_interfaces.msg import Time
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from std_srvs.srv import Trigger

    rclpy.init()
    node = Node("rclpy_robot_ping")
    efforts = []
    commands = f"{ns}/effort_controller/commands"
    node.create_subscription(Float64MultiArray, commands, lambda m: efforts.append(list(m.data)), 10)
    pub = node.create_publisher(JointState, f"{ns}/joint_states", 10)
    reset = node.create_client(Trigger, f"{ns}/policy/reset")
    from rosgraph_msgs.msg import Clock
    from ipiv_msgs.msg import Diagnostics

    clock = node.create_publisher(Clock, "/clock", 10)
    stamps, episodes = [], []
    node.create_subscription(
        Diagnostics, f"{ns}/ipiv/diagnostics",
        lambda d: (stamps.append(d.header.stamp.sec + d.header.stamp.nanosec * 1e-9), episodes.append(d.episode)),
        rclpy_qos(),
    )
    start = time.time()
    while time.time() - start < 30 and (pub.get_subscription_count() < 1 or node.count_publishers(commands) < 1):
        rclpy.spin_once(node, timeout_sec=0.05)
        clock.publish(Clock(clock=Time(sec=777)))
    time.sleep(1.0)
    clock.publish(Clock(clock=Time(sec=777)))
    for k in range(3):
        clock.publish(Clock(clock=Time(sec=777, nanosec=20_000_000 * k)))
        t0 = time.time()
        while time.time() - t0 < 0.2:
            rclpy.spin_once(node, timeout_sec=0.01)
        m = JointState()  # a zero stamp, as `ros2 topic pub` leaves it: stamped on arrival
        m.name, m.position, m.velocity = ["slider", "hinge_1"], [0.0, 0.02], [0.0, 0.0]
        pub.publish(m)
        t0 = time.time()
        while time.time() - t0 < 0.5:
            rclpy.spin_once(node, timeout_sec=0.01)
    # the simulator resets its clock: under use_sim_time the controllers restart, and the
    # reading stamped by the earlier /clock is not stale
    clock.publish(Clock(clock=Time(sec=700)))
    t0 = time.time()
    while time.time() - t0 < 0.2:
        rclpy.spin_once(node, timeout_sec=0.01)
    m = JointState()
    m.name, m.position, m.velocity = ["slider", "hinge_1"], [0.0, 0.02], [0.0, 0.0]
    pub.publish(m)
    t0 = time.time()
    while time.time() - t0 < 0.5:
        rclpy.spin_once(node, timeout_sec=0.01)
    answered = call(node, reset, Trigger.Request()).success
    write(out, [{"efforts": efforts, "reset_service": answered, "diagnostics_stamps": stamps, "episodes": episodes}])
    node.destroy_node()
    rclpy.shutdown()


def serialize(out, ours_path):
    # The same values as tests/ros_interop.rs's golden_messages(), field by field.
    from rclpy.serialization import deserialize_message, serialize_message
    import ipiv_msgs.msg as m

    def header(msg, sec, nanosec, frame):
        msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id = sec, nanosec, frame
        return msg

    s = header(m.CartPoleState(), 7, 8, "world")
    s.episode, s.step = 2, 499
    s.x, s.x_dot, s.theta, s.theta_dot = 0.5, -1.25, 0.03125, -2.0
    s.terminated, s.truncated = False, True
    c = header(m.Command(), 1, 999999999, "")
    c.episode, c.step, c.action, c.force = 4294967295, 0, 1, 10.0
    d = header(m.Diagnostics(), 3, 4, "policy")
    d.episode, d.step = 1, 2
    d.q, d.lower, d.upper, d.width = [1.5, -2.5], [0.25, 0.5], [3.0, 4.0], [2.75, 3.5]
    d.ais, d.detector, d.statistic, d.flagged, d.consecutive = 1.66, "motion", 0.75, True, 3
    d.mode, d.backup_after, d.window, d.blend, d.hold = "estimate", 3, 30, 0.5, 10
    d.controller, d.used, d.estimate = "ipiv", "estimate", [0.1, -0.2, 0.003, 4.0]
    d.estimator_reset, d.invalid_input, d.action = False, True, 1
    d.noise_std, d.skipped = [0.5, 0.25, 0.125, 1e-6], 2
    d.plant_flagged, d.plant_model = True, [-0.7, 0.98, 22.5, -2.09]
    d.sensor_innovation, d.sensor_innovation_threshold = 7.25, 6.47
    d.sensor_cusum, d.sensor_cusum_threshold = 1.75, 2.16
    d.sensor_intervals, d.sensor_intervals_threshold = 0.5, 2.29
    d.sensor_fired = ["innovation", "intervals"]
    d.sensor_flagged, d.sensor_degraded, d.plant_left_to_sensor = True, True, True
    e = header(m.Diagnostics(), 0, 0, "")
    e.detector = e.mode = e.controller = e.used = ""
    ours = [bytes.fromhex(l.strip()) for l in open(ours_path) if l.strip()]
    lines = []
    for k, x in enumerate((s, c, d, e)):
        try:
            reads = k < len(ours) and deserialize_message(ours[k], type(x)) == x
        except Exception as err:  # a payload rclpy cannot decode at all
            print(f"message {k}: {err}", file=sys.stderr)
            reads = False
        lines.append({"type": type(x).__name__, "cdr": serialize_message(x).hex(), "reads_ours": reads})
    write(out, lines)


def diagnostics(out, want):
    import rclpy
    from rclpy.node import Node
    from diagnostic_msgs.msg import DiagnosticArray
    from rcl_interfaces.msg import Log

    rclpy.init()
    node = Node("rclpy_diagnostics")
    node.last_message_at = None
    lines = []

    def cb(msg):
        now = time.time()
        node.last_message_at = now
        for s in msg.status:
            lines.append(
                {
                    "t": now,
                    "stamp": msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9,
                    "level": int.from_bytes(s.level, "little") if isinstance(s.level, bytes) else int(s.level),
                    "name": s.name,
                    "message": s.message,
                    "hardware_id": s.hardware_id,
                    "values": {kv.key: kv.value for kv in s.values},
                }
            )

    def on_log(msg):
        lines.append(
            {
                "log": {
                    "level": int.from_bytes(msg.level, "little") if isinstance(msg.level, bytes) else int(msg.level),
                    "name": msg.name,
                    "msg": msg.msg,
                    "file": msg.file,
                    "function": msg.function,
                    "line": msg.line,
                    "stamp": msg.stamp.sec + msg.stamp.nanosec * 1e-9,
                }
            }
        )

    node.create_subscription(DiagnosticArray, "/diagnostics", cb, 10)
    # rclpy's default QoS for a subscription (reliable, volatile, depth 10), as rqt_console's.
    node.create_subscription(Log, "/rosout", on_log, 10)

    def done():
        # WANT statuses from each of the three nodes, and the policy's WARN on /rosout.
        counts = {}
        for l in lines:
            if "name" in l:
                counts[l["name"]] = counts.get(l["name"], 0) + 1
        warned = any(l.get("log", {}).get("name") == "ipiv.policy" and l["log"]["level"] == 30 for l in lines)
        return len(counts) >= 3 and min(counts.values()) >= want and warned

    why = spin_until(node, done)
    write(out, lines + [{"stopped": why}])
    node.destroy_node()
    rclpy.shutdown()


def cli_qos(node, topic):
    """The QoS `ros2 topic echo` (Jazzy's ros2topic `choose_qos`) gives a new subscriber without
    --qos-* flags: the sensor-data profile's depth, reliable if every publisher is, transient-local
    if every publisher is (else best effort, volatile)."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

    infos = node.get_publishers_info_by_topic(topic)
    qos = QoSProfile(depth=qos_profile_sensor_data.depth)
    if infos and all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos):
        qos.reliability = ReliabilityPolicy.RELIABLE
    else:
        qos.reliability = ReliabilityPolicy.BEST_EFFORT
    if infos and all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos):
        qos.durability = DurabilityPolicy.TRANSIENT_LOCAL
    else:
        qos.durability = DurabilityPolicy.VOLATILE
    return qos


def echo_once(out, after):
    import rclpy
    from rclpy.node import Node
    import ipiv_msgs.msg as m

    rclpy.init()
    node = Node("rclpy_echo_once")
    newest = {"key": None, "since": None, "seen": 0}

    def follow(msg):
        newest["key"] = [msg.episode, msg.step]
        newest["since"] = newest["since"] or time.time()
        newest["seen"] += 1

    node.create_subscription(m.Diagnostics, "/ipiv/diagnostics", follow, rclpy_qos())
    start = time.time()
    while time.time() - start < DEADLINE:
        rclpy.spin_once(node, timeout_sec=0.05)
        if newest["since"] is not None and time.time() - newest["since"] > after:
            break
    qos = cli_qos(node, "/ipiv/diagnostics")
    at_subscribe, seen = newest["key"], newest["seen"]
    got = {}

    def once(msg):
        got.setdefault("first", [msg.episode, msg.step])

    node.create_subscription(m.Diagnostics, "/ipiv/diagnostics", once, qos)
    start = time.time()
    while "first" not in got and time.time() - start < 30:
        rclpy.spin_once(node, timeout_sec=0.05)
    write(
        out,
        [
            {
                "durability": qos.durability.name,
                "reliability": qos.reliability.name,
                "at_subscribe": at_subscribe,
                "seen": seen,
                "first": got.get("first"),
            }
        ],
    )
    node.destroy_node()
    rclpy.shutdown()


def lifecycle(out):
    import rclpy
    from rclpy.node import Node
    from lifecycle_msgs.msg import Transition, TransitionEvent
    from lifecycle_msgs.srv import ChangeState, GetAvailableStates, GetAvailableTransitions, GetState
    from ipiv_msgs.msg import CartPoleState

    rclpy.init()
    node = Node("rclpy_lifecycle_client")
    base = "/ipiv/noise"
    events, obs = [], {"n": 0}
    node.create_subscription(
        TransitionEvent, base + "/transition_event",
        lambda e: events.append({"id": e.transition.id, "label": e.transition.label,
                                 "start": e.start_state.label, "goal": e.goal_state.label}), 10)
    node.create_subscription(CartPoleState, "/cartpole/observation",
                             lambda m: obs.__setitem__("n", obs["n"] + 1), rclpy_qos())
    change = node.create_client(ChangeState, base + "/change_state")
    get = node.create_client(GetState, base + "/get_state")
    avail = node.create_client(GetAvailableTransitions, base + "/get_available_transitions")
    graph = node.create_client(GetAvailableTransitions, base + "/get_transition_graph")
    states = node.create_client(GetAvailableStates, base + "/get_available_states")

    def spin_for(seconds):
        end = time.time() + seconds
        while time.time() < end:
            rclpy.spin_once(node, timeout_sec=0.05)

    def published_over(seconds):
        spin_for(0.5)  # let samples in flight land
        before = obs["n"]
        spin_for(seconds)
        return obs["n"] - before

    def state():
        return call(node, get, GetState.Request()).current_state.label

    def transition(tid=0, label=""):
        req = ChangeState.Request()
        req.transition = Transition(id=tid, label=label)
        return call(node, change, req).success

    steps = []
    steps.append({"what": "start", "state": state(), "published": published_over(1.5),
                  "available": [t.transition.label for t in call(node, avail, GetAvailableTransitions.Request()).available_transitions]})
    doc = {
        "states": sorted(s.label for s in call(node, states, GetAvailableStates.Request()).available_states),
        "graph": len(call(node, graph, GetAvailableTransitions.Request()).available_transitions),
    }
    for what, tid, label in [("activate", Transition.TRANSITION_ACTIVATE, ""), ("configure", Transition.TRANSITION_CONFIGURE, ""),
                             ("activate", 0, "activate"), ("deactivate", Transition.TRANSITION_DEACTIVATE, ""),
                             ("cleanup", Transition.TRANSITION_CLEANUP, "")]:
        ok = transition(tid, label)
        steps.append({"what": what, "ok": ok, "state": state(), "published": published_over(1.5)})
    ok = transition(0, "shutdown")
    spin_for(1.0)
    steps.append({"what": "shutdown", "ok": ok})
    doc.update({"steps": steps, "events": events})
    write(out, [doc])
    node.destroy_node()
    rclpy.shutdown()


def intrude(out, seconds):
    import rclpy
    from rclpy.node import Node
    import ipiv_msgs.msg as m

    rclpy.init()
    node = Node("rclpy_intruder")
    heard = {t: 0 for t in TOPICS if t != "/cartpole/command"}

    def on(topic):
        def cb(_msg):
            heard[topic] += 1

        return cb

    # (no reader of the commands: it would hear this node's own)
    for topic in heard:
        node.create_subscription(getattr(m, TOPICS[topic]), topic, on(topic), rclpy_qos())
    pub = node.create_publisher(m.Command, "/cartpole/command", rclpy_qos())
    import os

    sent, start, last_push = 0, time.time(), 0.0
    while time.time() - start < seconds and not os.path.exists(out + ".stop"):
        rclpy.spin_once(node, timeout_sec=0.01)
        if time.time() - last_push >= 0.1:
            for episode in range(3):
                for step in range(500):
                    c = m.Command()
                    c.episode, c.step, c.action, c.force = episode, step, 1, 10.0
                    pub.publish(c)
                    sent += 1
            last_push = time.time()
    write(out, [{"heard": heard, "sent": sent}])
    node.destroy_node()
    rclpy.shutdown()


def json_safe(v):
    """NaN (a statistic that cannot test yet) as null, as serde_json writes it."""
    if isinstance(v, float) and math.isnan(v):
        return None
    if isinstance(v, dict):
        return {k: json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_safe(x) for x in v]
    return v


def write(out, lines):
    with open(out, "w") as f:
        for l in lines:
            f.write(json.dumps(json_safe(l)) + "\n")


if __name__ == "__main__":
    mode, out = sys.argv[1], sys.argv[2]
    if mode == "echo":
        echo(out)
    elif mode == "cyclone":
        cyclone(out)
    elif mode == "drive":
        drive(out, int(sys.argv[3]), int(sys.argv[4]))
    elif mode == "params":
        params(out)
    elif mode == "sigma-step":
        sigma_step(out, int(sys.argv[3]), int(sys.argv[4]))
    elif mode == "graph":
        graph(out)
    elif mode == "cli-pub":
        cli_pub(out)
    elif mode == "diagnostics":
        diagnostics(out, int(sys.argv[3]))
    elif mode == "echo-once":
        echo_once(out, float(sys.argv[3]))
    elif mode == "lifecycle":
        lifecycle(out)
    elif mode == "serialize":
        serialize(out, sys.argv[3])
    elif mode == "robot-pub":
        robot_pub(out)
    elif mode == "robot-ping":
        robot_ping(out, sys.argv[3])
    elif mode == "intrude":
        intrude(out, float(sys.argv[3]))
    else:
        raise SystemExit(f"ros_peer.py: unknown mode {mode!r}")
