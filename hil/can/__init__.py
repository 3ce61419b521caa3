"""The CAN link: DBC codec, E2E counter and CRC, the python-can bus, CAN logs, bus load."""
