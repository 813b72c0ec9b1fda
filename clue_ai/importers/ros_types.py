"""ROS message definitions the importer ships, so bags can be read with ``rosbags`` and no ROS install.

``sensor_msgs`` and ``std_msgs`` come with rosbags' stores; ``audio_common_msgs`` (ros-drivers/audio_common)
and ``baxter_core_msgs`` (RethinkRobotics/baxter_common) do not, so their ``.msg`` text is kept here verbatim
in field order (comments dropped) and registered into a typestore. A bag's own embedded definitions win
when present; these fill in for bags recorded without them.
"""

from __future__ import annotations

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

MESSAGE_DEFINITIONS: dict[str, str] = {
    "audio_common_msgs/msg/AudioData": "uint8[] data\n",
    "audio_common_msgs/msg/AudioDataStamped": "std_msgs/Header header\naudio_common_msgs/AudioData audio\n",
    "audio_common_msgs/msg/AudioInfo": (
        "uint8 channels\nuint32 sample_rate\nstring sample_format\nuint32 bitrate\nstring coding_format\n"
    ),
    "baxter_core_msgs/msg/EndEffectorState": (
        "time timestamp\n"
        "uint32 id\n"
        "uint8 STATE_FALSE=0\nuint8 STATE_TRUE=1\nuint8 STATE_UNKNOWN=2\n"
        "uint8 enabled\nuint8 calibrated\nuint8 ready\nuint8 moving\nuint8 gripping\nuint8 missed\nuint8 error\n"
        "uint8 reverse\n"
        "float32 position\nfloat32 POSITION_CLOSED=0.0\nfloat32 POSITION_OPEN=100.0\n"
        "float32 force\nfloat32 FORCE_MIN=0.0\nfloat32 FORCE_MAX=100.0\n"
        "string state\nstring command\nstring command_sender\nuint32 command_sequence\n"
    ),
}
"""Shipped definitions. EndEffectorState's position and force are percentages (0 closed .. 100 open; 0 .. 100
of the gripper's maximum force)."""


def shipped_types() -> dict:
    """The shipped definitions parsed into rosbags' type dictionary."""
    types: dict = {}
    for name, text in MESSAGE_DEFINITIONS.items():
        types.update(get_types_from_msg(text, name))
    return types


def typestore(ros1: bool) -> Typestore:
    """A typestore with the standard messages of ROS1 Noetic or ROS2 Humble plus the shipped ones."""
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    store.register(shipped_types())
    return store


def fill_missing(store: Typestore, fallback: Typestore) -> None:
    """Register into ``store`` (built from a bag's embedded definitions) every type it lacks from ``fallback``."""
    missing = {name: fallback.fielddefs[name] for name in fallback.fielddefs.keys() - store.fielddefs.keys()}
    if missing:
        store.register(missing)
