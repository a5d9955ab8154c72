"""lvadcore: a fast CVS + HVAD simulator (Rust core, Python face) for LVAD physiological-control research.

>>> import lvadcore
>>> r = lvadcore.simulate(lvadcore.Patient.from_preset("default"), speed=2800, duration=20)
>>> r.summary()["co"]  # doctest: +SKIP
"""

from lvadcore import errors
from lvadcore._core import __version__
from lvadcore.control import ControllerConfig
from lvadcore.loop import ClosedLoopResult, run
from lvadcore.patient import Patient, parameter_table, presets
from lvadcore.protocol import Protocol
from lvadcore.result import SimulationResult
from lvadcore.simulate import simulate

__all__ = [
    "ClosedLoopResult",
    "ControllerConfig",
    "Patient",
    "Protocol",
    "SimulationResult",
    "__version__",
    "errors",
    "parameter_table",
    "presets",
    "run",
    "simulate",
]
