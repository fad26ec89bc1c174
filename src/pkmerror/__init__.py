"""pkmerror: geometric accuracy design of parallel kinematic machines.

Screw-theory error models, sensitivity and error propagation of the over-constrained
2PRU-1PRS spindle head of Shen, Tang, Fang (Machines 2024, 12(9), 651), and of other
P-R-(U|S) heads from the same engine.  Units: mm and rad everywhere.
"""

from .errors_base import InputError, PkmError, PresetError
from .mechanism import Mechanism, load_mechanism, presets
from .kinematics import forward_kinematics, inverse_kinematics
from .errors import error_table, source_errors
from .wrenches import actuation_wrenches, constraint_wrenches
from .model import ErrorModel
from .tolerances import Tolerances

__version__ = "0.1.0"

__all__ = [
    "PkmError", "PresetError", "InputError",
    "Mechanism", "load_mechanism", "presets",
    "inverse_kinematics", "forward_kinematics",
    "source_errors", "error_table",
    "constraint_wrenches", "actuation_wrenches",
    "ErrorModel", "Tolerances",
]


def __getattr__(name):
    # Heavier layers load on first use so `import pkmerror` stays fast.
    lazy = {
        "reachable_workspace": ("workspace", "reachable_workspace"),
        "propagation_indices": ("propagation", "propagation_indices"),
        "Study": ("study", "Study"),
        "open_result": ("study", "open_result"),
        "allocate_tolerances": ("synthesis", "allocate_tolerances"),
        "calibrate": ("calibration", "calibrate"),
        "simulate_measurements": ("calibration", "simulate_measurements"),
        "sobol_indices": ("globalsens", "sobol_indices"),
        "sweep": ("sweep", "sweep"),
    }
    if name in lazy:
        import importlib

        module, attr = lazy[name]
        return getattr(importlib.import_module(f".{module}", __name__), attr)
    raise AttributeError(f"module 'pkmerror' has no attribute {name!r}")
