"""tests/check_rosbag2_metadata.py: checks a bag directory's metadata the way rosbag2 Jazzy
decodes it, not the way a lenient reader does (`rosbags` accepts a v9 QoS string; rosbag2
throws). The rules mirror ros2/rosbag2 (jazzy) rosbag2_storage: yaml.hpp
`convert<BagMetadata|TopicInformation|TopicMetadata|FileInformation>::decode` and qos.cpp
`convert<rclcpp::QoS>::decode`, including which fields each metadata version requires; and
rosbag2_storage_mcap's `read_metadata`: the MCAP `rosbag2` record's `serialized_metadata` is
decoded by the same rules (a Jazzy bag must have the record), and each channel's
`offered_qos_profiles` string must decode as a QoS list.

    check_rosbag2_metadata.py BAG_DIR     # exit 0 and "ok …", or exit 1 naming the first fault
"""

import sys
from pathlib import Path

import yaml
from mcap.reader import make_reader

HISTORY = {"system_default", "keep_last", "keep_all", "unknown"}
RELIABILITY = {"system_default", "reliable", "best_effort", "unknown", "best_available"}
DURABILITY = {"system_default", "transient_local", "volatile", "unknown", "best_available"}
LIVELINESS = {"system_default", "automatic", "manual_by_topic", "unknown", "best_available"}


class Fault(Exception):
    pass


def need(node, key, where):
    if not isinstance(node, dict) or key not in node:
        raise Fault(f"{where}: missing {key!r}")
    return node[key]


def scalar(node, key, where, kind):
    v = need(node, key, where)
    if kind is str:
        # yaml-cpp's as<std::string> takes any scalar, but not a map, a sequence or null
        if isinstance(v, (dict, list)) or v is None:
            raise Fault(f"{where}.{key}: expected a string scalar, got {type(v).__name__}")
        return str(v)
    if kind is int:
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise Fault(f"{where}.{key}: expected an unsigned integer, got {v!r}")
        return v
    if kind is bool:
        if not isinstance(v, bool):
            raise Fault(f"{where}.{key}: expected a bool, got {v!r}")
        return v
    raise AssertionError(kind)


def rmw_time(node, key, where):
    t = need(node, key, where)
    scalar(t, "sec", f"{where}.{key}", int)
    scalar(t, "nsec", f"{where}.{key}", int)


def qos(node, where):
    """convert<rclcpp::QoS>::decode: integer policies mean the v8 encoding, names v9."""
    if not isinstance(node, dict):
        raise Fault(f"{where}: a QoS profile must be a map")
    h = need(node, "history", where)
    if isinstance(h, int) and not isinstance(h, bool):
        if not 0 <= h <= 3:
            raise Fault(f"{where}.history: {h} is no rmw history policy")
        for k in ("reliability", "durability", "liveliness"):
            v = need(node, k, where)
            if not isinstance(v, int) or isinstance(v, bool):
                raise Fault(f"{where}.{k}: v8 profile needs an integer, got {v!r}")
    else:
        for k, names in (
            ("history", HISTORY),
            ("reliability", RELIABILITY),
            ("durability", DURABILITY),
            ("liveliness", LIVELINESS),
        ):
            v = need(node, k, where)
            if v not in names:
                raise Fault(f"{where}.{k}: {v!r} is not one of {sorted(names)}")
    if h in ("keep_last", 1):
        scalar(node, "depth", where, int)
    for k in ("deadline", "lifespan", "liveliness_lease_duration"):
        rmw_time(node, k, where)
    scalar(node, "avoid_ros_namespace_conventions", where, bool)


def qos_list(node, where):
    if not isinstance(node, list):
        raise Fault(f"{where}: a QoS list must be a YAML sequence, got {type(node).__name__}")
    for i, p in enumerate(node):
        qos(p, f"{where}[{i}]")
    return node


def topic_metadata(node, version, where):
    for k in ("name", "type", "serialization_format"):
        scalar(node, k, where, str)
    if version >= 9:
        qos_list(need(node, "offered_qos_profiles", where), f"{where}.offered_qos_profiles")
    elif version >= 4:
        text = scalar(node, "offered_qos_profiles", where, str)
        if text:
            qos_list(yaml.safe_load(text), f"{where}.offered_qos_profiles (string)")
    if version >= 7:
        scalar(node, "type_description_hash", where, str)


def bag_metadata(node, where):
    """convert<BagMetadata>::decode."""
    version = need(node, "version", where)
    if not isinstance(version, int) or isinstance(version, bool):
        raise Fault(f"{where}.version: expected an integer, got {version!r}")
    scalar(node, "storage_identifier", where, str)
    scalar(need(node, "duration", where), "nanoseconds", f"{where}.duration", int)
    start = scalar(
        need(node, "starting_time", where), "nanoseconds_since_epoch", f"{where}.starting_time", int
    )
    total = scalar(node, "message_count", where, int)
    topics = need(node, "topics_with_message_count", where)
    if not isinstance(topics, list):
        raise Fault(f"{where}.topics_with_message_count: must be a sequence")
    counted = 0
    for i, t in enumerate(topics):
        w = f"{where}.topics_with_message_count[{i}]"
        topic_metadata(need(t, "topic_metadata", w), version, f"{w}.topic_metadata")
        counted += scalar(t, "message_count", w, int)
    if counted != total:
        raise Fault(f"{where}: topic counts add up to {counted}, message_count says {total}")
    paths = need(node, "relative_file_paths", where)
    if not isinstance(paths, list) or not all(isinstance(p, str) for p in paths):
        raise Fault(f"{where}.relative_file_paths: must be a sequence of strings")
    if version >= 3:
        scalar(node, "compression_format", where, str)
        scalar(node, "compression_mode", where, str)
    if version >= 5:
        files = need(node, "files", where)
        if not isinstance(files, list):
            raise Fault(f"{where}.files: must be a sequence")
        for i, f in enumerate(files):
            w = f"{where}.files[{i}]"
            scalar(f, "path", w, str)
            scalar(need(f, "starting_time", w), "nanoseconds_since_epoch", f"{w}.starting_time", int)
            scalar(need(f, "duration", w), "nanoseconds", f"{w}.duration", int)
            scalar(f, "message_count", w, int)
    if version >= 6:
        custom = need(node, "custom_data", where)
        if custom is not None and not isinstance(custom, dict):
            raise Fault(f"{where}.custom_data: must be a map (or empty)")
    if version >= 8:
        scalar(node, "ros_distro", where, str)
    return version, start, paths


def main():
    bag = Path(sys.argv[1])
    meta_path = bag / "metadata.yaml"
    doc = yaml.safe_load(meta_path.read_text())
    version, start, paths = bag_metadata(
        need(doc, "rosbag2_bagfile_information", str(meta_path)),
        f"{meta_path}:rosbag2_bagfile_information",
    )
    for rel in paths:
        mcap_path = bag / rel
        if not mcap_path.is_file():
            raise Fault(f"{meta_path}: relative_file_paths names {rel}, which does not exist")
        with open(mcap_path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                raise Fault(f"{mcap_path}: no summary statistics (rosbag2 needs them)")
            if reader.get_header().profile != "ros2":
                raise Fault(f"{mcap_path}: profile {reader.get_header().profile!r}, not 'ros2'")
            records = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
            if not records:
                raise Fault(f"{mcap_path}: no 'rosbag2' metadata record (Jazzy writes one)")
            channel_version = 8
            for m in records:
                text = m.metadata.get("serialized_metadata")
                if text is None:
                    raise Fault(f"{mcap_path}: 'rosbag2' record without serialized_metadata")
                channel_version, _, _ = bag_metadata(yaml.safe_load(text), f"{mcap_path}:rosbag2")
            for ch in summary.channels.values():
                text = ch.metadata.get("offered_qos_profiles")
                if text:
                    parsed = yaml.safe_load(text)
                    qos_list(parsed, f"{mcap_path}:channel {ch.topic}.offered_qos_profiles")
            if summary.statistics.message_start_time != start:
                raise Fault(
                    f"{meta_path}: starting_time {start} != the first log_time "
                    f"{summary.statistics.message_start_time}"
                )
    print(f"ok: {bag} (metadata v{version}, channel QoS decoded as v{channel_version})")


if __name__ == "__main__":
    try:
        main()
    except Fault as e:
        print(f"rosbag2 would refuse this bag: {e}", file=sys.stderr)
        sys.exit(1)
