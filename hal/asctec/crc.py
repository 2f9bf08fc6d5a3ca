"""CRC16 of the AscTec links: reflected CCITT (poly 0x8408 LSB first), initial value 0x00FF, no final XOR.

One routine serves the LL ``>*>`` frames (over the payload) and the ETH HL frames (over id, flag and
payload). `fastcrc`'s "kermit" variant is the same reflected CCITT CRC with init 0; it takes the
register start value as `initial`, so init 0x00FF reproduces AscTec's routine (check value 0x9DB8).
"""

from __future__ import annotations

import fastcrc

CRC_INIT = 0x00FF
CHECK_VALUE = 0x9DB8  # crc16(b"123456789"), protocol notes section 1.4


def crc16(data: bytes | bytearray | memoryview, initial: int = CRC_INIT) -> int:
    """CRC16 of `data`, continuing from `initial` (chain calls to cover several buffers)."""
    return fastcrc.crc16.kermit(bytes(data), initial)
