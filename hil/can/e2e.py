"""E2E protection of the link's frames: CRC-8 SAE J1850 and the alive counter.

Every frame of the DBC is classic CAN, 8 bytes, protected AUTOSAR E2E profile-1 style::

    byte 0        CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xor-out 0xFF, not reflected) over
                  [E2E_DataID low byte, E2E_DataID high byte, byte 1, ..., byte 7]
    byte 1 bits 0-3   alive counter, +1 mod 16 per frame of that message

(Strict AUTOSAR profile 1 chains the library CRC so that its effective start value is 0x00; this
link uses the plain SAE J1850 parameters instead, whose published check value is
``crc8_sae_j1850(b"123456789") == 0x4B``, SAE J1850 / AUTOSAR "Specification of CRC Routines"
§7.2.1.1.)
"""

from __future__ import annotations

from typing import Iterable

__all__ = ["CRC8_TABLE", "crc8_register", "crc8_sae_j1850", "e2e_seed", "e2e_crc", "COUNTER_MODULO"]

#: The alive counter wraps at this value (4 bits).
COUNTER_MODULO = 16


def _crc8_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


#: 256-entry lookup table of the MSB-first CRC-8 with polynomial 0x1D.
CRC8_TABLE = _crc8_table(0x1D)


def crc8_register(data: bytes | Iterable[int], register: int = 0xFF) -> int:
    """Run the CRC-8 (poly 0x1D) shift register over ``data`` from ``register`` (no xor-out).

    Parameters
    ----------
    data : bytes or iterable of int (0..255)
    register : int
        Start value of the 8-bit register.

    Returns
    -------
    int
        The register after the last byte.
    """
    table = CRC8_TABLE
    for b in data:
        register = table[register ^ b]
    return register


def crc8_sae_j1850(data: bytes | Iterable[int]) -> int:
    """CRC-8 SAE J1850: poly 0x1D, init 0xFF, xor-out 0xFF, not reflected (check value 0x4B)."""
    return crc8_register(data, 0xFF) ^ 0xFF


def e2e_seed(data_id: int) -> int:
    """The CRC register after the two E2E data-id bytes (low, high) of a message: the start value
    for :func:`crc8_register` over bytes 1..7 of its frames."""
    return crc8_register((data_id & 0xFF, (data_id >> 8) & 0xFF))


def e2e_crc(data_id: int, data: bytes, seed: int | None = None) -> int:
    """The E2E CRC of an 8-byte frame: CRC-8 SAE J1850 over the data id (lo, hi) and ``data[1:]``.

    ``seed`` (``e2e_seed(data_id)``, if the caller keeps it per message) skips the two id bytes.
    """
    reg = e2e_seed(data_id) if seed is None else seed
    return crc8_register(data[1:], reg) ^ 0xFF
