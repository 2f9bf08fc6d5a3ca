"""AscTec Pelican backend: the LL serial protocol and the ETH HL interface, with a device emulator.

`AscTecBackend` (backend.py) talks to the vehicle through one of two transports: "ll", the
AutoPilot LL processor's scientific serial interface (``>*>`` framing, polled), or "hl", the ETH
``asctec_mav_framework`` HL firmware (``a*>`` framing, subscribed streams). The codecs are pure
functions (codec_ll.py, codec_hl.py, crc.py, scaling.py); emulator.py is the device side that
speaks the same bytes on a pseudo-terminal, driven by the simulator's dynamics.
"""
