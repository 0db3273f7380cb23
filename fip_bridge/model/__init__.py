"""The network layer: Fast Inertial Poser (``fip``), its frame-by-frame streaming wrapper
and checkpoint I/O (``stream``).

Public API::

    from fip_bridge.model import FIP, FIPStream, save_checkpoint, load_checkpoint
"""

from .fip import (
    FIP, HalfBodyRegressor, InitialLeafRegressor, SharedIntegralRegressor, TPoseRegressor,
    TreeIKSolver, MLPIKSolver,
)
from . import onnx_export  # noqa: F401,E402  (registers FastFIPStream's ONNX Runtime backend)
from .stream import (
    ARCHITECTURES, DEFAULT_CHECKPOINT, FIPStream, load_checkpoint, load_default, make_stream,
    resolve_checkpoint, save_checkpoint,
)

__all__ = [
    "ARCHITECTURES", "DEFAULT_CHECKPOINT", "FIP", "FIPStream", "load_default", "make_stream", "resolve_checkpoint", "HalfBodyRegressor", "InitialLeafRegressor", "MLPIKSolver",
    "SharedIntegralRegressor", "TPoseRegressor", "TreeIKSolver", "load_checkpoint",
    "save_checkpoint",
]
