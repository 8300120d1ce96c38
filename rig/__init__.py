"""rig: software for the RML Glove index-finger linkage test rig."""

from rig.errors import RigError

__version__ = "0.1.0"
__all__ = ["RigError", "__version__"]
