"""AscTec Pelican backend: the LL serial protocol and the ETH HL interface, with a device emulator.

`AscTecBackend` (backend.py) talks to the vehicle through one of two transports: "ll", the
AutoPilot LL processor's scientific serial interface (``>*>`` framing, polled), or "hl", the ETH
``asctec_mav_framework`` HL firmware (``a*>`` framing, subscribed streams); session.py is the host
side of each protocol, params.py the mission parameters. The codecs are pure functions
(codec_ll.py, codec_hl.py, crc.py, scaling.py). emulator.py is the device side that speaks the same
bytes on a pseudo-terminal, running the boards' firmware (firmware.py) on the simulator's dynamics;
it is imported only when a mission asks for it. Firmware variants are parameters: the LL's telemetry
sign generation (`ll_firmware`, scaling.LL_FIRMWARES) and the HL's HLI_IMU layout (`hl_imu_bytes`,
codec_hl.HLI_IMU_LAYOUTS), each cited to the source that defines it.
"""
