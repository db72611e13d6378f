"""Hardware in the loop: the Plant FMU swapped for a CAN gateway to the joint cards.

    Gateway      hil.gateway: the Plant's ports, talking to the cards over python-can
    CardEmulator hil.emulator: the Plant FMU behind the cards' protocol, with fault injection
    Protocol     hil.protocol: the cards' messages as a DBC file plus a mapping
    Cia402Gateway hil.drive402: CiA 402 drives instead of the AIC cards; imported here so that
                 its profile is registered with Gateway (a mapping's `profile = "cia402"`)
"""
from . import drive402  # noqa: F401  (registers the cia402 profile)
from .emulator import CardEmulator, Faults
from .gateway import Gateway, HilFault
from .protocol import Protocol, ProtocolError

__all__ = ["CardEmulator", "Faults", "Gateway", "HilFault", "Protocol", "ProtocolError"]
