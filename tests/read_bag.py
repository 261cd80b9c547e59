"""tests/read_bag.py: decode every message of a bag with two independent Python readers and
print them as JSON lines, for tests/bags.rs to compare with ipiv's own reader.

    read_bag.py rosbags BAG_DIR     # rosbags AnyReader, types registered from the bag's schemas
    read_bag.py mcap    BAG.mcap    # mcap + mcap-ros2-support
"""

import dataclasses
import json
import math
import sys
from pathlib import Path


def plain(msg):
    # NaN (a statistic that cannot test yet) as null, which is how serde_json writes it
    if isinstance(msg, float) and math.isnan(msg):
        return None
    if dataclasses.is_dataclass(msg):
        # Not the class variables: a .msg's constants (Log's DEBUG=10 …), which rosbags
        # annotates as the string "ClassVar[…]" (so dataclasses lists them as fields).
        return {
            f.name: plain(getattr(msg, f.name))
            for f in dataclasses.fields(msg)
            if not str(f.type).startswith(("ClassVar", "typing.ClassVar"))
        }
    if hasattr(msg, "__slots__"):
        return {k: plain(getattr(msg, k)) for k in msg.__slots__}
    if isinstance(msg, (bytes, bytearray)):
        return list(msg)
    if isinstance(msg, (list, tuple)):
        return [plain(v) for v in msg]
    if hasattr(msg, "tolist"):
        return plain(msg.tolist())
    return msg


def with_rosbags(path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    with AnyReader([Path(path)], default_typestore=store) as reader:
        for conn, t, raw in reader.messages(connections=reader.connections):
            msg = reader.deserialize(raw, conn.msgtype)
            yield conn.topic, t, plain(msg)


def with_mcap(path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            yield channel.topic, message.log_time, plain(decoded)


def main():
    kind, path = sys.argv[1], sys.argv[2]
    for topic, t, msg in (with_rosbags if kind == "rosbags" else with_mcap)(path):
        print(json.dumps({"topic": topic, "log_time": t, "msg": msg}))


if __name__ == "__main__":
    main()
