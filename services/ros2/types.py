"""The ROS 2 message types: rosbags' typestore of a distro (Jazzy by default, Humble selectable) with the
vision_msgs 4.x definitions of services/ros2/msg registered, and the CDR (de)serialisation every ROS 2
path here uses (a bag's messages and the DDS bridge's are the same bytes)."""
from __future__ import annotations

import functools
from pathlib import Path

MSG_DIR = Path(__file__).with_name("msg")
"""Message definitions the typestores lack (vision_msgs), one ``<package>/<Name>.msg`` each."""
DISTROS = ("jazzy", "humble")
"""ROS 2 distributions whose message set the mapping speaks (rosbags' Stores.ROS2_JAZZY / ROS2_HUMBLE)."""
INSTALL_HINT = "pip install -e '.[ros2]'"


class Ros2Missing(RuntimeError):
    """The [ros2] extra is not installed; the message is the one line to print."""


@functools.cache
def typestore(distro: str = "jazzy"):
    """The distro's typestore with the project's vision_msgs registered (cached: one per distro)."""
    if distro not in DISTROS:
        raise ValueError(f"unknown ROS 2 distro {distro!r}; known: {', '.join(DISTROS)}")
    try:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    except ImportError:
        raise Ros2Missing(f"ROS 2 support needs the rosbags package: {INSTALL_HINT}") from None
    store = get_typestore(Stores.ROS2_JAZZY if distro == "jazzy" else Stores.ROS2_HUMBLE)
    types: dict = {}
    for path in sorted(MSG_DIR.glob("*/*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"{path.parent.name}/msg/{path.stem}"))
    store.register(types)
    return store
