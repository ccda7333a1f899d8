"""The ODIN CAN bus: the DBC database, its cantools codec, the bus factory and the candump logger.

The database ``odin.dbc`` is the one definition of every frame; docs/can-protocol.md explains it.
"""

from odin_fc.protocol.can.bus import BusSpecError, open_bus
from odin_fc.protocol.can.codec import (
    DBC_PATH,
    CodecError,
    EscFault,
    MessageCodec,
    decode,
    decode_strict,
    encode,
    encode_thruster_command,
    frame_id,
    load_database,
    message_codec,
    thruster_command_name,
    thruster_of,
    thruster_status_name,
)
from odin_fc.protocol.can.logger import CandumpLogger

__all__ = [
    "DBC_PATH",
    "BusSpecError",
    "CandumpLogger",
    "CodecError",
    "EscFault",
    "MessageCodec",
    "decode",
    "decode_strict",
    "encode",
    "encode_thruster_command",
    "frame_id",
    "load_database",
    "message_codec",
    "open_bus",
    "thruster_command_name",
    "thruster_of",
    "thruster_status_name",
]
