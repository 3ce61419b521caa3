"""The CAN link: DBC codec, E2E counter and CRC, the python-can bus, CAN logs, bus load.

Modules, along the data flow::

    legs_m --codec.LinkSender / LinkCodec (DBC, e2e CRC + counter)--> frame.LinkFrame
           --bus.CanLink.send (python-can bus, log.open_log writer, bus load)--> bus
    bus --bus.CanLink.drain--> frames --LinkCodec.unpack_legs / decode--> values

``e2e``: CRC-8 SAE J1850 and the E2E CRC; ``codec``: the DBC codec and the sender's counters;
``frame``: the frame object; ``bus``: the python-can endpoint and wire-time accounting; ``log``:
the python-can writers.
"""

from hil.can.bus import CanLink, LinkStats, fd_frame_time_s, frame_bits
from hil.can.codec import DBC_PATH, FAULTS, REQUESTS, STATES, Decoded, LinkCodec, LinkEncodeError, LinkSender
from hil.can.e2e import CRC8_TABLE, crc8_register, crc8_sae_j1850, e2e_crc
from hil.can.frame import LinkFrame

__all__ = ["CanLink", "LinkCodec", "LinkSender", "LinkStats", "LinkEncodeError", "Decoded", "LinkFrame",
           "DBC_PATH", "REQUESTS", "STATES", "FAULTS", "CRC8_TABLE", "crc8_register", "crc8_sae_j1850",
           "e2e_crc", "frame_bits", "fd_frame_time_s"]
