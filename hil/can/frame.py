"""The frame object of the link: a :class:`can.Message` whose deep copy is built directly.

python-can's virtual bus hands every receiver ``copy.deepcopy(msg)``; ``can.Message.__deepcopy__``
deep-copies the channel and the data through :func:`copy.deepcopy` again. A :class:`LinkFrame` has
the same fields and the same copy semantics (a new message with its own ``bytearray`` of data; the
channel, a hashable name, is shared as deepcopy shares immutables) from one constructor call.
"""

from __future__ import annotations

import can

__all__ = ["LinkFrame", "data_frame"]


class LinkFrame(can.Message):
    """A :class:`can.Message` (every field, every method) with a direct ``__deepcopy__``."""

    __slots__ = ()

    def __deepcopy__(self, memo) -> "LinkFrame":
        channel = self.channel
        if not isinstance(channel, (str, int, type(None))):     # anything else: deep-copied, as python-can does
            import copy
            channel = copy.deepcopy(channel, memo)
        return LinkFrame(self.timestamp, self.arbitration_id, self.is_extended_id, self.is_remote_frame,
                         self.is_error_frame, channel, self.dlc, bytearray(self.data), self.is_fd, self.is_rx,
                         self.bitrate_switch, self.error_state_indicator)


def data_frame(frame_id: int, data: bytearray) -> LinkFrame:
    """A classic data frame with an 11-bit ``frame_id`` and ``data`` (``dlc = len(data)``)."""
    return LinkFrame(0.0, frame_id, False, False, False, None, len(data), data)
