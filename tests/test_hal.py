"""The HAL contract run against every backend that exists."""

from hal.sim.backend import SimBackend
from tests.hal_contract import HalContract


class TestSimBackendContract(HalContract):
    def make_backend(self):
        return SimBackend(seed=3)
