"""The AscTec backend: codecs on the protocol notes' byte fixtures, the emulator, the HAL contract, link faults."""

from __future__ import annotations

import pytest

from hal.asctec.backend import AscTecBackend, AscTecParams
from tests.hal_contract import HalContract


class TestAscTecLlContract(HalContract):
    def make_backend(self):
        return AscTecBackend(AscTecParams(transport="ll"), seed=3)


class TestAscTecHlContract(HalContract):
    def make_backend(self):
        return AscTecBackend(AscTecParams(transport="hl"), seed=3)
